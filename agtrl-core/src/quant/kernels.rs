//! int8 kernels over rows: per-tensor affine activations, per-output-channel symmetric weights,
//! int32 accumulation, requantization with an integer multiplier and shift.
//!
//! Weights and the per-channel integer parameters are read straight from the model bytes
//! ([`I8s`], [`LeI32s`], views of [`crate::le`]): no alignment is required of the buffer and nothing is copied, so a
//! model can stay in flash.
//!
//! # How the MACs run
//! Weights are `[out][in]` int8 and shared by every row, so [`LinearQ::for_each_acc`] computes
//! **2-row × 2-channel tiles**: each step of the inner loop loads one 32-bit word (four int8
//! values) of two input rows and of two weight rows and feeds all four pairings, so every
//! loaded word serves two dot products. On Armv7E-M (`cfg(agtrl_dsp)`) a word is split into
//! two int16 pairs with `SXTB16` / `SXTB16 ROR 8` and multiplied with `SMLAD`, two MACs per
//! instruction ([`super::dsp`]); elsewhere the same code runs the portable equivalents. The
//! int32 results are exactly the scalar `Σ x·w` (wrapping), in any order, so every target
//! agrees bit for bit. [`LinearQ::for_each_acc_i16`] does the same for int16 activations
//! (TFLite 16x8): two `LDR`s of activation pairs, one weight word, `SMLAD` ×2.

use core::ops::Range;

#[cfg(all(target_arch = "arm", agtrl_dsp))]
use super::dsp::{Clamp16, dot_row1_layer, dot_rows4_layer, dot_rows8_layer, requant_store_i16};
use super::dsp::{pack_hi, pack_lo, smlad, smlald, sxtb16, sxtb16_ror8};
use super::fixed::multiply_by_quantized_multiplier;
pub use crate::le::{I8s, LeI32s};

/// One quantized linear layer `y = W x + b` (PyTorch `nn.Linear` layout: `W` is
/// `[out_features, in_features]`, row-major).
///
/// * `weights`: int8, symmetric per output channel (`w_real[c][k] = w_scale[c] * w[c][k]`).
/// * `bias`: int32 per output channel, in units of `in_scale * w_scale[c]`, **with the input
///   zero point folded in**: `bias[c] = round(b[c] / (in_scale * w_scale[c])) - in_zp * Σ_k w[c][k]`,
///   so the kernel accumulates raw int8 products only.
/// * `requant`: `[out_features, 2]` int32 — per output channel the pair `(multiplier, shift)` of
///   `in_scale * w_scale[c] / out_scale` as a [`QuantizedMultiplier`](super::QuantizedMultiplier).
#[derive(Clone, Copy, Debug, Default)]
pub struct LinearQ<'a> {
    /// Input features per row.
    pub in_features: usize,
    /// Output features per row.
    pub out_features: usize,
    /// `[out_features, in_features]` int8.
    pub weights: I8s<'a>,
    /// `[out_features]` int32, zero point folded in.
    pub bias: LeI32s<'a>,
    /// `[out_features, 2]` interleaved `(multiplier, shift)` pairs.
    pub requant: LeI32s<'a>,
}

/// One weight word split into its even and odd int16 lanes (`SXTB16`, `SXTB16 ROR 8`).
#[derive(Clone, Copy)]
struct Split(u32, u32);

#[inline(always)]
fn split(w: &[u8; 4]) -> Split {
    let w = u32::from_le_bytes(*w);
    Split(sxtb16(w), sxtb16_ror8(w))
}

/// Four int8 products of an activation word with a split weight word, added to `acc`.
#[inline(always)]
fn mac4(x: Split, w: Split, acc: i32) -> i32 {
    smlad(x.1, w.1, smlad(x.0, w.0, acc))
}

/// The weight word as the natural-order int16 pairs `(w0, w1)`, `(w2, w3)` (for int16
/// activations, which come in natural order).
#[inline(always)]
fn split_natural(w: &[u8; 4]) -> Split {
    let Split(e, o) = split(w);
    Split(pack_lo(e, o), pack_hi(e, o))
}

/// Two int16 activations as one word (low lane first), the `LDR` of a `[i16; 2]`.
#[cfg(not(target_endian = "little"))]
#[inline(always)]
fn pair16(x: &[i16]) -> u32 {
    match x {
        [a, b, ..] => u32::from(*a as u16) | u32::from(*b as u16) << 16,
        [a] => u32::from(*a as u16),
        [] => 0,
    }
}

/// Scalar tail: `Σ x[i] w[i]` over the common prefix.
#[inline(always)]
fn tail_dot<X: Copy + Into<i32>>(x: &[X], w: &[u8], acc: i32) -> i32 {
    x.iter().zip(w).fold(acc, |a, (x, w)| {
        a.wrapping_add((*x).into() * i32::from(*w as i8))
    })
}

/// How one activation type feeds `SMLAD`: an activation chunk of four values and a weight word
/// become two matching pairs of int16 lanes.
trait Lanes: Copy + Into<i32> {
    /// The activation chunk as two lane pairs.
    fn x(c: &[Self; 4]) -> Split;
    /// The weight word as two lane pairs in the same order as [`Lanes::x`].
    fn w(c: &[u8; 4]) -> Split;
}

impl Lanes for i8 {
    /// Even lanes `(x0, x2)`, odd lanes `(x1, x3)`, like the weights.
    #[inline(always)]
    fn x(c: &[i8; 4]) -> Split {
        split(&c.map(|v| v as u8))
    }
    #[inline(always)]
    fn w(c: &[u8; 4]) -> Split {
        split(c)
    }
}

impl Lanes for i16 {
    /// Natural pairs `(x0, x1)`, `(x2, x3)`: two plain word loads; the weights are repacked.
    #[inline(always)]
    fn x(c: &[i16; 4]) -> Split {
        // Little endian: the eight bytes are the two words `(x0, x1)`, `(x2, x3)` as they
        // sit in memory, so each becomes one `LDR` (LLVM does not merge two `LDRH` itself).
        #[cfg(target_endian = "little")]
        {
            let [b0, b1, b2, b3, b4, b5, b6, b7]: [u8; 8] = bytemuck::cast(*c);
            Split(
                u32::from_le_bytes([b0, b1, b2, b3]),
                u32::from_le_bytes([b4, b5, b6, b7]),
            )
        }
        #[cfg(not(target_endian = "little"))]
        {
            let [a, b, d, e] = *c;
            Split(pair16(&[a, b]), pair16(&[d, e]))
        }
    }
    #[inline(always)]
    fn w(c: &[u8; 4]) -> Split {
        split_natural(c)
    }
}

/// The 4-element chunks of `v` (its first `k` values) and the scalar remainder.
#[inline(always)]
fn chunks<T>(v: &[T], k: usize) -> (&[[T; 4]], &[T]) {
    v.get(..k).unwrap_or(v).as_chunks::<4>()
}

