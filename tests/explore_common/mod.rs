//! Shared generators and reference formulas for the explore tests (written independently of
//! the solver: original or whitened coordinates, plain loops, faer Cholesky).
#![allow(dead_code, clippy::needless_range_loop)]

use oac2::explore::gaussian::entropy_diag;
use oac2::explore::{Problem, Solution};
use oac2::rng::{self, Purpose};
use rand_chacha::ChaCha8Rng;

/// What kind of Hessian a generated case has.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HessKind {
    /// No Hessian (linear model).
    None,
    /// `H = 0` given explicitly.
    Zero,
    /// Negative definite, full.
    Concave,
    /// Indefinite, full (at least one positive and one negative eigenvalue when d ≥ 2).
    Indefinite,
    /// Diagonal with random signs (the ReLU-critic case).
    Diagonal,
}

pub const KINDS: [HessKind; 5] = [
    HessKind::None,
    HessKind::Zero,
    HessKind::Concave,
    HessKind::Indefinite,
    HessKind::Diagonal,
];

#[derive(Clone, Debug)]
pub struct Case {
    pub d: usize,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    pub grad: Vec<f64>,
    pub hess: Option<Vec<f64>>,
    pub delta: f64,
    pub min_entropy: f64,
}

impl Case {
    pub fn problem(&self) -> Problem<'_> {
        Problem {
            mean: &self.mean,
            std: &self.std,
            grad: &self.grad,
            hess: self.hess.as_deref(),
            delta: self.delta,
            min_entropy: self.min_entropy,
        }
    }

    pub fn target_entropy(&self) -> f64 {
        entropy_diag(&self.std).unwrap()
    }

    /// `ε̂ = ε − entropy(π_T)`.
    pub fn eps_hat(&self) -> f64 {
        self.min_entropy - self.target_entropy()
    }

    /// `H` as a dense row-major matrix (zeros for the linear model).
    pub fn hess_dense(&self) -> Vec<f64> {
        self.hess
            .clone()
            .unwrap_or_else(|| vec![0.0; self.d * self.d])
    }

    /// `max(max |σ_i h_i|, max |σ_i H_ij σ_j|)`, the natural scale of objective and multipliers.
    pub fn scale(&self) -> f64 {
        let (hh, hm) = self.whitened_model();
        hh.iter()
            .chain(hm.iter())
            .fold(0.0f64, |m, x| m.max(x.abs()))
            .max(f64::MIN_POSITIVE)
    }

    /// `(ĥ, Ĥ)` = `(S h, S H S)`, row-major.
    pub fn whitened_model(&self) -> (Vec<f64>, Vec<f64>) {
        let d = self.d;
        let h = self.hess_dense();
        let hh = (0..d).map(|i| self.std[i] * self.grad[i]).collect();
        let mut hm = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                hm[i * d + j] = self.std[i] * h[i * d + j] * self.std[j];
            }
        }
        (hh, hm)
    }
}

pub fn uniform(r: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    rng::uniform(r, lo, hi)
}

pub fn normal(r: &mut ChaCha8Rng) -> f64 {
    rng::standard_normal(r)
}

/// A random orthogonal matrix (modified Gram–Schmidt on a Gaussian matrix), row-major.
pub fn random_orthogonal(r: &mut ChaCha8Rng, d: usize) -> Vec<f64> {
    let mut q = vec![0.0; d * d];
    for j in 0..d {
        loop {
            let mut v: Vec<f64> = (0..d).map(|_| normal(r)).collect();
            for k in 0..j {
                let dot: f64 = (0..d).map(|i| v[i] * q[i * d + k]).sum();
                for i in 0..d {
                    v[i] -= dot * q[i * d + k];
                }
            }
            let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
            if n > 1e-6 {
                for i in 0..d {
                    q[i * d + j] = v[i] / n;
                }
                break;
            }
        }
    }
    q
}

