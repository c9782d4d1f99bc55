//! f32 slice kernels of the forward pass. Weights come as [`LeF32`] views over the weight
//! file (little-endian bytes, any alignment; read as native `&[f32]` when 4-byte aligned);
//! activations are plain `f32` slices.
//!
//! On x86-64 hosts with the `std` feature (or an AVX2 + FMA build), [`linear`],
//! [`layer_norm`], [`softmax_weights`] and [`weighted_sum`] run the AVX2 + FMA kernels of
//! [`crate::simd`] when the CPU has them; the `*_portable` functions are the portable code
//! every other target runs and the oracle the SIMD kernels are tested against.
//!
//! The kernels never panic: where lengths disagree they work on the common prefix (`zip`
//! semantics). [`crate::model::Model::from_bytes`] has checked every weight shape and
//! [`crate::policy::step`] every input length before they run, so in the forward pass lengths
//! always agree.

use crate::format::LeF32;

/// PyTorch's `LayerNorm` epsilon.
pub const LAYER_NORM_EPS: f32 = 1e-5;

/// Dot product of a weight row and `x`, four partial sums for instruction-level parallelism.
/// Reads the weights as a native `&[f32]` when they are aligned ([`LeF32::as_f32s`]), else
/// byte by byte; both paths compute the same sums in the same order, so the result is the
/// same bits either way.
#[inline]
pub fn dot(w: LeF32<'_>, x: &[f32]) -> f32 {
    match w.as_f32s() {
        Some(w) => dot_f32(w, x),
        None => dot_bytes(w.as_bytes(), x),
    }
}

