//! Exploration for one environment step of `N` states (Algorithm 1, the acting line).
//!
//! For each state `s` the policy gives `π_T = N(μ_T, diag σ²)` over pre-tanh actions. Then:
//!
//! - `sac`: `u ~ π_T`;
//! - `oac` (eq. 10): `u ~ N(μ_E, Σ_T)` with `μ_E = μ_T + sqrt(2δ) Σ_T h / ‖h‖_Σ`, `h = ∇_u Q_UB`
//!   at `μ_T`;
//! - `oac2` (eq. 14, paper mode): `u ~ N(μ_E, Σ_E)` from the second-order model (`h` and the exact
//!   `H = ∇²_u Q_UB`) when `H ≺ 0`, else the OAC answer;
//! - `oac2-trust-region`: the second-order solve in every state.
//!
//! `Q_UB = ½(Q1 + Q2) + β_UB ½|Q1 − Q2|` with its derivatives w.r.t. the pre-tanh action come
//! from the tape ([`QubEvaluator`]), the exploration policy from [`crate::explore`], and
//! `u = μ_E + L z` with `z ~ N(0, I)` drawn from env instance `i`'s
//! [`Purpose::Exploration`](crate::rng::Purpose::Exploration) stream (`d` draws per step for
//! every algorithm). The normalised action is `tanh u`.

use super::policy;
use super::sac::{AgentError, Sac};
use crate::explore::{self, BatchSolution, Method, Oac2Mode};
use crate::nn::{QubEvaluator, QubOutput};
use crate::rng;
use faer::MatRef;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// The exploration rule, i.e. the algorithm (they share the SAC update).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    /// Sample the target policy π_T.
    Sac,
    /// OAC, eq. 10.
    Oac,
    /// OAC2, eq. 14, the paper's Algorithm 1 (second order only where `H ≺ 0`).
    Oac2,
    /// OAC2 with the trust-region solve in every state.
    Oac2TrustRegion,
}

impl Algo {
    /// Every algorithm, in CLI order.
    pub const ALL: [Algo; 4] = [Algo::Sac, Algo::Oac, Algo::Oac2, Algo::Oac2TrustRegion];

    /// The CLI name (`sac`, `oac`, `oac2`, `oac2-trust-region`).
    pub fn name(self) -> &'static str {
        match self {
            Algo::Sac => "sac",
            Algo::Oac => "oac",
            Algo::Oac2 => "oac2",
            Algo::Oac2TrustRegion => "oac2-trust-region",
        }
    }

    /// Parses a CLI name.
    pub fn from_name(name: &str) -> Option<Algo> {
        Algo::ALL.into_iter().find(|a| a.name() == name)
    }

    fn method(self) -> Option<(Method, bool)> {
        match self {
            Algo::Sac => None,
            Algo::Oac => Some((Method::Oac, false)),
            Algo::Oac2 => Some((Method::Oac2(Oac2Mode::Paper), true)),
            Algo::Oac2TrustRegion => Some((Method::Oac2(Oac2Mode::TrustRegion), true)),
        }
    }
}

/// Exploration hyperparameters; the defaults are the paper's.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExploreConfig {
    /// KL budget δ (OAC and OAC2).
    pub delta: f64,
    /// Optimism β_UB of `Q_UB`.
    pub beta_ub: f64,
    /// Minimum entropy ε of the exploration policy (OAC2).
    pub min_entropy: f64,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        ExploreConfig {
            delta: 23.53,
            beta_ub: 4.66,
            min_entropy: -6.0,
        }
    }
}

/// Sums over explored states, accumulated in env order (so they are seed-determined).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ExploreTotals {
    /// States explored with an OAC/OAC2 solve.
    pub states: u64,
    /// States whose model was concave (`H ≺ 0`).
    pub concave: u64,
    pub lambda_sum: f64,
    pub omega_sum: f64,
    pub kl_sum: f64,
    /// States whose OAC2 problem had no feasible point: they acted with eq. 10
    /// ([`explore::Fallback::EntropyInfeasible`]).
    pub entropy_infeasible: u64,
    /// States the solver could not answer for a numerical reason (e.g. critics so large that
    /// `σ·h` overflows): they acted with `π_T`, as SAC does (λ = ω = KL = 0).
    pub unsolved: u64,
}

/// Per-epoch means of [`ExploreTotals`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExploreMeans {
    pub concave_fraction: f64,
    pub lambda: f64,
    pub omega: f64,
    pub kl: f64,
    pub entropy_infeasible_fraction: f64,
    pub unsolved_fraction: f64,
}

