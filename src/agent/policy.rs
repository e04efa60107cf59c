//! The tanh-Gaussian policy's semantics on plain numbers (f64), one state at a time.
//!
//! The actor network outputs, per state, a pre-tanh mean `μ_T` and a `log σ` (each of length
//! `d = |A|`). The target policy over pre-tanh actions is `π_T = N(μ_T, diag σ²)`; the
//! executed (normalised) action is `a = tanh(u) ∈ (−1, 1)^d`, scaled to the environment's
//! bounds only at the environment boundary. `log σ` is clamped to `[−20, 2]` (Appendix B).
//!
//! Density of `a = tanh(u)` (change of variables, `da/du = 1 − tanh² u`):
//!
//! ```text
//! log π(a) = Σ_i [ log N(u_i; μ_i, σ_i) − log(1 − tanh² u_i) ]
//! log(1 − tanh² u) = 2 (log 2 − u − softplus(−2u))      (exact, finite for every finite u)
//! ```
//!
//! The tape's actor loss (eq. 11) builds the same expression on the graph; these functions are
//! the reference it is tested against, and what the environment loop uses.

use std::f64::consts::{LN_2, PI};

/// Lower clamp of `log σ`.
pub const LOG_STD_MIN: f64 = -20.0;
/// Upper clamp of `log σ`.
pub const LOG_STD_MAX: f64 = 2.0;

/// `log σ` clamped to `[LOG_STD_MIN, LOG_STD_MAX]`.
pub fn clamp_log_std(log_std: f64) -> f64 {
    log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)
}

/// `log(1 + eˣ)` without overflow or loss of precision for large `|x|`.
pub fn softplus(x: f64) -> f64 {
    x.max(0.0) + (-x.abs()).exp().ln_1p()
}

/// `log(1 − tanh² u) = log(da/du)`, finite for every finite `u` (≈ `2 log 2 − 2|u|` in the
/// tails, where `1 − tanh² u` underflows in floating point).
pub fn log_tanh_jacobian(u: f64) -> f64 {
    2.0 * (LN_2 - u - softplus(-2.0 * u))
}

/// `log N(u; μ, σ)` in one dimension from the standardised value `z = (u − μ)/σ`.
pub fn normal_log_density(z: f64, log_std: f64) -> f64 {
    -0.5 * z * z - log_std - 0.5 * (2.0 * PI).ln()
}

/// `log π(tanh u)` for the tanh-Gaussian with pre-tanh mean `mu` and (unclamped) `log_std`,
/// evaluated at the pre-tanh point `u`. All slices have length `d`.
pub fn log_prob(u: &[f64], mu: &[f64], log_std: &[f64]) -> f64 {
    u.iter()
        .zip(mu)
        .zip(log_std)
        .map(|((&u, &m), &ls)| {
            let ls = clamp_log_std(ls);
            normal_log_density((u - m) / ls.exp(), ls) - log_tanh_jacobian(u)
        })
        .sum()
}

/// A reparameterised sample `u = μ + σ ε` from standard-normal `noise`, written into `u`;
/// returns `log π(tanh u)` computed from `ε` directly (no cancellation in `(u − μ)/σ`).
pub fn sample(mu: &[f64], log_std: &[f64], noise: &[f64], u: &mut [f64]) -> f64 {
    let mut lp = 0.0;
    for i in 0..mu.len() {
        let ls = clamp_log_std(log_std[i]);
        u[i] = mu[i] + ls.exp() * noise[i];
        lp += normal_log_density(noise[i], ls) - log_tanh_jacobian(u[i]);
    }
    lp
}

/// The deterministic (evaluation) action `tanh(μ_T)`, written into `a`.
pub fn deterministic_action(mu: &[f64], a: &mut [f64]) {
    for (a, m) in a.iter_mut().zip(mu) {
        *a = m.tanh();
    }
}

