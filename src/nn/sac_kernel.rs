//! The SAC losses and their gradients without a tape: hand-written forward and backward
//! passes over preallocated buffers, the same mathematics as [`super::sac_loss`] (which stays
//! the readable reference; `tests/sac_kernel.rs` checks the two agree).
//!
//! What it saves over the tape, for the same results up to rounding:
//!
//! - whole-batch GEMMs (`B × 256 × 256`) instead of blocks of 64 rows plus a block reduction;
//! - the critics' observation part `b₁ + s·W₁[obs]` is computed once and shared by the critic
//!   loss at `(s, a)` and the actor loss at `(s, π(s))` (same pre-update critics);
//! - the actor loss needs only `∂Q_LB/∂a`: no critic weight gradients, and a row goes back
//!   through critic `i` only if its weight `∂Q_LB/∂Q_i = ½ ± ½β_LB·sign(Q₁ − Q₂)` is non-zero
//!   (for min-double-Q, `β_LB = −1`, each row goes through one critic only);
//! - the two cores work on fixed halves of the work via `rayon::join` (critic 1 | critic 2,
//!   policy at `s'` | policy at `s`, rows `[0, B/2)` | `[B/2, B)`, weight | input gradient of a
//!   layer). The split never depends on the thread count, and every sum has a fixed order, so
//!   the results are bit-identical on any number of threads.
//!
//! All GEMMs run with `faer::Par::Seq`.

use super::sac_loss::{LOG_STD_MAX, LOG_STD_MIN};
use super::{Mlp, NnError, check_finite, mat_entries};
use crate::autodiff::ops;
use crate::autodiff::{Real, Unary};
use faer::{Accum, MatMut, MatRef, Par};

/// One minibatch with the update's standard-normal noise (`B` rows each).
#[derive(Clone, Copy, Debug)]
pub struct KernelBatch<'a, T> {
    /// `B × obs_dim`.
    pub obs: MatRef<'a, T>,
    /// `B × d`.
    pub action: MatRef<'a, T>,
    /// `B`.
    pub reward: &'a [T],
    /// `B × obs_dim`.
    pub next_obs: MatRef<'a, T>,
    /// `B`.
    pub terminated: &'a [bool],
    /// `B × d`, the noise of `a ~ π(·|s)` (actor loss).
    pub noise: MatRef<'a, T>,
    /// `B × d`, the noise of `a' ~ π(·|s')` (soft target).
    pub next_noise: MatRef<'a, T>,
}

/// The networks an update reads (all before the update).
#[derive(Clone, Copy, Debug)]
pub struct KernelNets<'a, T> {
    pub policy: &'a Mlp<T>,
    pub q1: &'a Mlp<T>,
    pub q2: &'a Mlp<T>,
    pub q1_target: &'a Mlp<T>,
    pub q2_target: &'a Mlp<T>,
}

/// Scalars of the losses.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KernelParams {
    /// Discount γ.
    pub gamma: f64,
    /// Temperature α.
    pub alpha: f64,
    /// β_LB of the actor's lower bound (eq. 11).
    pub beta_lb: f64,
}

/// Loss values of [`SacKernel::compute`].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct KernelLosses {
    /// `J_Q` (SAC eq. 5, both critics).
    pub critic: f64,
    /// `J_π` (OAC eq. 11).
    pub actor: f64,
}

/// Per-layer buffers of one MLP pass over `rows` rows (column-major `rows × width`).
#[derive(Default)]
struct Pass<T> {
    /// Pre-activations `z_l`, kept only where the activation's derivative needs them
    /// ([`keeps_pre`]); ReLU layers are activated in place (their mask `z > 0` is `h > 0`).
    z: Vec<Vec<T>>,
    /// Activations `h_l = act(z_l)`.
    h: Vec<Vec<T>>,
    /// Adjoints `∂L/∂h_l`, turned into `∂L/∂z_l` in place.
    dh: Vec<Vec<T>>,
}

