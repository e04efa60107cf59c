//! OAC2, eq. 14, solved exactly through the dual of Prop. 2.
//!
//! Maximise `E_{N(μ,Σ)}[q̄]`, `q̄(u) = q0 + hᵀ(u − μ_T) + ½ (u − μ_T)ᵀ H (u − μ_T)`, subject to
//! `KL(N(μ,Σ) ‖ π_T) ≤ δ` and `entropy(N(μ,Σ)) ≥ ε`.
//!
//! # Derivation (checked by the zero-duality-gap property test)
//!
//! 1. Whiten with `S = diag(σ)`: `μ = μ_T + S ν`, `Σ = S Σ̂ S`, `ĥ = S h`, `Ĥ = S H S`. Then
//!    `E[q̄] − q0 = ĥᵀν + ½ νᵀĤν + ½ tr(Σ̂ Ĥ)`, `KL = ½ (tr Σ̂ + νᵀν − d − ln det Σ̂)` and
//!    `entropy = entropy(π_T) + ½ ln det Σ̂`; write `ε̂ = ε − entropy(π_T)`.
//! 2. `Ĥ = V diag(η) Vᵀ` (symmetric; [`super::symeig`] for `d ≤ 8`, faer above), `c = Vᵀ ĥ`;
//!    concave ⇔ `max η < 0`.
//! 3. Lagrangian `L = E[q̄] − λ (KL − δ) + ω (½ ln det Σ̂ − ε̂)`, `λ, ω ≥ 0`. Stationarity:
//!    `ĥ + Ĥν − λν = 0` and `½Ĥ − ½λ (I − Σ̂⁻¹) + ½ω Σ̂⁻¹ = 0`, so with `a_i = λ − η_i > 0`:
//!    `ν = V diag(1/a) c`, `Σ̂ = (λ + ω) (λI − Ĥ)⁻¹ = V diag(s) Vᵀ`, `s_i = (λ + ω)/a_i`;
//!    i.e. `μ = μ_T + (λ Σ_T⁻¹ − H)⁻¹ h`, `Σ = (λ + ω)(λ Σ_T⁻¹ − H)⁻¹` (Prop. 2). At `λ = 0`
//!    (concave, KL inactive) this is the entropy-constrained Newton step `Σ = ω (−H)⁻¹`.
//! 4. The dual function is
//!    `g(λ, ω) = ½ Σ c_i²/a_i + ½ (λ + ω) (d ln(λ + ω) − d − Σ ln a_i) + λ (δ + d/2) − ω ε̂`,
//!    with `∂g/∂ω = ½ ln det Σ̂ − ε̂` and `∂g/∂λ = δ − KL`. Minimising over `ω ≥ 0` in closed
//!    form: `ω(λ) = max(0, exp(2ε̂/d + mean_i ln a_i) − λ)`.
//! 5. `G(λ) = g(λ, ω(λ))` is convex with `G'(λ) = δ − KL(λ)`, so `KL(λ)` is non-increasing and
//!    the KL multiplier is the root of `KL(λ) = δ` on `λ > max(η_max, 0)` (or `λ = 0` when
//!    concave and `KL(0) ≤ δ`). We solve it by safeguarded Newton on `ln KL` against `ln τ`,
//!    `τ = λ − max(η_max, 0)` (nearly linear at both ends: `KL ~ τ⁻²`), inside a bracket.
//! 6. As `λ → ∞`, `ν → 0` and `Σ̂ → t I`, `t = max(1, e^{2ε̂/d})`: the least KL compatible with
//!    the entropy bound is `½ d (t − 1 − ln t)`. If it exceeds `δ`, the problem is infeasible:
//!    the answer is then eq. 10's (`Σ_E = Σ_T`, flagged [`Fallback::EntropyInfeasible`]), or
//!    [`ExploreError::InfeasibleEntropyBound`] under [`super::Method::Oac2Strict`]. In `Paper`
//!    mode the test comes after Algorithm 1's concavity test, so a non-concave state never
//!    looks at `ε`.
//! 7. Sampling needs no Cholesky: `L = S V diag(√s)` gives `Σ = L Lᵀ`.
//!
//! Typos in the paper's printed equations that this derivation corrects: eq. 12 has the wrong
//! sign on the `μ_Tᵀh` term, and the dual eq. 15 writes `β` where the entropy bound `ε` is
//! meant.
//!
//! Near the pole `λ → η_max` the covariance `s_i` blows up as well as the mean, so `KL → ∞` even
//! when `c` has no component along the top eigenvector: there is no "hard case" as in classic
//! trust-region subproblems.