/// A 2-row × 2-channel tile of dot products of length `k`, added to `acc`
/// (`[[r0·w0, r0·w1], [r1·w0, r1·w1]]`).
#[inline(always)]
fn tile22<T: Lanes>(x: [&[T]; 2], w: [&[u8]; 2], k: usize, acc: &mut [[i32; 2]; 2]) {
    let ((x0, x0t), (x1, x1t)) = (chunks(x[0], k), chunks(x[1], k));
    let ((w0, w0t), (w1, w1t)) = (chunks(w[0], k), chunks(w[1], k));
    let [[mut a00, mut a01], [mut a10, mut a11]] = *acc;
    for (((x0, x1), w0), w1) in x0.iter().zip(x1).zip(w0).zip(w1) {
        let (x0, x1, w0, w1) = (T::x(x0), T::x(x1), T::w(w0), T::w(w1));
        a00 = mac4(x0, w0, a00);
        a01 = mac4(x0, w1, a01);
        a10 = mac4(x1, w0, a10);
        a11 = mac4(x1, w1, a11);
    }
    *acc = [
        [tail_dot(x0t, w0t, a00), tail_dot(x0t, w1t, a01)],
        [tail_dot(x1t, w0t, a10), tail_dot(x1t, w1t, a11)],
    ];
}

/// A 1-row × 2-channel tile.
#[inline(always)]
fn tile12<T: Lanes>(x: [&[T]; 1], w: [&[u8]; 2], k: usize, acc: &mut [[i32; 2]; 1]) {
    let (x0, x0t) = chunks(x[0], k);
    let ((w0, w0t), (w1, w1t)) = (chunks(w[0], k), chunks(w[1], k));
    let [[mut a00, mut a01]] = *acc;
    for ((x0, w0), w1) in x0.iter().zip(w0).zip(w1) {
        let (x0, w0, w1) = (T::x(x0), T::w(w0), T::w(w1));
        a00 = mac4(x0, w0, a00);
        a01 = mac4(x0, w1, a01);
    }
    *acc = [[tail_dot(x0t, w0t, a00), tail_dot(x0t, w1t, a01)]];
}

/// A 2-row × 1-channel tile.
#[inline(always)]
fn tile21<T: Lanes>(x: [&[T]; 2], w: [&[u8]; 1], k: usize, acc: &mut [[i32; 1]; 2]) {
    let ((x0, x0t), (x1, x1t)) = (chunks(x[0], k), chunks(x[1], k));
    let (w0, w0t) = chunks(w[0], k);
    let [[mut a00], [mut a10]] = *acc;
    for ((x0, x1), w0) in x0.iter().zip(x1).zip(w0) {
        let (x0, x1, w0) = (T::x(x0), T::x(x1), T::w(w0));
        a00 = mac4(x0, w0, a00);
        a10 = mac4(x1, w0, a10);
    }
    *acc = [[tail_dot(x0t, w0t, a00)], [tail_dot(x1t, w0t, a10)]];
}

/// A 1-row × 1-channel dot product.
#[inline(always)]
fn tile11<T: Lanes>(x: [&[T]; 1], w: [&[u8]; 1], k: usize, acc: &mut [[i32; 1]; 1]) {
    let (x0, x0t) = chunks(x[0], k);
    let (w0, w0t) = chunks(w[0], k);
    let mut a = acc[0][0];
    for (x0, w0) in x0.iter().zip(w0) {
        a = mac4(T::x(x0), T::w(w0), a);
    }
    acc[0][0] = tail_dot(x0t, w0t, a);
}

/// `Σ a[i]·b[i]` over the common prefix of two int16 rows, exact in 64 bits: pairs through
/// `SMLALD` (two products per instruction on Armv7E-M), an odd last element scalar. The
/// attention scores `q·k` of 16-bit points.
#[inline]
pub fn dot_i16_i64(a: &[i16], b: &[i16]) -> i64 {
    let n = a.len().min(b.len());
    let (ap, at) = a.get(..n).unwrap_or(&[]).as_chunks::<2>();
    let (bp, bt) = b.get(..n).unwrap_or(&[]).as_chunks::<2>();
    let pair = |p: &[i16; 2]| u32::from(p[0] as u16) | u32::from(p[1] as u16) << 16;
    let acc = ap
        .iter()
        .zip(bp)
        .fold(0i64, |acc, (x, y)| smlald(pair(x), pair(y), acc));
    at.iter()
        .zip(bt)
        .fold(acc, |acc, (x, y)| acc + i64::from(*x) * i64::from(*y))
}

/// `acc + Σ x[i]·w[i]` with `w` little-endian int16 bytes (the embedding's weight row), exact
/// in 64 bits: pairs of products through `SMLALD` (a weight word is already a natural int16
/// pair), an odd last element scalar.
#[inline]
pub fn dot_i16_le_i64(x: &[i16], w: &[u8], acc: i64) -> i64 {
    let n = x.len().min(w.len() / 2);
    let (xp, xt) = x.get(..n).unwrap_or(&[]).as_chunks::<2>();
    let (wp, wt) = w.get(..2 * n).unwrap_or(&[]).as_chunks::<4>();
    let pair = |p: &[i16; 2]| u32::from(p[0] as u16) | u32::from(p[1] as u16) << 16;
    let acc = xp.iter().zip(wp).fold(acc, |acc, (x, w)| {
        smlald(pair(x), u32::from_le_bytes(*w), acc)
    });
    let (wt, _) = wt.as_chunks::<2>();
    xt.iter().zip(wt).fold(acc, |acc, (x, w)| {
        acc + i64::from(*x) * i64::from(i16::from_le_bytes(*w))
    })
}

/// One output channel's `(multiplier, shift)` prepared once per kernel call, so that the rows
/// of that channel pay only the arithmetic: the same result as
/// [`multiply_by_quantized_multiplier`] for every input, computed with one 64-bit multiply-add
/// and one shift instead of two roundings.
///
/// With `x = acc << left` and `p = x·m + 2^30`, TFLite's doubling high multiply is exactly
/// `t = floor(p / 2^31)` (its nudge and truncation toward zero come to this floor) and its
/// rounding right shift by `r >= 1` is `RDP(t, r) = floor((t + 2^(r-1) - [t < 0]) / 2^r)`, so
/// the two roundings fold into one floor division:
/// `floor((p + (2^(r-1) - [p < 0])·2^31) / 2^(31+r))` (`[t < 0] = [p < 0]`). For `r = 0` the
/// result is `t`. The one input where `t` does not fit an `i32` (`x = m = i32::MIN`, which
/// TFLite saturates) is never produced by a validated model; `m = i32::MIN` takes the reference
/// function.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Requant {
    multiplier: i32,
    shift: i32,
    left: u32,
    right: u32,
    /// `2^(right-1)` (`0` when `right = 0`).
    half: i32,
}