impl<T: Real> Pass<T> {
    fn size(&mut self, net: &Mlp<T>, rows: usize) {
        let n = net.layers().len();
        for v in [&mut self.z, &mut self.h, &mut self.dh] {
            v.resize_with(n, Vec::new);
        }
        for (l, (layer, act)) in net.layers().iter().zip(net.activations()).enumerate() {
            let len = rows * layer.out_dim();
            self.z[l].resize(if keeps_pre(act.unary()) { len } else { 0 }, T::ZERO);
            self.h[l].resize(len, T::ZERO);
            self.dh[l].resize(len, T::ZERO);
        }
    }
    fn out(&self) -> &[T] {
        self.h.last().expect("an MLP has a layer")
    }
}

/// Whether a layer with activation `u` stores its pre-activation apart from `h`: not for the
/// identity (`h = z`) nor ReLU (`h > 0 ⇔ z > 0`, so `h` carries the mask).
fn keeps_pre(u: Option<Unary>) -> bool {
    u.is_some_and(|f| f != Unary::Relu)
}

/// Buffers of the actor's pass back through one critic for a subset of rows.
#[derive(Default)]
struct Gather<T> {
    sel: Vec<usize>,
    /// Gathered `z_l`, `h_l` of the selected rows, and adjoints.
    z: Vec<T>,
    h: Vec<T>,
    dz: Vec<T>,
    dh: Vec<T>,
    /// `k × d` gradient with respect to the action columns.
    da: Vec<T>,
}

/// One half of the rows of the actor's pass back through the critics.
#[derive(Default)]
struct ActorHalf<T> {
    through: [Gather<T>; 2],
}

/// Buffers and gradients of the SAC losses, reused across updates.
#[derive(Default)]
pub struct SacKernel<T> {
    /// Policy at `s'` (soft target) and at `s` (actor loss).
    pol_next: Pass<T>,
    pol: Pass<T>,
    /// Target critics at `(s', a')`.
    targ: [Pass<T>; 2],
    /// Critics at `(s, a)` (critic loss) and `(s, π(s))` (actor loss).
    crit: [Pass<T>; 2],
    act: [Pass<T>; 2],
    /// `b₁ + s·W₁[obs rows]` of each critic.
    obs_part: [Vec<T>; 2],
    halves: [ActorHalf<T>; 2],
    /// Sampled actions, log-probabilities and σ of the two policy passes.
    next_action: Vec<T>,
    next_log_prob: Vec<T>,
    action: Vec<T>,
    log_prob: Vec<T>,
    std: Vec<T>,
    /// `∂J_π/∂a` (`B × d`).
    d_action: Vec<T>,
    /// Weights `∂Q_LB/∂Q_i` per row.
    coef: [Vec<T>; 2],
    target: Vec<T>,
    policy_grads: Vec<Vec<T>>,
    critic_grads: [Vec<Vec<T>>; 2],
}

impl<T: Real> SacKernel<T> {
    pub fn new() -> Self {
        Self::default()
    }

    /// `∂J_π/∂φ` of the last [`compute`](Self::compute), in [`Mlp::params`] order.
    pub fn policy_grads(&self) -> &[Vec<T>] {
        &self.policy_grads
    }

    /// `∂J_Q/∂θ_i` of the last compute (`i` = 0, 1), in [`Mlp::params`] order.
    pub fn critic_grads(&self, i: usize) -> &[Vec<T>] {
        &self.critic_grads[i]
    }

    /// `log π(a_b|s_b)` of the actor loss's samples (`B`; input of the α loss).
    pub fn log_prob(&self) -> &[T] {
        &self.log_prob
    }

    /// The soft targets `y` (OAC eq. 3, `B`).
    pub fn target(&self) -> &[T] {
        &self.target
    }