use super::jacobi::{JACOBI_MAX_DIM, jacobi_eigen};
use super::symeig::{SMALL_MAX_DIM, sym_eigen_unsorted};
use super::{EigenSolver, ExploreError, Fallback, MethodUsed, Whitened, Workspace, oac};
use faer::Par;
use faer::dyn_stack::{MemStack, StackReq};
use faer::linalg::evd::{ComputeEigenvectors, self_adjoint_evd, self_adjoint_evd_scratch};

/// How OAC2 treats states whose model is not concave.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Oac2Mode {
    /// The paper's Algorithm 1: the second-order solution when the whitened Hessian is
    /// negative definite, else exactly the OAC answer (eq. 10; entropy bound not enforced).
    Paper,
    /// Beyond the paper: the second-order solution in every state, with `λ > max η` for
    /// indefinite Hessians (a trust-region step). With `H = 0` and `ε ≤ entropy(π_T)` it is OAC.
    TrustRegion,
}

/// Scratch needed by faer's symmetric eigendecomposition of a `d×d` matrix.
pub(crate) fn evd_scratch(d: usize) -> StackReq {
    self_adjoint_evd_scratch::<f64>(d, ComputeEigenvectors::Yes, Par::Seq, Default::default())
}

/// Relative accuracy of the KL root: `|KL/δ − 1| ≤ LN_KL_TOL` (≈ `|ln KL − ln δ|`).
const LN_KL_TOL: f64 = 1e-11;
/// Range of `τ` searched, `[e^−700, e^700]`, and the expansion factor `e^8` used before a
/// bracket is found.
const TAU_MIN: f64 = 9.859_676_543_759_77e-305;
const TAU_MAX: f64 = 1.014_232_054_735_004_5e304;
const E8: f64 = 2_980.957_987_041_728;
const MAX_ITER: usize = 300;

/// KL and its `τ`-derivative at `λ = λ_min + τ`, with `ω = ω(λ)`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Eval {
    kl: f64,
    dkl: f64,
    omega: f64,
    /// `λ + ω`.
    m: f64,
}

/// Below this `|s − 1|` a variance ratio's KL term is summed by series, above it through one
/// logarithm of a running product (the cancellation there costs at most `2ε/0.1` relative).
const NEAR_ONE: f64 = 0.1;

/// `x − ln(1 + x)` for `|x| ≤ NEAR_ONE`, without a logarithm: with `u = x/(2 + x)`,
/// `ln(1 + x) = 2 atanh u = 2(u + u³/3 + u⁵/5 + …)` and `x − 2u = u x`, so
/// `x − ln(1 + x) = u x − 2u³ (1/3 + u²/5 + u⁴/7 + …)` (no cancellation; `u² ≤ 0.0028`, seven
/// terms reach 1e-17 relative).
#[inline]
fn x_minus_ln_1p_near(x: f64) -> f64 {
    let u = x / (2.0 + x);
    let u2 = u * u;
    let series = 1.0 / 3.0
        + u2 * (1.0 / 5.0
            + u2 * (1.0 / 7.0
                + u2 * (1.0 / 9.0 + u2 * (1.0 / 11.0 + u2 * (1.0 / 13.0 + u2 * (1.0 / 15.0))))));
    u * x - 2.0 * u * u2 * series
}

/// `ln Π x_i` for positive `x_i`, one logarithm per ~1e150 of dynamic range.
#[derive(Clone, Copy)]
struct LnProd {
    prod: f64,
    ln: f64,
}

impl LnProd {
    const NEW: LnProd = LnProd { prod: 1.0, ln: 0.0 };

    #[inline]
    fn push(&mut self, x: f64) {
        if (1e-100..=1e100).contains(&x) {
            self.prod *= x;
            if !(1e-150..=1e150).contains(&self.prod) {
                self.ln += self.prod.ln();
                self.prod = 1.0;
            }
        } else {
            self.ln += x.ln();
        }
    }

