//! The int8-weight quantized path: fixed-point primitives, kernels and quantization helpers.
//!
//! # Scheme (format v2: TFLite / CMSIS-NN "16x8", int8 weights)
//! * **Weights**: int8, symmetric, one scale per output channel (`zero point = 0`, values in
//!   `-127..=127`) for every linear layer except the embedding, whose `hidden × feat_dim`
//!   weights are int16 per output channel (the policy is most sensitive to its input; see
//!   `docs/DEPLOY.md` for the measurements).
//! * **Activations**: per tensor, each activation point 8-bit affine
//!   (`real = scale * (q - zero_point)`) or 16-bit symmetric (zero point 0) as the file's
//!   `quant.activations` says; the exporter writes 16 bits everywhere by default. Codes are
//!   stored in `i16` buffers either way.
//! * **Biases**: int32 (int64 for the embedding) in units of `in_scale * w_scale[c]`, with the
//!   input zero point folded in.
//! * **Accumulation**: int32 for int8 weights (the loader proves per channel that it cannot
//!   overflow, [`acc_fits_i32`]), int64 for the embedding. **Requantization**: an integer
//!   multiplier and shift per output channel ([`fixed::multiply_by_quantized_multiplier`];
//!   [`fixed::multiply_by_quantized_multiplier_64`] for the embedding), so linear layers are
//!   bit-identical on every target.
//!
//! # Example
//! ```
//! use agtrl_core::quant::{ActQuant, quantize_multiplier, multiply_by_quantized_multiplier};
//!
//! // An int32 accumulator of 1000 in units of 0.01 (= 10.0) requantized to a scale of 0.1:
//! let m = quantize_multiplier(0.01 / 0.1).unwrap();
//! assert_eq!(multiply_by_quantized_multiplier(1000, m.multiplier, m.shift), 100);
//!
//! // Activations: calibrate from an observed range, then quantize / dequantize.
//! let act = ActQuant::from_range(-1.0, 3.0).unwrap();
//! let q = act.quantize(1.5);
//! assert!((act.dequantize(q) - 1.5).abs() <= act.scale / 2.0);
//! ```

pub mod dsp;
pub mod fixed;
pub mod intnorm;
pub mod kernels;
pub mod model;

pub use fixed::{
    MultiplierError, QuantizedMultiplier, i64_to_f32, multiply_by_quantized_multiplier,
    multiply_by_quantized_multiplier_64, quantize_multiplier, round_to_i32, rounding_divide_by_pot,
    saturating_rounding_doubling_high_mul,
};
pub use kernels::{I8s, LeI32s, LinearQ, OutCodes};
pub use model::{
    ActPoint, I16s, Int8Scratch, LayerPoint, LeI64s, LinearSite, Phase, QModel, QTensor,
    QuantLoadError, ScaleProblem, ScratchShortfall,
};

/// Why quantization parameters could not be formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QuantError {
    /// A calibration range bound was NaN or infinite.
    NonFiniteRange,
    /// A scale was zero, negative, NaN or infinite.
    BadScale,
    /// A weight was NaN or infinite.
    NonFiniteWeight,
    /// Buffer lengths disagree with the stated shape.
    ShapeMismatch,
    /// A quantized bias is beyond [`BIAS64_LIMIT`], or an int8-weight site's int32 accumulator
    /// could overflow ([`acc_fits_i32`]).
    BiasOverflow,
    /// A requantization multiplier could not be represented.
    Multiplier(MultiplierError),
}

impl core::fmt::Display for QuantError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::NonFiniteRange => f.write_str("calibration range is not finite"),
            Self::BadScale => f.write_str("quantization scale is zero, negative or not finite"),
            Self::NonFiniteWeight => f.write_str("weight is NaN or infinite"),
            Self::ShapeMismatch => f.write_str("buffer length does not match the shape"),
            Self::BiasOverflow => {
                f.write_str("quantized bias too large for its accumulator (int32 bound or 2^46)")
            }
            Self::Multiplier(e) => write!(f, "{e}"),
        }
    }
}

impl core::error::Error for QuantError {}

impl From<MultiplierError> for QuantError {
    fn from(e: MultiplierError) -> Self {
        Self::Multiplier(e)
    }
}

/// Largest magnitude a 64-bit bias (the embedding's) may have: with `|x|, |w| <= 2^15` and at
/// most 1024 input features the accumulator stays below `2^47`, TFLite's bound for
/// [`multiply_by_quantized_multiplier_64`].
pub const BIAS64_LIMIT: i64 = 1 << 46;

/// `true` when an int32 accumulator `bias + Σ_k x_k w_k` cannot overflow for any input codes
/// `|x_k| <= x_max`: `|bias| + x_max · Σ_k |w_k| < 2^31`. The loader checks this per output
/// channel of every int8-weight site, from the stored weights (so no wrap ever happens).
pub fn acc_fits_i32(bias: i64, abs_weight_sum: i64, x_max: i64) -> bool {
    bias.unsigned_abs() as i128 + i128::from(abs_weight_sum) * i128::from(x_max) < 1i128 << 31
}