    /// Evaluates the soft target (eq. 3), the critic loss (SAC eq. 5) and the actor loss
    /// (OAC eq. 11) with their gradients, as [`super::sac_loss::SacLosses`] does.
    pub fn compute(
        &mut self,
        nets: KernelNets<'_, T>,
        batch: KernelBatch<'_, T>,
        p: KernelParams,
    ) -> Result<KernelLosses, NnError> {
        let KernelNets {
            policy,
            q1,
            q2,
            q1_target,
            q2_target,
        } = nets;
        let b = batch.obs.nrows();
        let o = batch.obs.ncols();
        let d = batch.action.ncols();
        check("rows of action", b, batch.action.nrows())?;
        check("rows of next_obs", b, batch.next_obs.nrows())?;
        check("columns of next_obs", o, batch.next_obs.ncols())?;
        check("rows of noise", b, batch.noise.nrows())?;
        check("rows of next_noise", b, batch.next_noise.nrows())?;
        check("columns of noise", d, batch.noise.ncols())?;
        check("columns of next_noise", d, batch.next_noise.ncols())?;
        check("length of reward", b, batch.reward.len())?;
        check("length of terminated", b, batch.terminated.len())?;
        check("policy input width (obs_dim)", o, policy.in_dim())?;
        check("policy output width (2·act_dim)", 2 * d, policy.out_dim())?;
        for (i, q) in [q1, q2, q1_target, q2_target].into_iter().enumerate() {
            if q.out_dim() != 1 {
                return Err(NnError::CriticOutput {
                    index: i % 2 + 1,
                    out_dim: q.out_dim(),
                });
            }
            check("critic input width (obs_dim + act_dim)", o + d, q.in_dim())?;
        }
        check_finite("obs", mat_entries(batch.obs))?;
        check_finite("action", mat_entries(batch.action))?;
        check_finite("next_obs", mat_entries(batch.next_obs))?;
        check_finite("noise", mat_entries(batch.noise))?;
        check_finite("next_noise", mat_entries(batch.next_noise))?;
        check_finite("reward", batch.reward.iter().copied())?;
        for (what, v) in [
            ("gamma", p.gamma),
            ("alpha", p.alpha),
            ("beta_lb", p.beta_lb),
        ] {
            check_finite(what, [v])?;
        }
        self.size(nets, b, d);
        let Self {
            pol_next,
            pol,
            targ: [t1, t2],
            crit: [c1, c2],
            act: [a1, a2],
            obs_part: [s1, s2],
            halves: [half0, half1],
            next_action,
            next_log_prob,
            action,
            log_prob,
            std,
            d_action,
            coef: [coef1, coef2],
            target,
            policy_grads,
            critic_grads: [g1, g2],
        } = self;
        let (obs, act) = (batch.obs, batch.action);

        // Phase 1: the policy at s' and at s; each critic's observation part and its
        // values at the replayed (s, a).
        rayon::join(
            || {
                mlp_forward(policy, &[batch.next_obs], None, pol_next, b);
                sample_head(
                    pol_next.out(),
                    batch.next_noise,
                    next_action,
                    next_log_prob,
                    None,
                );
                obs_part(q1, obs, s1, b);
                mlp_forward(q1, &[act], Some((&s1[..], o)), c1, b);
            },
            || {
                mlp_forward(policy, &[obs], None, pol, b);
                sample_head(pol.out(), batch.noise, action, log_prob, Some(std));
                obs_part(q2, obs, s2, b);
                mlp_forward(q2, &[act], Some((&s2[..], o)), c2, b);
            },
        );
        // Phase 2: the target critics at (s', a'), the critics at (s, π(s)).
        let na = MatRef::from_column_major_slice(next_action, b, d);
        let pa = MatRef::from_column_major_slice(action, b, d);
        rayon::join(
            || {
                mlp_forward(q1_target, &[batch.next_obs, na], None, t1, b);
                mlp_forward(q1, &[pa], Some((&s1[..], o)), a1, b);
            },
            || {
                mlp_forward(q2_target, &[batch.next_obs, na], None, t2, b);
                mlp_forward(q2, &[pa], Some((&s2[..], o)), a2, b);
            },
        );

        // Soft target (eq. 3) and the losses' output adjoints.
        let alpha = T::from_f64(p.alpha);
        let inv = T::from_f64(1.0 / b.max(1) as f64);
        let (q1n, q2n) = (t1.out(), t2.out());
        for i in 0..b {
            let qmin = if q1n[i] <= q2n[i] { q1n[i] } else { q2n[i] };
            let soft = qmin - alpha * next_log_prob[i];
            let cont = if batch.terminated[i] { 0.0 } else { 1.0 };
            target[i] = T::from_f64(batch.reward[i].to_f64() + p.gamma * cont * soft.to_f64());
        }
        check_finite("soft target y", target.iter().copied())?;
        let mut critic = 0.0;
        for c in [&mut *c1, &mut *c2] {
            let last = c.z.len() - 1;
            let (q, dq) = (&c.h[last], &mut c.dh[last]);
            let sq = vec_sum_sq(q, target) * inv;
            critic += sq.to_f64();
            for ((g, &q), &y) in dq.iter_mut().zip(q.iter()).zip(target.iter()) {
                let e = q - y;
                *g = (e + e) * inv;
            }
        }
        check_finite("critic loss", [critic])?;
        let (half_lo, half_hi) = (T::from_f64(0.5), T::from_f64(0.5 * p.beta_lb));
        let mut actor = T::ZERO;
        {
            let (qa, qb) = (a1.out(), a2.out());
            for i in 0..b {
                let diff = qa[i] - qb[i];
                let sign = if diff > T::ZERO {
                    T::ONE
                } else if diff < T::ZERO {
                    -T::ONE
                } else {
                    T::ZERO
                };
                let qlb = half_lo * (qa[i] + qb[i]) + half_hi * diff.abs();
                actor += alpha * log_prob[i] - qlb;
                // ∂J_π/∂Q_i = −(½ ± ½β·sign(Q₁ − Q₂)) / B.
                coef1[i] = -(half_lo + half_hi * sign) * inv;
                coef2[i] = -(half_lo - half_hi * sign) * inv;
            }
        }
        let actor = (actor * inv).to_f64();
        check_finite("actor loss", [actor])?;

        // Phase 3: critic i's backward pass (critic loss), and rows [0, B/2) | [B/2, B) of the
        // actor's pass back through the critics to the actions.
        let mid = b / 2;
        let (coef1, coef2) = (&*coef1, &*coef2);
        rayon::join(
            || {
                mlp_backward(q1, &[obs, act], c1, g1, b, false);
                action_grad_half([q1, q2], [&*a1, &*a2], [coef1, coef2], 0..mid, o, b, half0);
            },
            || {
                mlp_backward(q2, &[obs, act], c2, g2, b, false);
                action_grad_half([q1, q2], [&*a1, &*a2], [coef1, coef2], mid..b, o, b, half1);
            },
        );
        // ∂J_π/∂a: critic 1's rows, then critic 2's (a fixed order).
        d_action.fill(T::ZERO);
        for half in [&*half0, &*half1] {
            for g in &half.through {
                let k = g.sel.len();
                for j in 0..d {
                    for (r, &row) in g.sel.iter().enumerate() {
                        d_action[j * b + row] += g.da[j * k + r];
                    }
                }
            }
        }
        // Through the tanh-Gaussian head (see `sample_head`) to [∂mean ‖ ∂raw log σ].
        {
            let last = pol.z.len() - 1;
            let raw = &pol.h[last];
            let dout = &mut pol.dh[last];
            let (lo, hi) = (T::from_f64(LOG_STD_MIN), T::from_f64(LOG_STD_MAX));
            let a_lp = alpha * inv;
            let two = T::from_f64(2.0);
            for j in 0..d {
                for i in 0..b {
                    let k = j * b + i;
                    let a = action[k];
                    // ∂log π/∂u = −∂log(1 − tanh² u)/∂u = 2 tanh u.
                    let gu = a_lp * (two * a) + d_action[k] * (T::ONE - a * a);
                    let eps = *batch.noise.get(i, j);
                    let g_log_std = gu * std[k] * eps - a_lp;
                    let r = raw[(d + j) * b + i];
                    dout[k] = gu;
                    dout[(d + j) * b + i] = if r >= lo && r <= hi {
                        g_log_std
                    } else {
                        T::ZERO
                    };
                }
            }
        }
        // Phase 4: the policy's backward pass, each layer's weight and input gradients on the
        // two cores.
        mlp_backward(policy, &[obs], pol, policy_grads, b, true);
        Ok(KernelLosses { critic, actor })
    }

