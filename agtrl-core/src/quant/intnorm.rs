//! Integer LayerNorm and softmax: the fixed-point steps of the int-norm scheme
//! ([`crate::format::Precision::Int8IntNorm`]), so that an int8 step needs no floating point
//! between the input quantization and the head's dequantization.
//!
//! # LayerNorm (TFLite's int16 LayerNorm of its integer LSTM, adapted to a residual add)
//! One row of `H` channels: residual codes `r` (point `P_r`) plus branch codes `m` (point `P_m`).
//! 1. **Common scale.** `s_t = (s_r·c_r + s_m·c_m) / 2^15` (`c` = the point's largest `|code|`,
//!    `2^15` or `2^7`), `a_r = round(2^14·s_r/s_t)`, `a_m = round(2^14·s_m/s_t)` (computed at load
//!    in f64, [`NormQ::new`]); `t_i = (a_r·(r_i − z_r) + a_m·(m_i − z_m) + 2^13) >> 14`, so
//!    `|t_i| <= 2^15 + 1` in int32 (`a_r·c_r + a_m·c_m <= 2^29 + 2^15`).
//! 2. **Mean and variance.** `μ = ⌊(Σ t_i + ⌊H/2⌋) / H⌋`, `d_i = t_i − μ` (`|d_i| < 2^16`),
//!    `V = Σ d_i² + ε_H` with `ε_H = max(1, round(H·ε / s_t²))`: `V = H·(σ_t² + ε/s_t²)`,
//!    PyTorch's biased variance plus epsilon. `Σ d_i²` is `Σ t_i² − 2μ Σ t_i + H μ²`, exact in
//!    int64, from sums taken in the same pass as `t`.
//! 3. **Inverse standard deviation.** `V` shifted by an even amount `2e` into `[2^28, 2^30)`,
//!    `S = ⌊√(V·4^e)⌋` in `[2^14, 2^15)` (bitwise integer square root), then one u32 division
//!    per row: `M₀ = ⌊√H·2^(16+k) / S⌋` (`√H·2^(16+k)` normalised into `[2^30, 2^31)` at load),
//!    shifted to a 15-bit `M`, so that `n_i = (t_i·M − μ·M + 2^(sh−1)) >> sh ≈ 2^13 (t_i − mean)/σ`
//!    (**Q13**) with `|n_i| <= N_max ≈ √H·2^13`.
//! 4. **Affine and requantization.** Per channel `G_i = round(gain_i / s_out · 2^(g − 13))` and
//!    `B_i = round(bias_i / s_out · 2^g)` are stored in the file (I32), with one shift `g` per
//!    norm chosen by the exporter as large as `|G_i|·N_max + |B_i| + 2^(g−1) < 2^31` allows (the
//!    loader re-checks the bound, so the int32 never overflows):
//!    `code_i = clamp(((n_i·G_i + B_i + 2^(g−1)) >> g) + z_out, qmin, qmax)`.
//!
//! **Error.** Relative to the exact f64 LayerNorm of the same input codes, the output code is
//! off by at most `1 + |n|·2^(12−g) + 2^-(g+1) + |gain_i|/s_out · (|n|·2^-12 + 2^-12 + 1.5/σ_t)`
//! codes, `n` the exact normalised value and `σ_t` the row's standard deviation in `t` units:
//! 0.5 from the output rounding; the rounding of `G_i` (half a unit of `2^(g−13)`, times `n`)
//! and of `B_i`; the `t` rounding (≤ 1 unit with the rounded `a`) and the mean rounding
//! (0.5 unit), relative to `σ_t`; the square root and the 15-bit `M` (each `< 2^-14`
//! relative) and the Q13 `n_i` (`2^-14`). The shift `g` is what the int32 product leaves once
//! the worst case `|n| = √H` is provided for: 16–18 for the paper's hidden sizes and calibrated
//! output points, so the `G` term is `≤ |n|/16` codes; with 16-bit points `σ_t` is typically
//! `2^10..2^13`. The whole bound is property-tested against f64 in `tests/quant_intnorm.rs`.
//!
//! # Softmax (exp2 with a 65-entry table, one reciprocal per row)
//! Scores are the int64 `q·k` sums `A_j`; per query row `A_max = max_j A_j` over the allowed
//! keys, `x_j = −mbqm64(A_j − A_max, M_s)` with `M_s = quantize_multiplier(α·log2(e)·2^12)`,
//! `α = s_q·s_k/√(H/heads)`: `x_j ≈ (z_max − z_j)·log2(e)` in **Q12** (≥ 0). Then
//! `e_j = 2^(−x_j / 2^12)` in **Q15**: the integer part is a shift, the fraction a linear
//! interpolation in [`EXP2_Q30`] (`2^(−i/64)`, i = 0..=64, Q30) — the max key gets exactly
//! `2^15`; keys with `x_j >= 16·2^12` get 0. `ρ = ⌊(2^32 − 1) / Σ_j e_j⌋` (one division per
//! row) and `P_j = ((e_j·ρ >> 16) + 1) >> 1`, the Q15 probabilities of the float scheme
//! (`Σ_j P_j <= 2^15 + n/2`, as the p·v sum's bound needs).
//!
//! **Error.** The chord of `2^(−u)` over `1/64` is above the curve by at most
//! `(ln 2 / 64)² / 8 < 1.5·10⁻⁵` (relative); `e_j` is rounded to `2^-16`, the Q12 exponent to
//! `2^-13` (relative `< 10⁻⁴` of `e_j`) and the multiplier to 15 bits (relative `2^-15` of
//! `z_max − z_j`); `ρ` is within `2^-11` of `2^32/Σ` (relative, one factor common to the row).
//! So `|P_j − 2^15·p_j| <= 1 + 2^15·p_j·(2^-10 + 2^-15·x_j)`, property-tested against an f64
//! softmax.
//!
//! This is I-BERT's idea (integer-only exp via a range reduction to a power of two and a
//! low-order approximation) with CMSIS-NN's s16 choice of a table with interpolation instead
//! of I-BERT's second-order polynomial: the table is 260 bytes of flash and the interpolation
//! two multiplies, cheaper than the polynomial's squaring in Q30 on an M0.

