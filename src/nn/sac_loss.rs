//! SAC losses on the tape (Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and
//! Applications", SAC-v2; OAC paper: Ciosek et al. 2019), as the OAC reference code computes
//! them. All noise is an input, so every loss is a deterministic function of its arguments.
//!
//! - Policy: an [`Mlp`] from observations to `[mean ‖ log σ]` (`2·d` outputs), log σ clamped to
//!   `[LOG_STD_MIN, LOG_STD_MAX] = [−20, 2]`. Reparameterised sample
//!   `u = mean + σ ⊙ ε`, action `a = tanh u`, and
//!   `log π(a|s) = Σᵢ [−½εᵢ² − log σᵢ − ½log 2π − log(1 − tanh² uᵢ)]`
//!   (SAC eq. 26) with the stable form `log(1 − tanh² u) = 2(log 2 − u − softplus(−2u))`.
//! - Critic target (OAC eq. 3): `y = r + γ(1 − terminated)(min_i Q'_targ,i(s', a') − α log π(a'|s'))`,
//!   `a' ~ π(·|s')` with noise `ε'`. Bootstrap through truncation: only `terminated` cuts it.
//! - Critic loss (SAC eq. 5, as MSE per critic): `J_Q = mean_b (Q1(s,a) − y)² + mean_b (Q2(s,a) − y)²`.
//! - Actor loss (OAC eq. 11): `J_π = mean_b (α log π(a_b|s_b) − Q_LB(s_b, a_b))`,
//!   `Q_LB = μ_Q + β_LB σ_Q`, `μ_Q = ½(Q1+Q2)`, `σ_Q = ½|Q1 − Q2|` (`β_LB = −1`: min-double-Q).
//!   Critic weights are constants here (only the policy is differentiated).
//! - α loss (SAC eq. 18 with `log α` as the parameter, as in the OAC/rlkit code):
//!   `J(log α) = −mean_b log α · (log π(a_b|s_b) + H̄)`, `H̄ = −|A|`, `log π` detached.
//!
//! [`SacLosses`] evaluates them over a batch in fixed blocks of [`LOSS_BLOCK_ROWS`] rows in
//! parallel and sums the blocks' gradients in block order: bit-identical for any thread count.
//!
//! One SAC update, in CleanRL's order (critics, then the actor on the updated critics, then α,
//! then the Polyak targets):
//!
//! ```
//! use faer::Mat;
//! use oac2::nn::sac_loss::{self, SacLosses};
//! use oac2::nn::{Activation, Adam, AdamConfig, Init, Mlp};
//! let (obs_dim, d, b) = (3, 2, 8);
//! let mut rng = oac2::rng::stream(0, oac2::rng::Purpose::NetworkInit, 0);
//! let mut new = |sizes: &[usize]| {
//!     Mlp::<f32>::new(sizes, Activation::Relu, Activation::Identity, Init::TorchDefault, &mut rng)
//!         .unwrap()
//! };
//! let (mut q1, mut q2) = (new(&[obs_dim + d, 16, 1]), new(&[obs_dim + d, 16, 1]));
//! let mut policy = new(&[obs_dim, 16, 2 * d]);
//! let (mut q1_targ, mut q2_targ) = (q1.clone(), q2.clone());
//! let cfg = AdamConfig::default();
//! let (mut opt_q1, mut opt_q2) = (Adam::new(cfg, &q1.param_lens()), Adam::new(cfg, &q2.param_lens()));
//! let mut opt_pi = Adam::new(cfg, &policy.param_lens());
//! let (mut log_alpha, mut opt_alpha) = ([0.0f32], Adam::new(cfg, &[1]));
//! // A replay batch and the update's standard-normal noise (from oac2::rng streams in practice).
//! let obs = Mat::<f32>::from_fn(b, obs_dim, |i, j| (i + j) as f32 * 0.1);
//! let act = Mat::<f32>::from_fn(b, d, |i, j| ((i * j) as f32 * 0.3).sin());
//! let next_obs = obs.clone();
//! let (noise, next_noise) = (Mat::<f32>::zeros(b, d), Mat::<f32>::zeros(b, d));
//! let (reward, terminated) = (vec![1.0f32; b], vec![false; b]);
//!
//! let mut losses = SacLosses::new();
//! let alpha = (log_alpha[0] as f64).exp();
//! let y = losses.soft_q_target(&policy, &q1_targ, &q2_targ, next_obs.as_ref(),
//!     next_noise.as_ref(), &reward, &terminated, 0.99, alpha).unwrap();        // eq. 3
//! let cg = losses.critic(&q1, &q2, obs.as_ref(), act.as_ref(), &y).unwrap(); // eq. 5
//! opt_q1.step(&mut q1.params_mut(), cg.q1).unwrap();
//! opt_q2.step(&mut q2.params_mut(), cg.q2).unwrap();
//! let ag = losses.actor(&policy, &q1, &q2, obs.as_ref(), noise.as_ref(), alpha, -1.0).unwrap();
//! opt_pi.step(&mut policy.params_mut(), ag.policy).unwrap();                  // eq. 11
//! let (_, g) = sac_loss::alpha_loss_and_grad(log_alpha[0], ag.log_prob, -(d as f64)).unwrap();
//! opt_alpha.step(&mut [&mut log_alpha[..]], &[&[g][..]]).unwrap();            // eq. 18
//! q1_targ.soft_update_from(&q1, 0.005);
//! q2_targ.soft_update_from(&q2, 0.005);
//! ```

