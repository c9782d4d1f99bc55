//! AVX2 + FMA kernels (x86-64), reached only through [`Avx2Fma`], a token that exists only
//! when the CPU has both features.
//!
//! # The unsafe rule of this module
//! `unsafe` appears in exactly two forms, each block commented:
//! 1. calling a `#[target_feature(enable = "avx2,fma")]` function from a method of
//!    [`Avx2Fma`]: sound because a value of that type is only ever made by
//!    [`Avx2Fma::detect`], after the CPU (or the compiler's target) has been shown to have
//!    both features;
//! 2. unaligned loads and stores (`loadu` / `storeu` / `maskload`) through pointers taken
//!    from a reference to an array of exactly the lanes touched (`&[f32; 8]`, `&[i16; 16]`,
//!    ...), or — for `maskload` — from a slice at least as long as the lanes the mask
//!    enables (masked-off lanes are not accessed, Intel SDM Vol. 2 `VMASKMOV`).
//!
//! Everything else — arithmetic intrinsics inside `#[target_feature]` functions — is safe
//! Rust. The crate denies `unsafe_code`; this module alone allows it.
#![allow(unsafe_code)]

use crate::quant::model::MaskBits;
use core::arch::x86_64::*;
#[cfg(all(
    feature = "std",
    not(all(target_feature = "avx2", target_feature = "fma"))
))]
use core::sync::atomic::{AtomicU8, Ordering};

/// Proof that the CPU running this code has AVX2 and FMA. Only [`Avx2Fma::detect`] makes one.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Avx2Fma(());

/// The cached answer of the run-time check: 0 not asked yet, 1 no (or disabled), 2 yes.
#[cfg(all(
    feature = "std",
    not(all(target_feature = "avx2", target_feature = "fma"))
))]
static DETECTED: AtomicU8 = AtomicU8::new(0);

impl Avx2Fma {
    /// The token when the CPU has AVX2 and FMA (and, with `std`, `AGTRL_SIMD` is not `off`).
    #[inline]
    pub(crate) fn detect() -> Option<Self> {
        #[cfg(all(target_feature = "avx2", target_feature = "fma"))]
        {
            Some(Self(()))
        }
        #[cfg(all(
            feature = "std",
            not(all(target_feature = "avx2", target_feature = "fma"))
        ))]
        {
            let yes = match DETECTED.load(Ordering::Relaxed) {
                1 => false,
                2 => true,
                _ => {
                    let off = std::env::var_os("AGTRL_SIMD").is_some_and(|v| v == "off");
                    let yes = !off
                        && std::is_x86_feature_detected!("avx2")
                        && std::is_x86_feature_detected!("fma");
                    DETECTED.store(if yes { 2 } else { 1 }, Ordering::Relaxed);
                    yes
                }
            };
            yes.then_some(Self(()))
        }
    }

    /// `out[o] = bias[o] + Σ_i w[o, i] · x[i]` (`w` row-major `[out.len(), x.len()]`), for
    /// `min(out.len(), bias.len(), w.len() / x.len())` outputs; see the module doc of
    /// [`crate::simd`] for the rounding bound against [`crate::kernels::linear`].
    /// `w` and `bias` are little-endian f32 bytes, any alignment.
    pub(crate) fn linear(self, x: &[f32], w: &[u8], bias: &[u8], out: &mut [f32]) {
        // SAFETY: `self` exists only when the CPU has AVX2 and FMA (type invariant).
        unsafe { linear_avx2(x, w, bias, out) }
    }

    /// [`crate::kernels::layer_norm`] with 8-lane sums for the mean and the variance (the
    /// normalisation of each element is the same operations as the portable kernel).
    /// `gain` and `bias` are little-endian f32 bytes, any alignment.
    pub(crate) fn layer_norm(self, x: &mut [f32], gain: &[u8], bias: &[u8], eps: f32) {
        // SAFETY: as in `linear`.
        unsafe { layer_norm_avx2(x, gain, bias, eps) }
    }

    /// [`crate::kernels::softmax_weights`] for 8-wide heads (`q.len() == 8`, `weights.len()
    /// ≤ 64`): scores of 8 keys per reduction, the polynomial [`exp8`]. `None` (nothing
    /// written) for other shapes; the caller then runs the portable kernel.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn softmax_weights(
        self,
        q: &[f32],
        keys: &[f32],
        stride: usize,
        offset: usize,
        allow: u64,
        scale: f32,
        weights: &mut [f32],
    ) -> Option<bool> {
        let q: &[f32; 8] = q.try_into().ok()?;
        if weights.len() > 64 || !stride.is_multiple_of(8) || !offset.is_multiple_of(8) {
            return None;
        }
        // Keys as 8-wide blocks: key `k` is block `k·stride/8 + offset/8` (missing keys read
        // as zeros, like the portable kernel's empty windows).
        let (keys, _) = keys.as_chunks::<8>();
        let (stride8, offset8) = (stride / 8, offset / 8);
        // SAFETY: as in `linear`.
        Some(unsafe { softmax8_avx2(q, keys, stride8, offset8, allow, scale, weights) })
    }

    /// [`crate::kernels::weighted_sum`] with FMA (`out` in 8-lane blocks, the rest scalar),
    /// for `out.len() ≤ 64`; `None` (nothing written) otherwise.
    pub(crate) fn weighted_sum(
        self,
        weights: &[f32],
        values: &[f32],
        stride: usize,
        offset: usize,
        out: &mut [f32],
    ) -> Option<()> {
        if out.len() > 64 {
            return None;
        }
        // SAFETY: as in `linear`.
        unsafe { weighted_sum_avx2(weights, values, stride, offset, out) };
        Some(())
    }

    /// The int8 requantization of 8 accumulators whose channels are all plain right shifts
    /// (`multiplier ≠ i32::MIN`, `shift < 0`): `m` the multipliers, `half = 2^(right−1)`,
    /// `sh = right − 1`. Bit for bit the scalar `Requant::apply`.
    pub(crate) fn requant_right8(
        self,
        acc: &[i32; 8],
        m: &[i32; 8],
        half: &[i32; 8],
        sh: &[i32; 8],
    ) -> [i32; 8] {
        // SAFETY: as in `linear`.
        unsafe { requant_right8_avx2(acc, m, half, sh) }
    }

    /// The int8 path's whole matrix step for one group of `nc ≤ 8` channels whose
    /// requantizations are all plain right shifts (`m`, `half`, `sh` as in
    /// [`Avx2Fma::requant_right8`]): for every row `r` of `x` (`k16` blocks of 16 int16 per
    /// row) the accumulators `bias[c] + Σ_i x[r, i]·w[c, i]` (`w` int8 `[nc, 16·k16]`),
    /// requantized, clamped as `clamp(y + zp, lo, hi)` (`lo ≤ hi` int16 codes) and stored as
    /// `out[r·stride + c]` (codes outside `out` are dropped). Bit for bit the portable
    /// kernel's codes: exact integer sums, the same integer requantization, the same clamp.
    /// `false` (nothing written) when the group's sign-extended weights do not fit the
    /// kernel's stack buffer (`nc·k16 > 128`) or the clamp is not an int16 range.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn requant_group_i16(
        self,
        x: &[[i16; 16]],
        k16: usize,
        w: &[[u8; 16]],
        bias: &[i32; 8],
        rq: (&[i32; 8], &[i32; 8], &[i32; 8]),
        (zp, lo, hi): (i32, i32, i32),
        (out, stride, nc): (&mut [i16], usize, usize),
    ) -> bool {
        let i16s = i32::from(i16::MIN)..=i32::from(i16::MAX);
        if k16 == 0
            || nc == 0
            || nc > 8
            || nc * k16 > GROUP_WEIGHTS
            || w.len() < nc * k16
            || !(i16s.contains(&lo) && i16s.contains(&hi) && i16s.contains(&zp) && lo <= hi)
        {
            return false;
        }
        // SAFETY: as in `linear`.
        unsafe { requant_group_avx2(x, k16, w, bias, rq, (zp, lo, hi), (out, stride, nc)) };
        true
    }

    /// The int8 float-norm LayerNorm of `rows` rows (`forward::layer_norm_rows`' fast path):
    /// `t = residual[r] + a.0·(codes − a.1)`, mean and variance summed in column order (each
    /// row its own sequential sum, eight rows side by side), `y = (t − mean)·inv·g + b` into
    /// `out_f32[r]` and `quantize(y)` of the output point `o = (scale, zp, qmin, qmax)` into
    /// `out`. Every f32 operation is the portable kernel's, in its order, without FMA: the
    /// same bits. `false` (nothing written) when a buffer is short, `h` is 0 or `o` is not an
    /// int16 point with a zero point in int16 range.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn layer_norm_rows_q<const H: usize>(
        self,
        residual: &[[f32; H]],
        (codes, a): (&[i16], (f32, i32)),
        (gain, bias): (&[f32], &[f32]),
        (out_f32, out): (&mut [[f32; H]], &mut [i16]),
        o: (f32, i32, i32, i32),
        (rows, h): (usize, usize),
    ) -> bool {
        let i16s = i32::from(i16::MIN)..=i32::from(i16::MAX);
        let (_, zp, lo, hi) = o;
        if h == 0
            || h > H
            || residual.len() < rows
            || out_f32.len() < rows
            || codes.len() < rows * h
            || out.len() < rows * h
            || gain.len() < h
            || bias.len() < h
            || !(i16s.contains(&zp) && i16s.contains(&lo) && i16s.contains(&hi) && lo <= hi)
        {
            return false;
        }
        // SAFETY: as in `linear`.
        unsafe {
            layer_norm_rows_q_avx2(
                residual,
                (codes, a),
                (gain, bias),
                (out_f32, out),
                o,
                (rows, h),
            )
        };
        true
    }

    /// The int8 attention's `p·v` for 8 outputs (`forward::pv_accumulate`): `acc[t] += p_j ·
    /// (v[j·h + base + t] − zp)` (wrapping) over the keys `j` of `mask` (ascending) with
    /// `p_j ≠ 0` whose 8 values lie inside `v`. The same wrapping integer products and sums,
    /// so the same bits.
    pub(crate) fn pv8(
        self,
        probs: &[i32; 64],
        mask: u64,
        v: &[i16],
        (h, base, zp): (usize, usize, i32),
        acc: &mut [i32; 8],
    ) {
        // SAFETY: as in `linear`.
        unsafe { pv8_avx2(probs, mask, v, (h, base, zp), acc) }
    }

    /// The attention scores of one 8-wide query head against the keys of `mask`:
    /// `out[j] = Σ_t q[t]·k[j·h + off + t]` exact in 64 bits (`forward`'s `dot_i16_i64`), for
    /// every allowed `j < 64` (0 for a key whose 8 codes are not all inside `k`, as the
    /// portable kernel's empty window gives).
    pub(crate) fn scores8(
        self,
        q: &[i16; 8],
        k: &[i16],
        (h, off): (usize, usize),
        mask: u64,
        out: &mut [i64; 64],
    ) {
        // SAFETY: as in `linear`.
        unsafe { scores8_avx2(q, k, (h, off), mask, out) }
    }

    /// The int8 embedding of `n` staged rows (`forward`'s step 1, `staged` is `n × d` input
    /// codes, `w` the `[h, d]` little-endian int16 weights): per channel `c` the int64
    /// accumulator `acc = bias + Σ x·w`, its code `min(max(rq(acc), 0), hi − zp) + zp`
    /// (`rq` the channel's `Multiplier64`, `floor((acc·reduced + round) / 2^shift)` saturated
    /// to i32) into `codes[r·h + c]` and, with `res`, `max(acc as f32 · scale, 0)` (NaN → 0)
    /// into `res[r][c]`. Computed in f64 lanes where every value is an integer below 2^53 —
    /// exact, so the same bits as the integer code. `false` (nothing written) when that bound
    /// is not proven (`d > 16`, `h > 64`, a bias of 2^36 or more, a shift outside 8..=46) or a
    /// buffer is short.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn embed_rows<const H: usize>(
        self,
        (staged, n, d): (&[i16], usize, usize),
        w: &[u8],
        chan: &[EmbedChannel],
        (codes, h): (&mut [i16], usize),
        res: Option<&mut [[f32; H]]>,
        (zp, hi): (i32, i32),
    ) -> bool {
        let ok = d > 0
            && d <= 16
            && h > 0
            && h <= 64
            && chan.len() >= h
            && w.len() >= 2 * h * d
            && staged.len() >= n * d
            && codes.len() >= n * h
            && res.as_ref().is_none_or(|r| r.len() >= n && h <= H)
            && zp <= hi
            && chan.iter().take(h).all(|c| {
                c.bias.unsigned_abs() < 1 << 36
                    && (8..=46).contains(&c.shift)
                    && (0..=0x7FFF).contains(&c.reduced)
            });
        if !ok {
            return false;
        }
        // SAFETY: as in `linear`.
        unsafe { embed_rows_avx2((staged, n, d), w, chan, (codes, h), res, (zp, hi)) };
        true
    }

    /// 8 accumulators of one channel requantization `(m, half, sh)` (a plain right shift,
    /// as [`Avx2Fma::requant_right8`]) stored as `clamp(y + zp, lo, hi)` codes (`lo ≤ hi`,
    /// all int16): the attention context's store. `false` (nothing written) otherwise.
    pub(crate) fn requant_store8(
        self,
        acc: &[i32; 8],
        (m, half, sh): (i32, i32, i32),
        (zp, lo, hi): (i32, i32, i32),
        out: &mut [i16; 8],
    ) -> bool {
        let i16s = i32::from(i16::MIN)..=i32::from(i16::MAX);
        if !(i16s.contains(&lo) && i16s.contains(&hi) && i16s.contains(&zp) && lo <= hi) {
            return false;
        }
        // SAFETY: as in `linear`.
        unsafe { requant_store8_avx2(acc, (m, half, sh), (zp, lo, hi), out) };
        true
    }

    /// The `(m, half, sh)` lanes of [`Avx2Fma::requant_right8`] for 8 interleaved
    /// `(multiplier, shift)` pairs, as `Requant::new` derives them (`right = clamp(−shift, 0,
    /// 31)`, `half = 2^(right−1)`, `sh = right − 1`); `None` unless every channel is a plain
    /// right shift (`multiplier ≠ i32::MIN`, `right > 0`).
    pub(crate) fn right_shift_lanes(self, pairs: &[i32; 16]) -> Option<[[i32; 8]; 3]> {
        // SAFETY: as in `linear`.
        unsafe { right_shift_lanes_avx2(pairs) }
    }

    /// The int8 float-norm softmax's exponentials and probabilities over the first `n ≤ 64`
    /// keys (`forward::attention_probs`): `z[j] = libm::expf(z[j] − max)` for every `j < n`
    /// ([`expf8`], the same algorithm lane by lane: the same bits), then `sum` of the keys of
    /// `mask` in ascending order (scalar, the portable order), then `probs[j] =
    /// round_to_i32(z[j] / sum · one)` for the keys of `mask` (the other entries untouched).
    pub(crate) fn softmax_q15_f32(
        self,
        z: &mut [f32; 64],
        (n, max): (usize, f32),
        mask: u64,
        one: f32,
        probs: &mut [i32; 64],
    ) {
        // SAFETY: as in `linear`.
        unsafe { softmax_q15_f32_avx2(z, (n, max), mask, one, probs) }
    }

    /// [`isqrt_sd`], for tests.
    #[cfg(test)]
    pub(crate) fn isqrt_sd(self, v: u32) -> u32 {
        // SAFETY: as in `linear`.
        unsafe { isqrt_sd(v) }
    }

    /// [`expf8`] of 8 lanes, for tests.
    #[cfg(test)]
    pub(crate) fn expf8(self, x: [f32; 8]) -> [f32; 8] {
        let mut z = x;
        // SAFETY: as in `linear`.
        unsafe { expf8_array(&mut z) };
        z
    }

    /// The int-norm LayerNorm of `rows` rows (`forward::layer_norm_rows_int` with aligned
    /// parameters): per row [`crate::quant::intnorm::layer_norm_row`] of `res[r]`, `add[r]`
    /// (`h` codes each) with the channel parameters `(gain[i], bias[i])` into `out[r]`. Its
    /// two passes over the row on 8 lanes (the same wrapping int32 products, the sum of
    /// squares widened to u64) and its per-row multiplier in scalar code, the same steps: the
    /// same codes. `false` (nothing written) when a buffer is short, `h` is 0 or above 256,
    /// or the output range is not int16.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn layer_norm_rows_int(
        self,
        p: &crate::quant::intnorm::NormQ,
        (res, add): (&[i16], &[i16]),
        (gain, bias): (&[i32], &[i32]),
        o: crate::quant::intnorm::NormOut,
        out: &mut [i16],
        (rows, h): (usize, usize),
    ) -> bool {
        let i16s = i32::from(i16::MIN)..=i32::from(i16::MAX);
        if h == 0
            || h > INT_NORM_MAX_H
            || res.len() < rows * h
            || add.len() < rows * h
            || out.len() < rows * h
            || gain.len() < h
            || bias.len() < h
            || !(i16s.contains(&o.zero_point) && i16s.contains(&o.lo) && i16s.contains(&o.hi))
            || o.lo > o.hi
        {
            return false;
        }
        // SAFETY: as in `linear`.
        unsafe { layer_norm_rows_int_avx2(p, (res, add), (gain, bias), o, out, (rows, h)) };
        true
    }

    /// `exp(x)` of 8 lanes (the attention's polynomial), for tests and benches.
    #[cfg(test)]
    pub(crate) fn exp8(self, x: [f32; 8]) -> [f32; 8] {
        // SAFETY: as in `linear`.
        unsafe { exp8_array(x) }
    }

    /// The int8 path's matrix kernel: for every row `r < rows` of `x` (`rows × k` int16,
    /// row-major) and channel `c < n` (`n = min(bias.len(), 8)`), `acc[r·n + c] = bias[c] +
    /// Σ_i x[r, i]·w[c, i]` with `w` int8 `[n, k]` row-major, `k = 16·k16`. Integer sums:
    /// bit for bit the portable kernel's (no overflow on a validated model, see
    /// [`crate::quant`]).
    pub(crate) fn accumulate_i16(
        self,
        x: &[[i16; 16]],
        k16: usize,
        w: &[[u8; 16]],
        bias: &[i32],
        acc: &mut [i32],
    ) {
        // SAFETY: as in `linear`.
        unsafe { accumulate_i16_avx2(x, k16, w, bias, acc) }
    }
}