use super::fixed::{Multiplier64, QuantizedMultiplier, quantize_multiplier};

/// Fraction bits of the normalised LayerNorm value `n_i` (Q13).
pub const NORM_FRAC_BITS: u32 = 13;
/// Fraction bits of the softmax exponent `x_j` (Q12).
pub const EXP_FRAC_BITS: u32 = 12;
/// Largest LayerNorm output shift `g` an exporter may store.
pub const MAX_NORM_SHIFT: i32 = 30;
/// Exponents at or beyond `16·2^12` (`2^-16` and below) give a zero probability weight.
const EXP_CUTOFF: u32 = 16 << EXP_FRAC_BITS;
/// Interpolation bits below the table index (`EXP_FRAC_BITS − 6`).
const EXP_LO_BITS: u32 = EXP_FRAC_BITS - 6;

/// `round(2^30 · 2^(−i/64))` for `i = 0..=64` (computed in Python with `math`, independent of
/// this crate's arithmetic).
pub const EXP2_Q30: [u32; 65] = [
    1073741824, 1062175491, 1050733751, 1039415261, 1028218693, 1017142735, 1006186087, 995347464,
    984625594, 974019220, 963527098, 953147997, 942880699, 932724001, 922676710, 912737649,
    902905651, 893179563, 883558244, 874040567, 864625413, 855311680, 846098274, 836984114,
    827968132, 819049271, 810226483, 801498734, 792865000, 784324269, 775875538, 767517817,
    759250125, 751071493, 742980960, 734977579, 727060411, 719228525, 711481005, 703816941,
    696235434, 688735596, 681316545, 673977412, 666717336, 659535466, 652430958, 645402981,
    638450708, 631573326, 624770026, 618040012, 611382493, 604796689, 598281827, 591837143,
    585461881, 579155293, 572916640, 566745190, 560640218, 554601009, 548626854, 542717053,
    536870912,
];

