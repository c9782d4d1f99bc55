//! Building the int8-weight tensor set (format v2) from f32 weights and calibration samples.
//!
//! 1. Run the f32 reference ([`crate::reference`]) over every calibration sample, recording the
//!    values of each activation point; each point becomes an [`ActQuant`]: 16-bit symmetric
//!    (TFLite 16x8, the default) or 8-bit asymmetric, per [`QuantOptions::act_bits`].
//! 2. Per linear site ([`linear_sites`]): symmetric per-output-channel weights — int16 for the
//!    embedding, int8 for every other site, rounded with GPTQ (error-compensating rounding
//!    against the calibration inputs, [`Rounding::Gptq`], the default) or to nearest —,
//!    biases with the input zero point folded in (int64 for the embedding, int32 elsewhere,
//!    checked against the int32 accumulator bound), and the `(multiplier, shift)` of
//!    `in_scale · w_scale[c] / out_scale` ([`quantize_multiplier`]).
//! 3. LayerNorm gains and biases stay f32.
//!
//! The tensors come out in [`expected_int8_tensors`](agtrl_core::quant::model::expected_int8_tensors) order, so the loader's view and the
//! exporter's output cannot drift apart.

use std::collections::BTreeMap;

use agtrl_core::format::TensorKey;
use agtrl_core::quant::model::{
    ActPoint, LN_EPS, LayerPoint, LinearSite, QTensor, activation_count, expected_int8_tensors_for,
    linear_sites,
};
use agtrl_core::quant::{
    ActQuant, BITS_8, BITS_16, QuantError, acc_fits_i32, fold_bias, quantize_multiplier,
    quantize_weights_per_channel, quantize_weights_per_channel_i16,
};

use crate::calib::Sample;
use crate::reference::{Ranges, forward};
use crate::state_dict::StateDict;

/// Owned tensor data, ready for [`agtrl_core::format::write_model`].
#[derive(Clone, Debug, PartialEq)]
pub enum Data {
    /// f32 values.
    F32(Vec<f32>),
    /// i8 values.
    I8(Vec<i8>),
    /// i32 values.
    I32(Vec<i32>),
    /// i16 values.
    I16(Vec<i16>),
    /// i64 values.
    I64(Vec<i64>),
}

/// One tensor to write.
#[derive(Clone, Debug, PartialEq)]
pub struct OwnedTensor {
    /// Stored name.
    pub name: String,
    /// Shape.
    pub shape: Vec<u32>,
    /// Data.
    pub data: Data,
}

/// Quantization error of one weight tensor.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TensorError {
    /// Weight name.
    pub name: String,
    /// `max |w - q · scale|` over the tensor.
    pub max_abs_error: f32,
    /// `max |w|`, for scale.
    pub max_abs: f32,
    /// Largest per-channel scale (the worst-case rounding step).
    pub max_scale: f32,
}

/// The int8 tensors plus what the export log and `inspect` report.
#[derive(Clone, Debug)]
pub struct Int8Tensors {
    /// Tensors in [`expected_int8_tensors`](agtrl_core::quant::model::expected_int8_tensors) order.
    pub tensors: Vec<OwnedTensor>,
    /// Per weight tensor, its quantization error.
    pub errors: Vec<TensorError>,
    /// The calibrated activation parameters, in [`ActPoint::index`] order.
    pub activations: Vec<ActQuant>,
}

/// Why the int8 tensors could not be built.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum QuantizeError {
    /// No calibration samples.
    #[error("no calibration samples")]
    NoSamples,
    /// Integer LayerNorm / softmax asked for a mean-attention model (not covered).
    #[error("--int-norm is not available for mean attention")]
    IntNormMean,
    /// A quantization step failed for a tensor.
    #[error("quantizing {name}: {source}")]
    Quant {
        /// Tensor.
        name: String,
        /// Cause.
        source: QuantError,
    },
}

/// How weights are rounded to their per-channel grid.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
pub enum Rounding {
    /// GPTQ (Frantar et al. 2023, "OPTQ"): columns are rounded one at a time and each rounding
    /// error is compensated in the not-yet-rounded columns, weighted by the inverse Hessian
    /// `(XᵀX + λI)⁻¹` of the calibration inputs `X` of that layer. Same grid, same format;
    /// only which grid point each weight gets changes.
    Gptq,
    /// Round to nearest.
    Nearest,
}

