//! Fixed-point primitives with TFLite / gemmlowp / CMSIS-NN semantics.
//!
//! Every function here is pure integer arithmetic (except [`quantize_multiplier`], which runs
//! once, at export time, on the host), so host and microcontroller agree bit for bit.
//! The formulas follow the published reference implementations:
//! gemmlowp `fixedpoint.h` (`SaturatingRoundingDoublingHighMul`, `RoundingDivideByPOT`) and
//! TFLite `quantization_util.cc` (`QuantizeMultiplier`, `MultiplyByQuantizedMultiplier`).

/// Smallest right shift a requantization multiplier may carry (TFLite flushes smaller
/// multipliers to zero).
pub const MIN_SHIFT: i32 = -31;
/// Largest left shift a requantization multiplier may carry (TFLite's single-rounding limit).
pub const MAX_SHIFT: i32 = 30;
/// Largest left shift [`multiply_by_quantized_multiplier_64`] accepts (TFLite asserts
/// `shift < 8` in its int64 variant).
pub const MAX_SHIFT_64: i32 = 7;
/// Accumulators given to [`multiply_by_quantized_multiplier_64`] must lie in `[-2^47, 2^47)`.
pub const ACC64_LIMIT: i64 = 1 << 47;

/// `(a * b * 2) >> 32`, rounded to nearest (ties away from zero), saturating the one overflowing
/// case `i32::MIN * i32::MIN` to `i32::MAX`. gemmlowp's `SaturatingRoundingDoublingHighMul`.
///
/// Reads as: the product of two Q0.31 numbers, in Q0.31.
#[inline]
pub fn saturating_rounding_doubling_high_mul(a: i32, b: i32) -> i32 {
    if a == i32::MIN && b == i32::MIN {
        return i32::MAX;
    }
    let ab = i64::from(a) * i64::from(b);
    let nudge: i64 = if ab >= 0 { 1 << 30 } else { 1 - (1 << 30) };
    // C++ integer division truncates toward zero; so does Rust's `/` on i64. |ab| <= 2^62, so
    // the sum cannot overflow and the quotient fits in i32 (the only case that would not is
    // excluded above).
    ((ab + nudge) / (1i64 << 31)) as i32
}

/// `x / 2^exponent` rounded to nearest, ties away from zero. gemmlowp's `RoundingDivideByPOT`.
///
/// `exponent` is clamped to `0..=31` (the loader rejects shifts outside that range, so the
/// clamp never changes a validated model's result; it only keeps the function total).
#[inline]
pub fn rounding_divide_by_pot(x: i32, exponent: i32) -> i32 {
    let exponent = exponent.clamp(0, 31) as u32;
    let mask: i32 = ((1i64 << exponent) - 1) as i32;
    let remainder = x & mask;
    let threshold = (mask >> 1) + i32::from(x < 0);
    (x >> exponent) + i32::from(remainder > threshold)
}

/// `x * M * 2^shift` where `M = multiplier / 2^31`: TFLite's `MultiplyByQuantizedMultiplier`
/// (the double-rounding variant used by TFLite reference kernels and CMSIS-NN's
/// `arm_nn_requantize` without `CMSIS_NN_USE_SINGLE_ROUNDING`).
///
/// A positive `shift` is a left shift applied before the high multiply (wrapping, as the C++
/// does on two's-complement targets), a negative one a rounding right shift after it.
#[inline]
pub fn multiply_by_quantized_multiplier(x: i32, multiplier: i32, shift: i32) -> i32 {
    let left = shift.clamp(0, 31) as u32;
    let right = if shift < 0 { shift.wrapping_neg() } else { 0 };
    let shifted = x.wrapping_mul(1i32.wrapping_shl(left));
    rounding_divide_by_pot(
        saturating_rounding_doubling_high_mul(shifted, multiplier),
        right,
    )
}

/// `x * M * 2^shift` for a 64-bit accumulator: TFLite's
/// `MultiplyByQuantizedMultiplier(int64_t x, int32_t quantized_multiplier, int shift)` (the
/// requantization of its 16x8 kernels). The Q0.31 multiplier is first rounded to 16 bits
/// (`(m + 2^15) >> 16`, or `0x7FFF` when that would overflow), then one rounding right shift by
/// `15 - shift`: single rounding, round half up.
///
/// TFLite's preconditions (`multiplier >= 0`, `shift` in `-31..=7`, `|x| < 2^47`) are enforced
/// by the loader; here `x` and `shift` are clamped and a negative multiplier is treated as 0 so
/// that the function stays total. The result saturates to `i32`.
#[inline]
pub fn multiply_by_quantized_multiplier_64(x: i64, multiplier: i32, shift: i32) -> i32 {
    let m = i64::from(multiplier.max(0));
    let reduced = if m < 0x7FFF_0000 {
        (m + (1 << 15)) >> 16
    } else {
        0x7FFF
    };
    let total_shift = (15 - shift.clamp(MIN_SHIFT, MAX_SHIFT_64)) as u32; // 8..=46
    let x = x.clamp(-ACC64_LIMIT, ACC64_LIMIT - 1);
    // |x| < 2^47 and reduced <= 2^15: the product stays below 2^62.
    let result = (x * reduced + (1i64 << (total_shift - 1))) >> total_shift;
    result.clamp(i64::from(i32::MIN), i64::from(i32::MAX)) as i32
}