    fn size(&mut self, nets: KernelNets<'_, T>, b: usize, d: usize) {
        self.pol_next.size(nets.policy, b);
        self.pol.size(nets.policy, b);
        self.targ[0].size(nets.q1_target, b);
        self.targ[1].size(nets.q2_target, b);
        for (i, q) in [nets.q1, nets.q2].into_iter().enumerate() {
            self.crit[i].size(q, b);
            self.act[i].size(q, b);
            self.obs_part[i].resize(b * q.layers()[0].out_dim(), T::ZERO);
        }
        for v in [
            &mut self.next_action,
            &mut self.next_log_prob,
            &mut self.action,
            &mut self.log_prob,
            &mut self.std,
            &mut self.d_action,
        ] {
            v.resize(b * d, T::ZERO);
        }
        self.next_log_prob.truncate(b);
        self.log_prob.truncate(b);
        let [c1, c2] = &mut self.coef;
        for v in [c1, c2, &mut self.target] {
            v.resize(b, T::ZERO);
        }
        size_grads(&mut self.policy_grads, nets.policy);
        size_grads(&mut self.critic_grads[0], nets.q1);
        size_grads(&mut self.critic_grads[1], nets.q2);
    }
}

fn size_grads<T: Real>(g: &mut Vec<Vec<T>>, net: &Mlp<T>) {
    let lens = net.param_lens();
    g.resize_with(lens.len(), Vec::new);
    for (g, n) in g.iter_mut().zip(lens) {
        g.resize(n, T::ZERO);
    }
}