    #[inline]
    fn ln(&self) -> f64 {
        self.ln + self.prod.ln()
    }
}

/// `Σ (s_i − 1 − ln s_i)` and `Σ ln s_i` built term by term from `s` and `s − 1` (whichever is
/// accurate): by series near 1, through one logarithm of a product far from 1.
#[derive(Clone, Copy)]
struct VarSums {
    near_var: f64,
    near_ln: f64,
    far_sm1: f64,
    far: LnProd,
}

impl VarSums {
    const NEW: VarSums = VarSums {
        near_var: 0.0,
        near_ln: 0.0,
        far_sm1: 0.0,
        far: LnProd::NEW,
    };

    #[inline]
    fn push(&mut self, s: f64, sm1: f64) {
        if sm1.abs() < NEAR_ONE {
            let t = x_minus_ln_1p_near(sm1);
            self.near_var += t;
            self.near_ln += sm1 - t;
        } else {
            self.far_sm1 += sm1;
            self.far.push(s);
        }
    }

    /// `(Σ (s − 1 − ln s), Σ ln s)`.
    #[inline]
    fn finish(&self) -> (f64, f64) {
        let ln_far = self.far.ln();
        (
            self.near_var + (self.far_sm1 - ln_far),
            self.near_ln + ln_far,
        )
    }
}

struct Dual<'a> {
    c: &'a [f64],
    eta: &'a [f64],
    /// `g_i = λ_min − η_i ≥ 0`, so `a_i = τ + g_i` exactly.
    g: &'a [f64],
    lam_min: f64,
    /// `2ε̂/d` and its exponential.
    x: f64,
    ex: f64,
    mean_g: f64,
}

impl Dual<'_> {
    /// `ω(λ)` (step 4) and `λ + ω`, with `m'/m`.
    #[inline]
    fn omega(&self, tau: f64) -> (f64, f64, f64) {
        let lam = self.lam_min + tau;
        let d = self.g.len() as f64;
        // AM–GM: exp(x + mean ln a) ≤ e^x · mean a, so the bound is inactive without any log.
        if self.ex * (tau + self.mean_g) <= lam {
            return (0.0, lam, 1.0 / lam);
        }
        let mut ln_prod = LnProd::NEW;
        let mut sum_inv = 0.0;
        for &g in self.g {
            let a = tau + g;
            ln_prod.push(a);
            sum_inv += 1.0 / a;
        }
        let m_ent = (self.x + ln_prod.ln() / d).exp();
        if m_ent > lam {
            (m_ent - lam, m_ent, sum_inv / d)
        } else {
            (0.0, lam, 1.0 / lam)
        }
    }

    #[inline]
    fn eval(&self, tau: f64) -> Eval {
        let (omega, m, dm_over_m) = self.omega(tau);
        let mut kl = 0.0;
        let mut dkl = 0.0;
        let mut var = VarSums::NEW;
        for i in 0..self.g.len() {
            let a = tau + self.g[i];
            let inv_a = 1.0 / a;
            let nu = self.c[i] * inv_a;
            let sm1 = (self.eta[i] + omega) * inv_a;
            kl += nu * nu;
            var.push(m * inv_a, sm1);
            dkl += -2.0 * nu * nu * inv_a + sm1 * (dm_over_m - inv_a);
        }
        kl += var.finish().0;
        Eval {
            kl: 0.5 * kl,
            dkl: 0.5 * dkl,
            omega,
            m,
        }
    }
}

/// The scalars of one whitened OAC2 problem (its vectors and matrices live in the
/// [`Workspace`]), with the two quantities every step needs computed once.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Oac2Setup {
    pub d: usize,
    /// `Ĥ` is diagonal (e.g. ReLU critics): no eigendecomposition.
    pub diagonal: bool,
    pub delta: f64,
    pub min_entropy: f64,
    /// `entropy(π_T)`.
    pub target_entropy: f64,
    pub mode: Oac2Mode,
    /// An infeasible problem is an error rather than eq. 10's answer (step 6).
    pub strict: bool,
    /// `2ε̂/d`, `ε̂ = ε − entropy(π_T)` (step 4).
    x: f64,
    /// The least KL at entropy ≥ ε (step 6).
    min_kl: f64,
}