/// `x as f32` (round to nearest, ties to even), converting through `i32` when `x` fits and
/// through two exact halves below `2^47` (the embedding's and the attention scores' range):
/// the same value, but on a Cortex-M4F a few `VCVT`s and one `VADD` instead of the soft-float
/// `__aeabi_l2f` (~37 instructions).
#[inline(always)]
pub fn i64_to_f32(x: i64) -> f32 {
    if let Ok(v) = i32::try_from(x) {
        return v as f32;
    }
    if x.unsigned_abs() < 1 << 47 {
        // x = hi·2^24 + lo with |hi| <= 2^23 and 0 <= lo < 2^24: both halves and hi·2^24 are
        // exact in f32, so their one f32 addition is the correctly rounded x.
        let hi = (x >> 24) as i32;
        let lo = (x & 0xFF_FFFF) as i32;
        return hi as f32 * 16_777_216.0 + lo as f32;
    }
    x as f32
}

/// `libm::roundf(v) as i32` (round half away from zero) for `|v| <= 65536`; `v` is first
/// clamped to `±65536` and NaN gives `0`. Computed as the truncation plus a correction from the
/// exact fractional part (`v - trunc(v)` is exact in f32 below `2^23`): a few instructions
/// instead of `roundf`'s bit manipulation, the same integer.
#[inline(always)]
pub fn round_to_i32(v: f32) -> i32 {
    #[cfg(not(agtrl_soft_float))]
    {
        // t = trunc(v) (saturating, NaN → 0); below 2^24 the fraction f = v − t is exact and
        // in (−1, 1), so trunc(2f) is the rounding correction: ±1 iff |f| >= 0.5 (doubling
        // is exact). Beyond 2^24, v is an integer (f = 0) or the clamp decides anyway: with
        // |v| > 65536, t and t + correction lie beyond ±65536 on v's side. The clamp after the
        // conversion replaces the two float compares before it.
        let t = v as i32;
        let f = v - t as f32;
        t.saturating_add((f + f) as i32).clamp(-65536, 65536)
    }
    // Soft float (no FPU): `roundf` is integer code, cheaper than three float calls.
    #[cfg(agtrl_soft_float)]
    {
        let r = libm::roundf(v);
        let r = if r.is_nan() { 0.0 } else { r };
        r.clamp(-65536.0, 65536.0) as i32
    }
}

/// [`round_to_i32`] without its final clamp to `±65536` (FPU targets): the saturating
/// `trunc(v) + trunc(2·fraction)`, which equals `round_to_i32(v)` whenever that lies inside
/// `±65536` and lies beyond `±65536` on the same side otherwise. For callers that clamp to a
/// narrower range anyway ([`super::ActQuant::quantize`]).
#[cfg(not(agtrl_soft_float))]
#[inline(always)]
pub(crate) fn round_to_i32_unclamped(v: f32) -> i32 {
    let t = v as i32;
    let f = v - t as f32;
    t.saturating_add((f + f) as i32)
}

/// [`multiply_by_quantized_multiplier_64`] with its per-channel part (the 16-bit multiplier,
/// the shift and its rounding term) computed once, for a channel applied to many rows.
#[derive(Clone, Copy, Debug)]
pub struct Multiplier64 {
    reduced: i64,
    shift: u32,
    round: i64,
}

impl Multiplier64 {
    /// `(reduced, shift, round)`: [`Multiplier64::apply`] is `floor((x·reduced + round) /
    /// 2^shift)` saturated to `i32` (for the x86-64 vector form of the embedding).
    #[cfg(agtrl_avx2)]
    pub(crate) fn parts(self) -> (i64, u32, i64) {
        (self.reduced, self.shift, self.round)
    }