/// The least-KL log-scale of the entropy bound that keeps `KL_min ≤ δ`:
/// the `x > 0` with `½ d (eˣ − 1 − x) = δ`, returned as `ε̂_max = d x / 2`.
pub fn eps_hat_max(d: usize, delta: f64) -> f64 {
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    let f = |x: f64| 0.5 * d as f64 * (x.exp_m1() - x) - delta;
    while f(hi) < 0.0 {
        hi *= 2.0;
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if f(mid) < 0.0 { lo = mid } else { hi = mid }
    }
    0.5 * d as f64 * lo
}

/// A random problem: `σ` spanning three decades (`cond Σ_T ≤ 1e6`), Hessian eigenvalue
/// magnitudes spanning six decades (`cond H ≤ 1e6`), `δ ∈ [0.01, 30]`, and an entropy bound
/// that is inactive, or active, or in between.
pub fn gen_case(d: usize, seed: u64, kind: HessKind) -> Case {
    let mut r = rng::stream(seed, Purpose::Testing, d as u64);
    let std: Vec<f64> = (0..d)
        .map(|_| 10f64.powf(uniform(&mut r, -1.5, 1.5)))
        .collect();
    let mean: Vec<f64> = (0..d).map(|_| uniform(&mut r, -1.0, 1.0)).collect();
    let gscale = 10f64.powf(uniform(&mut r, -2.0, 2.0));
    let grad: Vec<f64> = (0..d).map(|_| gscale * normal(&mut r)).collect();
    let hscale = 10f64.powf(uniform(&mut r, -3.0, 1.0));
    let mags: Vec<f64> = (0..d)
        .map(|_| hscale * 10f64.powf(uniform(&mut r, -3.0, 3.0)))
        .collect();
    let hess = match kind {
        HessKind::None => None,
        HessKind::Zero => Some(vec![0.0; d * d]),
        HessKind::Diagonal => {
            let mut h = vec![0.0; d * d];
            for i in 0..d {
                let sign = if uniform(&mut r, 0.0, 1.0) < 0.5 {
                    -1.0
                } else {
                    1.0
                };
                h[i * d + i] = sign * mags[i];
            }
            Some(h)
        }
        HessKind::Concave | HessKind::Indefinite => {
            let eta: Vec<f64> = (0..d)
                .map(|i| {
                    let neg = match kind {
                        HessKind::Concave => true,
                        _ if d >= 2 && i == 0 => true,
                        _ if d >= 2 && i == 1 => false,
                        _ => uniform(&mut r, 0.0, 1.0) < 0.5,
                    };
                    if neg { -mags[i] } else { mags[i] }
                })
                .collect();
            let q = random_orthogonal(&mut r, d);
            // H = S⁻¹ Q diag(η) Qᵀ S⁻¹ so that the whitened Hessian has the chosen spectrum.
            let mut h = vec![0.0; d * d];
            for i in 0..d {
                for j in i..d {
                    let v: f64 = (0..d).map(|k| q[i * d + k] * eta[k] * q[j * d + k]).sum();
                    let v = v / (std[i] * std[j]);
                    h[i * d + j] = v;
                    h[j * d + i] = v;
                }
            }
            Some(h)
        }
    };
    let delta = 10f64.powf(uniform(&mut r, -2.0, 1.5));
    let target = entropy_diag(&std).unwrap();
    let emax = eps_hat_max(d, delta);
    let u = uniform(&mut r, 0.0, 1.0);
    let eps_hat = if u < 0.3 {
        -10.0 * d as f64 // far from active
    } else {
        emax * uniform(&mut r, -1.5, 0.98)
    };
    Case {
        d,
        mean,
        std,
        grad,
        hess,
        delta,
        min_entropy: target + eps_hat,
    }
}

/// Cholesky of a row-major SPD matrix; `None` if not positive definite. Lower factor, row-major.
pub fn cholesky(d: usize, a: &[f64]) -> Option<Vec<f64>> {
    let mut l = vec![0.0; d * d];
    for j in 0..d {
        let mut s = a[j * d + j];
        for k in 0..j {
            s -= l[j * d + k] * l[j * d + k];
        }
        if s.is_nan() || s <= 0.0 {
            return None;
        }
        let ljj = s.sqrt();
        l[j * d + j] = ljj;
        for i in j + 1..d {
            let mut v = a[i * d + j];
            for k in 0..j {
                v -= l[i * d + k] * l[j * d + k];
            }
            l[i * d + j] = v / ljj;
        }
    }
    Some(l)
}

