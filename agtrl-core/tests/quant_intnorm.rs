//! The int-norm scheme's integer LayerNorm and softmax (`agtrl_core::quant::intnorm`) against
//! f64 references (`std`'s `exp2`, `sqrt`, and the LayerNorm / softmax definitions written out
//! here), on random inputs, within the bounds stated in the module documentation.

use agtrl_core::quant::intnorm::{
    EXP2_Q30, MAX_NORM_SHIFT, NormOut, NormQ, exp2_neg_q15, isqrt_u32, isqrt_u64, layer_norm_row,
    quantize_norm, softmax_multiplier, softmax_q15,
};
use agtrl_core::quant::model::LN_EPS;
use agtrl_core::rng::Rng;

/// The table is `round(2^30 · 2^(−i/64))`, recomputed with f64 `exp2`.
#[test]
fn exp2_table_matches_f64() {
    for (i, v) in EXP2_Q30.iter().enumerate() {
        let want = ((1u64 << 30) as f64 * (-(i as f64) / 64.0).exp2()).round() as u32;
        assert_eq!(*v, want, "entry {i}");
    }
}

/// `exp2_neg_q15(x)` is within one Q15 unit of `2^15 · 2^(−x/4096)` for every `x` below the
/// cutoff (0.5 from the output rounding, < 0.5 from the chord), exactly `2^15` at 0 and 0 from
/// the cutoff on; it never increases with `x`.
#[test]
fn exp2_is_within_one_unit_everywhere() {
    assert_eq!(exp2_neg_q15(0), 1 << 15);
    assert_eq!(exp2_neg_q15(4096), 1 << 14);
    assert_eq!(exp2_neg_q15(16 << 12), 0);
    assert_eq!(exp2_neg_q15(u32::MAX), 0);
    let mut prev = u32::MAX;
    for x in 0..(16u32 << 12) {
        let got = exp2_neg_q15(x);
        let want = 32768.0 * (-f64::from(x) / 4096.0).exp2();
        assert!(
            (f64::from(got) - want).abs() <= 1.0,
            "x {x}: {got} vs {want}"
        );
        assert!(got <= prev, "not monotone at {x}");
        prev = got;
    }
}

#[test]
fn isqrt_is_the_floor_square_root() {
    let mut r = Rng::new(5);
    let edges = [
        0u32,
        1,
        2,
        3,
        4,
        15,
        16,
        17,
        1 << 28,
        (1 << 30) - 1,
        u32::MAX,
    ];
    for v in edges.into_iter().chain((0..100_000).map(|_| r.next_u32())) {
        let s = isqrt_u32(v);
        assert!(u64::from(s) * u64::from(s) <= u64::from(v), "{v}");
        assert!(u64::from(s + 1) * u64::from(s + 1) > u64::from(v), "{v}");
    }
    for v in [0u64, 1, 64 << 32, 1024 << 32, u64::MAX, (1 << 62) + 12345] {
        let s = isqrt_u64(v);
        assert!(u128::from(s) * u128::from(s) <= u128::from(v), "{v}");
        assert!(u128::from(s + 1) * u128::from(s + 1) > u128::from(v), "{v}");
    }
}

