//! Fixed-point primitives against hand-computed values and the published TFLite / gemmlowp
//! reference formulas (`SaturatingRoundingDoublingHighMul`, `RoundingDivideByPOT`,
//! `QuantizeMultiplier`, `MultiplyByQuantizedMultiplier`), with explicit tolerances.

use agtrl_core::quant::{
    QuantizedMultiplier, multiply_by_quantized_multiplier, quantize_multiplier,
    rounding_divide_by_pot, saturating_rounding_doubling_high_mul,
};
use proptest::prelude::*;

#[test]
fn srdhm_table() {
    // (a, b, expected) — each worked by hand from (a*b + nudge) / 2^31, truncated toward zero,
    // nudge = 2^30 for a*b >= 0, 1 - 2^30 otherwise.
    let table: &[(i32, i32, i32)] = &[
        (i32::MIN, i32::MIN, i32::MAX), // the one saturating case
        (1 << 30, 1 << 30, 1 << 29),    // 0.5 * 0.5 = 0.25 in Q0.31
        (1000, i32::MAX, 1000),         // x * (1 - 2^-31) rounds back to x
        (-1000, i32::MAX, -1000),
        (3, 1 << 30, 2),   // 1.5 -> 2
        (-3, 1 << 30, -1), // -1.5 -> -1 (the reference nudge: ties toward +inf for negatives)
        (0, i32::MIN, 0),
        (i32::MAX, i32::MAX, i32::MAX - 1),
        (i32::MIN, i32::MAX, -i32::MAX),
        (i32::MIN, 1 << 30, -(1 << 30)),
    ];
    for &(a, b, want) in table {
        assert_eq!(
            saturating_rounding_doubling_high_mul(a, b),
            want,
            "srdhm({a}, {b})"
        );
    }
}

#[test]
fn rdbpot_table() {
    // Ties go away from zero.
    let table: &[(i32, i32, i32)] = &[
        (5, 1, 3),   // 2.5 -> 3
        (-5, 1, -3), // -2.5 -> -3
        (-4, 1, -2),
        (7, 2, 2),   // 1.75
        (-7, 2, -2), // -1.75
        (6, 2, 2),   // 1.5
        (-6, 2, -2), // -1.5
        (5, 2, 1),   // 1.25
        (-5, 2, -1), // -1.25
        (12345, 0, 12345),
        (i32::MIN, 31, -1),
        (i32::MAX, 31, 1),
        (1 << 30, 31, 1), // exactly 0.5 -> 1
        (-(1 << 30), 31, -1),
    ];
    for &(x, e, want) in table {
        assert_eq!(rounding_divide_by_pot(x, e), want, "rdbpot({x}, {e})");
    }
}

#[test]
fn quantize_multiplier_matches_tflite_golden_values() {
    // Golden values of TFLite's / NNAPI's quantization_util tests.
    let table: &[(f64, i32, i32)] = &[
        (-4.0, -1073741824, 3),
        (-1.0, -1073741824, 1),
        (-0.125, -1073741824, -2),
        (0.0, 0, 0),
        (0.125, 1073741824, -2),
        (0.25, 1073741824, -1),
        (0.5, 1073741824, 0),
        (1.0, 1073741824, 1),
        (2.0, 1073741824, 2),
        (4.0, 1073741824, 3),
        (0.50 - 5e-9, 2147483627, -1),
        (0.50 - 1e-10, 1073741824, 0),
        (0.75, 1610612736, 0),
        (1.0 - 1e-9, 2147483646, 0),
        (1.0 + 1e-11, 1073741824, 1),
        (1.25, 1342177280, 1),
        (1.75, 1879048192, 1),
        (2.0 - 1e-9, 2147483647, 1),
        (2.0 - 1e-11, 1073741824, 2),
        // Underflow: flushed to zero below 2^-32.
        (libm::ldexp(1.0, -31), 1073741824, -30),
        (libm::ldexp(1.0, -32), 1073741824, -31),
        (libm::ldexp(0.99f32 as f64, -32), 0, 0),
        (libm::ldexp(1.0, -33), 0, 0),
    ];
    for &(real, m, s) in table {
        let got = quantize_multiplier(real).unwrap();
        assert_eq!(
            got,
            QuantizedMultiplier {
                multiplier: m,
                shift: s
            },
            "quantize_multiplier({real:e})"
        );
        assert!(got.is_canonical());
    }
    assert!(quantize_multiplier(f64::NAN).is_err());
    assert!(quantize_multiplier(f64::INFINITY).is_err());
    assert!(quantize_multiplier(libm::ldexp(1.0, 31)).is_err());
}

#[test]
fn mbqm_table_shows_tflite_double_rounding() {
    let half = 1 << 30; // 0.5 in Q0.31
    let table: &[(i32, i32, i32, i32)] = &[
        (1000, half, 0, 500),  // * 0.5
        (1000, half, -1, 250), // * 0.25
        (1000, half, 1, 1000), // * 1.0
        (1000, half, 2, 2000), // * 2.0
        // 1001 * 0.25 = 250.25, but the reference rounds twice (500.5 -> 501, 250.5 -> 251):
        // we match the reference, not the exact value.
        (1001, half, -1, 251),
        (-1001, half, -1, -250),
        (0, 1610612736, 5, 0),
    ];
    for &(x, m, s, want) in table {
        assert_eq!(
            multiply_by_quantized_multiplier(x, m, s),
            want,
            "mbqm({x}, {m}, {s})"
        );
    }
}