use super::{Mlp, MlpVars, NnError, check_finite, mat_entries};
use crate::autodiff::{Real, Tape, Var, Workspace};
use faer::MatRef;
use rayon::prelude::*;

/// Lower clamp of the policy's log σ.
pub const LOG_STD_MIN: f64 = -20.0;
/// Upper clamp of the policy's log σ.
pub const LOG_STD_MAX: f64 = 2.0;
/// Rows per parallel block of [`SacLosses`] (fixed).
pub const LOSS_BLOCK_ROWS: usize = 64;

/// The nodes of a reparameterised tanh-Gaussian policy sample.
#[derive(Clone, Debug)]
pub struct PolicySample {
    /// `B × d` mean of `u`.
    pub mean: Var,
    /// `B × d` clamped log σ.
    pub log_std: Var,
    /// `B × d` pre-tanh sample `u = mean + σ ⊙ ε`.
    pub u: Var,
    /// `B × d` action `tanh u`.
    pub action: Var,
    /// `B × 1` `log π(a|s)` with the tanh correction.
    pub log_prob: Var,
    /// The policy's parameter leaves ([`Mlp::params`] order).
    pub params: Vec<Var>,
}

/// Records `π(·|s)` and a reparameterised sample (see the module docs) for `obs` (`B × obs_dim`)
/// and standard-normal `noise` (`B × d`) on the tape.
///
/// # Panics
/// If `policy`'s widths do not fit (`in = obs_dim`, `out = 2·d`).
pub fn policy_sample<'p, T: Real>(
    tape: &mut Tape<'p, T>,
    policy: &'p Mlp<T>,
    obs: Var,
    noise: Var,
    grad: bool,
) -> PolicySample {
    let d = tape.shape(noise).1;
    assert_eq!(policy.out_dim(), 2 * d, "policy outputs [mean ‖ log σ]");
    let MlpVars { out, params } = policy.on_tape(tape, obs, grad);
    let mean = tape.slice_cols(out, 0, d);
    let raw = tape.slice_cols(out, d, d);
    let log_std = tape.clamp(raw, LOG_STD_MIN, LOG_STD_MAX);
    let std = tape.exp(log_std);
    let spread = tape.mul(std, noise);
    let u = tape.add(mean, spread);
    let action = tape.tanh(u);
    // log(1 − tanh² u) = 2(log 2 − u − softplus(−2u)).
    let m2u = tape.scale(u, -2.0);
    let sp = tape.softplus(m2u);
    let u_sp = tape.add(u, sp);
    let neg = tape.scale(u_sp, -2.0);
    let log_jac = tape.add_scalar(neg, 2.0 * std::f64::consts::LN_2);
    let eps2 = tape.square(noise);
    let gauss = tape.scale(eps2, -0.5);
    let g2 = tape.sub(gauss, log_std);
    let per = tape.sub(g2, log_jac);
    let per = tape.add_scalar(per, -0.5 * (2.0 * std::f64::consts::PI).ln());
    let log_prob = tape.sum_cols(per);
    PolicySample {
        mean,
        log_std,
        u,
        action,
        log_prob,
        params,
    }
}