/// Width of an activation point's integer codes.
pub const BITS_8: u8 = 8;
/// Width of an activation point's integer codes (TFLite 16x8: symmetric, zero point 0).
pub const BITS_16: u8 = 16;

/// Per-tensor quantization of an activation: `real = scale * (q - zero_point)` with `q` an
/// 8-bit code (affine, `-128..=127`) or a 16-bit code (symmetric, zero point 0,
/// `-32768..=32767`, TFLite's int16 activations).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ActQuant {
    /// Step between adjacent codes (finite, `> 0`).
    pub scale: f32,
    /// The code of real zero: in `-128..=127` for 8 bits, `0` for 16 bits.
    pub zero_point: i32,
    /// Code width, [`BITS_8`] or [`BITS_16`].
    pub bits: u8,
}

impl ActQuant {
    /// TFLite's asymmetric 8-bit calibration: widen `[min, max]` to include zero, spread it over
    /// the 256 int8 codes, and round the zero point so that real zero is exactly representable.
    /// A degenerate range (all zeros) gets scale `1/255` over `[0, 1]`.
    pub fn from_range(min: f32, max: f32) -> Result<Self, QuantError> {
        if !min.is_finite() || !max.is_finite() {
            return Err(QuantError::NonFiniteRange);
        }
        let lo = min.min(max).min(0.0);
        let hi = max.max(min).max(0.0);
        let mut scale = (hi - lo) / 255.0;
        if !scale.is_finite() || scale <= f32::MIN_POSITIVE {
            scale = 1.0 / 255.0;
        }
        let zp = libm::roundf(-128.0 - lo / scale).clamp(-128.0, 127.0) as i32;
        Ok(Self {
            scale,
            zero_point: zp,
            bits: BITS_8,
        })
    }

    /// TFLite's symmetric 16-bit calibration: `scale = max(|min|, |max|) / 32767`, zero point 0
    /// (a degenerate range gets scale `1/32767`).
    pub fn symmetric16(min: f32, max: f32) -> Result<Self, QuantError> {
        if !min.is_finite() || !max.is_finite() {
            return Err(QuantError::NonFiniteRange);
        }
        let abs = min.abs().max(max.abs());
        let mut scale = abs / 32767.0;
        if !scale.is_finite() || scale <= f32::MIN_POSITIVE {
            scale = 1.0 / 32767.0;
        }
        Ok(Self {
            scale,
            zero_point: 0,
            bits: BITS_16,
        })
    }

    /// Smallest code: `-128` or `-32768`.
    #[inline]
    pub const fn qmin(self) -> i32 {
        if self.bits == BITS_16 { -32768 } else { -128 }
    }

    /// Largest code: `127` or `32767`.
    #[inline]
    pub const fn qmax(self) -> i32 {
        if self.bits == BITS_16 { 32767 } else { 127 }
    }

    /// Largest `|code|` an int32 accumulator must allow for (`128` or `32768`).
    #[inline]
    pub const fn code_abs_max(self) -> i64 {
        if self.bits == BITS_16 { 32768 } else { 128 }
    }

    /// `true` when the scale is finite and positive, the width 8 or 16, and the zero point a
    /// code of that width (`0` for 16 bits).
    pub fn is_valid(self) -> bool {
        let zp_ok = match self.bits {
            BITS_8 => (-128..=127).contains(&self.zero_point),
            BITS_16 => self.zero_point == 0,
            _ => false,
        };
        self.scale.is_finite() && self.scale > 0.0 && zp_ok
    }

    /// `clamp(round(x / scale) + zero_point, qmin, qmax)`; NaN maps to the zero point.
    #[inline]
    pub fn quantize(self, x: f32) -> i32 {
        let v = x / self.scale;
        // With |zero_point| <= 2^15 the clamp below implies round_to_i32's clamp to ±65536
        // (a value beyond it lands beyond the code range on the same side either way), so the
        // unclamped rounding gives the same code with two compares fewer.
        #[cfg(not(agtrl_soft_float))]
        if (-32768..=32767).contains(&self.zero_point) {
            let q = fixed::round_to_i32_unclamped(v).saturating_add(self.zero_point);
            return q.clamp(self.qmin(), self.qmax());
        }
        // `roundf`, clamped to ±65536 first so the integer conversion is exact ([`round_to_i32`]).
        let q = fixed::round_to_i32(v) + self.zero_point;
        q.clamp(self.qmin(), self.qmax())
    }

    /// `scale * (q - zero_point)`.
    #[inline]
    pub fn dequantize(self, q: i32) -> f32 {
        self.scale * (q - self.zero_point) as f32
    }
}