/// a * b / 2^31, computed exactly in i128 and then converted.
fn exact_q31(a: i32, b: i32) -> f64 {
    (i128::from(a) * i128::from(b)) as f64 / (1u64 << 31) as f64
}

proptest! {
    #[test]
    fn srdhm_within_half_ulp(a in any::<i32>(), b in any::<i32>()) {
        prop_assume!(!(a == i32::MIN && b == i32::MIN));
        let got = saturating_rounding_doubling_high_mul(a, b);
        // Tolerance: 0.5 (round to nearest) plus f64 slack.
        prop_assert!((f64::from(got) - exact_q31(a, b)).abs() <= 0.5 + 1e-6);
    }

    #[test]
    fn rdbpot_within_half(x in any::<i32>(), e in 0i32..=31) {
        let got = rounding_divide_by_pot(x, e);
        let exact = f64::from(x) / (1u64 << e) as f64;
        prop_assert!((f64::from(got) - exact).abs() <= 0.5);
        // Ties away from zero.
        if (exact - exact.trunc()).abs() == 0.5 {
            prop_assert_eq!(f64::from(got), exact + 0.5 * exact.signum());
        }
    }

    #[test]
    fn mbqm_close_to_real_product(x in -(1i32 << 24)..(1i32 << 24), real in 1e-6f64..64.0) {
        let m = quantize_multiplier(real).unwrap();
        let got = m.apply(x);
        // Double rounding: at most 1 from the exact product, plus the multiplier's own
        // relative error of 2^-31.
        let exact = f64::from(x) * real;
        prop_assert!((f64::from(got) - exact).abs() <= 1.0 + exact.abs() * 1e-9,
            "x={} real={} got={} exact={}", x, real, got, exact);
        prop_assert!((m.to_f64() - real).abs() <= real * 2f64.powi(-30));
    }
}

/// TFLite's int64 `MultiplyByQuantizedMultiplier` (the embedding's requantization), worked by
/// hand: `r = (m + 2^15) >> 16`, then `(x·r + 2^(14−s)) >> (15−s)` (floor shift).
#[test]
fn mbqm64_table() {
    use agtrl_core::quant::multiply_by_quantized_multiplier_64 as m64;
    let half = 1 << 30; // 0.5 in Q0.31 -> reduced 2^14
    // x · 0.5 · 2^0: 1000 -> 500; 3 -> 1.5 rounds half up to 2; -3 -> -1.5 rounds up to -1.
    assert_eq!(m64(1000, half, 0), 500);
    assert_eq!(m64(3, half, 0), 2);
    assert_eq!(m64(-3, half, 0), -1);
    // A right shift of 10 on top: 2^20 · 0.5 / 2^10 = 512.
    assert_eq!(m64(1 << 20, half, -10), 512);
    // Values beyond int32 in, scaled down into range: 2^40 · 0.5 · 2^-20 = 2^19.
    assert_eq!(m64(1i64 << 40, half, -20), 1 << 19);
    // The 16-bit rounding of the multiplier: m = 0x7FFF_0000 and above become 0x7FFF (not
    // 0x8000, which would overflow the 16 bits), so x · (1 − 2^-15): 2^16 -> 65534.
    assert_eq!(m64(1 << 16, i32::MAX, 0), 65534);
    assert_eq!(m64(1 << 16, 0x7FFE_FFFF, 0), 65534);
    assert_eq!(m64(1 << 16, 0x7FFE_7FFF, 0), 65532);
    // Saturation to int32, and the clamps that keep it total.
    assert_eq!(m64(1i64 << 46, i32::MAX, 7), i32::MAX);
    assert_eq!(m64(-(1i64 << 46), i32::MAX, 7), i32::MIN);
    assert_eq!(m64(1000, -5, 0), 0, "negative multipliers act as 0");
}

proptest! {
    /// Against the real product: within 1 + |x · M| · 2^-15 (the multiplier keeps 16 bits).
    #[test]
    fn mbqm64_matches_the_real_product(
        x in -(1i64 << 40)..(1i64 << 40),
        log2_real in -30.0f64..7.0,
    ) {
        let real = 2f64.powf(log2_real);
        let q = quantize_multiplier(real).unwrap();
        // Scale x so the product fits int32 (the exporter's scales guarantee this in use).
        let x = (x as f64 * (1e9 / (x.unsigned_abs().max(1) as f64 * real)).min(1.0)) as i64;
        let got = f64::from(q.apply_64(x));
        let want = x as f64 * q.to_f64();
        let tol = 1.0 + want.abs() * 2f64.powi(-15);
        prop_assert!((got - want).abs() <= tol, "x={x} real={real} got={got} want={want}");
    }
}