/// Maps a normalised action `a ∈ [−1, 1]` to `[low, high]`: `low + (a + 1)(high − low)/2`.
pub fn scale_action(a: f64, low: f64, high: f64) -> f64 {
    low + 0.5 * (a + 1.0) * (high - low)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Standard normal CDF Φ(x) by high-resolution Simpson
    /// integration of the density from −12 (tail mass < 1e-32).
    fn normal_cdf(x: f64) -> f64 {
        simpson(
            |t| (-0.5 * t * t).exp() / (2.0 * PI).sqrt(),
            -12.0,
            x,
            20_000,
        )
    }

    fn simpson(f: impl Fn(f64) -> f64, a: f64, b: f64, n: usize) -> f64 {
        let h = (b - a) / n as f64;
        let mut s = f(a) + f(b);
        for k in 1..n {
            let w = if k % 2 == 1 { 4.0 } else { 2.0 };
            s += w * f(a + k as f64 * h);
        }
        s * h / 3.0
    }

    #[test]
    fn log_prob_matches_the_closed_form_away_from_saturation() {
        // log π(tanh u) = log N(u; μ, σ) − log(1 − tanh² u), written naively.
        let (mu, ls) = ([0.3, -1.2], [-0.5, 0.4]);
        let u = [0.1, -2.0];
        let naive: f64 = (0..2)
            .map(|i| {
                let s: f64 = f64::exp(ls[i]);
                let z = (u[i] - mu[i]) / s;
                -0.5 * z * z - s.ln() - 0.5 * (2.0 * PI).ln() - (1.0 - u[i].tanh().powi(2)).ln()
            })
            .sum();
        let got = log_prob(&u, &mu, &ls);
        assert!((got - naive).abs() < 1e-12, "{got} vs {naive}");
    }

    #[test]
    fn density_of_tanh_action_integrates_to_the_gaussian_cdf() {
        // In 1-D, P(a ≤ tanh x) = Φ((x − μ)/σ): integrate exp(log π(a)) over a ∈ (−1, tanh x)
        // with u = atanh(a).
        let (mu, ls) = (0.4, -0.3);
        let density = |a: f64| (log_prob(&[a.atanh()], &[mu], &[ls])).exp();
        for x in [-1.0f64, 0.0, 0.7, 1.5] {
            // Start just inside −1: the mass below atanh(−1 + 1e-12) ≈ −13.8 is negligible.
            let lower = -1.0 + 1e-12;
            let mass = simpson(density, lower, x.tanh(), 200_000);
            let expected = normal_cdf((x - mu) / ls.exp());
            assert!(
                (mass - expected).abs() < 1e-6,
                "x={x}: {mass} vs {expected}"
            );
        }
    }

    #[test]
    fn tanh_correction_is_finite_at_saturation() {
        for u in [20.0, -20.0, 50.0, -400.0] {
            let j = log_tanh_jacobian(u);
            // Asymptote: log(4 e^{−2|u|}) = 2 log 2 − 2|u|.
            assert!(j.is_finite());
            assert!(
                (j - (2.0 * LN_2 - 2.0 * f64::abs(u))).abs() < 1e-9,
                "{u}: {j}"
            );
            let lp = log_prob(&[u], &[u], &[0.0]);
            assert!(lp.is_finite() && lp > 0.0, "{lp}");
        }
        // The naive formula fails at |u| = 20 (1 − tanh² 20 rounds to 0), which is why the
        // stable form exists.
        assert_eq!((1.0 - f64::tanh(20.0).powi(2)).ln(), f64::NEG_INFINITY);
    }

    #[test]
    fn log_std_is_clamped_to_minus_20_and_2() {
        assert_eq!(clamp_log_std(5.0), 2.0);
        assert_eq!(clamp_log_std(-30.0), -20.0);
        assert_eq!(clamp_log_std(0.5), 0.5);
        // log_prob uses the clamped value: σ = e² for any log σ ≥ 2.
        assert_eq!(
            log_prob(&[0.3], &[0.0], &[9.0]),
            log_prob(&[0.3], &[0.0], &[2.0])
        );
    }

    #[test]
    fn sample_uses_reparameterisation_and_matches_log_prob() {
        let (mu, ls, eps) = ([0.2, -0.1], [-1.0, 0.5], [0.7, -1.3]);
        let mut u = [0.0; 2];
        let lp = sample(&mu, &ls, &eps, &mut u);
        assert!((u[0] - (0.2 + (-1.0f64).exp() * 0.7)).abs() < 1e-15);
        assert!((lp - log_prob(&u, &mu, &ls)).abs() < 1e-12);
        let mut a = [0.0; 2];
        deterministic_action(&mu, &mut a);
        assert_eq!(a, [0.2f64.tanh(), (-0.1f64).tanh()]);
    }

    #[test]
    fn scale_action_maps_unit_interval_to_bounds() {
        assert_eq!(scale_action(-1.0, -2.0, 2.0), -2.0);
        assert_eq!(scale_action(1.0, -2.0, 2.0), 2.0);
        assert_eq!(scale_action(0.0, 0.0, 4.0), 2.0);
    }
}
