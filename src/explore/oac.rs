//! OAC, eq. 10 (Ciosek et al. 2019): `μ_E = μ_T + sqrt(2δ) Σ_T h / sqrt(hᵀ Σ_T h)`, `Σ_E = Σ_T`.
//!
//! In whitened coordinates (`ν = S⁻¹(μ − μ_T)`, `ĥ = S h`) this is `ν = sqrt(2δ) ĥ / ‖ĥ‖`, the
//! maximiser of `ĥᵀν` on the ball `½‖ν‖² ≤ δ`, so `KL(π_E ‖ π_T) = ½‖ν‖² = δ` exactly; `h = 0`
//! gives `μ_E = μ_T`. Call it through [`super::solve`] with [`super::Method::Oac`].

use super::{MethodUsed, Whitened, Workspace};

/// Eq. 10 in whitened, scaled coordinates: writes `ν` and `L̂ = I` into `ws`. The objective is
/// `ĥᵀν + ½ νᵀĤν + ½ tr Ĥ` (`Ĥ = 0` without a Hessian).
pub(crate) fn closed_form(ws: &mut Workspace, d: usize, delta: f64, concave: bool) -> Whitened {
    // ‖ĥ‖ computed as m ‖ĥ/m‖, m = max |ĥ_i|, so tiny entries do not underflow when squared.
    let m = ws.hh[..d].iter().fold(0.0f64, |a, x| a.max(x.abs()));
    let n_rel = if m > 0.0 {
        ws.hh[..d]
            .iter()
            .map(|x| (x / m) * (x / m))
            .sum::<f64>()
            .sqrt()
    } else {
        0.0
    };
    // sqrt(2δ) without forming 2δ (which may overflow).
    let r = std::f64::consts::SQRT_2 * delta.sqrt();
    let (lambda, kl) = if m > 0.0 {
        let mut unit2 = 0.0;
        for i in 0..d {
            let u = (ws.hh[i] / m) / n_rel;
            unit2 += u * u;
            ws.nu[i] = r * u;
        }
        (m * n_rel / r, delta * unit2)
    } else {
        ws.nu[..d].fill(0.0);
        (0.0, 0.0)
    };
    for i in 0..d {
        for j in 0..d {
            ws.lhat[i * d + j] = if i == j { 1.0 } else { 0.0 };
        }
    }
    let mut objective = 0.0;
    for i in 0..d {
        let mut hnu = 0.0;
        for j in 0..d {
            hnu += ws.hmat[i * d + j] * ws.nu[j];
        }
        objective += ws.hh[i] * ws.nu[i] + 0.5 * ws.nu[i] * hnu + 0.5 * ws.hmat[i * d + i];
    }
    Whitened {
        method_used: MethodUsed::Oac,
        concave,
        lambda,
        omega: 0.0,
        kl,
        half_ln_det: 0.0,
        objective,
        fallback: None,
    }
}

/// Whether the whitened Hessian in `ws.hmat` is negative definite (Cholesky of `−Ĥ`, using
/// `ws.lhat` as scratch).
pub(crate) fn negative_definite(ws: &mut Workspace, d: usize) -> bool {
    (0..d).all(|j| cholesky_column(ws, d, j))
}

/// [`negative_definite`] for the workspaces `ws[k]` with `take[k]` (each of dimension `d`),
/// one column of each in turn: `Some(answer)` for those, `None` for the others.
pub(crate) fn negative_definite_group<const K: usize>(
    ws: &mut [&mut Workspace; K],
    take: [bool; K],
    d: usize,
) -> [Option<bool>; K] {
    let mut ok = take.map(|t| t.then_some(true));
    for j in 0..d {
        for (w, ok) in ws.iter_mut().zip(&mut ok) {
            if *ok == Some(true) {
                *ok = Some(cholesky_column(w, d, j));
            }
        }
    }
    ok
}

/// Column `j` of the Cholesky factor of `−Ĥ` (columns `< j` done); `false` if the pivot is
/// not positive.
#[inline(always)]
fn cholesky_column(ws: &mut Workspace, d: usize, j: usize) -> bool {
    let l = &mut ws.lhat;
    let mut diag = -ws.hmat[j * d + j];
    for k in 0..j {
        diag -= l[j * d + k] * l[j * d + k];
    }
    if diag.is_nan() || diag <= 0.0 {
        return false;
    }
    let ljj = diag.sqrt();
    l[j * d + j] = ljj;
    for i in j + 1..d {
        let mut v = -ws.hmat[i * d + j];
        for k in 0..j {
            v -= l[i * d + k] * l[j * d + k];
        }
        l[i * d + j] = v / ljj;
    }
    true
}