impl Requant {
    #[inline(always)]
    pub(crate) fn new(multiplier: i32, shift: i32) -> Self {
        let left = shift.clamp(0, 31) as u32;
        let right = if shift < 0 { shift.wrapping_neg() } else { 0 }.clamp(0, 31) as u32;
        Self {
            multiplier,
            shift,
            left,
            right,
            half: if right > 0 { 1 << (right - 1) } else { 0 },
        }
    }

    /// The reference double rounding.
    #[inline(always)]
    fn apply_reference(self, acc: i32) -> i32 {
        multiply_by_quantized_multiplier(acc, self.multiplier, self.shift)
    }

    /// `right = 0` (multiplier not `i32::MIN`).
    #[inline(always)]
    fn apply_left(self, acc: i32) -> i32 {
        let x = acc.wrapping_shl(self.left);
        ((i64::from(x) * i64::from(self.multiplier) + (1i64 << 30)) >> 31) as i32
    }

    /// `right >= 1` (then `left = 0`; multiplier not `i32::MIN`).
    #[inline(always)]
    fn apply_right(self, acc: i32) -> i32 {
        // p = x·m + 2^30 (one SMLAL), then + (2^(r-1) - [p < 0])·2^31; the quotient by
        // 2^(31+r) is the high word shifted by r - 1.
        let p = i64::from(acc) * i64::from(self.multiplier) + (1i64 << 30);
        let c = self.half + (p >> 63) as i32;
        let p = p + (i64::from(c) << 31);
        ((p >> 32) as i32) >> (self.right - 1)
    }

    /// `(multiplier, 2^(right-1), right - 1)` when this is a plain right shift (the form the
    /// `asm!` store loop takes, [`super::dsp::requant_store_i16`], and the AVX2 lanes);
    /// `None` otherwise.
    #[cfg(any(all(target_arch = "arm", agtrl_dsp), agtrl_avx2))]
    #[inline(always)]
    pub(crate) fn right_shift(self) -> Option<(i32, i32, u32)> {
        (self.multiplier != i32::MIN && self.right > 0).then_some((
            self.multiplier,
            self.half,
            self.right - 1,
        ))
    }

    /// Exactly `multiply_by_quantized_multiplier(acc, multiplier, shift)`.
    #[inline(always)]
    pub(crate) fn apply(self, acc: i32) -> i32 {
        if self.multiplier == i32::MIN {
            self.apply_reference(acc)
        } else if self.right == 0 {
            self.apply_left(acc)
        } else {
            self.apply_right(acc)
        }
    }
}

/// Where a requantizing kernel call writes: output channel `c` of row `r` goes to
/// `buf[r * stride + (c - channels.start)]` as `clamp(y + zero_point, lo, hi)`.
#[derive(Debug)]
pub struct OutCodes<'b> {
    /// Destination codes.
    pub buf: &'b mut [i16],
    /// Row stride of `buf`.
    pub stride: usize,
    /// Added to every requantized value (the activation point's zero point).
    pub zero_point: i32,
    /// Lower clamp (the point's smallest code, or its zero point for a fused ReLU).
    pub lo: i32,
    /// Upper clamp (the point's largest code).
    pub hi: i32,
}

impl OutCodes<'_> {
    #[inline(always)]
    fn put(&mut self, r: usize, col: usize, y: i32) {
        let v = y.saturating_add(self.zero_point).max(self.lo).min(self.hi) as i16;
        if let Some(slot) = self.buf.get_mut(r * self.stride + col) {
            *slot = v;
        }
    }
}

/// Four rows × one channel over whole chunks of four (the fast path of
/// [`LinearQ::requant_i16`]): each weight word is split once and feeds four rows; four
/// accumulators, five pointers and the split pair fit the M4's registers without spilling.
#[inline(always)]
fn tile41_chunks(x: [&[[i16; 4]]; 4], w: &[[u8; 4]], acc: [i32; 4]) -> [i32; 4] {
    let [mut a0, mut a1, mut a2, mut a3] = acc;
    let [x0, x1, x2, x3] = x;
    for ((((x0, x1), x2), x3), w) in x0.iter().zip(x1).zip(x2).zip(x3).zip(w) {
        let w = <i16 as Lanes>::w(w);
        a0 = mac4(<i16 as Lanes>::x(x0), w, a0);
        a1 = mac4(<i16 as Lanes>::x(x1), w, a1);
        a2 = mac4(<i16 as Lanes>::x(x2), w, a2);
        a3 = mac4(<i16 as Lanes>::x(x3), w, a3);
    }
    [a0, a1, a2, a3]
}

/// Four rows × one channel, `K4` chunks of four per row known at compile time: the row
/// offsets become immediates, so one activation pointer serves all four rows.
#[inline(always)]
fn tile41_fixed<const K4: usize>(x: [&[[i16; 4]; K4]; 4], w: &[[u8; 4]; K4], b: i32) -> [i32; 4] {
    let [x0, x1, x2, x3] = x;
    let mut a = [b; 4];
    for ((((x0, x1), x2), x3), w) in x0.iter().zip(x1).zip(x2).zip(x3).zip(w) {
        let w = <i16 as Lanes>::w(w);
        a[0] = mac4(<i16 as Lanes>::x(x0), w, a[0]);
        a[1] = mac4(<i16 as Lanes>::x(x1), w, a[1]);
        a[2] = mac4(<i16 as Lanes>::x(x2), w, a[2]);
        a[3] = mac4(<i16 as Lanes>::x(x3), w, a[3]);
    }
    a
}

/// Rows of one channel accumulated before they are requantized and stored together.
const BLOCK: usize = 16;

/// The accumulators `bias + Σ x·w` of the rows of `blk` (at most [`BLOCK`]) for one channel
/// into `acc[..blk.len()]`: 4-row tiles, then single rows.
#[inline(always)]
fn block_accs<const K4: usize>(
    blk: &[[[i16; 4]; K4]],
    w: &[[u8; 4]; K4],
    b: i32,
    acc: &mut [i32; BLOCK],
) {
    let mut quads = blk.chunks_exact(4);
    for (quad, a) in (&mut quads).zip(acc.as_chunks_mut::<4>().0) {
        if let [x0, x1, x2, x3] = quad {
            *a = tile41_fixed([x0, x1, x2, x3], w, b);
        }
    }
    let done = blk.len() - quads.remainder().len();
    for (x, a) in quads.remainder().iter().zip(acc.iter_mut().skip(done)) {
        *a = tile11_chunks(x, w, b);
    }
}

/// The `asm!` store's clamp for `out`'s point: 16 bits, zero point 0, full range or ReLU.
#[cfg(all(target_arch = "arm", agtrl_dsp))]
#[inline(always)]
fn clamp16((zp, lo, hi): (i32, i32, i32)) -> Option<Clamp16> {
    match (zp, lo, hi) {
        (0, -32768, 32767) => Some(Clamp16::Full),
        (0, 0, 32767) => Some(Clamp16::Relu),
        _ => None,
    }
}