/// [`dot`] over native f32 weights: `((a0 + a1) + (a2 + a3)) + tail`, where `a_j` sums the
/// products of lane `j` of every full chunk of four and `tail` the remaining products.
#[inline]
pub fn dot_f32(w: &[f32], x: &[f32]) -> f32 {
    let (wq, wt) = w.as_chunks::<4>();
    let (xq, xt) = x.as_chunks::<4>();
    let mut acc = [0.0f32; 4];
    for (wc, xc) in wq.iter().zip(xq) {
        for ((a, wv), xv) in acc.iter_mut().zip(wc).zip(xc) {
            *a += wv * xv;
        }
    }
    let mut tail = 0.0f32;
    for (wv, xv) in wt.iter().zip(xt) {
        tail += wv * xv;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// [`dot`] over little-endian weight bytes (any alignment).
fn dot_bytes(bytes: &[u8], x: &[f32]) -> f32 {
    let mut acc = [0.0f32; 4];
    let mut wq = bytes.chunks_exact(16);
    let mut xq = x.chunks_exact(4);
    for (wc, xc) in (&mut wq).zip(&mut xq) {
        for ((a, wb), xv) in acc.iter_mut().zip(wc.chunks_exact(4)).zip(xc) {
            *a += f32::from_le_bytes(wb.try_into().unwrap_or([0; 4])) * xv;
        }
    }
    let mut tail = 0.0f32;
    for (wb, xv) in wq.remainder().chunks_exact(4).zip(xq.remainder()) {
        tail += f32::from_le_bytes(wb.try_into().unwrap_or([0; 4])) * xv;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `out[o] = bias[o] + Σ_i w[o, i] · x[i]`: a PyTorch `Linear` on one row, with `w` row-major
/// `[out.len(), x.len()]` (PyTorch's `[out, in]`).
pub fn linear(x: &[f32], w: LeF32<'_>, bias: LeF32<'_>, out: &mut [f32]) {
    #[cfg(agtrl_avx2)]
    if let Some(isa) = crate::simd::x86::Avx2Fma::detect() {
        // Aligned or not, the same loads (so a misaligned model gives the same bits).
        isa.linear(x, w.as_bytes(), bias.as_bytes(), out);
        return;
    }
    linear_portable(x, w, bias, out);
}

/// [`linear`] in portable code: the same sums on every target (bit for bit).
pub fn linear_portable(x: &[f32], w: LeF32<'_>, bias: LeF32<'_>, out: &mut [f32]) {
    if let (Some(wf), Some(bf), false) = (w.as_f32s(), bias.as_f32s(), x.is_empty()) {
        #[cfg(target_arch = "arm")]
        for ((o, row), b) in out.iter_mut().zip(wf.chunks_exact(x.len())).zip(bf) {
            *o = b + dot_f32(row, x);
        }
        #[cfg(not(target_arch = "arm"))]
        linear_grouped(x, wf, bf, out);
        return;
    }
    for ((o, row), b) in out.iter_mut().zip(w.rows(x.len())).zip(bias.iter()) {
        *o = b + dot(row, x);
    }
}

/// Outputs per [`lane_sums`] call in [`linear_grouped`].
#[cfg(not(target_arch = "arm"))]
const GROUP: usize = 16;

/// [`linear`] over native f32 weights for SIMD targets: the lane sums of up to [`GROUP`]
/// outputs come from one out-of-line [`lane_sums`] call, then each output is reduced exactly as
/// [`dot_f32`] does (same operations in the same order, so the same bits).
///
/// Why not [`dot_f32`] per output, as on Arm: when LLVM sees the loop and the final
/// `(a0 + a1) + (a2 + a3)` in one function, its SLP vectoriser packs the accumulators as
/// `(a0, a2)` / `(a1, a3)` to suit the reduction and shuffles every product inside the loop
/// (x86-64 baseline: 10.5 instructions per 4 MACs, against 9 for a byte-at-a-time loop). With the
/// reduction out of sight the loop is two loads, `mulps`, `addps` per 4 MACs.
#[cfg(not(target_arch = "arm"))]
fn linear_grouped(x: &[f32], w: &[f32], bias: &[f32], out: &mut [f32]) {
    let k = x.len();
    let mut parts = [([0.0f32; 4], 0.0f32); GROUP];
    for ((o, wg), bg) in out
        .chunks_mut(GROUP)
        .zip(w.chunks(GROUP * k))
        .zip(bias.chunks(GROUP))
    {
        lane_sums(x, wg, &mut parts);
        for ((o, (a, tail)), b) in o.iter_mut().zip(parts.iter()).zip(bg) {
            *o = b + ((a[0] + a[1]) + (a[2] + a[3]) + tail);
        }
    }
}

/// For each row of `w` (`x.len()` columns; at most `parts.len()` rows): the four lane sums
/// and the tail sum of [`dot_f32`], unreduced. Out of line on purpose (see [`linear_grouped`]).
#[cfg(not(target_arch = "arm"))]
#[inline(never)]
fn lane_sums(x: &[f32], w: &[f32], parts: &mut [([f32; 4], f32)]) {
    let (xq, xt) = x.as_chunks::<4>();
    for (p, row) in parts.iter_mut().zip(w.chunks_exact(x.len().max(1))) {
        let (wq, wt) = row.as_chunks::<4>();
        let mut acc = [0.0f32; 4];
        for (wc, xc) in wq.iter().zip(xq) {
            for ((a, wv), xv) in acc.iter_mut().zip(wc).zip(xc) {
                *a += wv * xv;
            }
        }
        let mut tail = 0.0f32;
        for (wv, xv) in wt.iter().zip(xt) {
            tail += wv * xv;
        }
        *p = (acc, tail);
    }
}

/// `x = max(x, 0)` element-wise.
pub fn relu(x: &mut [f32]) {
    for v in x {
        // `v.max(0.0)` as libm's `fmaxf` computes it (NaN → 0, `-0.0` kept), without the call
        // (the M4's FPv4 has no VMAXNM).
        if v.is_nan() || *v < 0.0 {
            *v = 0.0;
        }
    }
}

/// `x += y` element-wise.
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

/// PyTorch `LayerNorm` over `x` in place: `(x - mean) / sqrt(var + eps) · gain + bias` with
/// the biased variance.
pub fn layer_norm(x: &mut [f32], gain: LeF32<'_>, bias: LeF32<'_>, eps: f32) {
    #[cfg(agtrl_avx2)]
    if let Some(isa) = crate::simd::x86::Avx2Fma::detect() {
        isa.layer_norm(x, gain.as_bytes(), bias.as_bytes(), eps);
        return;
    }
    layer_norm_portable(x, gain, bias, eps);
}

/// [`layer_norm`] in portable code.
pub fn layer_norm_portable(x: &mut [f32], gain: LeF32<'_>, bias: LeF32<'_>, eps: f32) {
    let n = x.len() as f32;
    if x.is_empty() {
        return;
    }
    let mean = x.iter().sum::<f32>() / n;
    let var = x.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / n;
    let inv = 1.0 / libm::sqrtf(var + eps);
    for ((v, g), b) in x.iter_mut().zip(gain.iter()).zip(bias.iter()) {
        *v = (*v - mean) * inv * g + b;
    }
}

/// `true` when bit `k` of `mask` is set (`false` for `k >= 64`).
#[inline]
pub fn allows(mask: u64, k: usize) -> bool {
    u32::try_from(k)
        .ok()
        .and_then(|k| mask.checked_shr(k))
        .is_some_and(|m| m & 1 == 1)
}

/// Row `k` of a row-major matrix with `stride` columns, columns `offset .. offset + width`
/// (empty when out of range).
#[inline]
pub fn row_window(m: &[f32], stride: usize, k: usize, offset: usize, width: usize) -> &[f32] {
    let start = k.saturating_mul(stride).saturating_add(offset);
    m.get(start..start.saturating_add(width)).unwrap_or(&[])
}

/// Masked scaled-dot-product attention weights of one query over the keys (Eq. 11):
/// `weights[k] = exp(s_k - max) / Σ exp(s_j - max)` with `s_k = scale · q·key_k` for each
/// `k < weights.len()` that `allow` permits, and exactly `0.0` for blocked keys. Key `k` is
/// `row_window(keys, stride, k, offset, q.len())`. Subtracting the max keeps `exp` finite.
/// Returns `false` (all weights 0) when `allow` permits no key.
pub fn softmax_weights(
    q: &[f32],
    keys: &[f32],
    stride: usize,
    offset: usize,
    allow: u64,
    scale: f32,
    weights: &mut [f32],
) -> bool {
    #[cfg(agtrl_avx2)]
    if let Some(isa) = crate::simd::x86::Avx2Fma::detect()
        && let Some(any) = isa.softmax_weights(q, keys, stride, offset, allow, scale, weights)
    {
        return any;
    }
    softmax_weights_portable(q, keys, stride, offset, allow, scale, weights)
}

/// [`softmax_weights`] in portable code (`libm::expf`).
pub fn softmax_weights_portable(
    q: &[f32],
    keys: &[f32],
    stride: usize,
    offset: usize,
    allow: u64,
    scale: f32,
    weights: &mut [f32],
) -> bool {
    let mut max = f32::NEG_INFINITY;
    for (k, w) in weights.iter_mut().enumerate() {
        if allows(allow, k) {
            let key = row_window(keys, stride, k, offset, q.len());
            let s = scale * q.iter().zip(key).map(|(a, b)| a * b).sum::<f32>();
            *w = s;
            // `f32::max` without the libm call on the M4 (no VMAXNM): the same value for every
            // non-NaN score; a NaN score leaves `max` alone in both.
            if s > max {
                max = s;
            }
        } else {
            *w = 0.0;
        }
    }
    if max == f32::NEG_INFINITY {
        weights.fill(0.0);
        return false;
    }
    let mut sum = 0.0f32;
    for (k, w) in weights.iter_mut().enumerate() {
        if allows(allow, k) {
            *w = libm::expf(*w - max);
            sum += *w;
        }
    }
    // sum >= 1 (the max term is exp(0) = 1), so the division is safe.
    let inv = 1.0 / sum;
    for (k, w) in weights.iter_mut().enumerate() {
        if allows(allow, k) {
            *w *= inv;
        }
    }
    true
}

/// "w/o Adaptive" weights: `1 / n` for each of the `n` allowed keys `k < weights.len()`,
/// exactly `0.0` for blocked keys. Returns `false` (all 0) when none is allowed.
pub fn uniform_weights(allow: u64, weights: &mut [f32]) -> bool {
    let n = (0..weights.len()).filter(|&k| allows(allow, k)).count();
    if n == 0 {
        weights.fill(0.0);
        return false;
    }
    let w = 1.0 / n as f32;
    for (k, out) in weights.iter_mut().enumerate() {
        *out = if allows(allow, k) { w } else { 0.0 };
    }
    true
}

/// `out = Σ_k weights[k] · value_k` with value `k` = `row_window(values, stride, k, offset,
/// out.len())`; zero-weight rows are skipped.
pub fn weighted_sum(
    weights: &[f32],
    values: &[f32],
    stride: usize,
    offset: usize,
    out: &mut [f32],
) {
    #[cfg(agtrl_avx2)]
    if let Some(isa) = crate::simd::x86::Avx2Fma::detect()
        && isa
            .weighted_sum(weights, values, stride, offset, out)
            .is_some()
    {
        return;
    }
    weighted_sum_portable(weights, values, stride, offset, out);
}

/// [`weighted_sum`] in portable code.
pub fn weighted_sum_portable(
    weights: &[f32],
    values: &[f32],
    stride: usize,
    offset: usize,
    out: &mut [f32],
) {
    out.fill(0.0);
    let width = out.len();
    for (k, &w) in weights.iter().enumerate() {
        if w != 0.0 {
            let v = row_window(values, stride, k, offset, width);
            for (o, x) in out.iter_mut().zip(v) {
                *o += w * x;
            }
        }
    }
}

/// Mean-aggregation message (paper Eq. 2 with mean instead of sum): `out = x_v + mean_{u ∈
/// N(v)} x_u` where `N(v)` = the rows `u < n_rows`, `u != v`, that `allow` permits (no mean
/// term when `N(v)` is empty). Row `u` is `row_window(rows, stride, u, 0, out.len())`.
pub fn self_plus_neighbour_mean(
    rows: &[f32],
    stride: usize,
    n_rows: usize,
    v: usize,
    allow: u64,
    out: &mut [f32],
) {
    let width = out.len();
    out.fill(0.0);
    let mut count = 0usize;
    for u in (0..n_rows).filter(|&u| u != v && allows(allow, u)) {
        add_assign(out, row_window(rows, stride, u, 0, width));
        count += 1;
    }
    if count > 0 {
        let inv = 1.0 / count as f32;
        for o in out.iter_mut() {
            *o *= inv;
        }
    }
    add_assign(out, row_window(rows, stride, v, 0, width));
}

/// Policy of Eq. 12: `probs = softmax(logits)` over the available actions (all when
/// `available` is `None`), exactly `0.0` for unavailable ones. Returns `false` (all 0) when no
/// action is available.
pub fn masked_softmax(logits: &[f32], available: Option<&[bool]>, probs: &mut [f32]) -> bool {
    let ok = |i: usize| available.is_none_or(|m| m.get(i).copied().unwrap_or(false));
    let mut max = f32::NEG_INFINITY;
    for (i, &l) in logits.iter().enumerate() {
        if ok(i) {
            max = max.max(l);
        }
    }
    if max == f32::NEG_INFINITY {
        probs.fill(0.0);
        return false;
    }
    let mut sum = 0.0f32;
    for (i, (p, &l)) in probs.iter_mut().zip(logits).enumerate() {
        *p = if ok(i) { libm::expf(l - max) } else { 0.0 };
        sum += *p;
    }
    let inv = 1.0 / sum;
    for p in probs.iter_mut() {
        *p *= inv;
    }
    true
}

/// Index of the largest logit among the available actions (lowest index on ties), `None`
/// when none is available.
pub fn masked_argmax(logits: &[f32], available: Option<&[bool]>) -> Option<usize> {
    let ok = |i: usize| available.is_none_or(|m| m.get(i).copied().unwrap_or(false));
    let mut best: Option<(usize, f32)> = None;
    for (i, &l) in logits.iter().enumerate() {
        if ok(i) && best.is_none_or(|(_, b)| l > b) {
            best = Some((i, l));
        }
    }
    best.map(|(i, _)| i)
}

/// Inverse-CDF sampling: the first action whose cumulative probability exceeds `u`, skipping
/// zero-probability actions; when rounding leaves `u` at or above the total, the last action
/// with positive probability. `None` when no probability is positive.
pub fn sample_index(probs: &[f32], u: f32) -> Option<usize> {
    let mut cum = 0.0f32;
    let mut last = None;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            cum += p;
            last = Some(i);
            if u < cum {
                return Some(i);
            }
        }
    }
    last
}