impl ExploreTotals {
    /// The means over the explored states, `None` without solved states (SAC).
    pub fn means(&self) -> Option<ExploreMeans> {
        if self.states == 0 {
            return None;
        }
        let n = self.states as f64;
        Some(ExploreMeans {
            concave_fraction: self.concave as f64 / n,
            lambda: self.lambda_sum / n,
            omega: self.omega_sum / n,
            kl: self.kl_sum / n,
            entropy_infeasible_fraction: self.entropy_infeasible as f64 / n,
            unsolved_fraction: self.unsolved as f64 / n,
        })
    }
}

/// Reusable buffers for exploring `N` states per step.
pub struct Explorer {
    pub algo: Algo,
    pub config: ExploreConfig,
    qub: QubEvaluator<f32>,
    qub_out: QubOutput,
    solution: BatchSolution,
    obs32: Vec<f32>,
    mean: Vec<f64>,
    std: Vec<f64>,
    log_std: Vec<f64>,
    z: Vec<f64>,
    u: Vec<f64>,
    /// Per state of the last step: the solver gave no answer, `π_T` was used.
    unsolved: Vec<bool>,
}

/// Solves `batch` state by state into `out`; a state without an answer gets `π_T` itself
/// (`μ_E = μ_T`, `L = diag σ`, zero multipliers and KL) and `unsolved[k] = true`.
fn solve_states_or_target(
    batch: &explore::Batch<'_>,
    method: Method,
    out: &mut BatchSolution,
    unsolved: &mut Vec<bool>,
) {
    let (n, d) = (batch.len(), batch.dim);
    out.dim = d;
    out.mean.resize(n * d, 0.0);
    out.factor.resize(n * d * d, 0.0);
    unsolved.clear();
    unsolved.resize(n, false);
    let mut ws = explore::Workspace::new(d);
    let mut stats = Vec::with_capacity(n);
    for (k, unsolved) in unsolved.iter_mut().enumerate() {
        let p = batch.state(k);
        let (mean, factor) = (
            &mut out.mean[k * d..(k + 1) * d],
            &mut out.factor[k * d * d..(k + 1) * d * d],
        );
        match explore::solve_into(&p, method, &mut ws, mean, factor) {
            Ok(s) => stats.push(s),
            Err(_) => {
                *unsolved = true;
                mean.copy_from_slice(p.mean);
                factor.fill(0.0);
                for i in 0..d {
                    factor[i * d + i] = p.std[i];
                }
                stats.push(explore::Stats {
                    method_used: explore::MethodUsed::Oac,
                    concave: false,
                    lambda: 0.0,
                    omega: 0.0,
                    kl: 0.0,
                    entropy: d as f64 * explore::gaussian::HALF_LN_2PI_E
                        + p.std.iter().map(|s| s.ln()).sum::<f64>(),
                    objective: 0.0,
                    fallback: None,
                });
            }
        }
    }
    out.stats = stats;
}

impl std::fmt::Debug for Explorer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Explorer")
            .field("algo", &self.algo)
            .field("config", &self.config)
            .finish()
    }
}

impl Explorer {
    pub fn new(algo: Algo, config: ExploreConfig) -> Self {
        Explorer {
            algo,
            config,
            qub: QubEvaluator::new(),
            qub_out: QubOutput::default(),
            solution: BatchSolution::default(),
            obs32: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            log_std: Vec::new(),
            z: Vec::new(),
            u: Vec::new(),
            unsolved: Vec::new(),
        }
    }

    /// Runs the policy on `obs` (`N × obs_dim`): fills `mean` (μ_T), `log_std` (clamped) and
    /// `std`, all `N × d`. Fails if `obs` is not a whole number of rows.
    fn policy_heads(&mut self, sac: &Sac, obs: &[f64]) -> Result<usize, AgentError> {
        let (o, d) = (sac.obs_dim(), sac.act_dim());
        let n = obs.len() / o;
        if obs.len() != n * o {
            return Err(AgentError::BatchShape {
                field: "obs (a multiple of obs_dim)",
                got: obs.len(),
                expected: (n + 1) * o,
            });
        }
        self.obs32.clear();
        self.obs32.extend(obs.iter().map(|&x| x as f32));
        let out = sac
            .policy
            .forward(MatRef::from_row_major_slice(&self.obs32, n, o));
        self.mean.resize(n * d, 0.0);
        self.log_std.resize(n * d, 0.0);
        self.std.resize(n * d, 0.0);
        for i in 0..n {
            for j in 0..d {
                let ls = policy::clamp_log_std(out[(i, d + j)] as f64);
                self.mean[i * d + j] = out[(i, j)] as f64;
                self.log_std[i * d + j] = ls;
                self.std[i * d + j] = ls.exp();
            }
        }
        Ok(n)
    }