pub fn ln_det_chol(d: usize, l: &[f64]) -> f64 {
    2.0 * (0..d).map(|i| l[i * d + i].ln()).sum::<f64>()
}

/// Solves `L Lᵀ x = b`.
pub fn chol_solve(d: usize, l: &[f64], b: &[f64]) -> Vec<f64> {
    let mut y = b.to_vec();
    for i in 0..d {
        for k in 0..i {
            y[i] -= l[i * d + k] * y[k];
        }
        y[i] /= l[i * d + i];
    }
    for i in (0..d).rev() {
        for k in i + 1..d {
            y[i] -= l[k * d + i] * y[k];
        }
        y[i] /= l[i * d + i];
    }
    y
}

/// A solution in whitened coordinates: `ν = S⁻¹(μ − μ_T)`, `Σ̂ = S⁻¹ L Lᵀ S⁻¹` (row-major).
pub fn whiten_solution(case: &Case, sol: &Solution) -> (Vec<f64>, Vec<f64>) {
    let d = case.d;
    let nu = (0..d)
        .map(|i| (sol.mean[i] - case.mean[i]) / case.std[i])
        .collect();
    let mut lh = sol.factor.clone();
    for i in 0..d {
        for j in 0..d {
            lh[i * d + j] /= case.std[i];
        }
    }
    let mut sh = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            sh[i * d + j] = (0..d).map(|k| lh[i * d + k] * lh[j * d + k]).sum();
        }
    }
    (nu, sh)
}

/// Whitened objective `ĥᵀν + ½ νᵀĤν + ½ tr(Σ̂ Ĥ)`.
pub fn objective_whitened(case: &Case, nu: &[f64], sh: &[f64]) -> f64 {
    let d = case.d;
    let (hh, hm) = case.whitened_model();
    let mut f = 0.0;
    for i in 0..d {
        f += hh[i] * nu[i];
        for j in 0..d {
            f += 0.5 * nu[i] * hm[i * d + j] * nu[j] + 0.5 * sh[i * d + j] * hm[j * d + i];
        }
    }
    f
}

/// `(KL, ½ ln det Σ̂)` of a whitened candidate; `None` if `Σ̂` is not positive definite.
pub fn kl_and_half_ln_det(d: usize, nu: &[f64], sh: &[f64]) -> Option<(f64, f64)> {
    let l = cholesky(d, sh)?;
    let ld = ln_det_chol(d, &l);
    let tr: f64 = (0..d).map(|i| sh[i * d + i]).sum();
    let nn: f64 = nu.iter().map(|x| x * x).sum();
    Some((0.5 * (tr + nn - d as f64 - ld), 0.5 * ld))
}

/// The dual function of Prop. 2, evaluated independently with a Cholesky of `A = λI − Ĥ`:
/// `g = ½ ĥᵀA⁻¹ĥ + ½ (λ+ω)(d ln(λ+ω) − d − ln det A) + λ(δ + d/2) − ω ε̂`.
pub fn dual_value(case: &Case, lambda: f64, omega: f64) -> Option<f64> {
    let d = case.d;
    let (hh, hm) = case.whitened_model();
    let mut a = vec![0.0; d * d];
    for i in 0..d {
        for j in 0..d {
            a[i * d + j] = -0.5 * (hm[i * d + j] + hm[j * d + i]);
        }
        a[i * d + i] += lambda;
    }
    let l = cholesky(d, &a)?;
    let x = chol_solve(d, &l, &hh);
    let quad: f64 = (0..d).map(|i| hh[i] * x[i]).sum();
    let m = lambda + omega;
    let df = d as f64;
    let cov_part = if m > 0.0 {
        0.5 * m * (df * m.ln() - df - ln_det_chol(d, &l))
    } else {
        0.0
    };
    Some(0.5 * quad + cov_part + lambda * (case.delta + 0.5 * df) - omega * case.eps_hat())
}