/// `2^(−x / 2^12)` in Q15 for `x >= 0` (0 from `16·2^12` on): the integer part of the exponent
/// is a shift, its fraction a linear interpolation in [`EXP2_Q30`].
#[inline]
pub fn exp2_neg_q15(x: u32) -> u32 {
    if x >= EXP_CUTOFF {
        return 0;
    }
    let k = x >> EXP_FRAC_BITS;
    let f = x & ((1 << EXP_FRAC_BITS) - 1);
    let i = (f >> EXP_LO_BITS) as usize;
    let lo = f & ((1 << EXP_LO_BITS) - 1);
    let a = EXP2_Q30.get(i).copied().unwrap_or(0);
    let b = EXP2_Q30.get(i + 1).copied().unwrap_or(0);
    // a − b < 2^24 and lo < 2^6: the product stays below 2^30.
    let v = a - (((a - b) * lo + (1 << (EXP_LO_BITS - 1))) >> EXP_LO_BITS);
    // v <= 2^30 and the rounding term <= 2^29: no overflow; the shift is 15..=30.
    (v + (1 << (14 + k))) >> (15 + k)
}

/// The load-time multiplier of the softmax exponent, `α·log2(e)·2^12` with `α` the float
/// scheme's score scale `s_q·s_k/√(H/heads)`; `None` when it is beyond the 64-bit
/// requantization's range (shift above 7).
pub fn softmax_multiplier(alpha: f64) -> Option<QuantizedMultiplier> {
    let real = alpha * core::f64::consts::LOG2_E * f64::from(1u32 << EXP_FRAC_BITS);
    let m = quantize_multiplier(real).ok()?;
    (m.multiplier >= 0 && m.shift <= super::fixed::MAX_SHIFT_64).then_some(m)
}

/// Q15 probabilities of one query row from its int64 scores: `scores[j]` for the keys `j` of
/// `keys` (ascending, at least one), written to `probs[j]` (other entries untouched). `exps`
/// is scratch of the same length as `probs`.
#[inline]
pub fn softmax_q15(
    keys: impl Iterator<Item = usize> + Clone,
    scores: &[i64],
    rq: Multiplier64,
    exps: &mut [u32],
    probs: &mut [i32],
) {
    let mut max = i64::MIN;
    for j in keys.clone() {
        if let Some(s) = scores.get(j)
            && *s > max
        {
            max = *s;
        }
    }
    let mut sum = 0u32;
    for j in keys.clone() {
        let (Some(s), Some(e)) = (scores.get(j), exps.get_mut(j)) else {
            continue;
        };
        // A_j − A_max <= 0 and >= −2^44 on a validated model: mbqm64's input range.
        let y = rq.apply(s.wrapping_sub(max));
        let x = (y as u32).wrapping_neg().min(EXP_CUTOFF);
        *e = if y > 0 { 0 } else { exp2_neg_q15(x) };
        sum += *e;
    }
    // The max key contributes 2^15, so the sum is in [2^15, 64·2^15].
    let recip = u32::MAX / sum.max(1 << 15);
    for j in keys {
        if let (Some(p), Some(e)) = (probs.get_mut(j), exps.get(j)) {
            // e <= 2^15 and recip <= (2^32 − 1)/2^15: the product fits in u32.
            *p = ((((*e).wrapping_mul(recip) >> 16) + 1) >> 1) as i32;
        }
    }
}