/// Requantizes and stores the accumulators of rows `r0..r0 + acc.len()` of one output column:
/// the channel's requantization kind and the clamp are chosen once, outside the row loop.
#[inline(always)]
fn store_column(acc: &[i32], q: Requant, out: &mut OutCodes<'_>, r0: usize, col: usize) {
    let stride = out.stride.max(1);
    let (zp, lo, hi) = (out.zero_point, out.lo, out.hi);
    let Some(buf) = out.buf.get_mut(r0 * stride + col..) else {
        return;
    };
    // Armv7E-M: the common case — a right shift into a 16-bit point with zero point 0 — as
    // one `asm!` loop (the portable path below is what every other target runs).
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    {
        if let (Some(clamp), true, true) =
            (clamp16((zp, lo, hi)), q.multiplier != i32::MIN, q.right > 0)
        {
            let rq = (q.multiplier, q.half, q.right - 1);
            requant_store_i16(acc, rq, clamp, buf, stride);
            return;
        }
    }
    let slots = buf.iter_mut().step_by(stride);
    #[inline(always)]
    fn run<'s>(
        acc: &[i32],
        slots: impl Iterator<Item = &'s mut i16>,
        rescale: impl Fn(i32) -> i32,
        clamp: impl Fn(i32) -> i32,
    ) {
        for (slot, a) in slots.zip(acc) {
            *slot = clamp(rescale(*a)) as i16;
        }
    }
    #[inline(always)]
    fn with_clamp<'s>(
        acc: &[i32],
        slots: impl Iterator<Item = &'s mut i16>,
        rescale: impl Fn(i32) -> i32,
        (zp, lo, hi): (i32, i32, i32),
    ) {
        // The common 16-bit points (zero point 0): SSAT / USAT on the M4.
        if zp == 0 && lo == -32768 && hi == 32767 {
            run(acc, slots, rescale, |y| y.clamp(-32768, 32767));
        } else if zp == 0 && lo == 0 && hi == 32767 {
            run(acc, slots, rescale, |y| y.clamp(0, 32767));
        } else {
            run(acc, slots, rescale, |y| {
                y.saturating_add(zp).max(lo).min(hi)
            });
        }
    }
    let cl = (zp, lo, hi);
    if q.multiplier == i32::MIN {
        with_clamp(acc, slots, |a| q.apply_reference(a), cl);
    } else if q.right == 0 {
        with_clamp(acc, slots, |a| q.apply_left(a), cl);
    } else {
        with_clamp(acc, slots, |a| q.apply_right(a), cl);
    }
}

/// One row × one channel over whole chunks.
#[inline(always)]
fn tile11_chunks(x: &[[i16; 4]], w: &[[u8; 4]], acc: i32) -> i32 {
    x.iter().zip(w).fold(acc, |a, (x, w)| {
        mac4(<i16 as Lanes>::x(x), <i16 as Lanes>::w(w), a)
    })
}