/// Loads 8 f32 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load(a: &[f32; 8]) -> __m256 {
    // SAFETY: `a` is 8 readable f32 values; `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_ps(a.as_ptr()) }
}

/// Stores 8 f32 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store(a: &mut [f32; 8], v: __m256) {
    // SAFETY: `a` is 8 writable f32 values; `storeu` has no alignment requirement.
    unsafe { _mm256_storeu_ps(a.as_mut_ptr(), v) }
}

/// 8 f32 lanes from 32 little-endian bytes (x86 is little-endian: the bytes are the lanes).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_le(a: &[u8; 32]) -> __m256 {
    // SAFETY: `a` is 32 readable bytes, 8 f32 lanes; `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_ps(a.as_ptr().cast()) }
}

/// The `t = s.len() / 4 < 8` little-endian f32 values of `s` in lanes `0..t`, the other
/// lanes 0; `mask` enables lanes `0..t`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_tail(s: &[u8], mask: __m256i) -> __m256 {
    if s.len() < 4 {
        return _mm256_setzero_ps();
    }
    // SAFETY: `mask` enables exactly lanes `0..s.len() / 4` (built by `tail_mask`), all inside
    // `s`; masked-off lanes are neither read nor faulted on (VMASKMOVPS), and the pointer
    // needs no alignment.
    unsafe { _mm256_maskload_ps(s.as_ptr().cast(), mask) }
}

/// Mask enabling lanes `0..t` (`t ≤ 8`) for [`load_tail`].
#[inline]
#[target_feature(enable = "avx2,fma")]
fn tail_mask(t: usize) -> __m256i {
    let t = t.min(8) as i32;
    let lanes = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    // maskload reads lane i when its sign bit is set: i − t < 0 ⇔ i < t.
    _mm256_sub_epi32(lanes, _mm256_set1_epi32(t))
}

/// Sum of the 8 lanes: `(lo + hi)` halves, then pairs.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum(v: __m256) -> f32 {
    let s: __m128 = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps::<1>(v));
    let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    _mm_cvtss_f32(_mm_add_ss(s, _mm_shuffle_ps::<0b01>(s, s)))
}

/// The lane sums of 8 vectors as one vector: lane `i` = sum of the lanes of `a[i]`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum8(a: &[__m256; 8]) -> __m256 {
    let [a0, a1, a2, a3, a4, a5, a6, a7] = *a;
    let s0123 = _mm256_hadd_ps(_mm256_hadd_ps(a0, a1), _mm256_hadd_ps(a2, a3));
    let s4567 = _mm256_hadd_ps(_mm256_hadd_ps(a4, a5), _mm256_hadd_ps(a6, a7));
    // s0123 = [Σlo a0..a3 | Σhi a0..a3]; add the halves across the two vectors.
    _mm256_add_ps(
        _mm256_permute2f128_ps::<0x20>(s0123, s4567),
        _mm256_permute2f128_ps::<0x31>(s0123, s4567),
    )
}

/// One row of `w` (little-endian bytes, `4·x.len()`) dotted with `x`, unreduced: FMA over
/// the whole chunks, the ragged tail masked (`xt` is `x`'s tail with zeros in the masked-off
/// lanes).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn row_dot(row: &[u8], xq: &[[f32; 8]], xt: __m256, mask: __m256i) -> __m256 {
    let (wq, wt) = row.as_chunks::<32>();
    let mut a = _mm256_setzero_ps();
    for (w, x) in wq.iter().zip(xq) {
        a = _mm256_fmadd_ps(load_le(w), load(x), a);
    }
    if wt.is_empty() {
        a
    } else {
        _mm256_fmadd_ps(load_tail(wt, mask), xt, a)
    }
}

/// [`row_dot`] for `K8` whole chunks, `x` held in registers.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn row_dot_fixed<const K8: usize>(row: &[[u8; 32]; K8], x: &[__m256; K8]) -> __m256 {
    let mut a = _mm256_setzero_ps();
    for (w, x) in row.iter().zip(x) {
        a = _mm256_fmadd_ps(load_le(w), *x, a);
    }
    a
}

/// Bias value `o` of little-endian bytes (0 past the end; never on a validated model).
#[inline]
fn bias_at(bias: &[u8], o: usize) -> f32 {
    let (b, _) = bias.as_chunks::<4>();
    b.get(o).map_or(0.0, |b| f32::from_le_bytes(*b))
}

/// [`linear_avx2`] for `x.len() = 8·K8`: groups of 8 rows, each row one FMA chain over `x` in
/// registers (the out-of-order core overlaps the 8 chains), one transposing reduction.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn linear_fixed<const K8: usize>(
    x: &[[f32; 8]; K8],
    w: &[[[u8; 32]; K8]],
    bias: &[u8],
    out: &mut [f32],
) {
    let mut xv = [_mm256_setzero_ps(); K8];
    for (v, c) in xv.iter_mut().zip(x) {
        *v = load(c);
    }
    let (wg, wrest) = w.as_chunks::<8>();
    let (og, orest) = out.as_chunks_mut::<8>();
    let (bg, _) = bias.as_chunks::<32>();
    for ((g, o), b) in wg.iter().zip(og.iter_mut()).zip(bg) {
        let [r0, r1, r2, r3, r4, r5, r6, r7] = g;
        let acc = [
            row_dot_fixed(r0, &xv),
            row_dot_fixed(r1, &xv),
            row_dot_fixed(r2, &xv),
            row_dot_fixed(r3, &xv),
            row_dot_fixed(r4, &xv),
            row_dot_fixed(r5, &xv),
            row_dot_fixed(r6, &xv),
            row_dot_fixed(r7, &xv),
        ];
        store(o, _mm256_add_ps(load_le(b), hsum8(&acc)));
    }
    let done = 8 * og.len();
    for (i, (o, r)) in orest.iter_mut().zip(wrest).enumerate() {
        *o = bias_at(bias, done + i) + hsum(row_dot_fixed(r, &xv));
    }
}

#[target_feature(enable = "avx2,fma")]
fn linear_avx2(x: &[f32], w: &[u8], bias: &[u8], out: &mut [f32]) {
    let k = x.len();
    if k == 0 {
        return;
    }
    let n = out.len().min(bias.len() / 4).min(w.len() / (4 * k));
    let out = out.get_mut(..n).unwrap_or_default();
    let w = w.get(..n * 4 * k).unwrap_or_default();
    let (xq, xt) = x.as_chunks::<8>();
    if xt.is_empty() {
        let (wq, _) = w.as_chunks::<32>();
        if let Some(x) = xq.first_chunk::<4>().filter(|_| xq.len() == 4) {
            return linear_fixed::<4>(x, wq.as_chunks::<4>().0, bias, out);
        }
        if let Some(x) = xq.first_chunk::<8>().filter(|_| xq.len() == 8) {
            return linear_fixed::<8>(x, wq.as_chunks::<8>().0, bias, out);
        }
    }
    let mask = tail_mask(xt.len());
    let xt = load_tail(bytemuck::cast_slice(xt), mask);
    let mut rows = w.chunks_exact(4 * k);
    let (og, orest) = out.as_chunks_mut::<8>();
    let (bg, _) = bias.as_chunks::<32>();
    for (o, b) in og.iter_mut().zip(bg) {
        let mut acc = [_mm256_setzero_ps(); 8];
        for (a, r) in acc.iter_mut().zip(&mut rows) {
            *a = row_dot(r, xq, xt, mask);
        }
        store(o, _mm256_add_ps(load_le(b), hsum8(&acc)));
    }
    let done = 8 * og.len();
    for (i, (o, r)) in orest.iter_mut().zip(rows).enumerate() {
        *o = bias_at(bias, done + i) + hsum(row_dot(r, xq, xt, mask));
    }
}

/// Sum of the values of `x`: 8-lane partial sums, then [`hsum`], then the tail.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn sum(x: &[f32], sub: f32, square: bool) -> f32 {
    let (q, t) = x.as_chunks::<8>();
    let m = _mm256_set1_ps(sub);
    let mut acc = _mm256_setzero_ps();
    for c in q {
        let d = _mm256_sub_ps(load(c), m);
        acc = if square {
            _mm256_fmadd_ps(d, d, acc)
        } else {
            _mm256_add_ps(acc, d)
        };
    }
    let mut s = hsum(acc);
    for &v in t {
        let d = v - sub;
        s += if square { d * d } else { d };
    }
    s
}

#[target_feature(enable = "avx2,fma")]
fn layer_norm_avx2(x: &mut [f32], gain: &[u8], bias: &[u8], eps: f32) {
    if x.is_empty() {
        return;
    }
    let n = x.len() as f32;
    let mean = sum(x, 0.0, false) / n;
    let var = sum(x, mean, true) / n;
    // `sqrtss` in its VEX form (IEEE square root, the value `libm::sqrtf` returns): the
    // legacy-SSE encoding libm's inlined call would emit stalls on dirty upper AVX state.
    let inv = 1.0 / _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(var + eps)));
    let (mv, iv) = (_mm256_set1_ps(mean), _mm256_set1_ps(inv));
    let len = x.len().min(gain.len() / 4).min(bias.len() / 4);
    let x = x.get_mut(..len).unwrap_or_default();
    let (xq, xt) = x.as_chunks_mut::<8>();
    let (gq, _) = gain.as_chunks::<32>();
    let (bq, _) = bias.as_chunks::<32>();
    for ((xc, g), b) in xq.iter_mut().zip(gq).zip(bq) {
        // (v - mean) · inv · g + b, each step rounded as in the portable kernel (no FMA).
        let v = _mm256_mul_ps(_mm256_mul_ps(_mm256_sub_ps(load(xc), mv), iv), load_le(g));
        store(xc, _mm256_add_ps(v, load_le(b)));
    }
    let done = 8 * xq.len();
    for (i, v) in xt.iter_mut().enumerate() {
        let (g, b) = (bias_at(gain, done + i), bias_at(bias, done + i));
        *v = (*v - mean) * inv * g + b;
    }
}