/// Symmetric per-output-channel int8 quantization of a `[out, in]` weight matrix: for each row
/// `scale[c] = max_k |w[c][k]| / 127` (or `1.0` for an all-zero row) and
/// `q[c][k] = round(w[c][k] / scale[c])` in `-127..=127`. Writes `q` and `scales`.
pub fn quantize_weights_per_channel(
    w: &[f32],
    out_features: usize,
    q: &mut [i8],
    scales: &mut [f32],
) -> Result<(), QuantError> {
    quantize_symmetric(w, out_features, 127, q, scales, |v| v as i8)
}

/// [`quantize_weights_per_channel`] to int16 (`-32767..=32767`, `scale = max |w| / 32767`): the
/// embedding's weights.
pub fn quantize_weights_per_channel_i16(
    w: &[f32],
    out_features: usize,
    q: &mut [i16],
    scales: &mut [f32],
) -> Result<(), QuantError> {
    quantize_symmetric(w, out_features, 32767, q, scales, |v| v as i16)
}

fn quantize_symmetric<T>(
    w: &[f32],
    out_features: usize,
    qmax: i32,
    q: &mut [T],
    scales: &mut [f32],
    cast: impl Fn(i32) -> T,
) -> Result<(), QuantError> {
    if out_features == 0 || !w.len().is_multiple_of(out_features) || q.len() != w.len() {
        return Err(QuantError::ShapeMismatch);
    }
    if scales.len() != out_features {
        return Err(QuantError::ShapeMismatch);
    }
    let k = w.len() / out_features;
    if w.iter().any(|v| !v.is_finite()) {
        return Err(QuantError::NonFiniteWeight);
    }
    let lim = qmax as f32;
    for ((row, qrow), s) in w
        .chunks_exact(k.max(1))
        .zip(q.chunks_exact_mut(k.max(1)))
        .zip(scales.iter_mut())
    {
        let max = row.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        *s = if max > 0.0 { max / lim } else { 1.0 };
        for (qv, v) in qrow.iter_mut().zip(row) {
            *qv = cast(libm::roundf(v / *s).clamp(-lim, lim) as i32);
        }
    }
    Ok(())
}

/// Quantize a bias to an integer in units of `in_scale * w_scale` and fold the input zero point
/// in: `round(b / (in_scale * w_scale)) - in_zp * Σ_k q[k]` (`weight_sum` = `Σ_k q[k]`, see
/// [`LinearQ`]). The result is bounded by [`BIAS64_LIMIT`]; an int8-weight site must also pass
/// [`acc_fits_i32`] (the exporter checks it, the loader re-checks it).
pub fn fold_bias(
    bias: f32,
    in_scale: f32,
    w_scale: f32,
    in_zp: i32,
    weight_sum: i64,
) -> Result<i64, QuantError> {
    if !bias.is_finite() {
        return Err(QuantError::NonFiniteWeight);
    }
    let unit = f64::from(in_scale) * f64::from(w_scale);
    if !unit.is_finite() || unit <= 0.0 {
        return Err(QuantError::BadScale);
    }
    let b = libm::round(f64::from(bias) / unit);
    let folded = b - (i64::from(in_zp) * weight_sum) as f64;
    if folded.is_nan() || folded.abs() >= BIAS64_LIMIT as f64 {
        return Err(QuantError::BiasOverflow);
    }
    Ok(folded as i64)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `quantize` equals its definition `clamp(round_to_i32(x / scale) + zp, qmin, qmax)` on
    /// random and extreme inputs, for 8- and 16-bit points and zero points inside and outside
    /// ±2^15 (the fast path's condition).
    #[test]
    fn quantize_equals_its_definition() {
        let mut s = crate::rng::Rng::new(21);
        let zps = [
            0,
            1,
            -1,
            127,
            -128,
            255,
            32767,
            -32768,
            40000,
            -40000,
            i32::MAX / 2,
        ];
        for &zp in &zps {
            for bits in [BITS_8, BITS_16] {
                for t in 0..20_000 {
                    let scale = match t % 4 {
                        0 => 1.0,
                        1 => 1e-4,
                        2 => 3.7e3,
                        _ => f32::from_bits(0x3000_0000 + (s.next_u64() as u32 >> 6)),
                    };
                    let a = ActQuant {
                        scale,
                        zero_point: zp,
                        bits,
                    };
                    let x = match t % 5 {
                        0 => f32::from_bits(s.next_u64() as u32),
                        1 => (t as f32 - 10_000.0) * 0.5 * scale,
                        _ => ((s.next_u64() >> 40) as f32 / 16_777_216.0 - 0.5) * 2e5 * scale,
                    };
                    let q = fixed::round_to_i32(x / scale).saturating_add(zp);
                    let want = q.clamp(a.qmin(), a.qmax());
                    assert_eq!(a.quantize(x), want, "x {x:e} scale {scale:e} zp {zp}");
                }
            }
        }
    }
}