impl LinearQ<'_> {
    /// `rows` int16 input rows (`rows × in_features`, row-major) through channels `channels` of
    /// this layer, requantized (per-channel multiplier and shift, the point's zero point, the
    /// clamp) straight into `out`: for every `(r, c)` the code
    /// `clamp(rescale(acc(r, c), c) + zero_point, lo, hi)` that [`LinearQ::for_each_acc_i16`]
    /// followed by [`LinearQ::rescale`] gives, bit for bit.
    ///
    /// When `in_features` is a multiple of 4 and every tensor is long enough (always, on a
    /// validated model) the work runs channel by channel as 4-row tiles over whole words, with
    /// each channel's bias and requantization read once per call instead of once per output;
    /// otherwise (and always with the crate's `small` feature, which keeps one copy of the
    /// loops for code size) it runs the general tile walk. Processes
    /// `min(rows, input.len() / in_features)` rows; outputs that fall outside `out.buf` are
    /// dropped.
    pub fn requant_i16(
        &self,
        input: &[i16],
        rows: usize,
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
    ) {
        let k = self.in_features;
        let end = channels.end.min(self.out_features);
        let c0 = channels.start;
        let rows = rows.min(input.len().checked_div(k).unwrap_or(0));
        let k4 = k / 4;
        let fast = k > 0
            && k.is_multiple_of(4)
            && self.weights.len() >= end * k
            && self.bias.len() >= end
            && self.requant.len() >= 2 * end;
        let (xs, _) = input.get(..rows * k).unwrap_or(&[]).as_chunks::<4>();
        let (ws, _) = self
            .weights
            .0
            .get(..end * k)
            .unwrap_or(&[])
            .as_chunks::<4>();
        #[cfg(agtrl_avx2)]
        if fast && c0 < end && k.is_multiple_of(16) && self.requant_avx2(input, rows, c0..end, out)
        {
            return;
        }
        // The `small` feature (code size first) takes the general tile walk for every layer:
        // one copy of the loops instead of one per input width.
        if !fast || c0 >= end || cfg!(feature = "small") {
            let (lin, c0) = (*self, c0);
            self.tiles(input, rows, channels, |r, c, acc| {
                out.put(r, c - c0, lin.rescale(acc, c));
            });
            return;
        }
        match k4 {
            8 => self.requant_fixed::<8>(xs, ws, c0..end, out),
            16 => self.requant_fixed::<16>(xs, ws, c0..end, out),
            _ => self.requant_any(xs, ws, k4, c0..end, out),
        }
    }

    /// x86-64 with AVX2: [`LinearQ::requant_i16`] for `in_features = 16·k16` with the
    /// accumulators of [`crate::simd`]'s `madd` kernel (exact integer sums, so the same values
    /// as the portable tiles), each requantized by the same [`Requant::apply`] and stored by
    /// the same clamp. `false` (nothing written) without the CPU features or with a
    /// misaligned bias tensor.
    #[cfg(agtrl_avx2)]
    fn requant_avx2(
        &self,
        input: &[i16],
        rows: usize,
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
    ) -> bool {
        /// Channels per accumulator block.
        const GROUP: usize = 8;
        /// Rows per accumulator block.
        const ROWS: usize = 64;
        let Some(isa) = crate::simd::x86::Avx2Fma::detect() else {
            return false;
        };
        let Some(bias) = self.bias.as_i32s() else {
            return false;
        };
        let k16 = self.in_features / 16;
        let (xs, _) = input.as_chunks::<16>();
        let (ws, _) = self.weights.0.as_chunks::<16>();
        let xs = xs.get(..rows * k16).unwrap_or(&[]);
        let c0 = channels.start;
        let mut g = channels.start;
        while g < channels.end {
            let ge = (g + GROUP).min(channels.end);
            let (Some(w), Some(b)) = (ws.get(g * k16..ge * k16), bias.get(g..ge)) else {
                return false;
            };
            let nc = ge - g;
            // Each channel's requantization lanes for the vector form (used when every channel
            // of the group is a plain right shift); the full `Requant`s only where one is not.
            let (mut m, mut half, mut sh) = ([0i32; GROUP], [1i32; GROUP], [0i32; GROUP]);
            let mut lanes = true;
            // A whole group of aligned pairs: the lanes in one vector pass.
            let pairs = self
                .requant
                .as_i32s()
                .and_then(|p| p.get(2 * g..)?.first_chunk::<16>());
            let vector = pairs
                .filter(|_| nc == GROUP)
                .map(|p| isa.right_shift_lanes(p));
            if let Some(v) = vector {
                match v {
                    Some([vm, vh, vs]) => (m, half, sh) = (vm, vh, vs),
                    None => lanes = false,
                }
            }
            let scalar = if vector.is_some() { 0 } else { nc };
            for (j, ((m, h), s)) in m
                .iter_mut()
                .zip(&mut half)
                .zip(&mut sh)
                .enumerate()
                .take(scalar)
            {
                let c = g + j;
                match Requant::new(self.requant.get(2 * c), self.requant.get(2 * c + 1))
                    .right_shift()
                {
                    Some((mj, hj, sj)) => (*m, *h, *s) = (mj, hj, sj as i32),
                    None => lanes = false,
                }
            }
            // Plain right shifts (every channel of a validated default export): the fused
            // kernel — accumulators, requantization, clamp and store in registers.
            let mut bias8 = [0i32; GROUP];
            for (d, s) in bias8.iter_mut().zip(b) {
                *d = *s;
            }
            let clamp = (out.zero_point, out.lo, out.hi);
            let dst = (
                out.buf.get_mut(g - c0..).unwrap_or_default(),
                out.stride,
                nc,
            );
            if lanes && isa.requant_group_i16(xs, k16, w, &bias8, (&m, &half, &sh), clamp, dst) {
                g = ge;
                continue;
            }
            // Else: accumulators in blocks of rows, each code requantized on its own.
            let mut q = [Requant::new(0, 0); GROUP];
            for (j, qj) in q.iter_mut().enumerate().take(nc) {
                let c = g + j;
                *qj = Requant::new(self.requant.get(2 * c), self.requant.get(2 * c + 1));
            }
            let mut acc = [0i32; GROUP * ROWS];
            for (blk, xb) in xs.chunks(ROWS * k16).enumerate() {
                let nr = xb.len() / k16;
                let a = acc.get_mut(..nr * nc).unwrap_or_default();
                isa.accumulate_i16(xb, k16, w, b, a);
                for (i, row) in a.chunks_exact(nc).enumerate() {
                    let r = blk * ROWS + i;
                    if lanes {
                        let mut v = [0i32; GROUP];
                        for (d, s) in v.iter_mut().zip(row) {
                            *d = *s;
                        }
                        let y = isa.requant_right8(&v, &m, &half, &sh);
                        for (j, y) in y.iter().enumerate().take(nc) {
                            out.put(r, g + j - c0, *y);
                        }
                    } else {
                        for ((j, &v), q) in row.iter().enumerate().zip(&q) {
                            out.put(r, g + j - c0, q.apply(v));
                        }
                    }
                }
            }
            g = ge;
        }
        true
    }

    /// The fast path of [`LinearQ::requant_i16`] for `in_features = 4·K4`: per channel, blocks
    /// of [`BLOCK`] rows are accumulated (4-row tiles, then single rows) and then requantized
    /// and stored by [`store_column`].
    #[inline(always)]
    fn requant_fixed<const K4: usize>(
        &self,
        xs: &[[i16; 4]],
        ws: &[[u8; 4]],
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
    ) {
        let (xrows, _) = xs.as_chunks::<K4>();
        let (wrows, _) = ws.as_chunks::<K4>();
        let c0 = channels.start;
        if xrows.len() < 4 {
            // No 4-row tile (the last layer's single row). Armv7E-M: each row through every
            // channel in one `asm!` block (if it declines, the loop below recomputes every
            // row: the same values).
            #[cfg(all(target_arch = "arm", agtrl_dsp))]
            if self.requant_rows_dsp(xrows, wrows, channels.clone(), out) {
                return;
            }
            // One dot product and one requantization per output, without the block machinery.
            for c in channels {
                let Some(w) = wrows.get(c) else {
                    return;
                };
                let b = self.bias.get(c);
                let q = Requant::new(self.requant.get(2 * c), self.requant.get(2 * c + 1));
                for (r, x) in xrows.iter().enumerate() {
                    out.put(r, c - c0, q.apply(tile11_chunks(x, w, b)));
                }
            }
            return;
        }
        // Every slot a block uses is written before it is read; zeroed once per call.
        let mut acc = [0i32; BLOCK];
        #[cfg(all(target_arch = "arm", agtrl_dsp))]
        if let Some(clamp) = clamp16((out.zero_point, out.lo, out.hi)) {
            self.requant_fixed_dsp(xrows, wrows, channels, out, clamp, &mut acc);
            return;
        }
        self.requant_columns(xrows, wrows, channels, out, 0, &mut acc);
    }

    /// Channel by channel: blocks of [`BLOCK`] rows accumulated by [`block_accs`], then
    /// requantized and stored by [`store_column`] from output row `first_row` on. The
    /// portable body of [`LinearQ::requant_fixed`] and the remainder of its Armv7E-M path.
    #[inline(always)]
    fn requant_columns<const K4: usize>(
        &self,
        xrows: &[[[i16; 4]; K4]],
        wrows: &[[[u8; 4]; K4]],
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
        first_row: usize,
        acc: &mut [i32; BLOCK],
    ) {
        let c0 = channels.start;
        for c in channels {
            let Some(w) = wrows.get(c) else {
                return;
            };
            let b = self.bias.get(c);
            let q = Requant::new(self.requant.get(2 * c), self.requant.get(2 * c + 1));
            let mut r = first_row;
            for blk in xrows.chunks(BLOCK) {
                block_accs(blk, w, b, acc);
                store_column(acc.get(..blk.len()).unwrap_or(&[]), q, out, r, c - c0);
                r += blk.len();
            }
        }
    }

    /// Armv7E-M, [`LinearQ::requant_fixed`] into a 16-bit point with zero point 0 (every
    /// point the exporter writes by default): whole octets of rows, then one quad, through
    /// every channel in one `asm!` block each ([`dot_rows8_layer`], [`dot_rows4_layer`]:
    /// MACs, requantization and store); the rows left over — or everything, when a block
    /// declines (misaligned parameters, a channel that is not a plain right shift) — channel
    /// by channel in Rust, stored by [`store_column`].
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    #[inline(always)]
    fn requant_fixed_dsp<const K4: usize>(
        &self,
        xrows: &[[[i16; 4]; K4]],
        wrows: &[[[u8; 4]; K4]],
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
        clamp: Clamp16,
        acc: &mut [i32; BLOCK],
    ) {
        let stride = out.stride.max(1);
        // Whole octets of rows through every channel, one `asm!` block per octet (when the
        // parameter tensors are aligned and every channel is a plain right shift).
        let mut skip = 0;
        let rq_pairs = self.requant.as_i32s().map(|r| r.as_chunks::<2>().0);
        if let (Some(ws), Some(bs), Some(rs)) = (
            wrows.get(channels.clone()),
            self.bias.as_i32s().and_then(|b| b.get(channels.clone())),
            rq_pairs.and_then(|r| r.get(channels.clone())),
        ) {
            let (octs, _) = xrows.as_chunks::<8>();
            if !octs.is_empty() && dot_rows8_layer(octs, ws, bs, rs, clamp, out.buf, stride) {
                skip = 8 * octs.len();
            }
            // Then one quad (the FFN's four-row calls, an odd half-octet).
            let quad = xrows.get(skip..).and_then(|r| r.first_chunk::<4>());
            if let Some(x) = quad.filter(|_| skip.is_multiple_of(8)) {
                let buf = out.buf.get_mut(skip * stride..).unwrap_or(&mut []);
                if dot_rows4_layer(x, ws, bs, rs, clamp, buf, stride) {
                    skip += 4;
                }
            }
        }
        let xrows = xrows.get(skip..).unwrap_or(&[]);
        if xrows.is_empty() {
            return;
        }
        // The rest (rows left over, or parameters the blocks decline): channel by channel.
        self.requant_columns(xrows, wrows, channels, out, skip, acc);
    }

    /// Armv7E-M, [`LinearQ::requant_fixed`] for fewer than 4 rows: each row through every
    /// channel in one `asm!` block ([`dot_row1_layer`]); `false` when that does not apply (the
    /// caller's loop then recomputes every row: the same values). Not inlined (its pair
    /// buffer stays out of the caller's frame: a smaller peak stack).
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    #[inline(never)]
    fn requant_rows_dsp<const K4: usize>(
        &self,
        xrows: &[[[i16; 4]; K4]],
        wrows: &[[[u8; 4]; K4]],
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
    ) -> bool {
        let (Some(clamp), Some(ws), Some(bs), Some(rs)) = (
            clamp16((out.zero_point, out.lo, out.hi)),
            wrows.get(channels.clone()),
            self.bias.as_i32s().and_then(|b| b.get(channels.clone())),
            self.requant
                .as_i32s()
                .map(|r| r.as_chunks::<2>().0)
                .and_then(|r| r.get(channels.clone())),
        ) else {
            return false;
        };
        let stride = out.stride.max(1);
        xrows.iter().enumerate().all(|(r, x)| {
            let buf = out.buf.get_mut(r * stride..).unwrap_or(&mut []);
            dot_row1_layer(x, ws, bs, rs, clamp, buf)
        })
    }

    /// The fast path of [`LinearQ::requant_i16`] for any `in_features = 4·k4`.
    fn requant_any(
        &self,
        xs: &[[i16; 4]],
        ws: &[[u8; 4]],
        k4: usize,
        channels: Range<usize>,
        out: &mut OutCodes<'_>,
    ) {
        let c0 = channels.start;
        for c in channels {
            let b = self.bias.get(c);
            let q = Requant::new(self.requant.get(2 * c), self.requant.get(2 * c + 1));
            let w = ws.get(c * k4..(c + 1) * k4).unwrap_or(&[]);
            let col = c - c0;
            let mut quads = xs.chunks_exact(4 * k4);
            let mut r = 0;
            for quad in &mut quads {
                let (x01, x23) = quad.split_at(2 * k4);
                let (x0, x1) = x01.split_at(k4);
                let (x2, x3) = x23.split_at(k4);
                let acc = tile41_chunks([x0, x1, x2, x3], w, [b; 4]);
                for (i, a) in acc.into_iter().enumerate() {
                    out.put(r + i, col, q.apply(a));
                }
                r += 4;
            }
            for x in quads.remainder().chunks_exact(k4) {
                out.put(r, col, q.apply(tile11_chunks(x, w, b)));
                r += 1;
            }
        }
    }

    /// The int32 accumulator of output channel `c` for one input row: `bias[c] + Σ_k x[k] w[c][k]`.
    ///
    /// `x` must hold `in_features` values (a shorter row is treated as zero-padded). Wrapping
    /// arithmetic keeps this total; the loader bounds `|bias| + in_features * 128 * 127` below
    /// `2^31`, so on a validated model no wrap happens.
    #[inline]
    pub fn accumulate(&self, x: &[i8], c: usize) -> i32 {
        self.accumulate_lanes(x, c)
    }

    /// [`LinearQ::accumulate`] for an int16 activation row.
    #[inline]
    pub fn accumulate_i16(&self, x: &[i16], c: usize) -> i32 {
        self.accumulate_lanes(x, c)
    }

    /// The one-row, one-channel dot product shared by the int8 and int16 paths.
    #[inline(always)]
    fn accumulate_lanes<T: Lanes>(&self, x: &[T], c: usize) -> i32 {
        let k = self.in_features;
        let row = self.weights.window(c.wrapping_mul(k), k);
        let k = k.min(x.len()).min(row.len());
        let mut acc = [[self.bias.get(c)]];
        tile11::<T>([x], [row], k, &mut acc);
        acc[0][0]
    }

    /// Calls `sink(row, channel, acc)` with [`LinearQ::accumulate`]`(row r, channel)` for every
    /// row `r < rows` (of `input`, `rows × in_features` int8, row-major) and every channel in
    /// `channels` (clipped to `out_features`), computed in 2 × 2 tiles. The call order is
    /// unspecified (tile by tile); each `(row, channel)` is visited exactly once.
    ///
    /// Processes `min(rows, input.len() / in_features)` rows.
    #[inline]
    pub fn for_each_acc(
        &self,
        input: &[i8],
        rows: usize,
        channels: Range<usize>,
        sink: impl FnMut(usize, usize, i32),
    ) {
        self.tiles(input, rows, channels, sink);
    }

    /// [`LinearQ::for_each_acc`] for int16 activations (`rows × in_features` i16).
    #[inline]
    pub fn for_each_acc_i16(
        &self,
        input: &[i16],
        rows: usize,
        channels: Range<usize>,
        sink: impl FnMut(usize, usize, i32),
    ) {
        self.tiles(input, rows, channels, sink);
    }

    /// The tile walk shared by the int8 and int16 paths: channel pairs outside, row pairs
    /// inside; odd leftovers run as 1-row / 1-channel tiles.
    #[inline(always)]
    fn tiles<T: Lanes>(
        &self,
        input: &[T],
        rows: usize,
        channels: Range<usize>,
        mut sink: impl FnMut(usize, usize, i32),
    ) {
        let k = self.in_features;
        let rows = rows.min(input.len().checked_div(k).unwrap_or(rows));
        let row = |r: usize| input.get(r * k..r * k + k).unwrap_or(&[]);
        let wrow = |c: usize| self.weights.window(c * k, k);
        let end = channels.end.min(self.out_features);
        let mut c = channels.start;
        while c < end {
            let (b0, w0) = (self.bias.get(c), wrow(c));
            if c + 1 < end {
                let (b1, w1) = (self.bias.get(c + 1), wrow(c + 1));
                let mut r = 0;
                while r + 1 < rows {
                    let mut acc = [[b0, b1], [b0, b1]];
                    tile22([row(r), row(r + 1)], [w0, w1], k, &mut acc);
                    let [[a00, a01], [a10, a11]] = acc;
                    sink(r, c, a00);
                    sink(r, c + 1, a01);
                    sink(r + 1, c, a10);
                    sink(r + 1, c + 1, a11);
                    r += 2;
                }
                if r < rows {
                    let mut acc = [[b0, b1]];
                    tile12([row(r)], [w0, w1], k, &mut acc);
                    sink(r, c, acc[0][0]);
                    sink(r, c + 1, acc[0][1]);
                }
                c += 2;
            } else {
                let mut r = 0;
                while r + 1 < rows {
                    let mut acc = [[b0], [b0]];
                    tile21([row(r), row(r + 1)], [w0], k, &mut acc);
                    sink(r, c, acc[0][0]);
                    sink(r + 1, c, acc[1][0]);
                    r += 2;
                }
                if r < rows {
                    let mut acc = [[b0]];
                    tile11([row(r)], [w0], k, &mut acc);
                    sink(r, c, acc[0][0]);
                }
                c += 1;
            }
        }
    }

    /// An accumulator of channel `c` times that channel's `(multiplier, shift)`: the output
    /// in units of the output scale, before the zero point and clamping.
    #[inline(always)]
    pub fn rescale(&self, acc: i32, c: usize) -> i32 {
        multiply_by_quantized_multiplier(acc, self.requant.get(2 * c), self.requant.get(2 * c + 1))
    }

    /// Requantizes an accumulator of channel `c` to the output code: multiplier and shift,
    /// `+ out_zp`, clamped to `[act_min, act_max]` and to int8.
    #[inline(always)]
    fn requantize(&self, acc: i32, c: usize, out_zp: i32, act_min: i32, act_max: i32) -> i8 {
        self.rescale(acc, c)
            .saturating_add(out_zp)
            .max(act_min)
            .min(act_max)
            .clamp(-128, 127) as i8
    }

    /// `rows` input rows (`rows × in_features` int8, row-major) to `rows × out_features` int8:
    /// accumulate, requantize with the per-channel multiplier, add `out_zp`, clamp to
    /// `[act_min, act_max]` (pass `act_min = out_zp` for a fused ReLU).
    ///
    /// Processes `min(rows, input.len() / in_features, out.len() / out_features)` rows.
    pub fn forward_rows(
        &self,
        input: &[i8],
        rows: usize,
        out: &mut [i8],
        out_zp: i32,
        act_min: i32,
        act_max: i32,
    ) {
        self.forward_lanes(input, rows, out, out_zp, act_min, act_max);
    }

    /// [`LinearQ::forward_rows`] for int16 input rows (`rows × in_features` i16), int8 out.
    pub fn forward_rows_i16(
        &self,
        input: &[i16],
        rows: usize,
        out: &mut [i8],
        out_zp: i32,
        act_min: i32,
        act_max: i32,
    ) {
        self.forward_lanes(input, rows, out, out_zp, act_min, act_max);
    }
    /// The requantizing row walk shared by [`LinearQ::forward_rows`] and
    /// [`LinearQ::forward_rows_i16`].
    #[inline(always)]
    fn forward_lanes<T: Lanes>(
        &self,
        input: &[T],
        rows: usize,
        out: &mut [i8],
        out_zp: i32,
        act_min: i32,
        act_max: i32,
    ) {
        let n = self.out_features;
        let rows = rows.min(out.len().checked_div(n).unwrap_or(0));
        self.tiles(input, rows, 0..n, |r, c, acc| {
            if let Some(y) = out.get_mut(r * n + c) {
                *y = self.requantize(acc, c, out_zp, act_min, act_max);
            }
        });
    }
}

