//! int8 linear kernel and quantization helpers: hand-computed vectors and an error bound against
//! the f32 linear layer.

use agtrl_core::quant::{
    ActQuant, I8s, LeI32s, LinearQ, fold_bias, quantize_multiplier, quantize_weights_per_channel,
};
use proptest::prelude::*;

fn le(v: &[i32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

#[test]
fn act_quant_from_range_hand_values() {
    let a = ActQuant::from_range(-1.0, 3.0).unwrap();
    assert_eq!(a.scale, 4.0 / 255.0);
    // round(-128 + 1 / (4/255)) = round(-64.25) = -64
    assert_eq!(a.zero_point, -64);
    assert_eq!(a.dequantize(-64), 0.0);
    assert_eq!(a.quantize(3.0), 127);
    assert_eq!(a.quantize(-1.0), -128);
    assert_eq!(a.quantize(100.0), 127, "saturates");
    assert_eq!(a.quantize(f32::NAN), -64, "NaN maps to the zero point");
    // A positive-only range (post-ReLU) widens to include 0: zero point -128.
    let r = ActQuant::from_range(0.5, 2.0).unwrap();
    assert_eq!(r.zero_point, -128);
    assert_eq!(r.scale, 2.0 / 255.0);
    assert!(ActQuant::from_range(f32::NAN, 1.0).is_err());
    let z = ActQuant::from_range(0.0, 0.0).unwrap();
    assert!(z.is_valid());
}

#[test]
fn per_channel_weights_hand_values() {
    let w = [0.5f32, -1.0, 0.25, 0.0, 0.0, 0.0, 2.54, 1.27, -0.01];
    let mut q = [0i8; 9];
    let mut s = [0f32; 3];
    quantize_weights_per_channel(&w, 3, &mut q, &mut s).unwrap();
    assert_eq!(s, [1.0 / 127.0, 1.0, 2.54 / 127.0]);
    assert_eq!(q, [64, -127, 32, 0, 0, 0, 127, 64, -1]); // 63.5 rounds away from zero
    let mut bad = w;
    bad[4] = f32::NAN;
    assert!(quantize_weights_per_channel(&bad, 3, &mut q, &mut s).is_err());
    assert!(quantize_weights_per_channel(&w, 2, &mut q, &mut s).is_err());
}

#[test]
fn linear_hand_computed() {
    // W = [[1, 2], [-3, 4]], bias = [10, -5], x = [5, -6]
    // acc = [10 + 5 - 12, -5 - 15 - 24] = [3, -44]
    // channel 0: * 0.5 -> 1.5 -> 2; channel 1: * 0.25 -> -11; + zero point 3.
    let w: Vec<u8> = [1i8, 2, -3, 4].iter().map(|v| *v as u8).collect();
    let (bias, requant) = (le(&[10, -5]), le(&[1 << 30, 0, 1 << 30, -1]));
    let layer = LinearQ {
        in_features: 2,
        out_features: 2,
        weights: I8s(&w),
        bias: LeI32s(&bias),
        requant: LeI32s(&requant),
    };
    assert_eq!(layer.accumulate(&[5, -6], 0), 3);
    assert_eq!(layer.accumulate(&[5, -6], 1), -44);
    let mut out = [0i8; 2];
    layer.forward_rows(&[5, -6], 1, &mut out, 3, -128, 127);
    assert_eq!(out, [5, -8]);
    layer.forward_rows(&[5, -6], 1, &mut out, 3, 3, 127); // fused ReLU
    assert_eq!(out, [5, 3]);
    // Two rows at once, and a bogus clamp range (min > max) must not panic.
    let mut out2 = [0i8; 4];
    layer.forward_rows(&[5, -6, 0, 0], 2, &mut out2, 0, 10, -10);
    assert!(out2.iter().all(|v| *v == -10));
}

proptest! {
    /// The int8 linear layer against f32 `W x + b`, with a worst-case bound built from the
    /// quantization steps: input rounding (in_scale/2 per term), weight rounding
    /// (w_scale/2 per term), bias rounding, and the output's own rounding (1 LSB, double rounding).
    #[test]
    fn linear_matches_f32_within_bound(
        w in prop::collection::vec(-1.0f32..1.0, 24),
        b in prop::collection::vec(-0.5f32..0.5, 4),
        x in prop::collection::vec(-2.0f32..3.0, 6),
    ) {
        let (n, k) = (4usize, 6usize);
        let xin = ActQuant::from_range(-2.0, 3.0).unwrap();
        let mut y_f = vec![0f32; n];
        for c in 0..n {
            y_f[c] = b[c] + (0..k).map(|i| w[c * k + i] * x[i]).sum::<f32>();
        }
        let (lo, hi) = y_f.iter().fold((0f32, 0f32), |(l, h), v| (l.min(*v), h.max(*v)));
        let yq = ActQuant::from_range(lo, hi).unwrap();
        let mut q = vec![0i8; n * k];
        let mut s = vec![0f32; n];
        quantize_weights_per_channel(&w, n, &mut q, &mut s).unwrap();
        let mut bias = vec![];
        let mut requant = vec![];
        for c in 0..n {
            let wsum: i64 = q[c * k..(c + 1) * k].iter().map(|v| i64::from(*v)).sum();
            bias.push(fold_bias(b[c], xin.scale, s[c], xin.zero_point, wsum).unwrap() as i32);
            let m = quantize_multiplier(f64::from(xin.scale) * f64::from(s[c]) / f64::from(yq.scale)).unwrap();
            requant.push(m.multiplier);
            requant.push(m.shift);
        }
        let wb: Vec<u8> = q.iter().map(|v| *v as u8).collect();
        let (bb, rb) = (le(&bias), le(&requant));
        let layer = LinearQ { in_features: k, out_features: n, weights: I8s(&wb), bias: LeI32s(&bb),
            requant: LeI32s(&rb) };
        let xq: Vec<i8> = x.iter().map(|v| xin.quantize(*v) as i8).collect();
        let mut out = vec![0i8; n];
        layer.forward_rows(&xq, 1, &mut out, yq.zero_point, -128, 127);
        for c in 0..n {
            let got = yq.dequantize(i32::from(out[c]));
            let wsum: f32 = (0..k).map(|i| w[c * k + i].abs()).sum();
            let xsum: f32 = x.iter().map(|v| v.abs() + xin.scale).sum();
            let bound = yq.scale * 1.01 + wsum * xin.scale / 2.0 + xsum * s[c] / 2.0
                + xin.scale * s[c] + 1e-5;
            prop_assert!((got - y_f[c]).abs() <= bound, "c={} got={} want={} bound={}", c, got, y_f[c], bound);
        }
    }
}