/// `exp(x)` of 8 lanes: `x = n·ln 2 + r` (`n` nearest, `ln 2` in two parts, Cody–Waite),
/// `exp(r)` by Cephes' degree-6 `expf` polynomial, `2ⁿ` through the exponent bits. Lanes
/// below `-87` give exactly 0 (`exp(-87) < 1.7·10⁻³⁸`), lanes above `88` are clamped to
/// `exp(88)`; within 2 ulp of `libm::expf` in between (tested).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn exp8(x: __m256) -> __m256 {
    let lo = _mm256_set1_ps(-87.0);
    let small = _mm256_cmp_ps::<_CMP_LT_OQ>(x, lo);
    let x = _mm256_max_ps(x, lo);
    let x = _mm256_min_ps(x, _mm256_set1_ps(88.0));
    let n = _mm256_round_ps::<{ _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC }>(_mm256_mul_ps(
        x,
        _mm256_set1_ps(core::f32::consts::LOG2_E),
    ));
    let r = _mm256_fmadd_ps(n, _mm256_set1_ps(-0.693_359_4), x);
    let r = _mm256_fmadd_ps(n, _mm256_set1_ps(2.121_944_4e-4), r);
    let mut p = _mm256_set1_ps(1.987_569_1e-4);
    for c in [
        1.398_199_9e-3,
        8.333_452e-3,
        4.166_579_6e-2,
        1.666_666_5e-1,
        5e-1,
    ] {
        p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(c));
    }
    let y = _mm256_fmadd_ps(
        _mm256_mul_ps(p, r),
        r,
        _mm256_add_ps(r, _mm256_set1_ps(1.0)),
    );
    let e = _mm256_slli_epi32::<23>(_mm256_add_epi32(
        _mm256_cvtps_epi32(n),
        _mm256_set1_epi32(127),
    ));
    _mm256_andnot_ps(small, _mm256_mul_ps(y, _mm256_castsi256_ps(e)))
}

#[cfg(test)]
#[target_feature(enable = "avx2,fma")]
fn exp8_array(x: [f32; 8]) -> [f32; 8] {
    let mut out = [0.0f32; 8];
    store(&mut out, exp8(load(&x)));
    out
}

/// The all-ones lanes `i` of a block of 8 keys starting at `base` whose allow bit is set.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn allow_lanes(allow: u64, base: usize) -> __m256 {
    let bits = (allow >> base.min(63)) as i32 & 0xff;
    let lane_bits = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let set = _mm256_and_si256(_mm256_set1_epi32(bits), lane_bits);
    _mm256_castsi256_ps(_mm256_cmpeq_epi32(set, lane_bits))
}

#[target_feature(enable = "avx2,fma")]
fn softmax8_avx2(
    q: &[f32; 8],
    keys: &[[f32; 8]],
    stride8: usize,
    offset8: usize,
    allow: u64,
    scale: f32,
    weights: &mut [f32],
) -> bool {
    const ZERO: [f32; 8] = [0.0; 8];
    let n = weights.len();
    // Scores into blocks of 8 (at most 64 keys): -inf where blocked.
    let mut blocks = [[0.0f32; 8]; 8];
    let qv = load(q);
    let (sv, ninf) = (_mm256_set1_ps(scale), _mm256_set1_ps(f32::NEG_INFINITY));
    let mut maxv = ninf;
    let mut key = offset8;
    for (b, block) in blocks.iter_mut().enumerate().take(n.div_ceil(8)) {
        let mut prods = [_mm256_setzero_ps(); 8];
        for (i, p) in prods.iter_mut().enumerate() {
            if 8 * b + i < n {
                *p = _mm256_mul_ps(qv, load(keys.get(key).unwrap_or(&ZERO)));
            }
            key += stride8;
        }
        let mut lanes = allow_lanes(allow, 8 * b);
        if n < 8 * b + 8 {
            // Keys past `n` are not scored.
            let valid = (1u64 << (n - 8 * b)) - 1;
            lanes = _mm256_and_ps(lanes, allow_lanes(valid << (8 * b), 8 * b));
        }
        let s = _mm256_blendv_ps(ninf, _mm256_mul_ps(sv, hsum8(&prods)), lanes);
        maxv = _mm256_max_ps(maxv, s);
        store(block, s);
    }
    // The max over the lanes.
    let m = _mm_max_ps(
        _mm256_castps256_ps128(maxv),
        _mm256_extractf128_ps::<1>(maxv),
    );
    let m = _mm_max_ps(m, _mm_movehl_ps(m, m));
    let max = _mm_cvtss_f32(_mm_max_ss(m, _mm_shuffle_ps::<0b01>(m, m)));
    if max == f32::NEG_INFINITY {
        weights.fill(0.0);
        return false;
    }
    // exp(s - max) (exp(-inf) = 0 for blocked keys), the sum, then the normalisation.
    let mv = _mm256_set1_ps(max);
    let mut sumv = _mm256_setzero_ps();
    for block in blocks.iter_mut().take(n.div_ceil(8)) {
        let e = exp8(_mm256_sub_ps(load(block), mv));
        sumv = _mm256_add_ps(sumv, e);
        store(block, e);
    }
    let inv = _mm256_set1_ps(1.0 / hsum(sumv));
    let (wq, wt) = weights.as_chunks_mut::<8>();
    for (w, b) in wq.iter_mut().zip(blocks.iter()) {
        store(w, _mm256_mul_ps(load(b), inv));
    }
    if let Some(b) = blocks.get(wq.len()) {
        let mut last = [0.0f32; 8];
        store(&mut last, _mm256_mul_ps(load(b), inv));
        for (w, e) in wt.iter_mut().zip(last) {
            *w = e;
        }
    }
    true
}

#[target_feature(enable = "avx2,fma")]
fn weighted_sum_avx2(
    weights: &[f32],
    values: &[f32],
    stride: usize,
    offset: usize,
    out: &mut [f32],
) {
    let width = out.len();
    let (oq, ot) = out.as_chunks_mut::<8>();
    let mut acc = [_mm256_setzero_ps(); 8];
    let mut tail = [0.0f32; 8];
    for (k, &w) in weights.iter().enumerate() {
        if w == 0.0 {
            continue;
        }
        let v = crate::kernels::row_window(values, stride, k, offset, width);
        let (vq, vt) = v.as_chunks::<8>();
        let wv = _mm256_set1_ps(w);
        for (a, c) in acc.iter_mut().zip(vq) {
            *a = _mm256_fmadd_ps(wv, load(c), *a);
        }
        for (t, x) in tail.iter_mut().zip(vt) {
            *t += w * x;
        }
    }
    for (o, a) in oq.iter_mut().zip(acc) {
        store(o, a);
    }
    for (o, t) in ot.iter_mut().zip(tail) {
        *o = t;
    }
}

/// 16 int16 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_i16(a: &[i16; 16]) -> __m256i {
    // SAFETY: `a` is 16 readable i16 (32 bytes); `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_si256(a.as_ptr().cast()) }
}

/// 16 int8 lanes sign-extended to int16.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_i8_as_i16(a: &[u8; 16]) -> __m256i {
    // SAFETY: `a` is 16 readable bytes; `loadu` has no alignment requirement.
    _mm256_cvtepi8_epi16(unsafe { _mm_loadu_si128(a.as_ptr().cast()) })
}

/// Stores 8 int32 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store_i32(a: &mut [i32; 8], v: __m256i) {
    // SAFETY: `a` is 8 writable i32 (32 bytes); `storeu` has no alignment requirement.
    unsafe { _mm256_storeu_si256(a.as_mut_ptr().cast(), v) }
}

/// The lane sums of 8 int32 vectors as one vector (as [`hsum8`]).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn hsum8_i32(a: &[__m256i; 8]) -> __m256i {
    let [a0, a1, a2, a3, a4, a5, a6, a7] = *a;
    let s0123 = _mm256_hadd_epi32(_mm256_hadd_epi32(a0, a1), _mm256_hadd_epi32(a2, a3));
    let s4567 = _mm256_hadd_epi32(_mm256_hadd_epi32(a4, a5), _mm256_hadd_epi32(a6, a7));
    _mm256_add_epi32(
        _mm256_permute2x128_si256::<0x20>(s0123, s4567),
        _mm256_permute2x128_si256::<0x31>(s0123, s4567),
    )
}

#[target_feature(enable = "avx2,fma")]
fn accumulate_i16_avx2(x: &[[i16; 16]], k16: usize, w: &[[u8; 16]], bias: &[i32], acc: &mut [i32]) {
    if k16 == 0 {
        return;
    }
    let nc = bias.len().min(w.len() / k16).min(8);
    if nc == 0 {
        return;
    }
    let mut b = [0i32; 8];
    for (d, s) in b.iter_mut().zip(bias) {
        *d = *s;
    }
    let bv = load_i32(&b);
    for (xr, out) in x.chunks_exact(k16).zip(acc.chunks_exact_mut(nc)) {
        // One row × up to 8 channels: one `madd` chain per channel, one transposing reduction.
        let mut a = [_mm256_setzero_si256(); 8];
        for (aj, wrow) in a.iter_mut().zip(w.chunks_exact(k16)).take(nc) {
            for (xc, wc) in xr.iter().zip(wrow) {
                *aj = _mm256_add_epi32(*aj, _mm256_madd_epi16(load_i16(xc), load_i8_as_i16(wc)));
            }
        }
        let mut s = [0i32; 8];
        store_i32(&mut s, _mm256_add_epi32(hsum8_i32(&a), bv));
        for (o, v) in out.iter_mut().zip(s) {
            *o = v;
        }
    }
}

/// Stores 16 int16 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store_i16(a: &mut [i16; 16], v: __m256i) {
    // SAFETY: `a` is 16 writable i16 (32 bytes); `storeu` has no alignment requirement.
    unsafe { _mm256_storeu_si256(a.as_mut_ptr().cast(), v) }
}

/// Stores 8 int16 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn store_i16x8(a: &mut [i16; 8], v: __m128i) {
    // SAFETY: `a` is 8 writable i16 (16 bytes); `storeu` has no alignment requirement.
    unsafe { _mm_storeu_si128(a.as_mut_ptr().cast(), v) }
}

/// Sign-extended 16-int8 weight blocks the group kernel holds on its stack (4 KB: 8 channels
/// of up to 256 inputs).
const GROUP_WEIGHTS: usize = 128;

/// One row of [`requant_group_avx2`]: the 8 channel accumulators of row `xr` (`K16` blocks)
/// against the sign-extended weights `wx` (channel `j`'s blocks at `j·K16..`; for `K16 > 0`
/// all 8 channels' blocks, zeros past `nc`), without the bias. `K16 = 0` reads the block
/// count from `xr.len()`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn group_row<const K16: usize>(xr: &[[i16; 16]], wx: &[[i16; 16]], nc: usize) -> __m256i {
    let k16 = if K16 == 0 { xr.len() } else { K16 };
    let mut a = [_mm256_setzero_si256(); 8];
    if K16 > 0
        && let Some(xf) = xr.first_chunk::<K16>()
    {
        // The row in registers, each channel's blocks one `madd` chain.
        let mut xv = [_mm256_setzero_si256(); K16];
        for (v, c) in xv.iter_mut().zip(xf) {
            *v = load_i16(c);
        }
        // All 8 channels, unrolled (a short group's missing channels are zero weights).
        let (wc8, _) = wx.as_chunks::<K16>();
        for (aj, wrow) in a.iter_mut().zip(wc8) {
            for (xc, wc) in xv.iter().zip(wrow) {
                *aj = _mm256_add_epi32(*aj, _mm256_madd_epi16(*xc, load_i16(wc)));
            }
        }
        return hsum8_i32(&a);
    }
    for (aj, wrow) in a.iter_mut().zip(wx.chunks_exact(k16)).take(nc) {
        for (xc, wc) in xr.iter().zip(wrow) {
            *aj = _mm256_add_epi32(*aj, _mm256_madd_epi16(load_i16(xc), load_i16(wc)));
        }
    }
    hsum8_i32(&a)
}