#[cfg(test)]
mod tests {
    extern crate std;

    use super::*;

    /// The low 32 bits of the crate's SplitMix64 stream: enough for test inputs.
    fn next(s: &mut crate::rng::Rng) -> u32 {
        s.next_u64() as u32
    }

    /// `dot_i16_i64` and `dot_i16_le_i64` equal the plain 64-bit sum for every length up to 17
    /// and the extremes.
    #[test]
    fn dot_i16_i64_equals_the_sum() {
        let mut s = crate::rng::Rng::new(5);
        for n in 0..18 {
            for t in 0..200 {
                let draw = |s: &mut crate::rng::Rng| match t % 3 {
                    0 => i16::MIN,
                    _ => next(s) as i16,
                };
                let a: std::vec::Vec<i16> = (0..n).map(|_| draw(&mut s)).collect();
                let b: std::vec::Vec<i16> = (0..n + t % 2).map(|_| draw(&mut s)).collect();
                let want: i64 = a
                    .iter()
                    .zip(&b)
                    .map(|(x, y)| i64::from(*x) * i64::from(*y))
                    .sum();
                assert_eq!(dot_i16_i64(&a, &b), want, "n {n}");
                let wb: std::vec::Vec<u8> = b.iter().flat_map(|v| v.to_le_bytes()).collect();
                assert_eq!(dot_i16_le_i64(&a, &wb, -7), want - 7, "n {n}");
            }
        }
    }