/// Integer square root: `⌊√v⌋` (bitwise, 16 steps).
#[inline]
pub fn isqrt_u32(v: u32) -> u32 {
    let mut rem = v;
    let mut root = 0u32;
    let mut bit = 1u32 << 30;
    while bit > rem {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

/// `⌊√v⌋` of a u64 (load time only).
pub fn isqrt_u64(v: u64) -> u64 {
    let mut rem = v;
    let mut root = 0u64;
    let mut bit = 1u64 << 62;
    while bit > rem {
        bit >>= 2;
    }
    while bit != 0 {
        if rem >= root + bit {
            rem -= root + bit;
            root = (root >> 1) + bit;
        } else {
            root >>= 1;
        }
        bit >>= 2;
    }
    root
}

/// One integer LayerNorm's load-time constants (from the activation scales and `H`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NormQ {
    /// Residual multiplier `a_r` (Q14 of `s_r / s_t`).
    pub a_res: i32,
    /// Branch multiplier `a_m`.
    pub a_add: i32,
    /// Residual zero point.
    pub z_res: i32,
    /// Branch zero point.
    pub z_add: i32,
    /// `ε_H = max(1, round(H·ε/s_t²))`, saturated at `2^40`.
    pub eps_h: u64,
    /// `⌊√H · 2^16⌋`.
    pub sqrt_h_q16: u32,
    /// `sqrt_h_q16 << sqrt_h_shift`, in `[2^30, 2^31)`.
    pub sqrt_h_norm: u32,
    /// The shift that normalises `sqrt_h_q16`.
    pub sqrt_h_shift: i32,
    /// Bound on `|n_i|` (Q13), for the per-channel overflow check.
    pub n_max: u32,
}

impl NormQ {
    /// Constants of a LayerNorm over `h` channels whose input is residual codes at
    /// `(s_r, z_r)` with largest `|code − z|` `c_r` plus branch codes at `(s_m, z_m, c_m)`, with
    /// LayerNorm epsilon `eps`. `None` if a scale is not finite and positive or `h` is not in
    /// `1..=1024`.
    pub fn new(res: (f32, i32, i64), add: (f32, i32, i64), h: usize, eps: f32) -> Option<Self> {
        let (sr, sm) = (f64::from(res.0), f64::from(add.0));
        if !(sr.is_finite() && sm.is_finite() && sr > 0.0 && sm > 0.0) || h == 0 || h > 1024 {
            return None;
        }
        let st = (sr * res.2 as f64 + sm * add.2 as f64) / f64::from(1u32 << 15);
        let a_res = libm::round(sr / st * f64::from(1u32 << 14)) as i32;
        let a_add = libm::round(sm / st * f64::from(1u32 << 14)) as i32;
        let eps_h = libm::round(h as f64 * f64::from(eps) / (st * st))
            .clamp(1.0, (1u64 << 40) as f64) as u64;
        let sqrt_h_q16 = isqrt_u64((h as u64) << 32) as u32;
        let sqrt_h_shift = sqrt_h_q16.leading_zeros() as i32 - 1;
        let sqrt_h_norm = sqrt_h_q16 << sqrt_h_shift;
        // |n| <= √H·2^13·(1 + 2^-13) + 1: see the module doc.
        let n_max = (((u64::from(sqrt_h_q16) + 1) * ((1 << NORM_FRAC_BITS) + 1)) >> 16) as u32 + 2;
        // The common scale keeps |t| <= 2^15 + 1 (module doc).
        if i64::from(a_res) * res.2 + i64::from(a_add) * add.2 > (1 << 29) + (1 << 15) {
            return None;
        }
        Some(Self {
            a_res,
            a_add,
            z_res: res.1,
            z_add: add.1,
            eps_h,
            sqrt_h_q16,
            sqrt_h_norm,
            sqrt_h_shift,
            n_max,
        })
    }

    /// `true` when output channel `(g_i, b_i)` with shift `g` cannot overflow int32:
    /// `|G_i|·N_max + |B_i| + 2^(g−1) < 2^31` and `g` in `0..=MAX_NORM_SHIFT`.
    pub fn channel_fits(&self, g_i: i32, b_i: i32, g: i32) -> bool {
        if !(0..=MAX_NORM_SHIFT).contains(&g) {
            return false;
        }
        let round = if g > 0 { 1i64 << (g - 1) } else { 0 };
        i64::from(g_i.unsigned_abs()) * i64::from(self.n_max)
            + i64::from(b_i.unsigned_abs())
            + round
            < 1i64 << 31
    }
}

/// Where one integer LayerNorm writes: codes at `zero_point`, clamped to `lo..=hi`.
#[derive(Clone, Copy, Debug)]
pub struct NormOut {
    /// Output zero point.
    pub zero_point: i32,
    /// Smallest code.
    pub lo: i32,
    /// Largest code.
    pub hi: i32,
    /// The norm's output shift `g`.
    pub shift: i32,
}

/// Step 1 of [`layer_norm_row`] for one channel: the residual code `r` and the added code `m`
/// at the common scale, `t = (a_r·(r − z_r) + a_m·(m − z_m) + 2^13) >> 14`, wrapping.
/// a_r·c_r + a_m·c_m <= 2^29 + 2^15 (checked at load): no wrap on a validated model, and
/// |t| <= 2^15 + 1.
#[inline(always)]
pub(crate) fn common_scale(p: &NormQ, r: i16, m: i16) -> i32 {
    let x = p
        .a_res
        .wrapping_mul(i32::from(r) - p.z_res)
        .wrapping_add(p.a_add.wrapping_mul(i32::from(m) - p.z_add));
    x.wrapping_add(1 << 13) >> 14
}

/// Steps 2–3 of [`layer_norm_row`]: the row's multiplier, shift and offset `(m, sh, off)` from
/// `Σ t` and `Σ t²` over `h` values, with the integer square root `isqrt` ([`isqrt_u32`], or
/// a function equal to it on `[2^28, 2^30)`: the AVX2 kernel passes `sqrtsd`'s floor root).
#[inline(always)]
pub(crate) fn row_multiplier(
    p: &NormQ,
    sum: i32,
    sq: u64,
    h: usize,
    isqrt: impl FnOnce(u32) -> u32,
) -> (i32, u32, i32) {
    // 2. Rounded mean; Σ (t − μ)² = Σ t² − 2μ Σ t + H μ², exact in i64; plus ε.
    let hi = h as i32;
    let mean = sum.wrapping_add(hi / 2).div_euclid(hi);
    let (mu, s1) = (i64::from(mean), i64::from(sum));
    let dev = (sq as i64)
        .wrapping_sub(2 * mu * s1)
        .wrapping_add(i64::from(hi) * mu * mu);
    let v = (dev.max(0) as u64).saturating_add(p.eps_h).max(1);
    // 3. V·4^e in [2^28, 2^30), its square root S in [2^14, 2^15), and the row's multiplier:
    //    n = d·√H·2^(13+e)/S = d·m >> sh with √H = sqrt_h_norm·2^-(16+sqrt_h_shift).
    let bits = 64 - v.leading_zeros() as i32;
    let (vn, e) = if bits <= 30 {
        let e = (30 - bits) / 2;
        (v << (2 * e), e)
    } else {
        let e = (bits - 29) / 2;
        (v >> (2 * e), -e)
    };
    let s = isqrt(vn as u32).max(1);
    // sqrt_h_norm in [2^30, 2^31) and S in [2^14, 2^15): m0 in (2^15, 2^17]; m = m0 >> z.
    let m0 = p.sqrt_h_norm / s;
    let z = (32 - m0.leading_zeros() as i32 - 15).max(0);
    let mut m = (m0 >> z) as i32;
    let mut sh = 3 - e + p.sqrt_h_shift - z;
    if sh < 0 {
        // Only for a near-zero variance (tiny d): the left shift cannot overflow.
        m = m.wrapping_shl((-sh) as u32);
        sh = 0;
    }
    let sh = sh.min(31) as u32;
    // d·m = t·m − μ·m, wrapping: the true d·m fits in i32 (|d| < 2^16, m < 2^15).
    let rnd = if sh > 0 { 1i32 << (sh - 1) } else { 0 };
    let off = mean.wrapping_mul(m).wrapping_sub(rnd);
    (m, sh, off)
}

/// The integer LayerNorm of one row (module doc, steps 1–4): `res`, `add` and `out` hold `h`
/// codes each, `params` yields the per-channel `(G_i, B_i)`, `tmp` at least `h` entries of
/// scratch. Two passes over the row: the common-scale values with their sum and sum of squares,
/// then the normalised, scaled and requantized outputs.
#[inline]
pub fn layer_norm_row(
    p: &NormQ,
    (res, add): (&[i16], &[i16]),
    params: impl Iterator<Item = (i32, i32)>,
    o: NormOut,
    out: &mut [i16],
    tmp: &mut [i32],
) {
    let h = res.len().min(add.len()).min(out.len()).min(tmp.len());
    if h == 0 {
        return;
    }
    // 1. t_i at the common scale, Σ t (|Σ t| <= 1024·(2^15 + 1) < 2^31) and Σ t² (u64).
    let mut sum = 0i32;
    let mut sq = 0u64;
    for ((t, r), m) in tmp.iter_mut().zip(res).zip(add).take(h) {
        let v = common_scale(p, *r, *m);
        *t = v;
        sum = sum.wrapping_add(v);
        // |t| <= 2^15 + 1: the square is exact in u32.
        let a = v.unsigned_abs();
        sq += u64::from(a.wrapping_mul(a));
    }
    let (m, sh, off) = row_multiplier(p, sum, sq, h, isqrt_u32);
    // 4. n_i (Q13), the affine and the output code.
    let g = o.shift.clamp(0, 31) as u32;
    let rg = if g > 0 { 1i32 << (g - 1) } else { 0 };
    let rows = tmp.iter().zip(out.iter_mut()).zip(params).take(h);
    let y = |t: i32, (gi, bi): (i32, i32)| {
        let n = t.wrapping_mul(m).wrapping_sub(off) >> sh;
        n.wrapping_mul(gi).wrapping_add(bi).wrapping_add(rg) >> g
    };
    if o.zero_point == 0 && o.lo == -32768 && o.hi == 32767 {
        // The 16-bit point with zero point 0 (the exporter's default): one `SSAT`.
        for ((t, slot), gb) in rows {
            *slot = y(*t, gb).clamp(-32768, 32767) as i16;
        }
    } else {
        for ((t, slot), gb) in rows {
            *slot = y(*t, gb).saturating_add(o.zero_point).clamp(o.lo, o.hi) as i16;
        }
    }
}

/// The exporter's side of step 4: for a LayerNorm with f32 `gain`, `bias` (`H` each) whose
/// output point has scale `s_out`, the largest shift `g` in `0..=24` for which every channel's
/// `G_i = round(gain_i/s_out·2^(g−13))`, `B_i = round(bias_i/s_out·2^g)` passes
/// [`NormQ::channel_fits`]; writes `G` and `B` and returns `g` (`None` if even `g = 0` does
/// not fit, or a value is not finite).
pub fn quantize_norm(
    (gain, bias): (&[f32], &[f32]),
    s_out: f32,
    p: &NormQ,
    (g_out, b_out): (&mut [i32], &mut [i32]),
) -> Option<i32> {
    let s = f64::from(s_out);
    if !(s.is_finite() && s > 0.0) {
        return None;
    }
    let to_i32 = |v: f64| (v.is_finite() && v.abs() < 2_147_483_647.0).then_some(v as i32);
    'shift: for g in (0..=24).rev() {
        for (((gi, bi), go), bo) in gain
            .iter()
            .zip(bias)
            .zip(g_out.iter_mut())
            .zip(b_out.iter_mut())
        {
            let gq = to_i32(libm::round(
                f64::from(*gi) / s * libm::pow(2.0, f64::from(g - NORM_FRAC_BITS as i32)),
            ));
            let bq = to_i32(libm::round(
                f64::from(*bi) / s * libm::pow(2.0, f64::from(g)),
            ));
            match (gq, bq) {
                (Some(gq), Some(bq)) if p.channel_fits(gq, bq, g) => {
                    *go = gq;
                    *bo = bq;
                }
                _ => continue 'shift,
            }
        }
        return Some(g);
    }
    None
}