/// The policy's `μ_T` and `σ_T = exp(clamp(log σ, −20, 2))` for a batch of observations
/// (`B × obs_dim`, f32 or f64), as f64 `B × d` matrices: the target policy the exploration maths
/// starts from (OAC eq. 10, OAC2 eq. 14).
pub fn policy_mean_std<T: Real, U: Real>(
    policy: &Mlp<T>,
    obs: MatRef<'_, U>,
) -> Result<(faer::Mat<f64>, faer::Mat<f64>), NnError> {
    check_rows("policy input width (obs_dim)", policy.in_dim(), obs.ncols())?;
    if !policy.out_dim().is_multiple_of(2) {
        return Err(NnError::Shape {
            what: "policy output width (2·act_dim, even)",
            expected: policy.out_dim() + 1,
            got: policy.out_dim(),
        });
    }
    check_finite("obs", mat_entries(obs))?;
    let d = policy.out_dim() / 2;
    let out = policy.forward(obs);
    let mean = faer::Mat::from_fn(obs.nrows(), d, |i, j| out[(i, j)].to_f64());
    let std = faer::Mat::from_fn(obs.nrows(), d, |i, j| {
        out[(i, d + j)]
            .to_f64()
            .clamp(LOG_STD_MIN, LOG_STD_MAX)
            .exp()
    });
    check_finite("policy mean", mat_entries(mean.as_ref()))?;
    check_finite("policy std", mat_entries(std.as_ref()))?;
    Ok((mean, std))
}

/// `½(Q1+Q2) + β·½|Q1 − Q2|` of two `B × 1` nodes (`β = β_UB` for Q_UB, `β_LB` for Q_LB).
pub fn q_bound<T: Real>(tape: &mut Tape<'_, T>, q1: Var, q2: Var, beta: f64) -> Var {
    let s = tape.add(q1, q2);
    let mean = tape.scale(s, 0.5);
    let diff = tape.sub(q1, q2);
    let spread = tape.abs(diff);
    let bonus = tape.scale(spread, 0.5 * beta);
    tape.add(mean, bonus)
}

/// The critic loss of one block of rows (SAC eq. 5): `Σ_b [(Q1 − y)² + (Q2 − y)²] / total_rows`.
/// Returns `(loss, q1 vars, q2 vars)`; both critics' parameters are differentiated.
pub fn critic_loss<'p, T: Real>(
    tape: &mut Tape<'p, T>,
    q1: &'p Mlp<T>,
    q2: &'p Mlp<T>,
    obs: Var,
    action: Var,
    target: Var,
    total_rows: usize,
) -> (Var, MlpVars, MlpVars) {
    let x = tape.concat_cols(obs, action);
    let inv = 1.0 / total_rows.max(1) as f64;
    let mut parts = Vec::with_capacity(2);
    let mut vars = Vec::with_capacity(2);
    for q in [q1, q2] {
        let mv = q.on_tape(tape, x, true);
        let e = tape.sub(mv.out, target);
        let e2 = tape.square(e);
        let s = tape.sum(e2);
        parts.push(tape.scale(s, inv));
        vars.push(mv);
    }
    let loss = tape.add(parts[0], parts[1]);
    let v2 = vars.pop().expect("two critics");
    let v1 = vars.pop().expect("two critics");
    (loss, v1, v2)
}

/// The actor loss of one block of rows (OAC eq. 11): `Σ_b (α log π − Q_LB) / total_rows`.
/// Critics are constants; the policy is differentiated.
#[allow(clippy::too_many_arguments)]
pub fn actor_loss<'p, T: Real>(
    tape: &mut Tape<'p, T>,
    policy: &'p Mlp<T>,
    q1: &'p Mlp<T>,
    q2: &'p Mlp<T>,
    obs: Var,
    noise: Var,
    alpha: f64,
    beta_lb: f64,
    total_rows: usize,
) -> (Var, PolicySample) {
    let ps = policy_sample(tape, policy, obs, noise, true);
    let x = tape.concat_cols(obs, ps.action);
    let o1 = q1.on_tape(tape, x, false).out;
    let o2 = q2.on_tape(tape, x, false).out;
    let qlb = q_bound(tape, o1, o2, beta_lb);
    let alp = tape.scale(ps.log_prob, alpha);
    let per = tape.sub(alp, qlb);
    let s = tape.sum(per);
    let loss = tape.scale(s, 1.0 / total_rows.max(1) as f64);
    (loss, ps)
}