impl Oac2Setup {
    pub(crate) fn new(
        d: usize,
        diagonal: bool,
        delta: f64,
        min_entropy: f64,
        target_entropy: f64,
        mode: Oac2Mode,
        strict: bool,
    ) -> Self {
        let x = 2.0 * (min_entropy - target_entropy) / d as f64;
        let min_kl = if x > 0.0 {
            0.5 * d as f64 * (x.exp_m1() - x)
        } else {
            0.0
        };
        Oac2Setup {
            d,
            diagonal,
            delta,
            min_entropy,
            target_entropy,
            mode,
            strict,
            x,
            min_kl,
        }
    }

    /// Whether step 6 already shows the second-order problem infeasible.
    fn entropy_infeasible(&self) -> bool {
        self.min_kl.is_nan() || self.min_kl > self.delta
    }

    /// The answer for a state whose second-order problem has no feasible point (step 6): the
    /// error under `strict`, else eq. 10 (`Σ_E = Σ_T`) flagged. `concave`: Algorithm 1's verdict
    /// on `Ĥ`, if known (else decided here by a Cholesky of `−Ĥ`; `ws.hh`, `ws.hmat` are intact).
    fn infeasible(
        &self,
        ws: &mut Workspace,
        concave: Option<bool>,
    ) -> Result<Whitened, ExploreError> {
        if self.strict {
            return Err(ExploreError::InfeasibleEntropyBound {
                min_entropy: self.min_entropy,
                target_entropy: self.target_entropy,
                min_kl: self.min_kl,
                delta: self.delta,
            });
        }
        let concave = concave.unwrap_or_else(|| oac::negative_definite(ws, self.d));
        let mut w = oac::closed_form(ws, self.d, self.delta, concave);
        w.fallback = Some(Fallback::EntropyInfeasible);
        Ok(w)
    }
}

/// Solves the whitened, scaled OAC2 problem held in `ws` (`ĥ` in `ws.hh`, `Ĥ` in `ws.hmat`):
/// writes `ν` and `L̂` into the workspace.
pub(crate) fn solve_whitened(ws: &mut Workspace, p: &Oac2Setup) -> Result<Whitened, ExploreError> {
    if let Some(w) = begin(ws, p, None)? {
        return Ok(w);
    }
    eigen(ws, p.d, p.diagonal, None)?;
    after_eigen(ws, p)
}

/// The part of [`solve_whitened`] before the eigendecomposition: in `Paper` mode Algorithm 1's
/// concavity test (`negative_definite`: its outcome if already known), then the feasibility
/// check of step 6. `Some` if that already decides the answer.
pub(crate) fn begin(
    ws: &mut Workspace,
    p: &Oac2Setup,
    negative_definite: Option<bool>,
) -> Result<Option<Whitened>, ExploreError> {
    // Paper mode needs the eigendecomposition only for concave models: a Cholesky of −Ĥ decides
    // (a diagonal Ĥ is decided by its signs after `eigen`, which costs nothing).
    let mut concave = None;
    if p.mode == Oac2Mode::Paper && !p.diagonal {
        let nd = negative_definite.unwrap_or_else(|| oac::negative_definite(ws, p.d));
        if !nd {
            return Ok(Some(oac::closed_form(ws, p.d, p.delta, false)));
        }
        concave = Some(true);
    }
    if p.entropy_infeasible() {
        if p.mode == Oac2Mode::Paper && p.diagonal {
            // Algorithm 1 on a diagonal Ĥ: non-concave states are OAC's whatever ε is.
            let d = p.d;
            if !(0..d).all(|i| ws.hmat[i * d + i] < 0.0) {
                return Ok(Some(oac::closed_form(ws, d, p.delta, false)));
            }
            concave = Some(true);
        }
        return p.infeasible(ws, concave).map(Some);
    }
    Ok(None)
}

/// Whether [`eigen`] would use [`sym_eigen_unsorted`] (so such states can share
/// [`super::symeig::sym_eigen_group`]).
pub(crate) fn uses_symeig(ws: &Workspace, d: usize, diagonal: bool) -> bool {
    !diagonal && ws.eigensolver == EigenSolver::Auto && (2..=SMALL_MAX_DIM).contains(&d)
}