    /// The channel's `(multiplier, shift)`, prepared.
    #[inline(always)]
    pub fn new(multiplier: i32, shift: i32) -> Self {
        let m = i64::from(multiplier.max(0));
        let reduced = if m < 0x7FFF_0000 {
            (m + (1 << 15)) >> 16
        } else {
            0x7FFF
        };
        let shift = (15 - shift.clamp(MIN_SHIFT, MAX_SHIFT_64)) as u32; // 8..=46
        Self {
            reduced,
            shift,
            round: 1i64 << (shift - 1),
        }
    }

    /// Exactly `multiply_by_quantized_multiplier_64(x, multiplier, shift)`.
    #[inline(always)]
    pub fn apply(self, x: i64) -> i32 {
        // In range (always, on a validated model): one unsigned compare instead of a clamp.
        let in_range = (x.wrapping_add(ACC64_LIMIT) as u64) < (2 * ACC64_LIMIT) as u64;
        let x = if in_range {
            x
        } else {
            x.clamp(-ACC64_LIMIT, ACC64_LIMIT - 1)
        };
        // |x| <= 2^47 and reduced <= 2^15: |p| < 2^62.
        let p = x * self.reduced + self.round;
        if self.shift >= 32 {
            // floor(p / 2^s) = floor(floor(p / 2^32) / 2^(s - 32)), and |p >> 32| < 2^30: the
            // result fits an i32 without the clamp, from the high word alone.
            ((p >> 32) as i32) >> (self.shift - 32)
        } else {
            // 8 <= s < 32: the funnel shift of the two words, and the saturation decided by
            // the shifted high word (the result fits iff it is the low word's sign).
            let s = self.shift & 31;
            let (lo, hi) = (p as u32, (p >> 32) as i32);
            let y = ((lo >> s) | ((hi as u32) << ((32 - s) & 31))) as i32;
            let y_hi = hi >> s;
            if y_hi == y >> 31 {
                y
            } else if y_hi < 0 {
                i32::MIN
            } else {
                i32::MAX
            }
        }
    }
}

/// A real multiplier in the form TFLite stores it: `real ≈ multiplier / 2^31 * 2^shift`,
/// with `multiplier` in `[2^30, 2^31)` (or `0` for a real multiplier of zero).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct QuantizedMultiplier {
    /// Q0.31 mantissa, `|multiplier|` in `[2^30, 2^31)` or `0`.
    pub multiplier: i32,
    /// Power-of-two exponent in `MIN_SHIFT..=MAX_SHIFT`.
    pub shift: i32,
}

/// Why a real multiplier could not be expressed as a [`QuantizedMultiplier`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum MultiplierError {
    /// The real multiplier was NaN or infinite.
    NotFinite,
    /// The real multiplier is `>= 2^30`, beyond what a left shift of 30 can reach.
    TooLarge,
}

impl core::fmt::Display for MultiplierError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NotFinite => f.write_str("requantization multiplier is not finite"),
            Self::TooLarge => f.write_str("requantization multiplier is >= 2^30"),
        }
    }
}

impl core::error::Error for MultiplierError {}

/// TFLite's `QuantizeMultiplier`: split a real multiplier into a Q0.31 mantissa and a
/// power-of-two shift, rounding the mantissa half away from zero.
///
/// Multipliers smaller than about `2^-32` flush to zero (`multiplier = 0, shift = 0`), exactly as
/// TFLite does. Negative multipliers are accepted (negative mantissa), as in TFLite; agtrl only
/// produces positive ones. Runs at export / load time, not in the step.
pub fn quantize_multiplier(real: f64) -> Result<QuantizedMultiplier, MultiplierError> {
    if !real.is_finite() {
        return Err(MultiplierError::NotFinite);
    }
    if real == 0.0 {
        return Ok(QuantizedMultiplier {
            multiplier: 0,
            shift: 0,
        });
    }
    let (q, mut shift) = libm::frexp(real);
    let mut q_fixed = libm::round(q * (1u64 << 31) as f64) as i64;
    // |q| in [0.5, 1), so |q_fixed| <= 2^31 after rounding.
    if q_fixed == (1i64 << 31) || q_fixed == -(1i64 << 31) {
        q_fixed /= 2;
        shift += 1;
    }
    if shift < MIN_SHIFT {
        return Ok(QuantizedMultiplier {
            multiplier: 0,
            shift: 0,
        });
    }
    if shift > MAX_SHIFT {
        return Err(MultiplierError::TooLarge);
    }
    Ok(QuantizedMultiplier {
        multiplier: q_fixed as i32,
        shift,
    })
}

impl QuantizedMultiplier {
    /// Apply to an int32 accumulator ([`multiply_by_quantized_multiplier`]).
    #[inline]
    pub fn apply(self, x: i32) -> i32 {
        multiply_by_quantized_multiplier(x, self.multiplier, self.shift)
    }