/// Choices of the int8-weight export.
#[derive(Clone, Debug, PartialEq)]
pub struct QuantOptions {
    /// Width of every activation point ([`BITS_16`] or [`BITS_8`]), or one per point in
    /// [`ActPoint::index`] order.
    pub act_bits: ActBits,
    /// Weight rounding.
    pub rounding: Rounding,
    /// Integer LayerNorm and softmax (format version 3, `Precision::Int8IntNorm`): the
    /// LayerNorm gains and biases become I32 fixed-point multipliers
    /// (`agtrl_core::quant::intnorm`).
    pub int_norm: bool,
}

/// Activation widths.
#[derive(Clone, Debug, PartialEq)]
pub enum ActBits {
    /// The same width everywhere.
    All(u8),
    /// One width per activation point, [`ActPoint::index`] order.
    PerPoint(Vec<u8>),
}

impl Default for QuantOptions {
    /// 16-bit activations everywhere and GPTQ rounding: what reached ≥ 99 % greedy agreement
    /// (see `docs/DEPLOY.md`).
    fn default() -> Self {
        Self {
            act_bits: ActBits::All(BITS_16),
            rounding: Rounding::Gptq,
            int_norm: false,
        }
    }
}

impl QuantOptions {
    /// The activation widths as text (`"16"`, `"8"` or the per-point list).
    pub fn bits_label(&self) -> String {
        match &self.act_bits {
            ActBits::All(b) => b.to_string(),
            ActBits::PerPoint(v) => format!("{v:?}"),
        }
    }

    fn bits(&self, p: ActPoint) -> u8 {
        match &self.act_bits {
            ActBits::All(b) => *b,
            ActBits::PerPoint(v) => v.get(p.index()).copied().unwrap_or(BITS_16),
        }
    }
}

/// Share of the calibration values clipped at each end of an activation's range (the
/// `[q, 1 − q]` quantiles set the range instead of the min and max). 0: plain min/max — on the
/// paper-sized fixture, clipping 0.01 % or 0.1 % raised the max Q error and did not raise
/// agreement (measured with tests/accuracy.rs).
pub const CLIP_QUANTILE: f64 = CLIP_Q;
const CLIP_Q: f64 = 0.0;

/// Each calibrated 8-bit range is widened by this fraction of its width at both ends, so
/// observations slightly beyond what calibration saw are represented instead of saturating. 0:
/// with the f32 residual stream, margins of 5–20 % lowered held-out agreement (99.0 % → 98.4 %
/// at 10 %, format v1).
pub const RANGE_MARGIN: f32 = MARGIN;
const MARGIN: f32 = 0.0;

/// 16-bit points: the symmetric range is `max |v|` over the calibration values times this
/// factor, so values beyond what calibration saw do not saturate (16 bits leave the room: the
/// step is still `≈ 4·10⁻⁵ · max |v|`).
pub const RANGE_HEADROOM_16: f32 = HEADROOM_16;
const HEADROOM_16: f32 = 1.5;