/// The rows of [`Avx2Fma::requant_group_i16`] with `K16` blocks per row (0: any).
#[inline]
#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn group_rows<const K16: usize>(
    x: &[[i16; 16]],
    k16: usize,
    wx: &[[i16; 16]],
    bv: __m256i,
    (mv, hv, shv): (__m256i, __m256i, __m256i),
    (zp, lo, hi): (i32, i32, i32),
    (out, stride, nc): (&mut [i16], usize, usize),
) {
    // clamp(y + zp, lo, hi) = min(max(y, lo − zp), hi − zp) + zp: the same value without the
    // saturating add (every bound is an int16, so nothing here overflows).
    let (lov, hiv, zpv) = (
        _mm256_set1_epi32(lo - zp),
        _mm256_set1_epi32(hi - zp),
        _mm256_set1_epi32(zp),
    );
    for (r, xr) in x.chunks_exact(k16).enumerate() {
        let acc = _mm256_add_epi32(group_row::<K16>(xr, wx, nc), bv);
        let y = requant_right8_v(acc, mv, hv, shv);
        let y = _mm256_add_epi32(_mm256_min_epi32(_mm256_max_epi32(y, lov), hiv), zpv);
        // Every lane is an int16 now: the saturating pack is the plain `as i16`. Lanes 0..3
        // and 4..7 land in the low 64 bits of each half; gather them into the low half.
        let p = _mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(y, y));
        let codes = _mm256_castsi256_si128(p);
        let start = r * stride;
        if nc == 8
            && let Some(dst) = out.get_mut(start..).and_then(|o| o.first_chunk_mut::<8>())
        {
            store_i16x8(dst, codes);
        } else {
            let mut tmp = [0i16; 8];
            store_i16x8(&mut tmp, codes);
            let dst = out.get_mut(start..).unwrap_or_default();
            for (d, v) in dst.iter_mut().zip(tmp).take(nc) {
                *d = v;
            }
        }
    }
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn requant_group_avx2(
    x: &[[i16; 16]],
    k16: usize,
    w: &[[u8; 16]],
    bias: &[i32; 8],
    (m, half, sh): (&[i32; 8], &[i32; 8], &[i32; 8]),
    clamp: (i32, i32, i32),
    out: (&mut [i16], usize, usize),
) {
    let bv = load_i32(bias);
    let rq = (load_i32(m), load_i32(half), load_i32(sh));
    match k16 {
        1 => group_fixed::<1, 8>(x, w, bv, rq, clamp, out),
        2 => group_fixed::<2, 16>(x, w, bv, rq, clamp, out),
        3 => group_fixed::<3, 24>(x, w, bv, rq, clamp, out),
        4 => group_fixed::<4, 32>(x, w, bv, rq, clamp, out),
        _ => {
            // Any other width: the weights sign-extended once into a stack buffer.
            let nc = out.2;
            let mut wx = [[0i16; 16]; GROUP_WEIGHTS];
            for (d, s) in wx.iter_mut().zip(w).take(nc * k16) {
                store_i16(d, load_i8_as_i16(s));
            }
            let wx = wx.get(..nc * k16).unwrap_or_default();
            group_rows::<0>(x, k16, wx, bv, rq, clamp, out);
        }
    }
}

/// [`requant_group_avx2`] for `K16` blocks per row: the group's weights sign-extended once
/// into a buffer of exactly `N = 8·K16` blocks (written before they are read; only the
/// buffer's own size is zeroed).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn group_fixed<const K16: usize, const N: usize>(
    x: &[[i16; 16]],
    w: &[[u8; 16]],
    bv: __m256i,
    rq: (__m256i, __m256i, __m256i),
    clamp: (i32, i32, i32),
    out: (&mut [i16], usize, usize),
) {
    let nc = out.2;
    let mut wx = [[0i16; 16]; N];
    for (d, s) in wx.iter_mut().zip(w).take(nc * K16) {
        store_i16(d, load_i8_as_i16(s));
    }
    // All 8 channels' blocks (zeros past `nc`): [`group_row`] runs them unrolled.
    group_rows::<K16>(x, K16, &wx, bv, rq, clamp, out);
}

/// `ActQuant::quantize` of one value for an int16 point (`zp`, `lo..=hi` in int16 range):
/// `clamp(round_to_i32_unclamped(y / s) + zp, lo, hi)` with Rust's saturating `as i32`.
#[inline]
fn quantize1(y: f32, (s, zp, lo, hi): (f32, i32, i32, i32)) -> i16 {
    let v = y / s;
    let t = v as i32;
    let f = v - t as f32;
    let q = t.saturating_add((f + f) as i32).saturating_add(zp);
    q.max(lo).min(hi) as i16
}

/// [`quantize1`] of 8 lanes. `v` is clamped to `±2¹⁶` first (NaN to 0, as `as i32` maps it):
/// beyond that every lane lands past the int16 code range on the same side, as the scalar
/// saturating form does, and inside it the truncating conversions are exact.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn quantize8(y: __m256, s: __m256, zp: __m256i, lo: __m256i, hi: __m256i) -> __m128i {
    let v = _mm256_div_ps(y, s);
    let v = _mm256_and_ps(v, _mm256_cmp_ps::<_CMP_ORD_Q>(v, v));
    let lim = _mm256_set1_ps(65536.0);
    let v = _mm256_min_ps(
        _mm256_max_ps(v, _mm256_sub_ps(_mm256_setzero_ps(), lim)),
        lim,
    );
    let t = _mm256_cvttps_epi32(v);
    let f = _mm256_sub_ps(v, _mm256_cvtepi32_ps(t));
    let q = _mm256_add_epi32(
        _mm256_add_epi32(t, _mm256_cvttps_epi32(_mm256_add_ps(f, f))),
        zp,
    );
    let q = _mm256_min_epi32(_mm256_max_epi32(q, lo), hi);
    _mm256_castsi256_si128(_mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(q, q)))
}

/// Loads 8 int16 lanes sign-extended to int32.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_i16x8_as_i32(a: &[i16; 8]) -> __m256i {
    // SAFETY: `a` is 8 readable i16 (16 bytes); `loadu` has no alignment requirement.
    _mm256_cvtepi16_epi32(unsafe { _mm_loadu_si128(a.as_ptr().cast()) })
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn layer_norm_rows_q_avx2<const H: usize>(
    residual: &[[f32; H]],
    (codes, (scale, zp)): (&[i16], (f32, i32)),
    (gain, bias): (&[f32], &[f32]),
    (out_f32, out): (&mut [[f32; H]], &mut [i16]),
    o: (f32, i32, i32, i32),
    (rows, h): (usize, usize),
) {
    /// Rows whose sums run side by side.
    const B: usize = 8;
    let (sv, zv) = (_mm256_set1_ps(scale), _mm256_set1_epi32(zp));
    let (osv, ozv, olo, ohi) = (
        _mm256_set1_ps(o.0),
        _mm256_set1_epi32(o.1),
        _mm256_set1_epi32(o.2),
        _mm256_set1_epi32(o.3),
    );
    let hf = h as f32;
    let (gain, bias) = (
        gain.get(..h).unwrap_or_default(),
        bias.get(..h).unwrap_or_default(),
    );
    let (gq, gt) = gain.as_chunks::<8>();
    let (bq, bt) = bias.as_chunks::<8>();
    let res = residual.get(..rows).unwrap_or_default();
    let outs = out_f32.get_mut(..rows).unwrap_or_default();
    for (blk, (rb, ob)) in res.chunks(B).zip(outs.chunks_mut(B)).enumerate() {
        let r0 = blk * B;
        // t = x + scale·(q − zp) into the output rows (overwritten by y below).
        for (i, (xr, tr)) in rb.iter().zip(ob.iter_mut()).enumerate() {
            let q = codes
                .get((r0 + i) * h..(r0 + i + 1) * h)
                .unwrap_or_default();
            let (xq, xt) = xr.get(..h).unwrap_or_default().as_chunks::<8>();
            let (qq, qt) = q.as_chunks::<8>();
            let t = tr.get_mut(..h).unwrap_or_default();
            let (tq, tt) = t.as_chunks_mut::<8>();
            for ((t, x), q) in tq.iter_mut().zip(xq).zip(qq) {
                let d = _mm256_cvtepi32_ps(_mm256_sub_epi32(load_i16x8_as_i32(q), zv));
                store(t, _mm256_add_ps(load(x), _mm256_mul_ps(sv, d)));
            }
            for ((t, x), q) in tt.iter_mut().zip(xt).zip(qt) {
                *t = x + scale * (i32::from(*q) - zp) as f32;
            }
        }
        // Mean and variance: each row's sum in column order (the portable order), the rows
        // of the block as independent chains.
        let mut mean = [0f32; B];
        for c in 0..h {
            for (m, t) in mean.iter_mut().zip(ob.iter()) {
                *m += t.get(c).copied().unwrap_or(0.0);
            }
        }
        for m in &mut mean {
            *m /= hf;
        }
        let mut var = [0f32; B];
        for c in 0..h {
            for ((v, t), m) in var.iter_mut().zip(ob.iter()).zip(mean) {
                let d = t.get(c).copied().unwrap_or(0.0) - m;
                *v += d * d;
            }
        }
        let mut inv = [0f32; B];
        for (iv, v) in inv.iter_mut().zip(var) {
            // IEEE square root (`sqrtss`, the value `libm::sqrtf` returns), VEX-encoded.
            *iv = 1.0
                / _mm_cvtss_f32(_mm_sqrt_ss(_mm_set_ss(
                    v / hf + crate::quant::model::LN_EPS,
                )));
        }
        for (i, tr) in ob.iter_mut().enumerate() {
            let (m, iv) = (
                mean.get(i).copied().unwrap_or(0.0),
                inv.get(i).copied().unwrap_or(0.0),
            );
            let (mv, ivv) = (_mm256_set1_ps(m), _mm256_set1_ps(iv));
            let code = out
                .get_mut((r0 + i) * h..(r0 + i + 1) * h)
                .unwrap_or_default();
            let (cq, ct) = code.as_chunks_mut::<8>();
            let t = tr.get_mut(..h).unwrap_or_default();
            let (tq, tt) = t.as_chunks_mut::<8>();
            for (((t, g), b), c) in tq.iter_mut().zip(gq).zip(bq).zip(cq) {
                // ((t − mean)·inv)·g + b, each step rounded (no FMA).
                let y = _mm256_mul_ps(_mm256_mul_ps(_mm256_sub_ps(load(t), mv), ivv), load(g));
                let y = _mm256_add_ps(y, load(b));
                store(t, y);
                store_i16x8(c, quantize8(y, osv, ozv, olo, ohi));
            }
            for (((t, g), b), c) in tt.iter_mut().zip(gt).zip(bt).zip(ct) {
                let y = (*t - m) * iv * g + b;
                *t = y;
                *c = quantize1(y, o);
            }
        }
    }
}

#[target_feature(enable = "avx2,fma")]
fn pv8_avx2(
    probs: &[i32; 64],
    mask: u64,
    v: &[i16],
    (h, base, zp): (usize, usize, i32),
    acc: &mut [i32; 8],
) {
    let zv = _mm256_set1_epi32(zp);
    let mut a = load_i32(acc);
    for j in MaskBits::new(mask) {
        let Some(&p) = probs.get(j) else {
            break;
        };
        if p == 0 {
            continue;
        }
        let start = j * h + base;
        let Some(vj) = v.get(start..).and_then(|s| s.first_chunk::<8>()) else {
            continue;
        };
        let x = _mm256_sub_epi32(load_i16x8_as_i32(vj), zv);
        a = _mm256_add_epi32(a, _mm256_mullo_epi32(_mm256_set1_epi32(p), x));
    }
    store_i32(acc, a);
}

#[target_feature(enable = "avx2,fma")]
fn scores8_avx2(q: &[i16; 8], k: &[i16], (h, off): (usize, usize), mask: u64, out: &mut [i64; 64]) {
    // |q·k| ≤ 2^30 per product: exact in int32; the 8 products summed in int64.
    let qv = load_i16x8_as_i32(q);
    for j in MaskBits::new(mask) {
        let Some(o) = out.get_mut(j) else {
            break;
        };
        // A key past the buffer scores 0 (the portable empty window).
        let Some(kj) = k.get(j * h + off..).and_then(|s| s.first_chunk::<8>()) else {
            *o = 0;
            continue;
        };
        let p = _mm256_mullo_epi32(qv, load_i16x8_as_i32(kj));
        let s = _mm256_add_epi64(
            _mm256_cvtepi32_epi64(_mm256_castsi256_si128(p)),
            _mm256_cvtepi32_epi64(_mm256_extracti128_si256::<1>(p)),
        );
        let s = _mm_add_epi64(_mm256_castsi256_si128(s), _mm256_extracti128_si256::<1>(s));
        *o = _mm_cvtsi128_si64(_mm_add_epi64(s, _mm_unpackhi_epi64(s, s)));
    }
}

/// One embedding channel's parameters for [`Avx2Fma::embed_rows`]: the int64 bias, the
/// `Multiplier64` parts and the residual's f32 scale.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct EmbedChannel {
    pub(crate) bias: i64,
    pub(crate) reduced: i64,
    pub(crate) shift: u32,
    pub(crate) round: i64,
    pub(crate) scale: f32,
}

/// 4 f64 lanes of 4 int32 (exact).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_i32x4_pd(a: &[i32; 4]) -> __m256d {
    // SAFETY: `a` is 4 readable i32 (16 bytes); `loadu` has no alignment requirement.
    _mm256_cvtepi32_pd(unsafe { _mm_loadu_si128(a.as_ptr().cast()) })
}