fn check(what: &'static str, expected: usize, got: usize) -> Result<(), NnError> {
    if expected != got {
        return Err(NnError::Shape {
            what,
            expected,
            got,
        });
    }
    Ok(())
}

/// `Σ (q − y)²` in the tape's fixed order (eight interleaved partial sums).
fn vec_sum_sq<T: Real>(q: &[T], y: &[T]) -> T {
    let mut acc = [T::ZERO; 8];
    let n = q.len();
    let full = n - n % 8;
    for c in (0..full).step_by(8) {
        for i in 0..8 {
            let e = q[c + i] - y[c + i];
            acc[i] += e * e;
        }
    }
    let mut s = ((acc[0] + acc[4]) + (acc[2] + acc[6])) + ((acc[1] + acc[5]) + (acc[3] + acc[7]));
    for i in full..n {
        let e = q[i] - y[i];
        s += e * e;
    }
    s
}

#[inline]
fn cm<T: Real>(s: &[T], r: usize, c: usize) -> MatRef<'_, T> {
    MatRef::from_column_major_slice(&s[..r * c], r, c)
}

#[inline]
fn cm_mut<T: Real>(s: &mut [T], r: usize, c: usize) -> MatMut<'_, T> {
    MatMut::from_column_major_slice_mut(&mut s[..r * c], r, c)
}

/// `dst (+)= a·b`, sequential faer GEMM.
fn mm<T: Real>(dst: MatMut<'_, T>, add: bool, a: MatRef<'_, T>, b: MatRef<'_, T>) {
    if dst.nrows() == 0 || dst.ncols() == 0 {
        return;
    }
    if a.ncols() == 0 {
        if !add {
            let mut dst = dst;
            dst.fill(T::ZERO);
        }
        return;
    }
    let acc = if add { Accum::Add } else { Accum::Replace };
    faer::linalg::matmul::matmul(dst, acc, a, b, T::ONE, Par::Seq);
}

/// `out = 1·b₀ᵀ + s·W₀[0..o]` for a critic's first layer.
fn obs_part<T: Real>(q: &Mlp<T>, s: MatRef<'_, T>, out: &mut [T], rows: usize) {
    let l = &q.layers()[0];
    let m = l.out_dim();
    fill_columns(&mut out[..rows * m], l.bias(), rows);
    mm(
        cm_mut(out, rows, m),
        true,
        s,
        l.weight_mat().subrows(0, s.ncols()),
    );
}