    /// `true` when the pair is one [`quantize_multiplier`] can produce: shift in range and
    /// `|multiplier|` in `[2^30, 2^31)`, or the zero multiplier `(0, 0)`.
    pub fn is_canonical(self) -> bool {
        if self.multiplier == 0 {
            return self.shift == 0;
        }
        let m = i64::from(self.multiplier).abs();
        (MIN_SHIFT..=MAX_SHIFT).contains(&self.shift) && (1i64 << 30..1i64 << 31).contains(&m)
    }

    /// Apply to a 64-bit accumulator ([`multiply_by_quantized_multiplier_64`]).
    #[inline]
    pub fn apply_64(self, x: i64) -> i32 {
        multiply_by_quantized_multiplier_64(x, self.multiplier, self.shift)
    }

    /// The real number this pair stands for (`multiplier / 2^31 * 2^shift`).
    pub fn to_f64(self) -> f64 {
        f64::from(self.multiplier) / (1u64 << 31) as f64 * libm::exp2(f64::from(self.shift))
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;

    /// `round_to_i32` equals `roundf` then the clamp on ties, near-ties, the clamp edges,
    /// NaN, infinities and a dense random sweep.
    #[test]
    fn round_to_i32_equals_roundf() {
        let reference = |v: f32| {
            let r = libm::roundf(v);
            let r = if r.is_nan() { 0.0 } else { r };
            r.clamp(-65536.0, 65536.0) as i32
        };
        let mut s = crate::rng::Rng::new(11);
        let mut vals = std::vec::Vec::new();
        for i in -70000i32..70000 {
            let h = i as f32 * 0.5;
            vals.extend([
                h,
                f32::from_bits(h.to_bits() + 1),
                f32::from_bits(h.to_bits().wrapping_sub(1)),
            ]);
        }
        for _ in 0..200_000 {
            let u = (s.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
            vals.push((u * 2.0 - 1.0) * 70000.0);
            vals.push(f32::from_bits(s.next_u64() as u32));
        }
        vals.extend([
            f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            0.0,
            -0.0,
            65536.5,
            -65536.5,
        ]);
        for v in vals {
            assert_eq!(round_to_i32(v), reference(v), "{v:e} ({:#x})", v.to_bits());
        }
    }

    /// `Multiplier64` equals `multiply_by_quantized_multiplier_64` for every shift (in range and
    /// beyond), zero, small, large and negative multipliers, on accumulators across and beyond
    /// `±2^47`.
    #[test]
    fn multiplier64_equals_the_reference() {
        let mut s = crate::rng::Rng::new(13);
        for shift in (-40..=12).chain([i32::MIN, i32::MAX]) {
            for t in 0..3000u32 {
                let m = match t % 6 {
                    0 => 0,
                    1 => i32::MAX,
                    2 => 0x7FFF_0000,
                    3 => -(s.next_u64() as i32 >> 1).abs(),
                    _ => (1 << 30) | (s.next_u64() as i32 & 0x3FFF_FFFF),
                };
                let x = (s.next_u64() as i64) >> (t % 64);
                assert_eq!(
                    Multiplier64::new(m, shift).apply(x),
                    multiply_by_quantized_multiplier_64(x, m, shift),
                    "x {x} m {m} shift {shift}"
                );
            }
        }
    }

    /// `i64_to_f32` equals the direct conversion across and beyond the `i32` range.
    #[test]
    fn i64_to_f32_equals_the_cast() {
        let mut s = crate::rng::Rng::new(12);
        for i in 0..200_000u32 {
            let x = (s.next_u64() as i64) >> (i % 64);
            assert_eq!(i64_to_f32(x).to_bits(), (x as f32).to_bits(), "{x}");
        }
        // Around powers of two and exact ties (24 significant bits + a half), up to 2^50.
        for e in 24..50 {
            for d in -3i64..=3 {
                for base in [1i64 << e, 3i64 << (e - 1), (1i64 << e) + (1 << (e - 24))] {
                    for x in [base + d, -(base + d)] {
                        assert_eq!(i64_to_f32(x).to_bits(), (x as f32).to_bits(), "{x}");
                    }
                }
            }
        }
        for x in [
            i64::from(i32::MAX),
            i64::from(i32::MIN),
            i64::from(i32::MAX) + 1,
            i64::MIN,
            i64::MAX,
        ] {
            assert_eq!(i64_to_f32(x).to_bits(), (x as f32).to_bits(), "{x}");
        }
    }
}