/// Loads 4 f64 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_pd(a: &[f64; 4]) -> __m256d {
    // SAFETY: `a` is 4 readable f64; `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_pd(a.as_ptr()) }
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn embed_rows_avx2<const H: usize>(
    (staged, n, d): (&[i16], usize, usize),
    w: &[u8],
    chan: &[EmbedChannel],
    (codes, h): (&mut [i16], usize),
    mut res: Option<&mut [[f32; H]]>,
    (zp, hi): (i32, i32),
) {
    // The weights transposed to `[d][64]` (channel-contiguous), the channel constants as f64
    // lanes; channels past `h` are zeros and never stored.
    let mut wt = [[0i32; 64]; 16];
    let (wp, _) = w.as_chunks::<2>();
    for (c, row) in wp.chunks_exact(d).take(h).enumerate() {
        for (col, b) in wt.iter_mut().zip(row) {
            if let Some(slot) = col.get_mut(c) {
                *slot = i32::from(i16::from_le_bytes(*b));
            }
        }
    }
    let mut cb = [[0f64; 64]; 4];
    let mut scale = [0f32; 64];
    for (c, ch) in chan.iter().take(h).enumerate() {
        let [b, r, rd, inv] = &mut cb;
        if let (Some(b), Some(r), Some(rd), Some(inv), Some(s)) = (
            b.get_mut(c),
            r.get_mut(c),
            rd.get_mut(c),
            inv.get_mut(c),
            scale.get_mut(c),
        ) {
            // All exact: |bias| < 2^36, reduced ≤ 2^15, round and 2^-shift powers of two.
            (*b, *r, *rd) = (ch.bias as f64, ch.reduced as f64, ch.round as f64);
            *inv = f64::from_bits((1023 - u64::from(ch.shift)) << 52);
            *s = ch.scale;
        }
    }
    let (lo32, hi32) = (_mm256_set1_pd(-2147483648.0), _mm256_set1_pd(2147483647.0));
    let (zero, top, zpv) = (
        _mm256_setzero_si256(),
        _mm256_set1_epi32(hi - zp),
        _mm256_set1_epi32(zp),
    );
    let quads = h.div_ceil(4);
    for (r, x) in staged.chunks_exact(d).take(n).enumerate() {
        let xf: [f64; 16] = core::array::from_fn(|i| x.get(i).map_or(0.0, |v| f64::from(*v)));
        let mut acc_q = [0f64; 64];
        let mut ys = [0i32; 64];
        for q in 0..quads {
            let at = |a: &[f64; 64]| a.get(4 * q..).and_then(|s| s.first_chunk::<4>()).copied();
            let (Some(b), Some(rd), Some(rn), Some(inv)) =
                (at(&cb[0]), at(&cb[1]), at(&cb[2]), at(&cb[3]))
            else {
                continue;
            };
            // acc = bias + Σ x·w: integers below 2^37, exact in any order.
            let mut acc = load_pd(&b);
            for (xi, col) in xf.iter().zip(&wt).take(d) {
                let Some(wq) = col.get(4 * q..).and_then(|s| s.first_chunk::<4>()) else {
                    continue;
                };
                acc = _mm256_add_pd(acc, _mm256_mul_pd(_mm256_set1_pd(*xi), load_i32x4_pd(wq)));
            }
            // floor((acc·reduced + round) / 2^shift), |acc·reduced + round| < 2^53: exact.
            let p = _mm256_add_pd(_mm256_mul_pd(acc, load_pd(&rd)), load_pd(&rn));
            let y = _mm256_floor_pd(_mm256_mul_pd(p, load_pd(&inv)));
            let y = _mm256_min_pd(_mm256_max_pd(y, lo32), hi32);
            let yi = _mm256_cvttpd_epi32(y);
            let acc_dst = acc_q
                .get_mut(4 * q..)
                .and_then(|s| s.first_chunk_mut::<4>());
            let y_dst = ys.get_mut(4 * q..).and_then(|s| s.first_chunk_mut::<4>());
            if let (Some(a), Some(yd)) = (acc_dst, y_dst) {
                // SAFETY: `a` is 4 writable f64 and `yd` 4 writable i32; no alignment needed.
                unsafe {
                    _mm256_storeu_pd(a.as_mut_ptr(), acc);
                    _mm_storeu_si128(yd.as_mut_ptr().cast(), yi);
                }
            }
        }
        // Codes, 8 channels a vector: min(max(y, 0), hi − zp) + zp.
        let row = codes.get_mut(r * h..(r + 1) * h).unwrap_or_default();
        let (rq, rt) = row.as_chunks_mut::<8>();
        let (yq, _) = ys.as_chunks::<8>();
        for (dst, y) in rq.iter_mut().zip(yq) {
            let v = _mm256_add_epi32(
                _mm256_min_epi32(_mm256_max_epi32(load_i32(y), zero), top),
                zpv,
            );
            let p = _mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(v, v));
            store_i16x8(dst, _mm256_castsi256_si128(p));
        }
        let done = 8 * rq.len();
        for (i, dst) in rt.iter_mut().enumerate() {
            let y = ys.get(done + i).copied().unwrap_or(0);
            *dst = (y.max(0).min(hi - zp) + zp) as i16;
        }
        // The f32 residual: (acc as f32)·scale, then max(·, 0) with NaN → 0.
        if let Some(rrow) = res.as_deref_mut().and_then(|rs| rs.get_mut(r)) {
            let rrow = rrow.get_mut(..h).unwrap_or_default();
            let (fq, ft) = rrow.as_chunks_mut::<8>();
            let (aq, _) = acc_q.as_chunks::<8>();
            let (sq, _) = scale.as_chunks::<8>();
            for ((dst, a), s) in fq.iter_mut().zip(aq).zip(sq) {
                let [a0, a1, a2, a3, a4, a5, a6, a7] = *a;
                let f = _mm256_set_m128(
                    _mm256_cvtpd_ps(load_pd(&[a4, a5, a6, a7])),
                    _mm256_cvtpd_ps(load_pd(&[a0, a1, a2, a3])),
                );
                let y = _mm256_mul_ps(f, load(s));
                store(
                    dst,
                    _mm256_and_ps(y, _mm256_cmp_ps::<_CMP_GE_OQ>(y, _mm256_setzero_ps())),
                );
            }
            let done = 8 * fq.len();
            for (i, dst) in ft.iter_mut().enumerate() {
                let a = acc_q.get(done + i).copied().unwrap_or(0.0);
                let y = a as f32 * scale.get(done + i).copied().unwrap_or(0.0);
                *dst = if y.is_nan() || y < 0.0 { 0.0 } else { y };
            }
        }
    }
}

#[target_feature(enable = "avx2,fma")]
fn requant_store8_avx2(
    acc: &[i32; 8],
    (m, half, sh): (i32, i32, i32),
    (zp, lo, hi): (i32, i32, i32),
    out: &mut [i16; 8],
) {
    let y = requant_right8_v(
        load_i32(acc),
        _mm256_set1_epi32(m),
        _mm256_set1_epi32(half),
        _mm256_set1_epi32(sh),
    );
    // As in `group_rows`: the clamp without the saturating add, then the exact pack.
    let y = _mm256_min_epi32(
        _mm256_max_epi32(y, _mm256_set1_epi32(lo - zp)),
        _mm256_set1_epi32(hi - zp),
    );
    let y = _mm256_add_epi32(y, _mm256_set1_epi32(zp));
    let p = _mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(y, y));
    store_i16x8(out, _mm256_castsi256_si128(p));
}

#[target_feature(enable = "avx2,fma")]
fn right_shift_lanes_avx2(pairs: &[i32; 16]) -> Option<[[i32; 8]; 3]> {
    let (a, b) = pairs.split_at(8);
    let (Ok(a), Ok(b)) = (<&[i32; 8]>::try_from(a), <&[i32; 8]>::try_from(b)) else {
        return None;
    };
    // Each half's multipliers to its low 128 bits, shifts to its high 128 bits.
    let idx = _mm256_setr_epi32(0, 2, 4, 6, 1, 3, 5, 7);
    let (a, b) = (
        _mm256_permutevar8x32_epi32(load_i32(a), idx),
        _mm256_permutevar8x32_epi32(load_i32(b), idx),
    );
    let m = _mm256_permute2x128_si256::<0x20>(a, b);
    let shift = _mm256_permute2x128_si256::<0x31>(a, b);
    let zero = _mm256_setzero_si256();
    let right = _mm256_max_epi32(
        _mm256_min_epi32(_mm256_sub_epi32(zero, shift), _mm256_set1_epi32(31)),
        zero,
    );
    let bad = _mm256_or_si256(
        _mm256_cmpeq_epi32(m, _mm256_set1_epi32(i32::MIN)),
        _mm256_cmpeq_epi32(right, zero),
    );
    if _mm256_movemask_epi8(bad) != 0 {
        return None;
    }
    let sh = _mm256_sub_epi32(right, _mm256_set1_epi32(1));
    let half = _mm256_sllv_epi32(_mm256_set1_epi32(1), sh);
    let mut out = [[0i32; 8]; 3];
    let [o0, o1, o2] = &mut out;
    store_i32(o0, m);
    store_i32(o1, half);
    store_i32(o2, sh);
    Some(out)
}

#[cfg(test)]
#[target_feature(enable = "avx2,fma")]
fn expf8_array(z: &mut [f32; 8]) {
    store(z, expf8(load(z)));
}

/// `libm::expf` (FreeBSD `e_expf.c`, libm 0.2) of 8 lanes: the same special cases, argument
/// reduction, rational approximation and `scalbnf`, each branch computed for every lane and
/// selected per lane, every operation the scalar code's (no FMA, the same order) — so the
/// same bits for every input, NaN included.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn expf8(x: __m256) -> __m256 {
    // libm's constants, by their bits.
    const LN2_HI: f32 = f32::from_bits(0x3f31_7200);
    const LN2_LO: f32 = f32::from_bits(0x35bf_be8e);
    const INV_LN2: f32 = f32::from_bits(0x3fb8_aa3b);
    const P1: f32 = f32::from_bits(0x3e2a_aa8f); // 0xaaaa8f.0p-26
    const P2: f32 = f32::from_bits(0xbb35_5215); // -0xb55215.0p-32
    let ps = |v: f32| _mm256_set1_ps(v);
    let ep = |v: u32| _mm256_set1_epi32(v as i32);
    let bits = _mm256_castps_si256(x);
    let hx = _mm256_and_si256(bits, ep(0x7fff_ffff));
    let neg = _mm256_srai_epi32::<31>(bits); // all ones where the sign is set
    let gt = |a: __m256i, b: u32| _mm256_cmpgt_epi32(a, ep(b));
    let ge = |a: __m256i, b: u32| _mm256_cmpgt_epi32(a, ep(b - 1));
    // Argument reduction: k = trunc(INV_LN2·x ± 0.5) beyond 1.5 ln2, ±1 beyond 0.5 ln2.
    let half = _mm256_blendv_ps(ps(0.5), ps(-0.5), _mm256_castsi256_ps(neg));
    let k_far = _mm256_cvttps_epi32(_mm256_add_ps(_mm256_mul_ps(ps(INV_LN2), x), half));
    let k_near = _mm256_or_si256(neg, ep(1)); // 1 − 2·sign: 1 or −1
    let k = _mm256_blendv_epi8(k_near, k_far, gt(hx, 0x3f85_1592));
    let reduce = gt(hx, 0x3eb1_7218);
    let k = _mm256_and_si256(k, reduce);
    let kf = _mm256_cvtepi32_ps(k);
    let hi_r = _mm256_sub_ps(x, _mm256_mul_ps(kf, ps(LN2_HI)));
    let lo_r = _mm256_mul_ps(kf, ps(LN2_LO));
    let reduce_f = _mm256_castsi256_ps(reduce);
    let hi = _mm256_blendv_ps(x, hi_r, reduce_f);
    let lo = _mm256_blendv_ps(_mm256_setzero_ps(), lo_r, reduce_f);
    let xr = _mm256_blendv_ps(x, _mm256_sub_ps(hi_r, lo_r), reduce_f);
    let xx = _mm256_mul_ps(xr, xr);
    let c = _mm256_sub_ps(
        xr,
        _mm256_mul_ps(xx, _mm256_add_ps(ps(P1), _mm256_mul_ps(xx, ps(P2)))),
    );
    let q = _mm256_div_ps(_mm256_mul_ps(xr, c), _mm256_sub_ps(ps(2.0), c));
    let y = _mm256_add_ps(ps(1.0), _mm256_add_ps(_mm256_sub_ps(q, lo), hi));
    // scalbnf(y, k): k > 127 pre-scales by 2^127, k < −126 by 2^−102 (k ≥ −150 here, so
    // once is enough), then one multiply by 2^k.
    let up = _mm256_cmpgt_epi32(k, ep(127));
    let down = _mm256_cmpgt_epi32(ep(-126i32 as u32), k);
    let y = _mm256_blendv_ps(
        y,
        _mm256_mul_ps(y, ps(f32::from_bits(0x7f00_0000))),
        _mm256_castsi256_ps(up),
    );
    let pre = f32::from_bits(0x0080_0000) * f32::from_bits(0x4b80_0000); // 2^-126 · 2^24
    let y = _mm256_blendv_ps(y, _mm256_mul_ps(y, ps(pre)), _mm256_castsi256_ps(down));
    let k = _mm256_sub_epi32(k, _mm256_and_si256(up, ep(127)));
    let k = _mm256_add_epi32(k, _mm256_and_si256(down, ep(102)));
    let scale = _mm256_castsi256_ps(_mm256_slli_epi32::<23>(_mm256_add_epi32(k, ep(127))));
    let normal = _mm256_mul_ps(y, scale);
    // |x| ≤ 2^-14: 1 + x.
    let tiny = _mm256_castsi256_ps(_mm256_cmpgt_epi32(ep(0x3900_0001), hx));
    let r = _mm256_blendv_ps(normal, _mm256_add_ps(ps(1.0), x), tiny);
    // Special cases, in the scalar code's order of precedence (last blend wins).
    let under = _mm256_castsi256_ps(_mm256_and_si256(neg, ge(hx, 0x42cf_f1b5)));
    let r = _mm256_blendv_ps(r, _mm256_setzero_ps(), under);
    let over = _mm256_castsi256_ps(_mm256_andnot_si256(neg, ge(hx, 0x42b1_7218)));
    let r = _mm256_blendv_ps(r, _mm256_mul_ps(x, ps(f32::from_bits(0x7f00_0000))), over);
    let nan = _mm256_castsi256_ps(gt(hx, 0x7f80_0000));
    _mm256_blendv_ps(r, x, nan)
}

#[target_feature(enable = "avx2,fma")]
fn softmax_q15_f32_avx2(
    z: &mut [f32; 64],
    (n, max): (usize, f32),
    mask: u64,
    one: f32,
    probs: &mut [i32; 64],
) {
    let n = n.min(64);
    let mv = _mm256_set1_ps(max);
    let (zq, _) = z.as_chunks_mut::<8>();
    for c in zq.iter_mut().take(n.div_ceil(8)) {
        store(c, expf8(_mm256_sub_ps(load(c), mv)));
    }
    let (zq, _) = z.as_chunks::<8>();
    let mut sum = 0f32;
    for j in MaskBits::new(mask) {
        sum += z.get(j).copied().unwrap_or(0.0);
    }
    // round_to_i32(e / sum · one) of 8 keys a vector (NaN → 0 and the ±2^16 clamp first,
    // as `quantize8`), stored for the keys of `mask` only.
    let (sv, ov) = (_mm256_set1_ps(sum), _mm256_set1_ps(one));
    let lim = _mm256_set1_ps(65536.0);
    let bit = _mm256_setr_epi32(1, 2, 4, 8, 16, 32, 64, 128);
    let (pq, _) = probs.as_chunks_mut::<8>();
    for (i, (c, p)) in zq.iter().zip(pq).enumerate().take(n.div_ceil(8)) {
        let m8 = (mask >> (8 * i)) as u8;
        if m8 == 0 {
            continue;
        }
        let v = _mm256_mul_ps(_mm256_div_ps(load(c), sv), ov);
        let v = _mm256_and_ps(v, _mm256_cmp_ps::<_CMP_ORD_Q>(v, v));
        let v = _mm256_min_ps(
            _mm256_max_ps(v, _mm256_sub_ps(_mm256_setzero_ps(), lim)),
            lim,
        );
        let t = _mm256_cvttps_epi32(v);
        let f = _mm256_sub_ps(v, _mm256_cvtepi32_ps(t));
        let r = _mm256_add_epi32(t, _mm256_cvttps_epi32(_mm256_add_ps(f, f)));
        let keep = _mm256_cmpeq_epi32(_mm256_and_si256(_mm256_set1_epi32(i32::from(m8)), bit), bit);
        store_i32(p, _mm256_blendv_epi8(load_i32(p), r, keep));
    }
}