/// The α loss (SAC eq. 18, `log α` parameterisation): `−log α · Σ_b (log π_b + H̄) / total_rows`
/// with `log π` a constant `B × 1` node. Returns `(loss, log α leaf)`.
pub fn alpha_loss<'p, T: Real>(
    tape: &mut Tape<'p, T>,
    log_alpha: &'p [T],
    log_prob: Var,
    target_entropy: f64,
    total_rows: usize,
) -> (Var, Var) {
    let la = tape.param(1, 1, log_alpha);
    let c = tape.add_scalar(log_prob, target_entropy);
    let s = tape.sum(c);
    let p = tape.mul(la, s);
    (tape.scale(p, -1.0 / total_rows.max(1) as f64), la)
}

/// Gradients of the critic loss for both critics (borrowed from [`SacLosses`]).
#[derive(Debug)]
pub struct CriticGrads<'a, T> {
    /// `J_Q` (sum of both critics' MSE).
    pub loss: f64,
    /// `∂J_Q/∂θ₁` in [`Mlp::params`] order.
    pub q1: &'a [Vec<T>],
    /// `∂J_Q/∂θ₂` in [`Mlp::params`] order.
    pub q2: &'a [Vec<T>],
}

/// Gradients of the actor loss (borrowed from [`SacLosses`]).
#[derive(Debug)]
pub struct ActorGrads<'a, T> {
    /// `J_π`.
    pub loss: f64,
    /// `∂J_π/∂φ` in [`Mlp::params`] order.
    pub policy: &'a [Vec<T>],
    /// `log π(a_b|s_b)` of the sampled actions, `B` entries (input of the α loss).
    pub log_prob: &'a [T],
}

/// Evaluates the SAC losses and their gradients over a batch, reusing buffers across calls.
#[derive(Default)]
pub struct SacLosses<T: Real> {
    /// One set of block workspaces per loss graph (target, critic, actor), so each graph
    /// finds its own buffer sizes again on the next call.
    workspaces: [Vec<Workspace<T>>; 3],
    grads: Vec<Vec<T>>,
    extra: Vec<T>,
}

/// What a block's tape returns: the loss, the parameter leaves per group, and an optional
/// `B × 1` node whose values are collected.
struct BlockOut {
    loss: Var,
    params: Vec<Var>,
    extra: Option<Var>,
}

fn check_rows(what: &'static str, expected: usize, got: usize) -> Result<(), NnError> {
    if expected != got {
        return Err(NnError::Shape {
            what,
            expected,
            got,
        });
    }
    Ok(())
}

impl<T: Real> SacLosses<T> {
    pub fn new() -> Self {
        SacLosses {
            workspaces: [Vec::new(), Vec::new(), Vec::new()],
            grads: Vec::new(),
            extra: Vec::new(),
        }
    }