    /// The folded requantization equals the reference double rounding for every shift the
    /// loader admits and beyond (out-of-range shifts, zero, negative and `i32::MIN`
    /// multipliers), on random and extreme accumulators.
    #[test]
    fn requant_equals_the_reference() {
        let mut s = crate::rng::Rng::new(3);
        let extremes = [
            0,
            1,
            -1,
            2,
            -2,
            i32::MAX,
            i32::MIN,
            i32::MAX - 1,
            i32::MIN + 1,
        ];
        for shift in (-40..=40).chain([i32::MIN, i32::MAX]) {
            for t in 0..4000 {
                let m = match t % 8 {
                    0 => 0,
                    1 => i32::MIN,
                    2 => -(next(&mut s) as i32 >> 1).abs(),
                    3 => 1 << 30,
                    4 => i32::MAX,
                    _ => (1 << 30) | (next(&mut s) as i32 & 0x3FFF_FFFF),
                };
                let acc = match t % 5 {
                    0 => extremes[(t / 5) % extremes.len()],
                    1 => next(&mut s) as i32 >> (next(&mut s) % 31),
                    _ => next(&mut s) as i32,
                };
                assert_eq!(
                    Requant::new(m, shift).apply(acc),
                    multiply_by_quantized_multiplier(acc, m, shift),
                    "acc {acc} m {m} shift {shift}"
                );
            }
        }
    }