/// The widest row [`Avx2Fma::layer_norm_rows_int`] takes (its stack row buffer, 1 KB).
const INT_NORM_MAX_H: usize = 256;

/// `isqrt_u32` (the floor of the square root) by `sqrtsd`: the correctly rounded root of an
/// integer below 2^52 never rounds up to the next integer (the gap below `(r + 1)²` is at
/// least `1/(2r + 2)`, far above half an ulp), so its truncation is the integer root.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn isqrt_sd(v: u32) -> u32 {
    _mm_cvtsd_f64(_mm_sqrt_pd(_mm_set_sd(f64::from(v)))) as u32
}

/// Steps 2–3 of [`crate::quant::intnorm::layer_norm_row`]: the portable statements
/// (`intnorm::row_multiplier`) with the integer square root taken by `sqrtsd`
/// (`sqrtsd_floor_is_isqrt` and `layer_norm_rows_int_is_bit_exact` hold the two roots and the
/// rows together): the row's `(m, sh, off)` from `Σ t` and `Σ t²`.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn int_norm_multiplier(
    p: &crate::quant::intnorm::NormQ,
    sum: i32,
    sq: u64,
    h: usize,
) -> (i32, u32, i32) {
    crate::quant::intnorm::row_multiplier(p, sum, sq, h, |v| isqrt_sd(v))
}

#[target_feature(enable = "avx2,fma")]
#[allow(clippy::too_many_arguments)]
fn layer_norm_rows_int_avx2(
    p: &crate::quant::intnorm::NormQ,
    (res, add): (&[i16], &[i16]),
    (gain, bias): (&[i32], &[i32]),
    o: crate::quant::intnorm::NormOut,
    out: &mut [i16],
    (rows, h): (usize, usize),
) {
    let (ar, aa) = (_mm256_set1_epi32(p.a_res), _mm256_set1_epi32(p.a_add));
    let (zr, za) = (_mm256_set1_epi32(p.z_res), _mm256_set1_epi32(p.z_add));
    let g = o.shift.clamp(0, 31) as u32;
    let rg = if g > 0 { 1i32 << (g - 1) } else { 0 };
    let (lo, hi, zp) = (
        _mm256_set1_epi32(o.lo - o.zero_point),
        _mm256_set1_epi32(o.hi - o.zero_point),
        _mm256_set1_epi32(o.zero_point),
    );
    let gcount = _mm_cvtsi32_si128(g as i32);
    let (gain, bias) = (
        gain.get(..h).unwrap_or_default(),
        bias.get(..h).unwrap_or_default(),
    );
    let (gq, gt) = gain.as_chunks::<8>();
    let (bq, bt) = bias.as_chunks::<8>();
    let mut tmp = [0i32; INT_NORM_MAX_H];
    for r in 0..rows {
        let rr = res.get(r * h..(r + 1) * h).unwrap_or_default();
        let mr = add.get(r * h..(r + 1) * h).unwrap_or_default();
        let t = tmp.get_mut(..h).unwrap_or_default();
        // 1. t at the common scale, Σ t (wrapping i32) and Σ t² (u64 of the wrapping u32
        //    squares): lane sums, exact in any order.
        let (rq, rt) = rr.as_chunks::<8>();
        let (mq, mt) = mr.as_chunks::<8>();
        let (tq, tt) = t.as_chunks_mut::<8>();
        let (mut sv, mut qv) = (_mm256_setzero_si256(), _mm256_setzero_si256());
        for ((tc, rc), mc) in tq.iter_mut().zip(rq).zip(mq) {
            let x = _mm256_add_epi32(
                _mm256_mullo_epi32(ar, _mm256_sub_epi32(load_i16x8_as_i32(rc), zr)),
                _mm256_mullo_epi32(aa, _mm256_sub_epi32(load_i16x8_as_i32(mc), za)),
            );
            let v = _mm256_srai_epi32::<14>(_mm256_add_epi32(x, _mm256_set1_epi32(1 << 13)));
            store_i32(tc, v);
            sv = _mm256_add_epi32(sv, v);
            let a = _mm256_abs_epi32(v);
            let a2 = _mm256_mullo_epi32(a, a);
            qv = _mm256_add_epi64(qv, _mm256_cvtepu32_epi64(_mm256_castsi256_si128(a2)));
            qv = _mm256_add_epi64(qv, _mm256_cvtepu32_epi64(_mm256_extracti128_si256::<1>(a2)));
        }
        let mut sl = [0i32; 8];
        store_i32(&mut sl, sv);
        let mut sum = sl.iter().fold(0i32, |a, b| a.wrapping_add(*b));
        let mut ql = [0i64; 4];
        // SAFETY: `ql` is 4 writable i64 (32 bytes); `storeu` has no alignment requirement.
        unsafe { _mm256_storeu_si256(ql.as_mut_ptr().cast(), qv) };
        let mut sq = ql.iter().fold(0u64, |a, b| a.wrapping_add(*b as u64));
        for ((tc, rc), mc) in tt.iter_mut().zip(rt).zip(mt) {
            let v = crate::quant::intnorm::common_scale(p, *rc, *mc);
            *tc = v;
            sum = sum.wrapping_add(v);
            let a = v.unsigned_abs();
            sq = sq.wrapping_add(u64::from(a.wrapping_mul(a)));
        }
        // 2–3. The row's multiplier (scalar, the portable statements).
        let (m, sh, off) = int_norm_multiplier(p, sum, sq, h);
        // 4. n (Q13), the affine, the clamp: min(max(y, lo − zp), hi − zp) + zp.
        let (mv, offv, shc) = (
            _mm256_set1_epi32(m),
            _mm256_set1_epi32(off),
            _mm_cvtsi32_si128(sh as i32),
        );
        let rgv = _mm256_set1_epi32(rg);
        let orow = out.get_mut(r * h..(r + 1) * h).unwrap_or_default();
        let (oq, ot) = orow.as_chunks_mut::<8>();
        for (((oc, tc), gc), bc) in oq.iter_mut().zip(tq.iter()).zip(gq).zip(bq) {
            let n = _mm256_sra_epi32(
                _mm256_sub_epi32(_mm256_mullo_epi32(load_i32(tc), mv), offv),
                shc,
            );
            let y = _mm256_add_epi32(
                _mm256_add_epi32(_mm256_mullo_epi32(n, load_i32(gc)), load_i32(bc)),
                rgv,
            );
            let y = _mm256_sra_epi32(y, gcount);
            let y = _mm256_add_epi32(_mm256_min_epi32(_mm256_max_epi32(y, lo), hi), zp);
            let pk = _mm256_permute4x64_epi64::<0b1000>(_mm256_packs_epi32(y, y));
            store_i16x8(oc, _mm256_castsi256_si128(pk));
        }
        for (((oc, tc), gi), bi) in ot.iter_mut().zip(tt.iter()).zip(gt).zip(bt) {
            let n = tc.wrapping_mul(m).wrapping_sub(off) >> sh;
            let y = n.wrapping_mul(*gi).wrapping_add(*bi).wrapping_add(rg) >> g;
            *oc = y.saturating_add(o.zero_point).max(o.lo).min(o.hi) as i16;
        }
    }
}

/// Loads 8 int32 lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn load_i32(a: &[i32; 8]) -> __m256i {
    // SAFETY: `a` is 8 readable i32 (32 bytes); `loadu` has no alignment requirement.
    unsafe { _mm256_loadu_si256(a.as_ptr().cast()) }
}

/// `p + 2³⁰ + (h − [p + 2³⁰ < 0])·2³¹` on 64-bit lanes.
#[inline]
#[target_feature(enable = "avx2,fma")]
fn round_step(p: __m256i, h: __m256i) -> __m256i {
    let p = _mm256_add_epi64(p, _mm256_set1_epi64x(1 << 30));
    let neg = _mm256_cmpgt_epi64(_mm256_setzero_si256(), p);
    let c = _mm256_add_epi64(h, neg);
    _mm256_add_epi64(p, _mm256_slli_epi64::<31>(c))
}

/// `Requant::apply_right` of 8 lanes (see `quant::kernels`): `p = acc·m + 2³⁰` in 64 bits,
/// `p += (half − [p < 0])·2³¹`, then the high word shifted right by `sh` — the same integer
/// operations, so the same bits.
#[target_feature(enable = "avx2,fma")]
fn requant_right8_avx2(acc: &[i32; 8], m: &[i32; 8], half: &[i32; 8], sh: &[i32; 8]) -> [i32; 8] {
    let y = requant_right8_v(load_i32(acc), load_i32(m), load_i32(half), load_i32(sh));
    let mut out = [0i32; 8];
    store_i32(&mut out, y);
    out
}

/// [`requant_right8_avx2`] on registers (`shv` the lanes' `right − 1`).
#[inline]
#[target_feature(enable = "avx2,fma")]
fn requant_right8_v(a: __m256i, mv: __m256i, hv: __m256i, shv: __m256i) -> __m256i {
    let low32 = _mm256_set1_epi64x(0xffff_ffff);
    // Even lanes (0, 2, 4, 6) as i64, then odd lanes shifted down.
    let pe = round_step(_mm256_mul_epi32(a, mv), _mm256_and_si256(hv, low32));
    let po = round_step(
        _mm256_mul_epi32(_mm256_srli_epi64::<32>(a), _mm256_srli_epi64::<32>(mv)),
        _mm256_srli_epi64::<32>(hv),
    );
    // The high words: even lanes shifted down, odd lanes already in place.
    let hi = _mm256_blend_epi32::<0b1010_1010>(_mm256_srli_epi64::<32>(pe), po);
    _mm256_srav_epi32(hi, shv)
}

#[cfg(test)]
mod tests {
    //! Every kernel against the portable one (the oracle) on random shapes with ragged tails.
    extern crate std;
    use std::vec::Vec;

    use proptest::prelude::*;

    use super::Avx2Fma;
    use crate::format::LeF32;
    use crate::kernels;

    /// `γ_k = k·ε / (1 − k·ε)`, `ε = 2⁻²⁴`: the worst-case relative error of a `k`-term sum.
    fn gamma(k: usize) -> f64 {
        let u = f64::from(f32::EPSILON) / 2.0;
        k as f64 * u / (1.0 - k as f64 * u)
    }

