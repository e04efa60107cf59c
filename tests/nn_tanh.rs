//! The vectorisable `tanh` of `oac2::nn::tanh` against the C library's `tanh`: one fact per
//! property, 20 000 cases each.
//!
//! Tolerance: 6 ulp of the library's value (the worst seen over 2·10⁷ random arguments in
//! [−25, 25], [−1, 1] and log-uniform in [10⁻³⁰⁰, 1] was 4.0 ulp, from the cancellation in
//! `2p + 1` when `k = 1`; the library itself is within 1 ulp of the true value).

use oac2::nn::tanh::{tanh, tanh_in_place};
use proptest::prelude::*;

/// `|a − b|` in units of the spacing of f64 just above `|b|`.
fn ulps(a: f64, b: f64) -> f64 {
    let spacing = f64::from_bits(b.abs().to_bits() + 1) - b.abs();
    ((a - b) / spacing).abs()
}

fn config() -> ProptestConfig {
    ProptestConfig::with_cases(20_000)
}

/// Arguments from every regime: tiny (the series' leading term), around `½ ln 2` (where the
/// reduction switches `k`), moderate, and saturated (clamped at 20).
fn argument() -> impl Strategy<Value = f64> {
    prop_oneof![
        -1.0f64..1.0,
        -25.0f64..25.0,
        (-300.0f64..0.0, any::<bool>()).prop_map(|(e, neg)| {
            let v = 10f64.powf(e);
            if neg { -v } else { v }
        }),
        -1e300f64..1e300,
    ]
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn agrees_with_the_c_library_to_6_ulp(x in argument()) {
        let (got, want) = (tanh(x), x.tanh());
        prop_assert!(ulps(got, want) <= 6.0, "tanh({x:e}) = {got:e}, library {want:e}");
    }

    #[test]
    fn is_odd_to_the_bit(x in argument()) {
        prop_assert_eq!(tanh(-x).to_bits(), (-tanh(x)).to_bits());
    }

    #[test]
    fn stays_in_the_closed_unit_interval_with_the_sign_of_x(x in argument()) {
        let t = tanh(x);
        prop_assert!((-1.0..=1.0).contains(&t), "tanh({x:e}) = {t:e}");
        prop_assert_eq!(t.is_sign_negative(), x.is_sign_negative());
    }

    #[test]
    fn the_slice_version_gives_the_bits_of_the_scalar_one(
        xs in prop::collection::vec(argument(), 0..40)
    ) {
        let mut v = xs.clone();
        tanh_in_place(&mut v);
        for (x, t) in xs.iter().zip(&v) {
            prop_assert_eq!(t.to_bits(), tanh(*x).to_bits(), "x = {:e}", x);
        }
    }
}

#[test]
fn special_values() {
    assert_eq!(tanh(0.0).to_bits(), 0.0f64.to_bits());
    assert_eq!(tanh(-0.0).to_bits(), (-0.0f64).to_bits());
    assert_eq!(tanh(f64::INFINITY), 1.0);
    assert_eq!(tanh(f64::NEG_INFINITY), -1.0);
    assert!(tanh(f64::NAN).is_nan());
    let tiny = f64::from_bits(1); // the smallest subnormal: tanh x = x
    assert_eq!(tanh(tiny), tiny);
    assert_eq!(tanh(20.0), 1.0);
    assert_eq!(tanh(f64::MAX), 1.0);
    let mut v = [f64::NAN, -3.0, 0.5];
    tanh_in_place(&mut v);
    assert!(v[0].is_nan());
    assert_eq!(v[1..], [tanh(-3.0), tanh(0.5)]);
}