/// Calibrated activation parameters: run the reference over `samples` and convert ranges
/// (16-bit points symmetric with [`RANGE_HEADROOM_16`], 8-bit points asymmetric).
pub fn calibrate(
    sd: &StateDict,
    samples: &[Sample],
    opts: &QuantOptions,
) -> Result<(Vec<ActQuant>, Ranges), QuantizeError> {
    if samples.is_empty() {
        return Err(QuantizeError::NoSamples);
    }
    let mut ranges = Ranges::new(sd.config.layers);
    for s in samples {
        forward(sd, &s.obs, &s.allow, Some(&mut ranges));
    }
    let acts = ActPoint::all(sd.config.layers)
        .map(|p| {
            let (lo, hi) = ranges.get(p, CLIP_QUANTILE);
            let r = if opts.bits(p) == BITS_8 {
                let pad = RANGE_MARGIN * (hi - lo);
                ActQuant::from_range(lo - pad, hi + pad)
            } else {
                ActQuant::symmetric16(lo * RANGE_HEADROOM_16, hi * RANGE_HEADROOM_16)
            };
            r.map_err(|source| QuantizeError::Quant {
                name: format!("activation {p:?}"),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((acts, ranges))
}

/// Builds the int8-weight tensor set of `sd` with the default [`QuantOptions`], calibrated on
/// `samples`.
pub fn quantize(sd: &StateDict, samples: &[Sample]) -> Result<Int8Tensors, QuantizeError> {
    quantize_with(sd, samples, &QuantOptions::default())
}

/// Builds the int8-weight tensor set of `sd` with `opts`, calibrated on `samples`.
pub fn quantize_with(
    sd: &StateDict,
    samples: &[Sample],
    opts: &QuantOptions,
) -> Result<Int8Tensors, QuantizeError> {
    let cfg = sd.config;
    let (acts, ranges) = calibrate(sd, samples, opts)?;
    debug_assert_eq!(acts.len(), activation_count(cfg.layers));
    let act = |p: ActPoint| acts[p.index()];
    let err = |name: &str| {
        let name = name.to_string();
        move |source| QuantizeError::Quant { name, source }
    };
    let mut by_name: BTreeMap<String, Data> = BTreeMap::new();
    let mut errors = Vec::new();
    by_name.insert(
        QTensor::Activations.to_string(),
        Data::F32(
            acts.iter()
                .flat_map(|a| [a.scale, a.zero_point as f32, f32::from(a.bits)])
                .collect(),
        ),
    );
    for site in linear_sites(&cfg) {
        let wname = site.weight.to_string();
        let w = sd.get(site.weight);
        let b = sd.get(site.bias);
        let (q, scales) = quantize_site(&site, w, &ranges, opts).map_err(err(&wname))?;
        let x_in = act(site.in_point);
        let mut bias = Vec::with_capacity(site.out);
        let mut requant = Vec::new();
        let mut max_abs_error = 0f32;
        for c in 0..site.out {
            let qrow = &q[c * site.inp..(c + 1) * site.inp];
            let wrow = &w[c * site.inp..(c + 1) * site.inp];
            for (qv, wv) in qrow.iter().zip(wrow) {
                max_abs_error = max_abs_error.max((wv - *qv as f32 * scales[c]).abs());
            }
            let wsum: i64 = qrow.iter().map(|v| i64::from(*v)).sum();
            let folded = fold_bias(b[c], x_in.scale, scales[c], x_in.zero_point, wsum)
                .map_err(err(&site.bias.to_string()))?;
            if !site.wide {
                let abs: i64 = qrow.iter().map(|v| i64::from(v.unsigned_abs())).sum();
                if !acc_fits_i32(folded, abs, x_in.code_abs_max()) {
                    return Err(QuantizeError::Quant {
                        name: format!("{wname} channel {c}"),
                        source: QuantError::BiasOverflow,
                    });
                }
            }
            bias.push(folded);
            if let Some(p) = site.out_point(c, cfg.hidden) {
                let real = f64::from(x_in.scale) * f64::from(scales[c]) / f64::from(act(p).scale);
                let m = quantize_multiplier(real).map_err(|e| QuantizeError::Quant {
                    name: wname.clone(),
                    source: QuantError::Multiplier(e),
                })?;
                if site.wide && m.shift > agtrl_core::quant::fixed::MAX_SHIFT_64 {
                    return Err(QuantizeError::Quant {
                        name: wname.clone(),
                        source: QuantError::Multiplier(
                            agtrl_core::quant::MultiplierError::TooLarge,
                        ),
                    });
                }
                requant.extend([m.multiplier, m.shift]);
            }
        }
        errors.push(TensorError {
            name: wname.clone(),
            max_abs_error,
            max_abs: w.iter().fold(0f32, |m, v| m.max(v.abs())),
            max_scale: scales.iter().fold(0f32, |m, v| m.max(*v)),
        });
        let (wdata, bdata) = if site.wide {
            (
                Data::I16(q.iter().map(|v| *v as i16).collect()),
                Data::I64(bias),
            )
        } else {
            (
                Data::I8(q.iter().map(|v| *v as i8).collect()),
                // acc_fits_i32 above bounds |bias| below 2^31.
                Data::I32(bias.iter().map(|v| *v as i32).collect()),
            )
        };
        by_name.insert(QTensor::Values(site.weight).to_string(), wdata);
        by_name.insert(QTensor::Values(site.bias).to_string(), bdata);
        by_name.insert(QTensor::Scale(site.weight).to_string(), Data::F32(scales));
        if site.out_points.is_some() {
            by_name.insert(
                QTensor::Requant(site.weight).to_string(),
                Data::I32(requant),
            );
        }
    }
    if opts.int_norm {
        int_norm_tensors(sd, &act, &mut by_name)?;
    }
    let mut tensors = Vec::new();
    for (t, _dtype, shape) in expected_int8_tensors_for(&cfg, opts.int_norm) {
        let name = t.to_string();
        let data = match by_name.remove(&name) {
            Some(d) => d,
            // LayerNorm parameters (and anything else f32) copy through.
            None => match t {
                QTensor::Values(key @ TensorKey::Layer(..)) => Data::F32(sd.get(key).to_vec()),
                _ => Data::F32(Vec::new()),
            },
        };
        tensors.push(OwnedTensor {
            name,
            shape: shape.dims().to_vec(),
            data,
        });
    }
    Ok(Int8Tensors {
        tensors,
        errors,
        activations: acts,
    })
}

/// The int-norm scheme's LayerNorm tensors: per norm the fixed-point `G`, `B` (I32, under the
/// LayerNorm's own names) and its shift `g` in `quant.norm_shifts`, from the f32 parameters and
/// the calibrated points exactly as the loader derives its constants.
fn int_norm_tensors(
    sd: &StateDict,
    act: &impl Fn(ActPoint) -> ActQuant,
    by_name: &mut BTreeMap<String, Data>,
) -> Result<(), QuantizeError> {
    use agtrl_core::config::AttentionKind;
    use agtrl_core::format::LayerTensor as T;
    use agtrl_core::quant::intnorm::{NormQ, quantize_norm};
    let cfg = sd.config;
    if matches!(cfg.attention, AttentionKind::Mean) {
        return Err(QuantizeError::IntNormMean);
    }
    let point = |a: ActQuant| {
        let c = if a.bits == BITS_16 { 1 << 15 } else { 1 << 8 };
        (a.scale, a.zero_point, c)
    };
    let mut shifts = Vec::new();
    for l in 0..cfg.layers {
        let p = |lp| act(ActPoint::Layer(l as u8, lp));
        let norms = [
            (
                act(ActPoint::layer_input(l)),
                p(LayerPoint::Mix),
                p(LayerPoint::Norm1),
                T::Norm1Weight,
                T::Norm1Bias,
            ),
            (
                p(LayerPoint::Norm1),
                p(LayerPoint::FfnOut),
                p(LayerPoint::Norm2),
                T::Norm2Weight,
                T::Norm2Bias,
            ),
        ];
        for (res, add, out, wt, bt) in norms {
            let (wk, bk) = (TensorKey::Layer(l as u8, wt), TensorKey::Layer(l as u8, bt));
            let fail = |source| QuantizeError::Quant {
                name: wk.to_string(),
                source,
            };
            let nq = NormQ::new(point(res), point(add), cfg.hidden, LN_EPS)
                .ok_or(fail(QuantError::BadScale))?;
            let (mut g, mut b) = (vec![0i32; cfg.hidden], vec![0i32; cfg.hidden]);
            let shift = quantize_norm((sd.get(wk), sd.get(bk)), out.scale, &nq, (&mut g, &mut b))
                .ok_or(fail(QuantError::BiasOverflow))?;
            shifts.push(shift);
            by_name.insert(wk.to_string(), Data::I32(g));
            by_name.insert(bk.to_string(), Data::I32(b));
        }
    }
    by_name.insert(QTensor::NormShifts.to_string(), Data::I32(shifts));
    Ok(())
}

/// Per-channel symmetric weights of one site (int16 for the wide embedding, int8 otherwise) as
/// `i32` codes, and their scales; GPTQ-rounded when asked and calibration inputs exist.
fn quantize_site(
    site: &LinearSite,
    w: &[f32],
    ranges: &Ranges,
    opts: &QuantOptions,
) -> Result<(Vec<i32>, Vec<f32>), QuantError> {
    let mut scales = vec![0f32; site.out];
    let q: Vec<i32> = if site.wide {
        let mut q = vec![0i16; w.len()];
        quantize_weights_per_channel_i16(w, site.out, &mut q, &mut scales)?;
        q.into_iter().map(i32::from).collect()
    } else {
        let mut q = vec![0i8; w.len()];
        quantize_weights_per_channel(w, site.out, &mut q, &mut scales)?;
        q.into_iter().map(i32::from).collect()
    };
    let inputs = &ranges.values[site.in_point.index()];
    if opts.rounding == Rounding::Nearest || inputs.len() < site.inp || site.inp == 0 {
        return Ok((q, scales));
    }
    let qmax = if site.wide { 32767 } else { 127 };
    Ok((gptq(w, site.out, site.inp, inputs, &scales, qmax), scales))
}

/// GPTQ with a fixed per-row grid (`scales`, `-qmax..=qmax`): `x` holds the calibration inputs
/// of the layer, `inp` values per row. Deterministic (f64, fixed order).
fn gptq(w: &[f32], out: usize, inp: usize, x: &[f32], scales: &[f32], qmax: i32) -> Vec<i32> {
    // H = XᵀX, damped by 1 % of its mean diagonal (and a tiny floor for all-zero inputs).
    let mut h = vec![0f64; inp * inp];
    for row in x.chunks_exact(inp) {
        for i in 0..inp {
            let xi = f64::from(row[i]);
            if xi == 0.0 {
                continue;
            }
            for j in 0..inp {
                h[i * inp + j] += xi * f64::from(row[j]);
            }
        }
    }
    let mean_diag = (0..inp).map(|i| h[i * inp + i]).sum::<f64>() / inp as f64;
    let damp = 0.01 * mean_diag + 1e-9;
    for i in 0..inp {
        h[i * inp + i] += damp;
    }
    // U = upper Cholesky factor of H⁻¹ (H⁻¹ = UᵀU).
    let Some(l) = cholesky(&h, inp) else {
        return round_nearest(w, inp, scales, qmax);
    };
    let mut linv = vec![0f64; inp * inp];
    for c in 0..inp {
        for i in 0..inp {
            let mut s = if i == c { 1.0 } else { 0.0 };
            for k in 0..i {
                s -= l[i * inp + k] * linv[k * inp + c];
            }
            linv[i * inp + c] = s / l[i * inp + i];
        }
    }
    let mut hinv = vec![0f64; inp * inp];
    for i in 0..inp {
        for j in 0..inp {
            hinv[i * inp + j] = (0..inp)
                .map(|k| linv[k * inp + i] * linv[k * inp + j])
                .sum();
        }
    }
    let Some(lh) = cholesky(&hinv, inp) else {
        return round_nearest(w, inp, scales, qmax);
    };
    let u = |i: usize, j: usize| lh[j * inp + i];
    let lim = f64::from(qmax);
    let mut q = vec![0i32; out * inp];
    for c in 0..out {
        let s = f64::from(scales[c]);
        let mut row: Vec<f64> = w[c * inp..(c + 1) * inp]
            .iter()
            .map(|v| f64::from(*v))
            .collect();
        for i in 0..inp {
            let code = (row[i] / s).round().clamp(-lim, lim);
            q[c * inp + i] = code as i32;
            let e = (row[i] - code * s) / u(i, i);
            for (j, r) in row.iter_mut().enumerate().skip(i + 1) {
                *r -= e * u(i, j);
            }
        }
    }
    q
}

fn round_nearest(w: &[f32], inp: usize, scales: &[f32], qmax: i32) -> Vec<i32> {
    let lim = qmax as f32;
    w.iter()
        .enumerate()
        .map(|(i, v)| (v / scales[i / inp]).round().clamp(-lim, lim) as i32)
        .collect()
}

/// Lower Cholesky factor of a symmetric `n × n` matrix, `None` unless positive definite.
fn cholesky(a: &[f64], n: usize) -> Option<Vec<f64>> {
    let mut l = vec![0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let s = a[i * n + j] - (0..j).map(|k| l[i * n + k] * l[j * n + k]).sum::<f64>();
            if i == j {
                if s <= 0.0 || !s.is_finite() {
                    return None;
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Some(l)
}