    fn bytes(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    /// `v`'s bytes after `shift` zero bytes: `LeF32::new(&buf[shift..])` is then misaligned
    /// when `shift % 4 != 0`.
    fn shifted(v: &[f32], shift: usize) -> Vec<u8> {
        let mut buf = std::vec![0u8; shift];
        buf.extend(bytes(v));
        buf
    }

    fn isa() -> Avx2Fma {
        Avx2Fma::detect().expect("these tests need an AVX2 + FMA CPU")
    }

    fn vals(n: usize) -> impl Strategy<Value = Vec<f32>> {
        proptest::collection::vec(-2.0f32..2.0, n)
    }

    fn ulps(a: f32, b: f32) -> u32 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 256 }))]

        /// `linear`: within `2·γ_(k+1)·(|b| + Σ|w·x|)` of the portable kernel (both
        /// algorithms' worst cases), for any `k` (tails of 1..7) and any output count; the
        /// same bits from aligned and misaligned weight bytes.
        #[test]
        fn linear_matches_portable(
            (k, n) in (1usize..80, 1usize..40),
            seed in vals(80 * 40 + 40 + 80),
            shift in 0usize..4,
        ) {
            let (x, rest) = seed.split_at(k);
            let (w, rest) = rest.split_at(n * k);
            let b = &rest[..n];
            let (wb, bb) = (shifted(w, 0), shifted(b, 0));
            let (wl, bl) = (LeF32::new(&wb).unwrap(), LeF32::new(&bb).unwrap());
            let mut portable = std::vec![0.0f32; n];
            kernels::linear_portable(x, wl, bl, &mut portable);
            let mut simd = std::vec![0.0f32; n];
            isa().linear(x, wl.as_bytes(), bl.as_bytes(), &mut simd);
            for o in 0..n {
                let mag: f64 = b[o].abs() as f64
                    + (0..k).map(|i| (w[o * k + i] * x[i]).abs() as f64).sum::<f64>();
                let tol = 2.0 * gamma(k + 1) * mag;
                let d = (simd[o] as f64 - portable[o] as f64).abs();
                prop_assert!(d <= tol, "o={o} simd={} portable={} tol={tol}", simd[o], portable[o]);
            }
            let (wmb, bmb) = (shifted(w, shift), shifted(b, shift));
            let (wm, bm) = (&wmb[shift..], &bmb[shift..]);
            let mut misaligned = std::vec![0.0f32; n];
            isa().linear(x, wm, bm, &mut misaligned);
            prop_assert_eq!(simd, misaligned);
        }

        /// `layer_norm`: the mean and variance sums differ in order only, so each output is
        /// within `1e-5 · (|g|·√n + |b|)` of the portable kernel's.
        #[test]
        fn layer_norm_matches_portable(n in 1usize..70, seed in vals(3 * 70)) {
            let (x, rest) = seed.split_at(n);
            let (g, rest) = rest.split_at(n);
            let b = &rest[..n];
            let (gb, bb) = (shifted(g, 1), shifted(b, 0));
            let (gl, bl) = (LeF32::new(&gb[1..]).unwrap(), LeF32::new(&bb).unwrap());
            let mut portable = x.to_vec();
            kernels::layer_norm_portable(&mut portable, gl, bl, kernels::LAYER_NORM_EPS);
            let mut simd = x.to_vec();
            isa().layer_norm(&mut simd, gl.as_bytes(), bl.as_bytes(), kernels::LAYER_NORM_EPS);
            for i in 0..n {
                let tol = 1e-5 * (g[i].abs() * (n as f32).sqrt() + b[i].abs());
                prop_assert!((simd[i] - portable[i]).abs() <= tol, "i={i} {} {}", simd[i], portable[i]);
            }
        }

        /// Attention weights of an 8-wide head over up to 64 keys (any mask, ragged key
        /// counts): blocked keys exactly 0, the same "any allowed" answer, each weight within
        /// `1e-5` of the portable kernel's (weights are in [0, 1]).
        #[test]
        fn softmax_weights_match_portable(
            n in 1usize..=64,
            allow in any::<u64>(),
            heads in 1usize..5,
            seed in vals(8 + 64 * 32),
            scale in 0.1f32..1.0,
        ) {
            let stride = 8 * heads;
            let (q, keys) = seed.split_at(8);
            let keys = &keys[..n * stride];
            for offset in (0..stride).step_by(8) {
                let mut portable = std::vec![0.5f32; n];
                let a = kernels::softmax_weights_portable(q, keys, stride, offset, allow, scale, &mut portable);
                let mut simd = std::vec![0.5f32; n];
                let b = isa().softmax_weights(q, keys, stride, offset, allow, scale, &mut simd);
                prop_assert_eq!(Some(a), b);
                for k in 0..n {
                    if portable[k] == 0.0 && !kernels::allows(allow, k) {
                        prop_assert_eq!(simd[k], 0.0);
                    }
                    prop_assert!((simd[k] - portable[k]).abs() <= 1e-5, "k={k} {} {}", simd[k], portable[k]);
                }
            }
        }

        /// The weighted sum of value rows: within `2·γ_n·Σ|w·v|` per output.
        #[test]
        fn weighted_sum_matches_portable(
            (n, width) in (1usize..40, 1usize..=64),
            seed in vals(40 + 40 * 64),
        ) {
            let (w, values) = seed.split_at(n);
            let w: Vec<f32> = w.iter().map(|v| if *v < -1.5 { 0.0 } else { v.abs() }).collect();
            let values = &values[..n * width];
            let mut portable = std::vec![0.0f32; width];
            kernels::weighted_sum_portable(&w, values, width, 0, &mut portable);
            let mut simd = std::vec![0.0f32; width];
            prop_assert!(isa().weighted_sum(&w, values, width, 0, &mut simd).is_some());
            for c in 0..width {
                let mag: f64 = (0..n).map(|k| (w[k] * values[k * width + c]).abs() as f64).sum();
                let tol = 2.0 * gamma(n) * mag;
                prop_assert!(((simd[c] - portable[c]).abs() as f64) <= tol);
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 128 }))]

        /// The int8 path's matrix kernel, end to end through `LinearQ::requant_i16` (AVX2
        /// `madd` accumulators here) against the portable tile walk + `rescale` + clamp: the
        /// same codes, bit for bit, for any row count (ragged 2-row tiles), any channel range
        /// (ragged 4-channel tiles) and `in_features` 16, 32, 48 or 64.
        #[test]
        fn int8_requant_is_bit_exact(
            (k16, n, rows) in (1usize..=4, 1usize..40, 1usize..20),
            x in proptest::collection::vec(any::<i16>(), 64 * 20),
            w in proptest::collection::vec(any::<i8>(), 64 * 40),
            bias in proptest::collection::vec(-1_000_000i32..1_000_000, 40),
            mult in proptest::collection::vec(1i32 << 30..i32::MAX, 40),
            shift in proptest::collection::vec(-20i32..2, 40),
            relu in any::<bool>(),
            c0 in 0usize..8,
        ) {
            use crate::quant::{I8s, LeI32s, LinearQ, OutCodes};
            let k = 16 * k16;
            let wb: Vec<u8> = w[..n * k].iter().map(|v| *v as u8).collect();
            let bb: Vec<u8> = bias[..n].iter().flat_map(|v| v.to_le_bytes()).collect();
            let rb: Vec<u8> = (0..n)
                .flat_map(|c| [mult[c], shift[c]])
                .flat_map(|v: i32| v.to_le_bytes())
                .collect();
            // 4-byte aligned i32 tensors, as in a validated model.
            let bw: Vec<u32> = bb.chunks(4).map(|c| u32::from_le_bytes(c.try_into().unwrap())).collect();
            let lin = LinearQ {
                in_features: k,
                out_features: n,
                weights: I8s(&wb),
                bias: LeI32s(bytemuck::cast_slice(&bw)),
                requant: LeI32s(&rb),
            };
            let input = &x[..rows * k];
            let c0 = c0.min(n - 1);
            let width = n - c0;
            let (zp, lo, hi) = if relu { (0, 0, 32767) } else { (3, -32768, 32767) };
            let mut simd = std::vec![0i16; rows * width];
            let mut out = OutCodes { buf: &mut simd, stride: width, zero_point: zp, lo, hi };
            lin.requant_i16(input, rows, c0..n, &mut out);
            let mut portable = std::vec![0i16; rows * width];
            lin.for_each_acc_i16(input, rows, c0..n, |r, c, acc| {
                let y = lin.rescale(acc, c).saturating_add(zp).max(lo).min(hi);
                portable[r * width + c - c0] = y as i16;
            });
            prop_assert_eq!(simd, portable);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 256 }))]

        /// The fused group kernel (every channel a plain right shift, any int16 clamp and zero
        /// point, `in_features` 16 to 96 — the fixed 2- and 4-block loops and the generic one)
        /// through `LinearQ::requant_i16` against the portable accumulators + `rescale` +
        /// clamp: the same codes, bit for bit, for ragged row and channel counts.
        #[test]
        fn int8_fused_group_is_bit_exact(
            (k16, n, rows) in (1usize..=6, 1usize..30, 1usize..20),
            x in proptest::collection::vec(any::<i16>(), 96 * 20),
            w in proptest::collection::vec(any::<i8>(), 96 * 30),
            bias in proptest::collection::vec(any::<i32>(), 30),
            mult in proptest::collection::vec(1i32 << 30..i32::MAX, 30),
            shift in proptest::collection::vec(-31i32..0, 30),
            (zp, lo, hi) in (-300i32..300, -32768i32..=32767, -32768i32..=32767),
            c0 in 0usize..12,
            pad in 0usize..3,
        ) {
            use crate::quant::{I8s, LeI32s, LinearQ, OutCodes};
            let k = 16 * k16;
            let (lo, hi) = (lo.min(hi), lo.max(hi));
            let wb: Vec<u8> = w[..n * k].iter().map(|v| *v as u8).collect();
            let bw: Vec<i32> = bias[..n].to_vec();
            let rb: Vec<u8> = (0..n)
                .flat_map(|c| [mult[c], shift[c]])
                .flat_map(|v: i32| v.to_le_bytes())
                .collect();
            let lin = LinearQ {
                in_features: k,
                out_features: n,
                weights: I8s(&wb),
                bias: LeI32s(bytemuck::cast_slice(&bw)),
                requant: LeI32s(&rb),
            };
            let input = &x[..rows * k];
            let c0 = c0.min(n - 1);
            let width = n - c0;
            // A row stride wider than the channel range (the in_proj's q/k/v buffers).
            let stride = width + pad;
            let mut simd = std::vec![7i16; rows * stride];
            let mut out = OutCodes { buf: &mut simd, stride, zero_point: zp, lo, hi };
            lin.requant_i16(input, rows, c0..n, &mut out);
            let mut portable = std::vec![7i16; rows * stride];
            lin.for_each_acc_i16(input, rows, c0..n, |r, c, acc| {
                let y = lin.rescale(acc, c).saturating_add(zp).max(lo).min(hi);
                portable[r * stride + c - c0] = y as i16;
            });
            prop_assert_eq!(simd, portable);
        }
    }

    /// The portable float-norm LayerNorm of `forward::layer_norm_rows` (its fast path's
    /// loop, verbatim): the oracle of [`Avx2Fma::layer_norm_rows_q`].
    #[allow(clippy::too_many_arguments)]
    fn layer_norm_rows_oracle<const H: usize>(
        res: &[[f32; H]],
        codes: &[i16],
        b: crate::quant::ActQuant,
        (g, bs): (&[f32], &[f32]),
        (res_out, out): (&mut [[f32; H]], &mut [i16]),
        a_out: crate::quant::ActQuant,
        (rows, h): (usize, usize),
    ) {
        let (scale, zp) = (b.scale, b.zero_point);
        let mut tmp = [0f32; H];
        for r in 0..rows {
            let mut mean = 0f32;
            for ((t, x), q) in tmp
                .iter_mut()
                .zip(&res[r][..h])
                .zip(&codes[r * h..(r + 1) * h])
            {
                *t = x + scale * (i32::from(*q) - zp) as f32;
                mean += *t;
            }
            mean /= h as f32;
            let mut var = 0f32;
            for t in tmp.iter().take(h) {
                let d = *t - mean;
                var += d * d;
            }
            var /= h as f32;
            let inv = 1.0 / libm::sqrtf(var + crate::quant::model::LN_EPS);
            for c in 0..h {
                let y = (tmp[c] - mean) * inv * g[c] + bs[c];
                res_out[r][c] = y;
                out[r * h + c] = a_out.quantize(y) as i16;
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 512 }))]

        /// The float-norm LayerNorm rows: the same f32 outputs and codes, bit for bit, for any
        /// row count (ragged 8-row blocks), any width up to 64 (ragged 8-lane tails), 16- and
        /// 8-bit output points, scales that saturate some codes, and special values (±0, a
        /// NaN or an infinity in the residual).
        #[test]
        fn layer_norm_rows_q_is_bit_exact(
            (rows, h) in (1usize..20, 1usize..=64),
            res in proptest::collection::vec(-8.0f32..8.0, 20 * 64),
            codes in proptest::collection::vec(any::<i16>(), 20 * 64),
            gb in proptest::collection::vec(-2.0f32..2.0, 128),
            (in_scale, in_zp) in (1e-6f32..1e-2, -200i32..200),
            (out_scale, out_zp, eight) in (1e-5f32..1.0, -128i32..128, any::<bool>()),
            special in (0usize..20 * 64, 0usize..5),
        ) {
            use crate::quant::{ActQuant, BITS_8, BITS_16};
            let mut resv: Vec<[f32; 64]> = res.chunks(64).map(|c| c.try_into().unwrap()).collect();
            let (si, sk) = special;
            resv[si / 64][si % 64] = [0.0, -0.0, f32::NAN, f32::INFINITY, 1e30][sk];
            let a_in = ActQuant { scale: in_scale, zero_point: in_zp, bits: BITS_16 };
            let a_out = if eight {
                ActQuant { scale: out_scale, zero_point: out_zp, bits: BITS_8 }
            } else {
                ActQuant { scale: out_scale, zero_point: 0, bits: BITS_16 }
            };
            let (g, b) = gb.split_at(64);
            let mut want = (std::vec![[9.0f32; 64]; 20], std::vec![5i16; rows * h]);
            layer_norm_rows_oracle(&resv, &codes, a_in, (&g[..h], &b[..h]), (&mut want.0, &mut want.1), a_out, (rows, h));
            let mut got = (std::vec![[9.0f32; 64]; 20], std::vec![5i16; rows * h]);
            let o = (a_out.scale, a_out.zero_point, a_out.qmin(), a_out.qmax());
            prop_assert!(isa().layer_norm_rows_q(
                &resv[..rows], (&codes[..rows * h], (in_scale, in_zp)), (&g[..h], &b[..h]),
                (&mut got.0[..rows], &mut got.1), o, (rows, h),
            ));
            let bits = |v: &[[f32; 64]]| -> Vec<u32> {
                v.iter().flat_map(|r| r.iter().map(|x| x.to_bits())).collect()
            };
            prop_assert_eq!(bits(&got.0[..rows]), bits(&want.0[..rows]));
            prop_assert_eq!(got.1, want.1);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 512 }))]

        /// `p·v` of 8 outputs against the portable loop of `forward::pv_accumulate` (keys in
        /// mask order, zero probabilities skipped, keys past the buffer skipped), and the
        /// 8-wide scores against `dot_i16_i64` (0 past the buffer): bit for bit, with full
        /// range codes (-32768 included) and any zero point.
        #[test]
        fn pv8_and_scores8_are_bit_exact(
            (keys, heads) in (1usize..=64, 1usize..5),
            mask in any::<u64>(),
            probs in proptest::collection::vec(prop_oneof![Just(0i32), 0i32..=32768], 64),
            codes in proptest::collection::vec(prop_oneof![Just(i16::MIN), any::<i16>()], 64 * 32),
            zp in -255i32..=255,
            q in proptest::array::uniform8(prop_oneof![Just(i16::MIN), any::<i16>()]),
            short in 0usize..12,
            acc0 in proptest::array::uniform8(any::<i32>()),
        ) {
            let h = 8 * heads;
            let v = &codes[..(keys * h).saturating_sub(short)];
            let probs: [i32; 64] = probs.try_into().unwrap();
            let mask = if keys == 64 { mask } else { mask & ((1u64 << keys) - 1) };
            for base in (0..h).step_by(8) {
                let mut want = acc0;
                for j in (0..64).filter(|j| mask >> j & 1 == 1) {
                    let p = probs[j];
                    if p == 0 {
                        continue;
                    }
                    let Some(vj) = v.get(j * h + base..j * h + base + 8) else {
                        continue;
                    };
                    for (a, x) in want.iter_mut().zip(vj) {
                        *a = a.wrapping_add(p.wrapping_mul(i32::from(*x) - zp));
                    }
                }
                let mut got = acc0;
                isa().pv8(&probs, mask, v, (h, base, zp), &mut got);
                prop_assert_eq!(got, want);

                let mut scores = [7i64; 64];
                isa().scores8(&q, v, (h, base), mask, &mut scores);
                for (j, got) in scores.iter().enumerate() {
                    let want = if mask >> j & 1 == 0 {
                        7
                    } else {
                        let kj = v.get(j * h + base..j * h + base + 8).unwrap_or(&[]);
                        crate::quant::kernels::dot_i16_i64(&q, kj)
                    };
                    prop_assert_eq!(*got, want, "j={}", j);
                }
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 512 }))]

        /// The embedding rows against the portable per-channel code of `forward` (int64
        /// `dot_i16_le_i64`, `Multiplier64::apply`, the clamp, `i64_to_f32`·scale and the
        /// ReLU): the same codes and the same f32 bits, for full-range int16 inputs and
        /// weights, biases up to 2^36, every shift, 16- and 8-bit output points.
        #[test]
        fn embed_rows_is_bit_exact(
            (n, d, h) in (1usize..12, 1usize..=16, 1usize..=64),
            x in proptest::collection::vec(prop_oneof![Just(i16::MIN), any::<i16>()], 12 * 16),
            w in proptest::collection::vec(prop_oneof![Just(i16::MIN), any::<i16>()], 64 * 16),
            bias in proptest::collection::vec(-(1i64 << 36) + 1..1i64 << 36, 64),
            mult in proptest::collection::vec(0i32..i32::MAX, 64),
            shift in proptest::collection::vec(crate::quant::fixed::MIN_SHIFT..=crate::quant::fixed::MAX_SHIFT_64, 64),
            scales in proptest::collection::vec(1e-9f32..1e-3, 64),
            (eight, zp) in (any::<bool>(), -128i32..=127),
        ) {
            use crate::quant::fixed::{Multiplier64, i64_to_f32};
            let (zp, hi) = if eight { (zp, 127) } else { (0, 32767) };
            let wb: Vec<u8> = w[..h * d].iter().flat_map(|v| v.to_le_bytes()).collect();
            let staged = &x[..n * d];
            let rqs: Vec<Multiplier64> = (0..h).map(|c| Multiplier64::new(mult[c], shift[c])).collect();
            let chan: Vec<super::EmbedChannel> = (0..h)
                .map(|c| {
                    let (reduced, shift, round) = rqs[c].parts();
                    super::EmbedChannel { bias: bias[c], reduced, shift, round, scale: scales[c] }
                })
                .collect();
            let mut want = (std::vec![3i16; n * h], std::vec![[2.0f32; 64]; n]);
            for c in 0..h {
                let wrow = &wb[2 * c * d..2 * (c + 1) * d];
                for r in 0..n {
                    let acc = crate::quant::kernels::dot_i16_le_i64(&staged[r * d..(r + 1) * d], wrow, bias[c]);
                    let y = rqs[c].apply(acc);
                    want.0[r * h + c] = y.saturating_add(zp).clamp(zp, hi) as i16;
                    let f = i64_to_f32(acc) * scales[c];
                    want.1[r][c] = if f.is_nan() || f < 0.0 { 0.0 } else { f };
                }
            }
            let mut got = (std::vec![3i16; n * h], std::vec![[2.0f32; 64]; n]);
            prop_assert!(isa().embed_rows((staged, n, d), &wb, &chan, (&mut got.0, h), Some(&mut got.1[..]), (zp, hi)));
            prop_assert_eq!(&got.0, &want.0);
            let bits = |v: &[[f32; 64]]| -> Vec<u32> { v.iter().flat_map(|r| r.map(f32::to_bits)).collect() };
            prop_assert_eq!(bits(&got.1), bits(&want.1));
        }
    }

    /// The vector right-shift lanes against `Requant::new`'s fields.
    #[test]
    fn right_shift_lanes_match_requant() {
        let mut rng = crate::rng::Rng::new(5);
        for i in 0..20_000u32 {
            // Mostly all-right-shift groups (the common case), sometimes one odd channel.
            let odd = (i % 3 == 0).then_some((rng.next_u64() % 8) as usize);
            let pairs: [i32; 16] = core::array::from_fn(|j| {
                let v = rng.next_u64() as i32;
                let c = j / 2;
                let pick = (rng.next_u64() % 6) as usize;
                match (j % 2, odd == Some(c)) {
                    (0, false) => v.wrapping_abs().max(0),
                    (0, true) => [i32::MIN, 0, v, i32::MAX, 1 << 30, -5][pick],
                    (_, false) => -1 - (v.rem_euclid(31)),
                    (_, true) => [i32::MIN, 0, 7, -31, -32, v][pick],
                }
            });
            let qs: Vec<crate::quant::kernels::Requant> = (0..8)
                .map(|c| crate::quant::kernels::Requant::new(pairs[2 * c], pairs[2 * c + 1]))
                .collect();
            let want: Option<Vec<(i32, i32, u32)>> = qs.iter().map(|q| q.right_shift()).collect();
            let got = isa().right_shift_lanes(&pairs);
            match (got, want) {
                (None, None) => {}
                (Some([m, h, s]), Some(w)) => {
                    for c in 0..8 {
                        assert_eq!(
                            (m[c], h[c], s[c]),
                            (w[c].0, w[c].1, w[c].2 as i32),
                            "{pairs:?}"
                        );
                    }
                }
                (g, w) => panic!("{pairs:?}: {g:?} vs {w:?}"),
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 1024 }))]

        /// The context store: `Requant::apply` + saturating zero point + clamp, bit for bit.
        #[test]
        fn requant_store8_is_bit_exact(
            acc in proptest::array::uniform8(any::<i32>()),
            mult in prop_oneof![Just(i32::MIN), Just(i32::MAX), 0i32..=i32::MAX],
            shift in -31i32..=31,
            (zp, a, b) in (-32768i32..=32767, -32768i32..=32767, -32768i32..=32767),
        ) {
            let (lo, hi) = (a.min(b), a.max(b));
            let q = crate::quant::kernels::Requant::new(mult, shift);
            let want: [i16; 8] = core::array::from_fn(|i| q.apply(acc[i]).saturating_add(zp).clamp(lo, hi) as i16);
            if let Some((m, half, sh)) = q.right_shift() {
                let mut got = [0i16; 8];
                prop_assert!(isa().requant_store8(&acc, (m, half, sh as i32), (zp, lo, hi), &mut got));
                prop_assert_eq!(got, want);
            }
        }
    }

    /// The lane-wise `libm::expf` against `libm::expf`, bit for bit: every 251st f32 bit
    /// pattern (all signs, exponents, NaNs and infinities), a dense sweep of the softmax's
    /// range `[-110, 1]`, and the branch boundaries of the scalar code.
    #[test]
    fn expf8_is_libm_bit_for_bit() {
        let isa = isa();
        let check = |xs: [f32; 8]| {
            let got = isa.expf8(xs);
            for (g, x) in got.iter().zip(xs) {
                let want = libm::expf(x);
                assert!(
                    g.to_bits() == want.to_bits() || (g.is_nan() && want.is_nan()),
                    "x={x:e} ({:#x}): {g:e} vs {want:e}",
                    x.to_bits()
                );
            }
        };
        let stride = if cfg!(miri) { 1 << 24 } else { 251 };
        let mut b = 0u64;
        while b < 1 << 32 {
            check(core::array::from_fn(|i| {
                f32::from_bits((b + i as u64 * stride) as u32)
            }));
            b += 8 * stride;
        }
        let steps = if cfg!(miri) { 1_000 } else { 4_000_000 };
        for i in (0..steps).step_by(8) {
            check(core::array::from_fn(|j| {
                -110.0 + 111.0 * (i + j) as f32 / steps as f32
            }));
        }
        for edge in [
            0x42aeac50u32,
            0x42b17218,
            0x42cff1b5,
            0x3eb17218,
            0x3f851592,
            0x39000000,
        ] {
            for d in -4i32..=4 {
                let h = edge.wrapping_add_signed(d);
                check(core::array::from_fn(|i| {
                    f32::from_bits(h | if i % 2 == 0 { 0 } else { 1 << 31 })
                }));
            }
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 512 }))]

        /// The float-norm softmax's exponentials, sum and Q15 probabilities against the
        /// portable loop of `forward::attention_probs`: the same probabilities, bit for bit.
        #[test]
        fn softmax_q15_f32_is_bit_exact(
            n in 1usize..=64,
            mask in any::<u64>(),
            z in proptest::collection::vec(-120.0f32..30.0, 64),
        ) {
            let mask = if n == 64 { mask } else { mask & ((1u64 << n) - 1) };
            prop_assume!(mask != 0);
            let z: [f32; 64] = z.try_into().unwrap();
            let max = (0..64).filter(|j| mask >> j & 1 == 1).map(|j| z[j]).fold(f32::NEG_INFINITY, f32::max);
            let mut want = [-1i32; 64];
            let mut zw = z;
            let mut sum = 0f32;
            for j in (0..64).filter(|j| mask >> j & 1 == 1) {
                zw[j] = libm::expf(zw[j] - max);
                sum += zw[j];
            }
            for j in (0..64).filter(|j| mask >> j & 1 == 1) {
                want[j] = crate::quant::fixed::round_to_i32(zw[j] / sum * 32768.0);
            }
            let mut got = [-1i32; 64];
            let mut zg = z;
            isa().softmax_q15_f32(&mut zg, (n, max), mask, 32768.0, &mut got);
            prop_assert_eq!(got, want);
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(if cfg!(miri) { 4 } else { 512 }))]

        /// The int-norm LayerNorm rows against `intnorm::layer_norm_row` (the portable code):
        /// the same codes, bit for bit, for any row count, widths 1..=96 (ragged 8-lane
        /// tails), `NormQ` parameters from `NormQ::new` over random scales, full-range codes,
        /// random per-channel `(G, B)`, shifts and output points.
        #[test]
        fn layer_norm_rows_int_is_bit_exact(
            (rows, h) in (1usize..12, 1usize..=96),
            res in proptest::collection::vec(prop_oneof![Just(i16::MIN), any::<i16>()], 12 * 96),
            add in proptest::collection::vec(prop_oneof![Just(i16::MAX), any::<i16>()], 12 * 96),
            (sr, sm, zr, zm) in (1e-4f32..1.0, 1e-4f32..1.0, -128i32..128, -128i32..128),
            gain in proptest::collection::vec(-(1i32 << 16)..1 << 16, 96),
            bias in proptest::collection::vec(-(1i32 << 24)..1 << 24, 96),
            (shift, zp, a, b) in (0i32..=31, -128i32..128, -32768i32..=32767, -32768i32..=32767),
            full in any::<bool>(),
        ) {
            use crate::quant::intnorm::{NormOut, NormQ, layer_norm_row};
            let Some(p) = NormQ::new((sr, zr, 32768), (sm, zm, 32768), h, 1e-5) else {
                return Ok(());
            };
            let o = if full {
                NormOut { zero_point: 0, lo: -32768, hi: 32767, shift }
            } else {
                NormOut { zero_point: zp, lo: a.min(b), hi: a.max(b), shift }
            };
            let (res, add) = (&res[..rows * h], &add[..rows * h]);
            let mut want = std::vec![5i16; rows * h];
            let mut tmp = std::vec![0i32; h];
            for r in 0..rows {
                let params = gain.iter().copied().zip(bias.iter().copied());
                let rr = (&res[r * h..(r + 1) * h], &add[r * h..(r + 1) * h]);
                layer_norm_row(&p, rr, params, o, &mut want[r * h..(r + 1) * h], &mut tmp);
            }
            let mut got = std::vec![5i16; rows * h];
            prop_assert!(isa().layer_norm_rows_int(&p, (res, add), (&gain[..h], &bias[..h]), o, &mut got, (rows, h)));
            prop_assert_eq!(got, want);
        }
    }

    /// The `sqrtsd` floor root of `int_norm_multiplier` against `isqrt_u32` on the
    /// range it is used on, `[2^28, 2^30)` (every 97th value, every perfect square and its
    /// neighbours), and on small values.
    #[test]
    fn sqrtsd_floor_is_isqrt() {
        let isa = isa();
        let f = |v: u32| isa.isqrt_sd(v);
        let step = if cfg!(miri) { 1 << 20 } else { 97 };
        for v in ((1u32 << 28)..(1 << 30)).step_by(step).chain(0..100_000) {
            assert_eq!(f(v), crate::quant::intnorm::isqrt_u32(v), "{v}");
        }
        for r in (1u32 << 14)..=(1 << 15) {
            for v in [r * r - 1, r * r, r * r + 1] {
                assert_eq!(f(v), crate::quant::intnorm::isqrt_u32(v), "{v}");
            }
        }
    }

    /// The polynomial `exp` against `libm::expf`: at most 2 ulp apart on `[-87, 88]` (a
    /// sweep of 10⁶ points), exactly 0 below `-87`.
    #[test]
    fn exp8_within_two_ulp_of_libm() {
        let isa = isa();
        let steps = if cfg!(miri) { 1_000 } else { 1_000_000 };
        let mut worst = 0;
        for i in (0..steps).step_by(8) {
            let x: [f32; 8] =
                core::array::from_fn(|j| -87.0 + 175.0 * (i + j) as f32 / steps as f32);
            for (e, x) in isa.exp8(x).iter().zip(x) {
                worst = worst.max(ulps(*e, libm::expf(x)));
            }
        }
        assert!(worst <= 2, "worst {worst} ulp");
        assert_eq!(
            isa.exp8([
                -87.5,
                -100.0,
                -1e30,
                f32::NEG_INFINITY,
                -88.0,
                -87.01,
                -90.0,
                -200.0
            ]),
            [0.0; 8]
        );
    }
}