/// Random score rows (1 to 64 keys, score spreads from 0.01 to 40 in natural-log units): the
/// Q15 probabilities are within `1 + 2^15·p·(2^-10 + 2^-15·x)` units of `2^15·p` (f64
/// softmax), blocked entries stay untouched, and they sum to at most `2^15 + n/2`.
#[test]
fn softmax_is_within_its_bound() {
    let mut r = Rng::new(7);
    let mut worst = 0f64;
    for t in 0..20_000 {
        let n = 1 + r.below(64) as usize;
        // A score unit of alpha (natural-log units per integer score unit).
        let alpha = 10f64.powf(-9.0 + 4.0 * f64::from(r.next_f32()));
        let spread = [0.01, 0.5, 3.0, 10.0, 40.0][t % 5];
        let scores: Vec<i64> = (0..n)
            .map(|_| ((f64::from(r.next_f32()) - 0.5) * 2.0 * spread / alpha) as i64)
            .collect();
        let m = softmax_multiplier(alpha).expect("representable");
        let rq = agtrl_core::quant::fixed::Multiplier64::new(m.multiplier, m.shift);
        let mut exps = [0u32; 64];
        let mut probs = [-7i32; 64];
        softmax_q15(0..n, &scores, rq, &mut exps, &mut probs);
        let zmax = scores
            .iter()
            .map(|s| *s as f64 * alpha)
            .fold(f64::MIN, f64::max);
        let ez: Vec<f64> = scores
            .iter()
            .map(|s| (*s as f64 * alpha - zmax).exp())
            .collect();
        let sum: f64 = ez.iter().sum();
        let mut total = 0i64;
        for j in 0..n {
            let p = ez[j] / sum;
            let x = (zmax - scores[j] as f64 * alpha) * std::f64::consts::LOG2_E;
            let bound = 1.0 + 32768.0 * p * (2f64.powi(-10) + 2f64.powi(-15) * x);
            let err = (f64::from(probs[j]) - 32768.0 * p).abs();
            worst = worst.max(err / bound);
            assert!(
                err <= bound,
                "t {t} key {j}/{n}: {} vs {}",
                probs[j],
                32768.0 * p
            );
            total += i64::from(probs[j]);
        }
        assert!(total <= 32768 + n as i64 / 2, "sum {total}");
        assert!(probs[n..].iter().all(|p| *p == -7));
    }
    println!("softmax: worst error / bound {worst:.3}");
}

/// One random LayerNorm case: scales, codes, gains and biases.
struct Case {
    h: usize,
    res: (f32, i32, i64),
    add: (f32, i32, i64),
    r: Vec<i16>,
    m: Vec<i16>,
    gain: Vec<f32>,
    bias: Vec<f32>,
    s_out: f32,
}

fn random_case(r: &mut Rng, t: usize) -> Case {
    let h = [1usize, 2, 7, 8, 32, 64, 100, 256][t % 8];
    let sixteen = !t.is_multiple_of(3);
    let point = |r: &mut Rng| {
        let s = 10f32.powf(-5.0 + 3.0 * r.next_f32());
        if sixteen {
            (s, 0, 1i64 << 15)
        } else {
            (s, r.below(256) as i32 - 128, 1 << 8)
        }
    };
    let (res, add) = (point(r), point(r));
    let code = |r: &mut Rng, p: (f32, i32, i64), amp: f32| -> i16 {
        let (lo, hi) = if sixteen {
            (-32768, 32767)
        } else {
            (-128, 127)
        };
        let c = p.1 as f32 + (r.next_f32() - 0.5) * 2.0 * amp * (hi - lo) as f32 / 2.0;
        (c.round() as i32).clamp(lo, hi) as i16
    };
    // Row amplitude from a few codes to the full range.
    let amp = [1.0, 0.3, 0.05, 0.001][t % 4];
    let rr: Vec<i16> = (0..h).map(|_| code(r, res, amp)).collect();
    let mm: Vec<i16> = (0..h).map(|_| code(r, add, amp)).collect();
    let gain: Vec<f32> = (0..h).map(|_| (r.next_f32() - 0.3) * 3.0).collect();
    let bias: Vec<f32> = (0..h).map(|_| (r.next_f32() - 0.5) * 2.0).collect();
    // An output point covering |y| up to ~6 (what calibration gives a LayerNorm output).
    let s_out = 6.0 * 1.5 / 32767.0 * (0.5 + r.next_f32());
    Case {
        h,
        res,
        add,
        r: rr,
        m: mm,
        gain,
        bias,
        s_out,
    }
}