    /// Exploration actions for `N` states: writes normalised actions `tanh u` (`N × d`) into
    /// `actions`, drawing `z` from `rngs[i]` for state `i`, and adds the solver's statistics to
    /// `totals`.
    pub fn act(
        &mut self,
        sac: &Sac,
        obs: &[f64],
        rngs: &mut [ChaCha8Rng],
        actions: &mut [f64],
        totals: &mut ExploreTotals,
    ) -> Result<(), AgentError> {
        let d = sac.act_dim();
        let n = self.policy_heads(sac, obs)?;
        if rngs.len() != n || actions.len() != n * d {
            return Err(AgentError::BatchShape {
                field: "exploration states (obs rows, rngs, actions)",
                got: rngs.len(),
                expected: n,
            });
        }
        self.z.resize(n * d, 0.0);
        for (i, r) in rngs.iter_mut().enumerate() {
            for j in 0..d {
                self.z[i * d + j] = rng::standard_normal(r);
            }
        }
        self.u.resize(n * d, 0.0);
        match self.algo.method() {
            None => {
                for k in 0..n * d {
                    self.u[k] = self.mean[k] + self.std[k] * self.z[k];
                }
            }
            Some((method, hessian)) => {
                self.qub.evaluate(
                    &sac.q1,
                    &sac.q2,
                    MatRef::from_row_major_slice(&self.obs32, n, sac.obs_dim()),
                    MatRef::from_row_major_slice(&self.mean, n, d),
                    self.config.beta_ub,
                    hessian,
                    &mut self.qub_out,
                )?;
                let batch = explore::Batch {
                    dim: d,
                    mean: &self.mean,
                    std: &self.std,
                    grad: &self.qub_out.grad,
                    hess: hessian.then_some(&self.qub_out.hessian[..]),
                    delta: self.config.delta,
                    min_entropy: self.config.min_entropy,
                };
                if explore::solve_batch_into(&batch, method, &mut self.solution).is_err() {
                    // Rare: some state has no answer. Our own inputs are valid by construction
                    // (finite σ > 0 from the clamped log σ, finite h and H from the tape's
                    // checks), so it is an unlucky state, never a reason to end the run.
                    solve_states_or_target(&batch, method, &mut self.solution, &mut self.unsolved);
                } else {
                    self.unsolved.clear();
                    self.unsolved.resize(n, false);
                }
                for i in 0..n {
                    let (mu, l) = (self.solution.mean_of(i), self.solution.factor_of(i));
                    for r in 0..d {
                        let lz: f64 = (0..d).map(|c| l[r * d + c] * self.z[i * d + c]).sum();
                        self.u[i * d + r] = mu[r] + lz;
                    }
                    let s = &self.solution.stats[i];
                    totals.states += 1;
                    totals.concave += s.concave as u64;
                    totals.lambda_sum += s.lambda;
                    totals.omega_sum += s.omega;
                    totals.kl_sum += s.kl;
                    totals.entropy_infeasible +=
                        (s.fallback == Some(explore::Fallback::EntropyInfeasible)) as u64;
                    totals.unsolved += self.unsolved[i] as u64;
                }
            }
        }
        for (a, u) in actions.iter_mut().zip(&self.u) {
            *a = u.tanh();
        }
        Ok(())
    }

    /// The deterministic (evaluation) actions `tanh μ_T` for `N` states (`N × d`).
    pub fn act_deterministic(
        &mut self,
        sac: &Sac,
        obs: &[f64],
        actions: &mut [f64],
    ) -> Result<(), AgentError> {
        let n = self.policy_heads(sac, obs)?;
        if actions.len() != n * sac.act_dim() {
            return Err(AgentError::BatchShape {
                field: "actions",
                got: actions.len(),
                expected: n * sac.act_dim(),
            });
        }
        policy::deterministic_action(&self.mean, actions);
        Ok(())
    }

    /// `μ_T` of the last [`act`](Self::act) / [`act_deterministic`](Self::act_deterministic).
    pub fn last_mean(&self) -> &[f64] {
        &self.mean
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::agent::sac::SacConfig;
    use crate::rng::{Purpose, stream};

    fn agent() -> Sac {
        let config = SacConfig {
            hidden: vec![16, 16],
            ..SacConfig::default()
        };
        Sac::new(3, 2, config, 5).unwrap()
    }

    fn rngs(n: usize) -> Vec<ChaCha8Rng> {
        (0..n)
            .map(|i| stream(1, Purpose::Exploration, i as u64))
            .collect()
    }

    #[test]
    fn algo_names_round_trip() {
        for a in Algo::ALL {
            assert_eq!(Algo::from_name(a.name()), Some(a));
        }
        assert_eq!(Algo::from_name("ppo"), None);
    }

    #[test]
    fn sac_exploration_is_tanh_of_mean_plus_std_times_noise() {
        let sac = agent();
        let obs = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5];
        let mut ex = Explorer::new(Algo::Sac, ExploreConfig::default());
        let mut actions = [0.0; 4];
        let mut totals = ExploreTotals::default();
        ex.act(&sac, &obs, &mut rngs(2), &mut actions, &mut totals)
            .unwrap();
        let mut r = rngs(2);
        for (i, ri) in r.iter_mut().enumerate() {
            for j in 0..2 {
                let z = rng::standard_normal(ri);
                let k = i * 2 + j;
                let want = (ex.mean[k] + ex.std[k] * z).tanh();
                assert_eq!(actions[k], want);
            }
        }
        assert_eq!(totals.means(), None);
    }