    /// Runs `build` on every block of `rows` in parallel, back-propagates each block's loss, and
    /// sums losses and gradients in block order into `self.grads` (one entry per returned
    /// parameter, lengths `lens`); extra values go to `self.extra` (row order).
    fn run_blocks<'m, F>(
        &mut self,
        graph: usize,
        rows: usize,
        lens: &[usize],
        backward: bool,
        build: F,
    ) -> f64
    where
        F: Fn(&mut Tape<'m, T>, usize, usize) -> BlockOut + Sync,
    {
        let blocks = rows.div_ceil(LOSS_BLOCK_ROWS).max(1);
        let wss = &mut self.workspaces[graph];
        if wss.len() < blocks {
            wss.resize_with(blocks, Workspace::new);
        }
        let one = |(bi, ws): (usize, &mut Workspace<T>)| -> (f64, BlockOut) {
            let start = bi * LOSS_BLOCK_ROWS;
            let len = LOSS_BLOCK_ROWS.min(rows - start.min(rows));
            let mut tape: Tape<'m, T> = Tape::with_workspace(std::mem::take(ws));
            let out = build(&mut tape, start, len);
            if backward {
                tape.backward(out.loss).expect("loss node is on the tape");
            }
            let loss = tape.value(out.loss)[0].to_f64();
            // Keep the extra values in the value slot of the node; read back below.
            *ws = tape.into_workspace();
            (loss, out)
        };
        let results: Vec<(f64, BlockOut)> = if blocks == 1 {
            vec![one((0, &mut wss[0]))]
        } else {
            wss[..blocks].par_iter_mut().enumerate().map(one).collect()
        };
        // Fixed-order reduction: block 0 is copied, later blocks added in order.
        self.grads.resize_with(lens.len(), Vec::new);
        for (g, &n) in self.grads.iter_mut().zip(lens) {
            g.resize(n, T::ZERO);
        }
        self.extra.clear();
        let mut loss = 0.0;
        for (bi, (l, out)) in results.iter().enumerate() {
            loss += l;
            let ws = &self.workspaces[graph][bi];
            if backward {
                for (g, p) in self.grads.iter_mut().zip(&out.params) {
                    let src = &ws.adjs[p.0][..g.len()];
                    if bi == 0 {
                        g.copy_from_slice(src);
                    } else {
                        for (d, &s) in g.iter_mut().zip(src) {
                            *d += s;
                        }
                    }
                }
            }
            if let Some(e) = out.extra {
                self.extra.extend_from_slice(&ws.vals[e.0]);
            }
        }
        loss
    }

    /// The soft target `y` of OAC eq. 3 for a batch (`B` entries): `next_obs` `B × obs_dim`,
    /// `next_noise` `B × d` (standard normal), `reward`, `terminated` (`B`), discount `gamma`,
    /// temperature `alpha`. No gradients.
    #[allow(clippy::too_many_arguments)]
    pub fn soft_q_target(
        &mut self,
        policy: &Mlp<T>,
        q1_targ: &Mlp<T>,
        q2_targ: &Mlp<T>,
        next_obs: MatRef<'_, T>,
        next_noise: MatRef<'_, T>,
        reward: &[T],
        terminated: &[bool],
        gamma: f64,
        alpha: f64,
    ) -> Result<Vec<T>, NnError> {
        let b = next_obs.nrows();
        check_rows("rows of next_noise", b, next_noise.nrows())?;
        check_rows("length of reward", b, reward.len())?;
        check_rows("length of terminated", b, terminated.len())?;
        check_policy(policy, next_obs.ncols(), next_noise.ncols())?;
        check_critic(q1_targ, 1, next_obs.ncols() + next_noise.ncols())?;
        check_critic(q2_targ, 2, next_obs.ncols() + next_noise.ncols())?;
        check_finite("next_obs", mat_entries(next_obs))?;
        check_finite("next_noise", mat_entries(next_noise))?;
        check_finite("reward", reward.iter().copied())?;
        self.run_blocks(0, b, &[], false, |tape, start, len| {
            let s = tape.input(next_obs.subrows(start, len), false);
            let e = tape.input(next_noise.subrows(start, len), false);
            let ps = policy_sample(tape, policy, s, e, false);
            let x = tape.concat_cols(s, ps.action);
            let o1 = q1_targ.on_tape(tape, x, false).out;
            let o2 = q2_targ.on_tape(tape, x, false).out;
            let qmin = tape.min(o1, o2);
            let alp = tape.scale(ps.log_prob, alpha);
            let soft = tape.sub(qmin, alp);
            let sum = tape.sum(soft);
            BlockOut {
                loss: sum,
                params: Vec::new(),
                extra: Some(soft),
            }
        });
        let y: Vec<T> = (0..b)
            .map(|i| {
                let cont = if terminated[i] { 0.0 } else { 1.0 };
                T::from_f64(reward[i].to_f64() + gamma * cont * self.extra[i].to_f64())
            })
            .collect();
        check_finite("soft target y", y.iter().copied())?;
        Ok(y)
    }

    /// `J_Q` and its gradients for both critics at `(obs, action)` (`B` rows) with targets `y`.
    pub fn critic(
        &mut self,
        q1: &Mlp<T>,
        q2: &Mlp<T>,
        obs: MatRef<'_, T>,
        action: MatRef<'_, T>,
        target: &[T],
    ) -> Result<CriticGrads<'_, T>, NnError> {
        let b = obs.nrows();
        check_rows("rows of action", b, action.nrows())?;
        check_rows("length of target", b, target.len())?;
        check_critic(q1, 1, obs.ncols() + action.ncols())?;
        check_critic(q2, 2, obs.ncols() + action.ncols())?;
        check_finite("obs", mat_entries(obs))?;
        check_finite("action", mat_entries(action))?;
        check_finite("target", target.iter().copied())?;
        let mut lens = q1.param_lens();
        let n1 = lens.len();
        lens.extend(q2.param_lens());
        let loss = self.run_blocks(1, b, &lens, true, |tape, start, len| {
            let s = tape.input(obs.subrows(start, len), false);
            let a = tape.input(action.subrows(start, len), false);
            let y = tape.input_slice(len, 1, &target[start..start + len], false);
            let (loss, v1, v2) = critic_loss(tape, q1, q2, s, a, y, b);
            let mut params = v1.params;
            params.extend(v2.params);
            BlockOut {
                loss,
                params,
                extra: None,
            }
        });
        check_finite("critic loss", [loss])?;
        Ok(CriticGrads {
            loss,
            q1: &self.grads[..n1],
            q2: &self.grads[n1..],
        })
    }

    /// `J_π` and its gradient for the policy at `obs` with standard-normal `noise` (`B × d`).
    #[allow(clippy::too_many_arguments)]
    pub fn actor(
        &mut self,
        policy: &Mlp<T>,
        q1: &Mlp<T>,
        q2: &Mlp<T>,
        obs: MatRef<'_, T>,
        noise: MatRef<'_, T>,
        alpha: f64,
        beta_lb: f64,
    ) -> Result<ActorGrads<'_, T>, NnError> {
        let b = obs.nrows();
        check_rows("rows of noise", b, noise.nrows())?;
        check_policy(policy, obs.ncols(), noise.ncols())?;
        check_critic(q1, 1, obs.ncols() + noise.ncols())?;
        check_critic(q2, 2, obs.ncols() + noise.ncols())?;
        check_finite("obs", mat_entries(obs))?;
        check_finite("noise", mat_entries(noise))?;
        for (what, v) in [("alpha", alpha), ("beta_lb", beta_lb)] {
            check_finite(what, [v])?;
        }
        let lens = policy.param_lens();
        let loss = self.run_blocks(2, b, &lens, true, |tape, start, len| {
            let s = tape.input(obs.subrows(start, len), false);
            let e = tape.input(noise.subrows(start, len), false);
            let (loss, ps) = actor_loss(tape, policy, q1, q2, s, e, alpha, beta_lb, b);
            BlockOut {
                loss,
                params: ps.params,
                extra: Some(ps.log_prob),
            }
        });
        check_finite("actor loss", [loss])?;
        Ok(ActorGrads {
            loss,
            policy: &self.grads,
            log_prob: &self.extra,
        })
    }
}

