//! Cyclic Jacobi eigendecomposition for small symmetric matrices.
//!
//! The solver's previous small-d eigensolver, kept as the baseline that `benches/explore.rs`
//! times OAC2 against ([`super::EigenSolver::Jacobi`]); the default is now [`super::symeig`]
//! (about twice as fast at d = 6). It computes eigenvalues to high relative accuracy. Each
//! rotation `J` (angle `φ` in the `(p, q)` plane) is chosen so that `(JᵀAJ)_pq = 0`: with
//! `θ = cot 2φ = (a_qq − a_pp) / (2 a_pq)`, `t = tan φ = sgn θ / (|θ| + sqrt(θ² + 1))` (the
//! smaller root of `t² + 2θt − 1 = 0`), `c = 1/sqrt(1 + t²)`, `s = t c`, and then
//! `a_pp ← a_pp − t a_pq`, `a_qq ← a_qq + t a_pq`.

/// Largest dimension [`super::EigenSolver::Jacobi`] solves by Jacobi; above it faer is used.
pub const JACOBI_MAX_DIM: usize = 6;

const MAX_SWEEPS: usize = 40;

/// Diagonalises the symmetric row-major `d×d` matrix `a` in place (`a` ends diagonal up to
/// rounding) and writes the eigenvectors as the columns of `v` (row-major), so that
/// `A = V diag(a_ii) Vᵀ`. Returns `false` if it did not converge.
pub fn jacobi_eigen(d: usize, a: &mut [f64], v: &mut [f64]) -> bool {
    match d {
        2 => fixed::<2>(a, v),
        3 => fixed::<3>(a, v),
        4 => fixed::<4>(a, v),
        5 => fixed::<5>(a, v),
        6 => fixed::<6>(a, v),
        _ => dynamic(d, a, v),
    }
}