    /// `dsp::requant_store_i16_portable` (the definition the firmware's `asm!` store loop is
    /// checked against) equals `Requant::apply` + the clamp for every right shift.
    #[test]
    fn requant_store_portable_equals_requant() {
        use crate::quant::dsp::{Clamp16, requant_store_i16_portable};
        let mut s = crate::rng::Rng::new(9);
        for shift in -31..=-1 {
            for t in 0..300 {
                let m = (1 << 30) | (next(&mut s) as i32 & 0x3FFF_FFFF);
                let acc: std::vec::Vec<i32> = (0..5)
                    .map(|i| match (t + i) % 7 {
                        0 => i32::MIN,
                        1 => i32::MAX,
                        _ => next(&mut s) as i32,
                    })
                    .collect();
                let q = Requant::new(m, shift);
                let r = shift.unsigned_abs();
                for (clamp, lo) in [(Clamp16::Full, -32768), (Clamp16::Relu, 0)] {
                    let mut got = [0i16; 15];
                    requant_store_i16_portable(&acc, (m, 1 << (r - 1), r - 1), clamp, &mut got, 3);
                    for (i, a) in acc.iter().enumerate() {
                        assert_eq!(got[3 * i], q.apply(*a).clamp(lo, 32767) as i16);
                    }
                }
            }
        }
    }

    /// `requant_i16` writes exactly `clamp(rescale(acc) + zp, lo, hi)` of the accumulator walk,
    /// on the fast paths (in_features 32 and 64, other multiples of 4) and the fallback, for odd
    /// row and channel counts, more rows than one accumulator block, channel windows, and leaves
    /// every other slot alone.
    #[test]
    fn requant_i16_equals_accumulate_then_rescale() {
        let mut s = crate::rng::Rng::new(2);
        for rows in [1, 2, 3, 4, 5, 17, 22] {
            for k in [3, 4, 8, 9, 32, 64] {
                for n in 1..7 {
                    let w: std::vec::Vec<u8> = (0..n * k).map(|_| next(&mut s) as u8).collect();
                    let b: std::vec::Vec<u8> = (0..n)
                        .flat_map(|_| (next(&mut s) as i32 >> 12).to_le_bytes())
                        .collect();
                    let rq: std::vec::Vec<u8> = (0..n)
                        .flat_map(|_| {
                            let m = (1 << 30) | (next(&mut s) as i32 & 0x3FFF_FFFF);
                            let shift = (next(&mut s) % 24) as i32 - 20;
                            [m, shift]
                        })
                        .flat_map(i32::to_le_bytes)
                        .collect();
                    let lin = LinearQ {
                        in_features: k,
                        out_features: n,
                        weights: I8s(&w),
                        bias: LeI32s(&b),
                        requant: LeI32s(&rq),
                    };
                    let x: std::vec::Vec<i16> =
                        (0..rows * k).map(|_| next(&mut s) as i16).collect();
                    for (lo, hi, zp) in [(-32768, 32767, 0), (0, 32767, 0), (-3, 127, -3)] {
                        for ch in [0..n, 1..n, 0..n.saturating_sub(1)] {
                            let stride = n + 1;
                            let mut buf = std::vec![i16::MIN; rows * stride];
                            let mut out = OutCodes {
                                buf: &mut buf,
                                stride,
                                zero_point: zp,
                                lo,
                                hi,
                            };
                            lin.requant_i16(&x, rows, ch.clone(), &mut out);
                            let mut want = std::vec![i16::MIN; rows * stride];
                            lin.for_each_acc_i16(&x, rows, ch.clone(), |r, c, acc| {
                                let y = lin.rescale(acc, c).saturating_add(zp).clamp(lo, hi);
                                want[r * stride + c - ch.start] = y as i16;
                            });
                            assert_eq!(buf, want, "rows {rows} k {k} n {n} {ch:?}");
                        }
                    }
                }
            }
        }
    }

    /// Every (rows, in, out) shape up to odd sizes and tails: the tiled accumulators equal the
    /// scalar `bias + Σ x·w` for int8 and int16 activations, and every (row, channel) is
    /// visited once.
    #[test]
    fn tiles_equal_the_scalar_dot_product() {
        let mut s = crate::rng::Rng::new(1);
        for rows in 1..6 {
            for k in [1, 3, 4, 7, 8, 9, 32, 33] {
                for n in 1..6 {
                    let w: std::vec::Vec<u8> = (0..n * k).map(|_| next(&mut s) as u8).collect();
                    let b: std::vec::Vec<i32> = (0..n).map(|_| next(&mut s) as i32 >> 8).collect();
                    let bb: std::vec::Vec<u8> = b.iter().flat_map(|v| v.to_le_bytes()).collect();
                    let lin = LinearQ {
                        in_features: k,
                        out_features: n,
                        weights: I8s(&w),
                        bias: LeI32s(&bb),
                        requant: LeI32s(&[]),
                    };
                    let x8: std::vec::Vec<i8> = (0..rows * k).map(|_| next(&mut s) as i8).collect();
                    let x16: std::vec::Vec<i16> =
                        (0..rows * k).map(|_| next(&mut s) as i16).collect();
                    let want = |r: usize, c: usize, x: &dyn Fn(usize) -> i32| {
                        (0..k).fold(b[c], |a, i| {
                            a.wrapping_add(x(r * k + i) * i32::from(w[c * k + i] as i8))
                        })
                    };
                    let mut seen = std::vec![0u8; rows * n];
                    lin.for_each_acc(&x8, rows, 0..n, |r, c, acc| {
                        seen[r * n + c] += 1;
                        assert_eq!(acc, want(r, c, &|i| i32::from(x8[i])), "i8 {rows}x{k}x{n}");
                    });
                    assert!(seen.iter().all(|v| *v == 1));
                    let mut seen = std::vec![0u8; rows * n];
                    lin.for_each_acc_i16(&x16, rows, 0..n, |r, c, acc| {
                        seen[r * n + c] += 1;
                        assert_eq!(
                            acc,
                            want(r, c, &|i| i32::from(x16[i])),
                            "i16 {rows}x{k}x{n}"
                        );
                    });
                    assert!(seen.iter().all(|v| *v == 1));
                    for c in 0..n {
                        let r0 = |i| i32::from(x8[i]);
                        assert_eq!(lin.accumulate(&x8[..k], c), want(0, c, &r0));
                        let r0 = |i| i32::from(x16[i]);
                        assert_eq!(lin.accumulate_i16(&x16[..k], c), want(0, c, &r0));
                    }
                }
            }
        }
    }
}