/// `(J(log α), ∂J/∂log α)` for the batch's `log π` values (SAC eq. 18, `log α` parameter):
/// `J = −log α · mean_b (log π_b + H̄)`, `H̄ = target_entropy` (`−|A|`).
pub fn alpha_loss_and_grad<T: Real>(
    log_alpha: T,
    log_prob: &[T],
    target_entropy: f64,
) -> Result<(f64, T), NnError> {
    check_finite("log_alpha", [log_alpha])?;
    check_finite("log_prob", log_prob.iter().copied())?;
    let la = [log_alpha];
    let mut tape = Tape::new();
    let lp = tape.input_slice(log_prob.len(), 1, log_prob, false);
    let (loss, lav) = alpha_loss(&mut tape, &la, lp, target_entropy, log_prob.len());
    tape.backward(loss).expect("loss node is on the tape");
    let g = tape.grad(lav).map_or(T::ZERO, |g| g[0]);
    Ok((tape.scalar(loss).to_f64(), g))
}

fn check_policy<T: Real>(policy: &Mlp<T>, obs_dim: usize, d: usize) -> Result<(), NnError> {
    check_rows("policy input width (obs_dim)", policy.in_dim(), obs_dim)?;
    check_rows("policy output width (2·act_dim)", policy.out_dim(), 2 * d)
}

fn check_critic<T: Real>(q: &Mlp<T>, index: usize, in_dim: usize) -> Result<(), NnError> {
    if q.out_dim() != 1 {
        return Err(NnError::CriticOutput {
            index,
            out_dim: q.out_dim(),
        });
    }
    check_rows("critic input width (obs_dim + act_dim)", q.in_dim(), in_dim)
}