    #[test]
    fn oac_shift_attains_the_kl_budget_in_every_state() {
        let sac = agent();
        let obs = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5, 2.0, 0.0, -1.0];
        let mut ex = Explorer::new(Algo::Oac, ExploreConfig::default());
        let mut actions = [0.0; 6];
        let mut totals = ExploreTotals::default();
        ex.act(&sac, &obs, &mut rngs(3), &mut actions, &mut totals)
            .unwrap();
        let m = totals.means().unwrap();
        let (concave, omega, kl) = (m.concave_fraction, m.omega, m.kl);
        assert_eq!(totals.states, 3);
        assert_eq!((concave, omega), (0.0, 0.0));
        assert!((kl - 23.53).abs() < 1e-6, "{kl}");
        // KL(N(μ_E, Σ_T) ‖ N(μ_T, Σ_T)) = ½ Σ ((μ_E − μ_T)/σ)² = δ, checked from the mean.
        for i in 0..3 {
            let m = ex.solution.mean_of(i);
            let half_m: f64 = (0..2)
                .map(|j| ((m[j] - ex.mean[i * 2 + j]) / ex.std[i * 2 + j]).powi(2))
                .sum::<f64>()
                / 2.0;
            assert!((half_m - 23.53).abs() < 1e-6, "{half_m}");
        }
        assert!(actions.iter().all(|a| a.abs() <= 1.0));
    }

    #[test]
    fn oac2_modes_report_their_statistics_and_stay_within_budget() {
        let sac = agent();
        let obs = [0.1, -0.2, 0.3, 1.0, 0.5, -0.5];
        for algo in [Algo::Oac2, Algo::Oac2TrustRegion] {
            let mut ex = Explorer::new(algo, ExploreConfig::default());
            let mut actions = [0.0; 4];
            let mut totals = ExploreTotals::default();
            ex.act(&sac, &obs, &mut rngs(2), &mut actions, &mut totals)
                .unwrap();
            let m = totals.means().unwrap();
            let (concave, lambda, omega, kl) = (m.concave_fraction, m.lambda, m.omega, m.kl);
            assert!((0.0..=1.0).contains(&concave));
            assert!(lambda >= 0.0 && omega >= 0.0);
            assert!(kl <= 23.53 * (1.0 + 1e-9), "{algo:?}: {kl}");
        }
    }

    #[test]
    fn wrong_buffer_lengths_are_errors_not_panics() {
        let sac = agent();
        let mut ex = Explorer::new(Algo::Oac2, ExploreConfig::default());
        let mut totals = ExploreTotals::default();
        let mut actions = [0.0; 2];
        // 4 numbers are not a whole number of 3-wide observations.
        assert!(matches!(
            ex.act(&sac, &[0.0; 4], &mut rngs(1), &mut actions, &mut totals),
            Err(AgentError::BatchShape { .. })
        ));
        // One observation but two rngs.
        assert!(matches!(
            ex.act(&sac, &[0.0; 3], &mut rngs(2), &mut actions, &mut totals),
            Err(AgentError::BatchShape { .. })
        ));
        assert!(
            ex.act_deterministic(&sac, &[0.0; 3], &mut [0.0; 3])
                .is_err()
        );
        assert_eq!(totals, ExploreTotals::default());
    }

    #[test]
    fn deterministic_action_is_tanh_of_the_mean() {
        let sac = agent();
        let obs = [0.1, -0.2, 0.3];
        let mut ex = Explorer::new(Algo::Sac, ExploreConfig::default());
        let mut a = [0.0; 2];
        ex.act_deterministic(&sac, &obs, &mut a).unwrap();
        let out = sac
            .policy
            .forward(MatRef::from_row_major_slice(&[0.1f32, -0.2, 0.3], 1, 3));
        assert_eq!(
            a,
            [(out[(0, 0)] as f64).tanh(), (out[(0, 1)] as f64).tanh()]
        );
    }
}
