//! Gaussian helpers: entropy and KL divergence for diagonal and full covariances.
//!
//! For `p = N(μ_p, Σ_p)`, `q = N(μ_q, Σ_q)` in `R^d`:
//!
//! - `entropy(p) = ½ d ln(2πe) + ½ ln det Σ_p`,
//! - `KL(p‖q) = ½ (tr(Σ_q⁻¹ Σ_p) + (μ_q − μ_p)ᵀ Σ_q⁻¹ (μ_q − μ_p) − d + ln det Σ_q − ln det Σ_p)`.
//!
//! Full covariances are row-major `d×d` slices, factored with faer's Cholesky.

use super::error::{ExploreError, Field};
use faer::{Mat, MatRef, Par, Side};

/// `½ ln(2πe)`, the entropy of a standard normal per dimension.
pub const HALF_LN_2PI_E: f64 = 1.418_938_533_204_672_7;

/// `x − ln(1 + x)` for `x > −1`, accurate also for small `|x|` (KL of a variance ratio `1 + x`
/// is `½(x − ln(1 + x))`).
pub fn x_minus_ln_1p(x: f64) -> f64 {
    if x.abs() < 1e-2 {
        // x²/2 − x³/3 + x⁴/4 − …, truncated where the next term is below 1e-18 relative.
        let mut term = x * x;
        let mut sum = 0.0;
        for k in 2..12 {
            sum += term / k as f64 * if k % 2 == 0 { 1.0 } else { -1.0 };
            term *= x;
        }
        sum
    } else {
        x - x.ln_1p()
    }
}

fn check_finite(field: Field, xs: &[f64]) -> Result<(), ExploreError> {
    match xs.iter().position(|x| !x.is_finite()) {
        Some(index) => Err(ExploreError::NonFinite {
            field,
            index,
            value: xs[index],
        }),
        None => Ok(()),
    }
}

fn check_std(std: &[f64]) -> Result<(), ExploreError> {
    check_finite(Field::Std, std)?;
    match std.iter().position(|&s| s <= 0.0) {
        Some(index) => Err(ExploreError::NonPositiveStd {
            index,
            value: std[index],
        }),
        None => Ok(()),
    }
}

fn check_len(field: Field, xs: &[f64], expected: usize) -> Result<(), ExploreError> {
    if xs.len() == expected {
        Ok(())
    } else {
        Err(ExploreError::WrongLength {
            field,
            expected,
            got: xs.len(),
        })
    }
}

/// Entropy of `N(·, diag(std²))`.
pub fn entropy_diag(std: &[f64]) -> Result<f64, ExploreError> {
    check_std(std)?;
    Ok(std.len() as f64 * HALF_LN_2PI_E + std.iter().map(|s| s.ln()).sum::<f64>())
}

/// `KL(N(mean_p, diag(std_p²)) ‖ N(mean_q, diag(std_q²)))`.
pub fn kl_diag(
    mean_p: &[f64],
    std_p: &[f64],
    mean_q: &[f64],
    std_q: &[f64],
) -> Result<f64, ExploreError> {
    let d = mean_p.len();
    check_len(Field::Std, std_p, d)?;
    check_len(Field::Mean, mean_q, d)?;
    check_len(Field::Std, std_q, d)?;
    check_finite(Field::Mean, mean_p)?;
    check_finite(Field::Mean, mean_q)?;
    check_std(std_p)?;
    check_std(std_q)?;
    let mut kl = 0.0;
    for i in 0..d {
        let r = std_p[i] / std_q[i];
        let z = (mean_q[i] - mean_p[i]) / std_q[i];
        kl += 0.5 * (x_minus_ln_1p(r * r - 1.0) + z * z);
    }
    Ok(kl)
}

/// Cholesky factor of a row-major `d×d` covariance.
fn cholesky(dim: usize, cov: &[f64]) -> Result<Mat<f64>, ExploreError> {
    check_len(Field::Cov, cov, dim * dim)?;
    check_finite(Field::Cov, cov)?;
    let a = Mat::from_fn(dim, dim, |i, j| 0.5 * (cov[i * dim + j] + cov[j * dim + i]));
    match a.llt(Side::Lower) {
        Ok(llt) => Ok(llt.L().to_owned()),
        Err(faer::linalg::cholesky::llt::factor::LltError::NonPositivePivot { index }) => {
            Err(ExploreError::NotPositiveDefinite {
                field: Field::Cov,
                index,
            })
        }
    }
}

fn ln_det_from_cholesky(l: MatRef<'_, f64>) -> f64 {
    2.0 * (0..l.nrows()).map(|i| l[(i, i)].ln()).sum::<f64>()
}

/// Entropy of `N(·, cov)`, `cov` row-major `dim×dim` symmetric positive definite.
pub fn entropy_full(dim: usize, cov: &[f64]) -> Result<f64, ExploreError> {
    let l = cholesky(dim, cov)?;
    Ok(dim as f64 * HALF_LN_2PI_E + 0.5 * ln_det_from_cholesky(l.as_ref()))
}

/// `KL(N(mean_p, cov_p) ‖ N(mean_q, cov_q))`, covariances row-major `d×d`, `d = mean_p.len()`.
pub fn kl_full(
    mean_p: &[f64],
    cov_p: &[f64],
    mean_q: &[f64],
    cov_q: &[f64],
) -> Result<f64, ExploreError> {
    let d = mean_p.len();
    check_len(Field::Mean, mean_q, d)?;
    check_finite(Field::Mean, mean_p)?;
    check_finite(Field::Mean, mean_q)?;
    let lp = cholesky(d, cov_p)?;
    let lq = cholesky(d, cov_q)?;
    // tr(Σ_q⁻¹ Σ_p) = ‖L_q⁻¹ L_p‖_F², (μ_q − μ_p)ᵀ Σ_q⁻¹ (μ_q − μ_p) = ‖L_q⁻¹ (μ_q − μ_p)‖².
    let mut x = lp.clone();
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        lq.as_ref(),
        x.as_mut(),
        Par::Seq,
    );
    let mut y = Mat::from_fn(d, 1, |i, _| mean_q[i] - mean_p[i]);
    faer::linalg::triangular_solve::solve_lower_triangular_in_place(
        lq.as_ref(),
        y.as_mut(),
        Par::Seq,
    );
    let mut tr = 0.0;
    for j in 0..d {
        for i in 0..d {
            tr += x[(i, j)] * x[(i, j)];
        }
    }
    let maha: f64 = (0..d).map(|i| y[(i, 0)] * y[(i, 0)]).sum();
    let ln_det_q = ln_det_from_cholesky(lq.as_ref());
    let ln_det_p = ln_det_from_cholesky(lp.as_ref());
    Ok(0.5 * (tr + maha - d as f64 + ln_det_q - ln_det_p))
}