/// Step 2: eigen-decomposition (trivial when Ĥ is diagonal, e.g. ReLU critics; fixed-size
/// tridiagonal QL for d ≤ 8; faer above, or if QL does not converge), and `c = Vᵀĥ`.
/// `small`: the outcome of [`sym_eigen_unsorted`] if it has already been run on `ws`.
pub(crate) fn eigen(
    ws: &mut Workspace,
    d: usize,
    diagonal: bool,
    small: Option<bool>,
) -> Result<(), ExploreError> {
    if diagonal {
        for i in 0..d {
            ws.eta[i] = ws.hmat[i * d + i];
            ws.c[i] = ws.hh[i];
        }
        return Ok(());
    }
    ws.ensure_eigen()?;
    let done = match (small, ws.eigensolver) {
        (Some(done), _) => done,
        (None, EigenSolver::Auto) if d <= SMALL_MAX_DIM => {
            sym_eigen_unsorted(d, &ws.hmat, &mut ws.eta, &mut ws.v)
        }
        (None, EigenSolver::Jacobi) if d <= JACOBI_MAX_DIM => {
            ws.jac.copy_from_slice(&ws.hmat);
            let ok = jacobi_eigen(d, &mut ws.jac, &mut ws.v);
            for i in 0..d {
                ws.eta[i] = ws.jac[i * d + i];
            }
            ok
        }
        _ => false,
    };
    if !done {
        let stack = MemStack::new(&mut ws.mem);
        self_adjoint_evd(
            faer::MatRef::from_row_major_slice(&ws.hmat, d, d),
            ws.evals.as_diagonal_mut(),
            Some(ws.evecs.as_mut()),
            Par::Seq,
            stack,
            Default::default(),
        )
        .map_err(|_| ExploreError::EigenNoConvergence)?;
        for i in 0..d {
            ws.eta[i] = ws.evals[i];
            for j in 0..d {
                ws.v[i * d + j] = ws.evecs[(i, j)];
            }
        }
    }
    for j in 0..d {
        let mut cj = 0.0;
        for i in 0..d {
            cj += ws.v[i * d + j] * ws.hh[i];
        }
        ws.c[j] = cj;
    }
    Ok(())
}

/// The part of [`solve_whitened`] after [`eigen`]: the root find and the answer.
pub(crate) fn after_eigen(ws: &mut Workspace, p: &Oac2Setup) -> Result<Whitened, ExploreError> {
    let plan = match before_root(ws, p) {
        Ok(plan) => plan,
        Err(w) => return Ok(w),
    };
    let found = root(ws, &plan, p.d, p.delta);
    at_root(ws, p, &plan, found)
}

/// What [`before_root`] found: the pole `λ_min`, and the root if it needed no search.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RootPlan {
    x: f64,
    concave: bool,
    lam_min: f64,
    mean_g: f64,
    /// `(τ, dual at τ)` when no search is needed (`τ = 0`, or NaN when `h = 0`, `H = 0`).
    found: Option<(f64, Eval)>,
}

impl RootPlan {
    /// Whether [`find_tau`] must run.
    pub(crate) fn needs_search(&self) -> bool {
        self.found.is_none()
    }

    fn dual<'a>(&self, ws: &'a Workspace) -> Dual<'a> {
        Dual {
            c: &ws.c,
            eta: &ws.eta,
            g: &ws.g,
            lam_min: self.lam_min,
            x: self.x,
            ex: self.x.exp(),
            mean_g: self.mean_g,
        }
    }
}