/// The same sweeps on fixed-size arrays, so the compiler unrolls them and drops bounds checks.
fn fixed<const N: usize>(a_flat: &mut [f64], v_flat: &mut [f64]) -> bool {
    let mut a = [[0.0f64; N]; N];
    let mut v = [[0.0f64; N]; N];
    for i in 0..N {
        a[i].copy_from_slice(&a_flat[i * N..(i + 1) * N]);
        v[i][i] = 1.0;
    }
    let frob2: f64 = a.iter().flatten().map(|x| x * x).sum();
    let mut converged = frob2 == 0.0;
    let mut sweeps = 0;
    while !converged && sweeps < MAX_SWEEPS {
        sweeps += 1;
        let mut off = 0.0;
        for p in 0..N {
            for q in p + 1..N {
                off += a[p][q] * a[p][q];
            }
        }
        if off <= 1e-34 * frob2 {
            converged = true;
            break;
        }
        for p in 0..N {
            for q in p + 1..N {
                let apq = a[p][q];
                let (app, aqq) = (a[p][p], a[q][q]);
                if negligible(apq, app, aqq) {
                    a[p][q] = 0.0;
                    a[q][p] = 0.0;
                    continue;
                }
                let (c, s, t) = rotation(apq, app, aqq);
                for k in 0..N {
                    let akp = a[k][p];
                    let akq = a[k][q];
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..N {
                    a[p][k] = a[k][p];
                    a[q][k] = a[k][q];
                }
                a[p][p] = app - t * apq;
                a[q][q] = aqq + t * apq;
                a[p][q] = 0.0;
                a[q][p] = 0.0;
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    for i in 0..N {
        a_flat[i * N..(i + 1) * N].copy_from_slice(&a[i]);
        v_flat[i * N..(i + 1) * N].copy_from_slice(&v[i]);
    }
    converged
}

/// `a_pq` is below rounding of both diagonal entries (rotating would change nothing).
#[inline]
fn negligible(apq: f64, app: f64, aqq: f64) -> bool {
    let g = 100.0 * apq.abs();
    apq == 0.0 || (app.abs() + g == app.abs() && aqq.abs() + g == aqq.abs())
}

/// `(c, s, t)` of the rotation zeroing `a_pq`: `t = tan φ = sgn θ / (|θ| + sqrt(θ² + 1))`,
/// `θ = (a_qq − a_pp) / (2 a_pq)` (`t = 1/(2θ)` where `θ²` would overflow), `c = 1/sqrt(t² + 1)`,
/// `s = t c`. Also the 2×2 step of [`super::symeig`].
#[inline(always)]
pub(crate) fn rotation(apq: f64, app: f64, aqq: f64) -> (f64, f64, f64) {
    let theta = (aqq - app) / (2.0 * apq);
    let t = if theta.abs() > 1e150 {
        0.5 / theta
    } else {
        let t = 1.0 / (theta.abs() + (theta * theta + 1.0).sqrt());
        if theta < 0.0 { -t } else { t }
    };
    let c = 1.0 / (t * t + 1.0).sqrt();
    (c, t * c, t)
}

fn dynamic(d: usize, a: &mut [f64], v: &mut [f64]) -> bool {
    for i in 0..d {
        for j in 0..d {
            v[i * d + j] = if i == j { 1.0 } else { 0.0 };
        }
    }
    let frob2: f64 = a[..d * d].iter().map(|x| x * x).sum();
    if frob2 == 0.0 {
        return true;
    }
    for _ in 0..MAX_SWEEPS {
        let mut off = 0.0;
        for p in 0..d {
            for q in p + 1..d {
                off += a[p * d + q] * a[p * d + q];
            }
        }
        // Converged when the off-diagonal part is at rounding level of the whole matrix.
        if off <= 1e-34 * frob2 {
            return true;
        }
        for p in 0..d {
            for q in p + 1..d {
                let apq = a[p * d + q];
                if apq == 0.0 {
                    continue;
                }
                let app = a[p * d + p];
                let aqq = a[q * d + q];
                let (c, s, t) = rotation(apq, app, aqq);
                for k in 0..d {
                    if k == p || k == q {
                        continue;
                    }
                    let akp = a[k * d + p];
                    let akq = a[k * d + q];
                    let np = c * akp - s * akq;
                    let nq = s * akp + c * akq;
                    a[k * d + p] = np;
                    a[p * d + k] = np;
                    a[k * d + q] = nq;
                    a[q * d + k] = nq;
                }
                a[p * d + p] = app - t * apq;
                a[q * d + q] = aqq + t * apq;
                a[p * d + q] = 0.0;
                a[q * d + p] = 0.0;
                for k in 0..d {
                    let vkp = v[k * d + p];
                    let vkq = v[k * d + q];
                    v[k * d + p] = c * vkp - s * vkq;
                    v[k * d + q] = s * vkp + c * vkq;
                }
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jacobi_reconstructs_a_symmetric_matrix() {
        // Fixed, fully populated symmetric matrices with eigenvalues of both signs, through the
        // fixed-size (2 ≤ d ≤ 6) and the dynamic code.
        for d in [1, 2, 5, 6, 10, 12] {
            check(d);
        }
    }

    fn check(d: usize) {
        let mut a = vec![0.0; d * d];
        for i in 0..d {
            for j in 0..d {
                a[i * d + j] = ((i * 7 + j * 7 + i * j) % 11) as f64 - 5.0;
            }
        }
        let orig = a.clone();
        let mut v = vec![0.0; d * d];
        assert!(jacobi_eigen(d, &mut a, &mut v));
        for i in 0..d {
            for j in 0..d {
                let rec: f64 = (0..d)
                    .map(|k| v[i * d + k] * a[k * d + k] * v[j * d + k])
                    .sum();
                assert!((rec - orig[i * d + j]).abs() < 1e-11, "[{i}][{j}] {rec}");
                let vtv: f64 = (0..d).map(|k| v[k * d + i] * v[k * d + j]).sum();
                assert!((vtv - if i == j { 1.0 } else { 0.0 }).abs() < 1e-13);
            }
        }
    }
}