/// Random rows (widths 1–256, 8- and 16-bit points, scales over three decades, row amplitudes
/// from a few codes to the full range): the integer LayerNorm's code is within
/// `1 + |n|·2^(12−g) + 2^-(g+1) + |gain|/s_out·(|n|·2^-12 + 2^-12 + 1.5/σ_t)` of the exact
/// f64 LayerNorm's (PyTorch's
/// definition: biased variance, eps 1e-5) rounded to the output point.
#[test]
fn layer_norm_is_within_its_bound() {
    let mut r = Rng::new(11);
    let mut worst = 0f64;
    let mut max_codes = 0f64;
    for t in 0..20_000 {
        let c = random_case(&mut r, t);
        let p = NormQ::new(c.res, c.add, c.h, LN_EPS).expect("valid scales");
        let (mut g, mut b) = (vec![0i32; c.h], vec![0i32; c.h]);
        let shift = quantize_norm((&c.gain, &c.bias), c.s_out, &p, (&mut g, &mut b)).unwrap();
        assert!((0..=MAX_NORM_SHIFT).contains(&shift));
        assert!((0..c.h).all(|i| p.channel_fits(g[i], b[i], shift)));
        let o = NormOut {
            zero_point: 0,
            lo: -32768,
            hi: 32767,
            shift,
        };
        let mut out = vec![0i16; c.h];
        let mut tmp = vec![0i32; c.h];
        layer_norm_row(
            &p,
            (&c.r, &c.m),
            g.iter().copied().zip(b.iter().copied()),
            o,
            &mut out,
            &mut tmp,
        );
        // f64 reference.
        let x: Vec<f64> = (0..c.h)
            .map(|i| {
                f64::from(c.res.0) * f64::from(i32::from(c.r[i]) - c.res.1)
                    + f64::from(c.add.0) * f64::from(i32::from(c.m[i]) - c.add.1)
            })
            .collect();
        let mean = x.iter().sum::<f64>() / c.h as f64;
        let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / c.h as f64;
        let sd = (var + f64::from(LN_EPS)).sqrt();
        let s_t =
            (f64::from(c.res.0) * c.res.2 as f64 + f64::from(c.add.0) * c.add.2 as f64) / 32768.0;
        let sigma_t = var.sqrt() / s_t;
        for i in 0..c.h {
            let n = (x[i] - mean) / sd;
            let y = n * f64::from(c.gain[i]) + f64::from(c.bias[i]);
            let want = (y / f64::from(c.s_out)).round().clamp(-32768.0, 32767.0);
            let k = f64::from(c.gain[i]).abs() / f64::from(c.s_out);
            // The rounding of G_i (0.5 in units of 2^(g−13)) and of B_i (0.5·2^-g codes).
            let g_round = 0.5 * n.abs() * 2f64.powi(13 - shift) + 0.5 * 2f64.powi(-shift);
            let bound = 1.0
                + g_round
                + k * (n.abs() * 2f64.powi(-12) + 2f64.powi(-12) + 1.5 / sigma_t.max(1e-9));
            let err = (f64::from(out[i]) - want).abs();
            worst = worst.max(err / bound);
            if sigma_t > 1000.0 {
                max_codes = max_codes.max(err);
            }
            assert!(
                err <= bound,
                "t {t} h {} ch {i}: {} vs {want} (bound {bound:.2}, σ_t {sigma_t:.1}, shift {shift})",
                c.h,
                out[i]
            );
        }
    }
    println!(
        "layer norm: worst error / bound {worst:.3}, max error at σ_t > 1000: {max_codes} codes"
    );
}

/// The loader's overflow check is exact at the edge: `|G|·N_max + |B| + 2^(g−1) < 2^31`.
#[test]
fn channel_bound_edges() {
    let p = NormQ::new((1e-3, 0, 1 << 15), (1e-3, 0, 1 << 15), 64, LN_EPS).unwrap();
    // √64·2^13 = 65536: N_max is a little above.
    assert!((65536..=65546).contains(&p.n_max), "{}", p.n_max);
    let g_max = ((1i64 << 31) - 1 - (1 << 15)) / i64::from(p.n_max);
    let b_left = (1i64 << 31) - 1 - (1 << 15) - g_max * i64::from(p.n_max);
    assert!(p.channel_fits(g_max as i32, b_left as i32, 16));
    assert!(!p.channel_fits(g_max as i32, b_left as i32 + 1, 16));
    assert!(!p.channel_fits(0, 0, -1));
    assert!(!p.channel_fits(0, 0, MAX_NORM_SHIFT + 1));
    // Scales that are not positive give no constants.
    assert!(NormQ::new((0.0, 0, 1 << 15), (1e-3, 0, 1 << 15), 64, LN_EPS).is_none());
    assert!(NormQ::new((1e-3, 0, 1 << 15), (f32::NAN, 0, 1 << 15), 64, LN_EPS).is_none());
}