/// Steps 4–5 up to the root search: `Err` holds the answer if `Paper` mode falls back to OAC.
pub(crate) fn before_root(ws: &mut Workspace, p: &Oac2Setup) -> Result<RootPlan, Whitened> {
    let (d, delta, mode, x) = (p.d, p.delta, p.mode, p.x);
    let eta_max = ws.eta.iter().fold(f64::NEG_INFINITY, |m, &e| m.max(e));
    let eta_abs_max = ws.eta.iter().fold(0.0f64, |m, &e| m.max(e.abs()));
    let concave = eta_max < 0.0;
    if mode == Oac2Mode::Paper && !concave {
        return Err(oac::closed_form(ws, d, delta, false));
    }
    if eta_abs_max == 0.0 && ws.c.iter().all(|&c| c == 0.0) {
        // h = 0 and H = 0: the objective is constant; return the least-KL point ν = 0,
        // Σ̂ = t I with λ = ω = 0 (a KKT point: every term of the stationarity conditions is 0).
        ws.g.fill(0.0);
        let trivial = Eval {
            kl: 0.0,
            dkl: 0.0,
            omega: 0.0,
            m: f64::NAN,
        };
        return Ok(RootPlan {
            x,
            concave,
            lam_min: 0.0,
            mean_g: 0.0,
            found: Some((f64::NAN, trivial)),
        });
    }
    let lam_min = if concave { 0.0 } else { eta_max };
    for i in 0..d {
        ws.g[i] = lam_min - ws.eta[i];
    }
    let mean_g = ws.g.iter().sum::<f64>() / d as f64;
    let mut plan = RootPlan {
        x,
        concave,
        lam_min,
        mean_g,
        found: None,
    };
    let dual = plan.dual(ws);
    // Concave: λ = 0 unless KL(0) > δ. The mean part of KL(0), ½ Σ (c_i/η_i)², is a lower
    // bound found without a logarithm; when it already exceeds δ, skip evaluating KL(0).
    let at_zero = if concave {
        let mut mean_part = 0.0;
        for i in 0..d {
            let q = dual.c[i] / dual.g[i];
            mean_part += q * q;
        }
        (0.5 * mean_part <= delta).then(|| dual.eval(0.0))
    } else {
        None
    };
    if let Some(e) = at_zero
        && e.kl <= delta
    {
        plan.found = Some((0.0, e));
    }
    Ok(plan)
}

/// The root `(τ, dual at τ)`: the plan's, or [`find_tau`]'s.
#[inline]
pub(crate) fn root(ws: &Workspace, plan: &RootPlan, d: usize, delta: f64) -> Option<(f64, Eval)> {
    match plan.found {
        Some(found) => Some(found),
        None => find_tau(&plan.dual(ws), d, delta),
    }
}

/// One root search of [`find_tau_group`]: the workspace and plan of its state, `d`, `δ`.
pub(crate) type TauJob<'a> = (&'a Workspace, &'a RootPlan, usize, f64);