/// What a layer adds to its GEMM product `x·W` before the activation.
#[derive(Clone, Copy)]
enum Offset<'a, T> {
    /// The bias `b`, one value per column.
    Bias(&'a [T]),
    /// A precomputed `rows × m` block (a critic's `b₀ + s·W₀[0..o]`).
    Pre(&'a [T]),
    /// Already in the GEMM's destination.
    Added,
}

/// Forward pass. The input is the column blocks `parts` (e.g. `[s', a']`); with
/// `pre = Some((p, o))` the first layer starts from the precomputed `p = b₀ + s·W₀[0..o]` and
/// `parts` are the remaining columns.
///
/// A layer with one input block writes `x·W` (GEMM without accumulation) and adds the bias or
/// `p` in the activation's pass: the same sum as adding `x·W` to a destination filled with the
/// bias (faer's GEMM adds its `k`-sum to the destination once, and `+` commutes), without the
/// fill, the copy of `p` and the destination read. Several blocks accumulate onto the bias.
fn mlp_forward<T: Real>(
    net: &Mlp<T>,
    parts: &[MatRef<'_, T>],
    pre: Option<(&[T], usize)>,
    pass: &mut Pass<T>,
    rows: usize,
) {
    for (l, (layer, &act)) in net.layers().iter().zip(net.activations()).enumerate() {
        let (k, m) = (layer.in_dim(), layer.out_dim());
        let u = act.unary();
        let (done, rest) = pass.h.split_at_mut(l);
        let h = &mut rest[0];
        let z = &mut pass.z[l];
        // The GEMM writes the activation's input: `z`, or `h` itself where it is activated in
        // place.
        let dst = if keeps_pre(u) { &mut *z } else { &mut *h };
        let w = layer.weight_mat();
        // The input blocks with their rows of `W`, and what is added to their product.
        let prev;
        let (blocks, first_row, start): (&[MatRef<'_, T>], usize, Offset<'_, T>) = if l > 0 {
            prev = [cm(&done[l - 1], rows, k)];
            (&prev, 0, Offset::Bias(layer.bias()))
        } else {
            match pre {
                Some((p, o)) => (parts, o, Offset::Pre(&p[..rows * m])),
                None => (parts, 0, Offset::Bias(layer.bias())),
            }
        };
        // faer's matrix–vector product (m = 1) accumulates onto its destination, so it and
        // several blocks start from the offset instead.
        let offset = if let ([x], true) = (blocks, m > 1) {
            mm(
                cm_mut(dst, rows, m),
                false,
                *x,
                w.subrows(first_row, x.ncols()),
            );
            start
        } else {
            match start {
                Offset::Pre(p) => dst.copy_from_slice(p),
                Offset::Bias(b) => fill_columns(dst, b, rows),
                Offset::Added => {}
            }
            let mut off = first_row;
            for x in blocks {
                let n = x.ncols();
                mm(cm_mut(dst, rows, m), true, *x, w.subrows(off, n));
                off += n;
            }
            Offset::Added
        };
        match u {
            None => add_offset(h, offset, rows),
            Some(Unary::Relu) => super::wide(|| relu_offset(h, offset, rows)),
            Some(f) => {
                add_offset(z, offset, rows);
                ops::forward(f, z, h);
            }
        }
    }
}

/// Each column `c` of the column-major `x` (`rows` long) set to `v[c]`.
fn fill_columns<T: Real>(x: &mut [T], v: &[T], rows: usize) {
    for (col, &vc) in x.chunks_exact_mut(rows).zip(v) {
        col.fill(vc);
    }
}

/// `x ← f(x + offset)` elementwise (`f` the identity or ReLU: the pass that finishes a layer).
#[inline(always)]
fn offset_then<T: Real>(x: &mut [T], offset: Offset<'_, T>, rows: usize, f: impl Fn(T) -> T) {
    match offset {
        Offset::Bias(b) => {
            for (col, &bc) in x.chunks_exact_mut(rows).zip(b) {
                for v in col {
                    *v = f(*v + bc);
                }
            }
        }
        Offset::Pre(p) => {
            for (v, &pv) in x.iter_mut().zip(p) {
                *v = f(*v + pv);
            }
        }
        Offset::Added => {
            for v in x {
                *v = f(*v);
            }
        }
    }
}

/// `x ← x + offset`.
fn add_offset<T: Real>(x: &mut [T], offset: Offset<'_, T>, rows: usize) {
    if !matches!(offset, Offset::Added) {
        offset_then(x, offset, rows, |s| s);
    }
}

/// `h ← relu(h + offset)` in place.
#[inline(always)]
fn relu_offset<T: Real>(h: &mut [T], offset: Offset<'_, T>, rows: usize) {
    offset_then(h, offset, rows, |s| if s > T::ZERO { s } else { T::ZERO });
}

/// `dz ← dh ⊙ act'(z)` (in place); ReLU reads its mask from `h` (`z` is not kept, see
/// [`keeps_pre`]).
fn d_activate<T: Real>(u: Option<Unary>, z: &[T], h: &[T], dh: &mut [T]) {
    match u {
        None => {}
        Some(Unary::Relu) => super::wide(|| d_relu(h, dh)),
        Some(f) => {
            for ((g, &z), &h) in dh.iter_mut().zip(z).zip(h) {
                *g *= ops::d1(f, z, h);
            }
        }
    }
}

/// `dh ⊙ 1[h > 0]` (`h = relu(z)`, so the mask of `z > 0`) as a select (no branch: the mask is
/// random).
#[inline(always)]
fn d_relu<T: Real>(h: &[T], dh: &mut [T]) {
    for (g, &h) in dh.iter_mut().zip(h) {
        *g = if h > T::ZERO { *g } else { T::ZERO };
    }
}

/// Backward pass from `pass.dh[last]` (set by the caller): the gradients of every weight and
/// bias into `grads` ([`Mlp::params`] order); the input is the column blocks `parts`. With
/// `split`, each layer's weight gradient and input gradient run under `rayon::join`.
fn mlp_backward<T: Real>(
    net: &Mlp<T>,
    parts: &[MatRef<'_, T>],
    pass: &mut Pass<T>,
    grads: &mut [Vec<T>],
    rows: usize,
    split: bool,
) {
    let n = net.layers().len();
    for l in (0..n).rev() {
        let layer = &net.layers()[l];
        let (k, m) = (layer.in_dim(), layer.out_dim());
        let act = net.activations()[l].unary();
        d_activate(act, &pass.z[l], &pass.h[l], &mut pass.dh[l]);
        let (below, at) = pass.dh.split_at_mut(l);
        let dz = cm(&at[0], rows, m);
        let (gw, gb) = grads[2 * l..2 * l + 2].split_at_mut(1);
        let (gw, gb) = (&mut gw[0], &mut gb[0]);
        let h = &pass.h;
        let mut weight_grad = || {
            if l == 0 {
                let mut off = 0;
                for x in parts {
                    let c = x.ncols();
                    let g = cm_mut(gw, k, m);
                    mm(g.subrows_mut(off, c), false, x.transpose(), dz);
                    off += c;
                }
            } else {
                mm(
                    cm_mut(gw, k, m),
                    false,
                    cm(&h[l - 1], rows, k).transpose(),
                    dz,
                );
            }
            // Bias: column sums in row order.
            for (c, g) in gb.iter_mut().enumerate() {
                *g = crate::autodiff::sum_fixed(&at[0][c * rows..(c + 1) * rows]);
            }
        };
        if l == 0 {
            weight_grad();
            continue;
        }
        let mut input_grad = || {
            mm(
                cm_mut(&mut below[l - 1], rows, k),
                false,
                dz,
                layer.weight_mat().transpose(),
            )
        };
        if split {
            rayon::join(weight_grad, input_grad);
        } else {
            weight_grad();
            input_grad();
        }
    }
}

/// The reparameterised tanh-Gaussian head: from the policy output `[mean ‖ raw]` (`B × 2d`)
/// and noise `ε`, `a = tanh(mean + σ ε)` with `σ = exp(clamp(raw, −20, 2))`, and
/// `log π = Σ_j [−½ε² − log σ − log(1 − tanh² u) − ½ log 2π]` (SAC eq. 26, stable form
/// `log(1 − tanh² u) = 2(log 2 − u − softplus(−2u))`), in the tape's order of operations.
fn sample_head<T: Real>(
    out: &[T],
    noise: MatRef<'_, T>,
    action: &mut [T],
    log_prob: &mut [T],
    mut std_out: Option<&mut Vec<T>>,
) {
    let (b, d) = (noise.nrows(), noise.ncols());
    let (lo, hi) = (T::from_f64(LOG_STD_MIN), T::from_f64(LOG_STD_MAX));
    let (m2, half, ln2x2) = (
        T::from_f64(-2.0),
        T::from_f64(-0.5),
        T::from_f64(2.0 * std::f64::consts::LN_2),
    );
    let c = T::from_f64(-0.5 * (2.0 * std::f64::consts::PI).ln());
    log_prob[..b].fill(T::ZERO);
    for j in 0..d {
        for i in 0..b {
            let mean = out[j * b + i];
            let raw = out[(d + j) * b + i];
            let log_std = if raw < lo {
                lo
            } else if raw > hi {
                hi
            } else {
                raw
            };
            let std = log_std.exp();
            let eps = *noise.get(i, j);
            let u = mean + std * eps;
            let a = u.tanh();
            let sp = ops::softplus(m2 * u);
            let log_jac = m2 * (u + sp) + ln2x2;
            let per = ((half * (eps * eps)) - log_std) - log_jac + c;
            log_prob[i] += per;
            action[j * b + i] = a;
            if let Some(s) = std_out.as_deref_mut() {
                s[j * b + i] = std;
            }
        }
    }
}

/// `∂J_π/∂a` through both critics for the rows `range`: a row goes back through critic `i`
/// only if `coef[i][row] ≠ 0`; results in `half.through[i]` (`k × d` for the selected rows).
fn action_grad_half<T: Real>(
    qs: [&Mlp<T>; 2],
    passes: [&Pass<T>; 2],
    coef: [&[T]; 2],
    range: std::ops::Range<usize>,
    o: usize,
    rows: usize,
    half: &mut ActorHalf<T>,
) {
    for i in 0..2 {
        let (q, pass, g) = (qs[i], passes[i], &mut half.through[i]);
        g.sel.clear();
        g.sel
            .extend(range.clone().filter(|&r| coef[i][r] != T::ZERO));
        let k = g.sel.len();
        let d = q.in_dim() - o;
        g.da.resize(k * d, T::ZERO);
        if k == 0 {
            continue;
        }
        let n = q.layers().len();
        // Output layer adjoint: the per-row weight.
        let last_w = q.layers()[n - 1].out_dim();
        g.dh.clear();
        g.dh.extend(g.sel.iter().map(|&r| coef[i][r]));
        debug_assert_eq!(last_w, 1);
        for l in (0..n).rev() {
            let layer = &q.layers()[l];
            let (kin, m) = (layer.in_dim(), layer.out_dim());
            // dz_l = dh_l ⊙ act'(z_l) on the gathered rows (ReLU needs h only, identity
            // nothing).
            let act = q.activations()[l].unary();
            if keeps_pre(act) {
                gather(&pass.z[l], rows, m, &g.sel, &mut g.z);
            }
            if act.is_some() {
                gather(&pass.h[l], rows, m, &g.sel, &mut g.h);
            }
            d_activate(act, &g.z, &g.h, &mut g.dh);
            std::mem::swap(&mut g.dz, &mut g.dh);
            let w = layer.weight_mat();
            if l == 0 {
                mm(
                    cm_mut(&mut g.da, k, d),
                    false,
                    cm(&g.dz, k, m),
                    w.subrows(o, d).transpose(),
                );
            } else {
                g.dh.resize(k * kin, T::ZERO);
                mm(
                    cm_mut(&mut g.dh, k, kin),
                    false,
                    cm(&g.dz, k, m),
                    w.transpose(),
                );
            }
        }
    }
}

/// `out` (`k × m`) = the rows `sel` of the column-major `rows × m` matrix `x`.
fn gather<T: Real>(x: &[T], rows: usize, m: usize, sel: &[usize], out: &mut Vec<T>) {
    let k = sel.len();
    out.resize(k * m, T::ZERO);
    for (src, dst) in x[..rows * m]
        .chunks_exact(rows)
        .zip(out.chunks_exact_mut(k))
    {
        for (dst, &r) in dst.iter_mut().zip(sel) {
            *dst = src[r];
        }
    }
}