/// [`find_tau`] for several states in lockstep, one dual evaluation of each in turn (each
/// search does exactly what it does alone): `Some(root)` for each job, `None` for no job.
pub(crate) fn find_tau_group<const K: usize>(
    jobs: [Option<TauJob<'_>>; K],
) -> [Option<Option<(f64, Eval)>>; K] {
    let duals = jobs.map(|j| j.map(|(ws, plan, d, delta)| (plan.dual(ws), d, delta)));
    let mut searches = duals.each_ref().map(|j| {
        j.as_ref()
            .map(|(dual, d, delta)| TauSearch::new(dual, *d, *delta))
    });
    loop {
        let mut any = false;
        for (search, job) in searches.iter_mut().zip(&duals) {
            if let (Some(search), Some((dual, _, _))) = (search, job)
                && search.out.is_none()
            {
                search.step(dual);
                any = true;
            }
        }
        if !any {
            break;
        }
    }
    searches.map(|s| s.map(|s| s.out.flatten()))
}

/// Step 3 at the root `found` (`None`: the search failed, the entropy bound is infeasible).
pub(crate) fn at_root(
    ws: &mut Workspace,
    p: &Oac2Setup,
    plan: &RootPlan,
    found: Option<(f64, Eval)>,
) -> Result<Whitened, ExploreError> {
    let (d, diagonal, x) = (p.d, p.diagonal, p.x);
    let Some((tau, e)) = found else {
        return p.infeasible(ws, Some(plan.concave));
    };
    let (concave, lam_min, omega, m) = (plan.concave, plan.lam_min, e.omega, e.m);
    let eta = &ws.eta[..];
    let t_min = if x > 0.0 { x.exp() } else { 1.0 };

    // Step 3 at the root: ν = c/a, s = (λ + ω)/a, in eigen coordinates.
    let mut kl = 0.0;
    let mut var = VarSums::NEW;
    let mut objective = 0.0;
    for i in 0..d {
        let (nu, s, sm1) = if tau.is_nan() {
            (0.0, t_min, x.max(0.0).exp_m1())
        } else {
            let a = tau + ws.g[i];
            (ws.c[i] / a, m / a, (eta[i] + omega) / a)
        };
        ws.nu_eig[i] = nu;
        ws.s[i] = s;
        kl += nu * nu;
        var.push(s, sm1);
        objective += ws.c[i] * nu + 0.5 * eta[i] * (nu * nu + s);
    }
    let (var_sum, sum_ln_s) = var.finish();
    kl += var_sum;
    // Back to whitened coordinates: ν = V ν_eig, L̂ = V diag(√s).
    if diagonal {
        for i in 0..d {
            ws.nu[i] = ws.nu_eig[i];
            for j in 0..d {
                ws.lhat[i * d + j] = if i == j { ws.s[i].sqrt() } else { 0.0 };
            }
        }
    } else {
        for j in 0..d {
            ws.s[j] = ws.s[j].sqrt();
        }
        for i in 0..d {
            let mut v = 0.0;
            for j in 0..d {
                v += ws.v[i * d + j] * ws.nu_eig[j];
                ws.lhat[i * d + j] = ws.v[i * d + j] * ws.s[j];
            }
            ws.nu[i] = v;
        }
    }
    let lambda = if tau.is_nan() { 0.0 } else { lam_min + tau };
    Ok(Whitened {
        method_used: MethodUsed::Oac2,
        concave,
        lambda,
        omega,
        kl: 0.5 * kl,
        half_ln_det: 0.5 * sum_ln_s,
        objective,
        fallback: None,
    })
}

/// Step 5: the `τ > 0` with `KL(λ_min + τ) = δ` and the dual evaluated there, by safeguarded
/// Newton on `φ(τ) = KL^{−1/2}` (nearly linear at both ends, `KL ~ τ⁻²`, and free of
/// logarithms) inside a bracket, bisecting geometrically when Newton leaves it or stalls.
/// `None` if even `τ → ∞` leaves `KL > δ(1 + 1e-9)`.
fn find_tau(dual: &Dual<'_>, d: usize, delta: f64) -> Option<(f64, Eval)> {
    let mut search = TauSearch::new(dual, d, delta);
    loop {
        if let Some(out) = search.out {
            return out;
        }
        search.step(dual);
    }
}

/// [`find_tau`]'s iteration, resumable one dual evaluation at a time.
struct TauSearch {
    delta: f64,
    inv_sqrt_delta: f64,
    tau: f64,
    /// lo: KL > δ (τ too small); hi: KL ≤ δ. 0 and ∞ mean "not found yet".
    lo: f64,
    hi: f64,
    r_prev: f64,
    iter: usize,
    /// `Some(result)` once finished.
    out: Option<Option<(f64, Eval)>>,
}

impl TauSearch {
    #[inline(always)]
    fn new(dual: &Dual<'_>, d: usize, delta: f64) -> Self {
        // Initial guess from the large-λ expansion KL ≈ (½‖c‖² + ¼‖η‖²)/τ², moved by the mean
        // distance ḡ to the poles (KL ≈ num/(τ + ḡ)², which counts ~1 evaluation fewer on
        // SAC-like states), but never below a quarter of the first guess.
        let mut num = 0.0;
        for i in 0..d {
            num += 0.5 * dual.c[i] * dual.c[i] + 0.25 * dual.eta[i] * dual.eta[i];
        }
        let far_guess = (num / delta).sqrt();
        let guess = (far_guess - dual.mean_g).max(0.25 * far_guess);
        let tau = if guess > 0.0 && guess.is_finite() {
            guess.clamp(TAU_MIN, TAU_MAX)
        } else {
            1.0
        };
        TauSearch {
            delta,
            inv_sqrt_delta: 1.0 / delta.sqrt(),
            tau,
            lo: 0.0,
            hi: f64::INFINITY,
            // Before the first step nothing counts as stalled.
            r_prev: f64::INFINITY,
            iter: 0,
            out: None,
        }
    }

    /// One iteration (or, after `MAX_ITER`, the final answer).
    #[inline(always)]
    fn step(&mut self, dual: &Dual<'_>) {
        let delta = self.delta;
        if self.iter == MAX_ITER {
            self.out = Some(if self.hi < f64::INFINITY {
                Some((self.hi, dual.eval(self.hi)))
            } else {
                let e = dual.eval(self.lo);
                (e.kl <= delta * (1.0 + 1e-9)).then_some((self.lo, e))
            });
            return;
        }
        self.iter += 1;
        let tau = self.tau;
        let e = dual.eval(tau);
        let r = e.kl / delta;
        if (r - 1.0).abs() <= LN_KL_TOL {
            self.out = Some(Some((tau, e)));
            return;
        }
        if r > 1.0 || r.is_nan() {
            self.lo = tau;
        } else {
            self.hi = tau;
        }
        let (lo, hi) = (self.lo, self.hi);
        let bracketed = lo > 0.0 && hi < f64::INFINITY;
        if bracketed && hi - lo <= 8.0 * f64::EPSILON * hi {
            self.out = Some(Some((hi, dual.eval(hi))));
            return;
        }
        // Newton on φ − δ^{−1/2}: φ' = −½ KL^{−3/2} KL', so the step is 2 KL (1 − √r) / KL'
        // (√r as √KL · δ^{−1/2}, which does not wait for the division r = KL/δ).
        let sr = e.kl.sqrt() * self.inv_sqrt_delta;
        let newton = tau + 2.0 * e.kl * (1.0 - sr) / e.dkl;
        // Stalled if |√r − 1/√r| = 2 |sinh(½ ln r)| (a residual symmetric in ln r) did not
        // halve: (r − 1)²/r > ¼ (r_prev − 1)²/r_prev, compared without dividing.
        let r_prev = self.r_prev;
        let stalled = (r - 1.0) * (r - 1.0) * r_prev > 0.25 * (r_prev - 1.0) * (r_prev - 1.0) * r;
        self.r_prev = r;
        let newton_ok = newton.is_finite() && e.dkl < 0.0 && newton > lo && newton < hi;
        let tau_new = if newton_ok && !(stalled && bracketed) {
            newton
        } else if bracketed {
            lo.sqrt() * hi.sqrt()
        } else if lo > 0.0 {
            lo * E8
        } else {
            hi / E8
        };
        let tau_new = tau_new.clamp(TAU_MIN, TAU_MAX);
        if tau_new == tau {
            // Pinned at the end of the range.
            self.out = Some(if tau >= TAU_MAX {
                (e.kl <= delta * (1.0 + 1e-9)).then_some((tau, e))
            } else {
                Some((tau, e))
            });
            return;
        }
        self.tau = tau_new;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::explore::gaussian::x_minus_ln_1p;

    #[test]
    fn atanh_series_agrees_with_log1p_forms() {
        // Against the power series (|x| < 0.01) and x − ln_1p(x) (which loses ~2ε/|x|) above.
        let mut x = -NEAR_ONE;
        while x <= NEAR_ONE {
            let a = x_minus_ln_1p_near(x);
            let b = x_minus_ln_1p(x);
            let tol = if x.abs() < 1e-2 { 4.0 } else { 4.0 / x.abs() } * f64::EPSILON;
            assert!((a - b).abs() <= tol * b.abs(), "x = {x}: {a} vs {b}");
            x += 0.000_731;
        }
        assert_eq!(x_minus_ln_1p_near(0.0), 0.0);
    }

    #[test]
    fn var_sums_match_termwise_logs() {
        // Mixed near-1, far and extreme ratios (the product renormalises instead of overflowing).
        let s = [
            1.05,
            0.97,
            3.0,
            1e-120,
            1e160,
            0.5,
            1.0 + 1e-9,
            7e99,
            8e99,
            9e99,
        ];
        let mut v = VarSums::NEW;
        for &x in &s {
            v.push(x, x - 1.0);
        }
        let (var, ln) = v.finish();
        let ln_ref: f64 = s.iter().map(|x| x.ln()).sum();
        let var_ref: f64 = s
            .iter()
            .map(|&x| {
                if (x - 1.0).abs() < 0.5 {
                    x_minus_ln_1p(x - 1.0)
                } else {
                    x - 1.0 - x.ln()
                }
            })
            .sum();
        assert!(
            (ln - ln_ref).abs() <= 1e-13 * ln_ref.abs(),
            "{ln} vs {ln_ref}"
        );
        assert!(
            (var - var_ref).abs() <= 1e-13 * var_ref.abs(),
            "{var} vs {var_ref}"
        );
    }
}
