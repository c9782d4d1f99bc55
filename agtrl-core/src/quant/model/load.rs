//! The validated int8 network: [`QModel`], a zero-copy view of an int8 container's tensors,
//! and its loader [`QModel::from_container`], which checks every tensor against the schema
//! and every scale, zero point, requantization and bias bound once, so the forward pass has
//! no error paths.

use super::schema::{NORM_TENSORS, sites};
use super::{ACT_COLS, ActPoint, LayerPoint, PROB_ONE, QTensor, QuantLoadError, ScaleProblem};
use super::{expected_int8_tensors_for, parse_int8_name};
use crate::config::{AttentionKind, MAX_LAYERS, ModelConfig};
use crate::format::{Container, LayerTensor, Precision, TensorKey, TensorView};
use crate::le::{I16s, LeF32, LeI64s};
use crate::quant::fixed::{ACC64_LIMIT, MAX_SHIFT_64, QuantizedMultiplier, quantize_multiplier};
use crate::quant::intnorm::{NormQ, softmax_multiplier};
use crate::quant::kernels::{I8s, LeI32s, LinearQ};
use crate::quant::{ActQuant, BIAS64_LIMIT, BITS_8, BITS_16, acc_fits_i32};

/// One quantized linear layer of a validated model (weights, folded biases, requantization, and
/// the f32 per-channel weight scales).
#[derive(Clone, Copy, Debug, Default)]
pub struct QLinear<'a> {
    /// Kernel view.
    pub linear: LinearQ<'a>,
    /// `[out]` f32 weight scales.
    pub w_scale: LeF32<'a>,
}

/// The embedding of a validated model: int16 weights, int64 biases (input zero point folded
/// in), 64-bit requantization, f32 weight scales.
#[derive(Clone, Copy, Debug, Default)]
pub struct QEmbed<'a> {
    /// Input features (`feat_dim`).
    pub in_features: usize,
    /// Output features (`hidden`).
    pub out_features: usize,
    /// `[hidden, feat_dim]` int16.
    pub weights: I16s<'a>,
    /// `[hidden]` int64.
    pub bias: LeI64s<'a>,
    /// `[hidden, 2]` `(multiplier, shift)` for [`QuantizedMultiplier::apply_64`].
    pub requant: LeI32s<'a>,
    /// `[hidden]` f32 weight scales.
    pub w_scale: LeF32<'a>,
}

impl QEmbed<'_> {
    /// `bias[c] + Σ_k x[k] w[c][k]` in int64 (exact: the loader bounds it below `2^47`).
    #[inline]
    pub fn accumulate(&self, x: &[i16], c: usize) -> i64 {
        let k = self.in_features;
        let row = self.weights.slice(c * k, k).unwrap_or_default();
        x.iter()
            .take(k)
            .zip(row.iter())
            .fold(self.bias.get(c), |acc, (xi, wi)| {
                acc + i64::from(*xi) * i64::from(wi)
            })
    }
}

/// One validated int8 layer.
#[derive(Clone, Copy, Debug, Default)]
pub struct QLayer<'a> {
    /// `in_proj` (Softmax / Uniform) or `message` (Mean).
    pub mix_in: QLinear<'a>,
    /// `out_proj` (Softmax / Uniform); unused for Mean.
    pub out_proj: QLinear<'a>,
    /// `linear1`.
    pub linear1: QLinear<'a>,
    /// `linear2`.
    pub linear2: QLinear<'a>,
    /// `norm1.weight`, `norm1.bias`, `norm2.weight`, `norm2.bias` (f32 `[H]` each).
    pub norms: [LeF32<'a>; 4],
    /// Requantization of `p·v` (Q15 × value units) to context units.
    pub ctx_requant: QuantizedMultiplier,
    /// Int-norm files: the two integer LayerNorms' load-time constants (norm1, norm2).
    pub int_norm: [NormQ; 2],
    /// Int-norm files: `G`, `B` of norm1 then norm2 (I32 `[H]` each, same order as `norms`).
    pub norms_int: [LeI32s<'a>; 4],
    /// Int-norm files: the output shift `g` of norm1 and norm2.
    pub norm_shift: [i32; 2],
    /// Int-norm files: the softmax exponent's multiplier (`α·log2 e·2^12`).
    pub score_rq: QuantizedMultiplier,
}

/// A validated zero-copy view of an int8 network (built once at load) with room for `L`
/// layers.
///
/// `L` defaults to [`MAX_LAYERS`], which holds every valid config
/// ([`QModel::from_container`]); a firmware that knows its model can hold exactly its layer
/// count ([`QModel::from_container_with_capacity`]): each slot is a [`QLayer`], a few hundred
/// bytes of RAM wherever the model is held (and built, on the loader's stack).
#[derive(Clone, Copy, Debug)]
pub struct QModel<'a, const L: usize = MAX_LAYERS> {
    pub(super) config: ModelConfig,
    pub(super) acts: LeF32<'a>,
    pub(super) embed: QEmbed<'a>,
    pub(super) layers: [QLayer<'a>; L],
    pub(super) head: QLinear<'a>,
    pub(super) int_norm: bool,
}

fn find<'a>(c: &Container<'a>, t: QTensor) -> Option<TensorView<'a>> {
    c.tensors().find(|v| parse_int8_name(v.name) == Some(t))
}

/// Steps 1 and 2 of [`QModel::from_container_with_capacity`]: the table holds exactly the
/// tensors of an int8 network with `config` (no unknown names, no duplicates), each with the
/// expected dtype and shape.
#[inline(never)]
fn check_tensor_set(
    c: &Container<'_>,
    config: &ModelConfig,
    int_norm: bool,
) -> Result<(), QuantLoadError> {
    let expected_int8_tensors = |cfg| expected_int8_tensors_for(cfg, int_norm);
    // 1. The table holds exactly the expected set: no unknown names, no duplicates.
    for (index, v) in c.tensors().enumerate() {
        let known = parse_int8_name(v.name).filter(|t| {
            // A `for` over `next`, which step 2's loop runs too, rather than `any`: its own
            // `try_fold` through the whole adapter chain is 1.6 KB more code on thumbv6m.
            let mut found = false;
            for (e, _, _) in expected_int8_tensors(config) {
                if e == *t {
                    found = true;
                    break;
                }
            }
            found
        });
        let Some(t) = known else {
            return Err(QuantLoadError::Unknown {
                index: index as u32,
            });
        };
        if c.tensors()
            .take(index)
            .any(|w| parse_int8_name(w.name) == Some(t))
        {
            return Err(QuantLoadError::Duplicate(t));
        }
    }
    // 2. Every expected tensor present with the right dtype and shape.
    for (t, dtype, shape) in expected_int8_tensors(config) {
        let v = find(c, t).ok_or(QuantLoadError::Missing(t))?;
        if v.dtype != dtype {
            return Err(QuantLoadError::WrongDtype {
                tensor: t,
                expected: dtype,
                found: v.dtype,
            });
        }
        if v.shape != shape {
            return Err(QuantLoadError::ShapeMismatch {
                tensor: t,
                expected: shape,
                found: v.shape,
            });
        }
    }
    Ok(())
}

fn check_scale(tensor: QTensor, element: usize, s: f32) -> Result<(), QuantLoadError> {
    let problem = if !s.is_finite() {
        ScaleProblem::NonFinite
    } else if s == 0.0 {
        ScaleProblem::Zero
    } else if s < 0.0 {
        ScaleProblem::Negative
    } else {
        return Ok(());
    };
    Err(QuantLoadError::BadScale {
        tensor,
        element: element as u32,
        problem,
    })
}

impl<'a> QModel<'a> {
    /// Validates an int8 container (its precision tag already read as `Int8` or
    /// `Int8IntNorm` and its config already validated) into a model with [`MAX_LAYERS`] layer
    /// slots, enough for every valid config; see
    /// [`QModel::from_container_with_capacity`] for the checks.
    ///
    /// # Errors
    /// The first [`QuantLoadError`] found.
    #[inline]
    pub fn from_container(c: &Container<'a>) -> Result<Self, QuantLoadError> {
        Self::from_container_with_capacity(c)
    }
}

impl<'a, const L: usize> QModel<'a, L> {
    /// Validates an int8 container (its precision tag already read as `Int8` and its config
    /// already validated): the exact tensor set, every dtype and shape, every scale (finite,
    /// `> 0`), every zero point, every `(multiplier, shift)` (canonical and equal to what the
    /// stored scales give), every bias bound and every LayerNorm parameter; into a model with
    /// `L` layer slots (`QModel::<'_, 2>::from_container_with_capacity(&c)` for the paper's
    /// network).
    ///
    /// # Errors
    /// [`QuantLoadError::TooManyLayers`] when the config has more than `L` layers, else the
    /// first [`QuantLoadError`] found.
    // Not inlined into `Model::from_bytes`: its frame (the model under construction and the
    // validation's temporaries) then never adds to the f32 loader's on the stack.
    #[inline(never)]
    pub fn from_container_with_capacity(c: &Container<'a>) -> Result<Self, QuantLoadError> {
        let config = *c.config();
        if config.layers > L {
            return Err(QuantLoadError::TooManyLayers {
                layers: config.layers as u32,
                capacity: L as u32,
            });
        }
        let int_norm = c.precision() == Precision::Int8IntNorm;
        if int_norm && matches!(config.attention, AttentionKind::Mean) {
            return Err(QuantLoadError::IntNormMean);
        }
        // 1.–2. The tensor set, dtypes and shapes; then the model. Two calls, not inlined, so
        // that the first one's iterator state has left the stack when the model is built.
        check_tensor_set(c, &config, int_norm)?;
        Self::build(c, config, int_norm)
    }

    /// Steps 3–5 of [`QModel::from_container_with_capacity`], on a table that has passed
    /// steps 1–2 ([`check_tensor_set`]).
    #[inline(never)]
    fn build(
        c: &Container<'a>,
        config: ModelConfig,
        int_norm: bool,
    ) -> Result<Self, QuantLoadError> {
        let get = |t: QTensor| find(c, t).map(|v| v.data).ok_or(QuantLoadError::Missing(t));
        // 3. Activation scales, zero points and widths.
        let acts = LeF32::new(get(QTensor::Activations)?).unwrap_or_default();
        for p in 0..acts.len() / ACT_COLS {
            let at = ACT_COLS * p;
            check_scale(QTensor::Activations, at, acts.at(at))?;
            let bits = acts.at(at + 2);
            let wide = if bits == f32::from(BITS_8) {
                false
            } else if bits == f32::from(BITS_16) {
                true
            } else {
                return Err(QuantLoadError::BadBits { point: p as u32 });
            };
            let zp = acts.at(at + 1);
            let zp_ok = if wide {
                zp == 0.0
            } else {
                (-128.0..=127.0).contains(&zp) && libm::roundf(zp) == zp
            };
            if !zp_ok {
                return Err(QuantLoadError::BadZeroPoint { point: p as u32 });
            }
        }
        let act = |p: ActPoint| act_at(acts, p);
        // 4. Linear sites.
        let mut model = Self {
            config,
            acts,
            embed: QEmbed::default(),
            layers: [QLayer::default(); L],
            head: QLinear::default(),
            int_norm,
        };
        for s in sites(&config) {
            let w = get(QTensor::Values(s.weight))?;
            let b = get(QTensor::Values(s.bias))?;
            let ws = LeF32::new(get(QTensor::Scale(s.weight))?).unwrap_or_default();
            let rq = match s.out_points {
                Some(_) => LeI32s(get(QTensor::Requant(s.weight))?),
                None => LeI32s(&[]),
            };
            let x_in = act(s.in_point);
            for ch in 0..s.out {
                let scale = ws.at(ch);
                check_scale(QTensor::Scale(s.weight), ch, scale)?;
                if s.wide {
                    // |acc| <= |b| + inp · 2^15 · 2^15 < 2^46 + 2^40 < 2^47 (inp <= 1024).
                    if LeI64s::new(b).unwrap_or_default().get(ch).unsigned_abs()
                        >= BIAS64_LIMIT as u64
                    {
                        return Err(QuantLoadError::BiasOutOfRange {
                            tensor: QTensor::Values(s.bias),
                            channel: ch as u32,
                        });
                    }
                    debug_assert!((s.inp as i64) << 30 < ACC64_LIMIT - BIAS64_LIMIT);
                } else {
                    let wsum: i64 = I8s(w)
                        .window(ch * s.inp, s.inp)
                        .iter()
                        .map(|v| i64::from((*v as i8).unsigned_abs()))
                        .sum();
                    let bias = i64::from(LeI32s(b).get(ch));
                    if !acc_fits_i32(bias, wsum, x_in.code_abs_max()) {
                        return Err(QuantLoadError::AccumulatorOverflow {
                            tensor: QTensor::Values(s.weight),
                            channel: ch as u32,
                        });
                    }
                }
                let Some(out_point) = s.out_point(ch, config.hidden) else {
                    continue;
                };
                let stored = QuantizedMultiplier {
                    multiplier: rq.get(2 * ch),
                    shift: rq.get(2 * ch + 1),
                };
                let tensor = QTensor::Requant(s.weight);
                let wide_ok = !s.wide || (stored.multiplier >= 0 && stored.shift <= MAX_SHIFT_64);
                if !stored.is_canonical() || !wide_ok {
                    return Err(QuantLoadError::BadRequant {
                        tensor,
                        channel: ch as u32,
                    });
                }
                let real =
                    f64::from(x_in.scale) * f64::from(scale) / f64::from(act(out_point).scale);
                let want = quantize_multiplier(real)
                    .map_err(|_| QuantLoadError::ScaleRatioTooLarge { tensor })?;
                if want != stored {
                    return Err(QuantLoadError::RequantMismatch {
                        tensor,
                        channel: ch as u32,
                    });
                }
            }
            if s.wide {
                model.embed = QEmbed {
                    in_features: s.inp,
                    out_features: s.out,
                    weights: I16s::new(w).unwrap_or_default(),
                    bias: LeI64s::new(b).unwrap_or_default(),
                    requant: rq,
                    w_scale: ws,
                };
                continue;
            }
            let q = QLinear {
                linear: LinearQ {
                    in_features: s.inp,
                    out_features: s.out,
                    weights: I8s(w),
                    bias: LeI32s(b),
                    requant: rq,
                },
                w_scale: ws,
            };
            match s.weight {
                TensorKey::HeadWeight => model.head = q,
                TensorKey::Layer(l, t) => {
                    if let Some(layer) = model.layers.get_mut(usize::from(l)) {
                        match t {
                            LayerTensor::InProjWeight | LayerTensor::MessageWeight => {
                                layer.mix_in = q
                            }
                            LayerTensor::OutProjWeight => layer.out_proj = q,
                            LayerTensor::Linear1Weight => layer.linear1 = q,
                            _ => layer.linear2 = q,
                        }
                    }
                }
                _ => {}
            }
        }
        // 5. LayerNorm parameters and the p·v requantization of every layer.
        for (l, layer) in model
            .layers
            .iter_mut()
            .enumerate()
            .take(config.layers.min(L))
        {
            if int_norm {
                let shifts = LeI32s(get(QTensor::NormShifts)?);
                let p = |lp| act(ActPoint::Layer(l as u8, lp));
                // Largest |code − zero point|: 2^15 (16 bits) or 255 (8-bit affine), rounded up.
                let point = |a: ActQuant| {
                    let c = if a.bits == BITS_16 { 1 << 15 } else { 1 << 8 };
                    (a.scale, a.zero_point, c)
                };
                let ins = [
                    (act(ActPoint::layer_input(l)), p(LayerPoint::Mix)),
                    (p(LayerPoint::Norm1), p(LayerPoint::FfnOut)),
                ];
                let slots = layer
                    .int_norm
                    .iter_mut()
                    .zip(layer.norm_shift.iter_mut())
                    .zip(layer.norms_int.chunks_exact_mut(2))
                    .zip(NORM_TENSORS.chunks_exact(2));
                for (n, ((((nq_slot, g_slot), gb_slot), names), (res, add))) in
                    slots.zip(ins).enumerate()
                {
                    let nq = NormQ::new(point(res), point(add), config.hidden, super::LN_EPS)
                        .ok_or(QuantLoadError::IntNormScales { layer: l as u32 })?;
                    let g = shifts.get(2 * l + n);
                    let &[wt, bt] = names else {
                        continue;
                    };
                    let key = QTensor::Values(TensorKey::Layer(l as u8, wt));
                    let gain = LeI32s(get(key)?);
                    let bias = LeI32s(get(QTensor::Values(TensorKey::Layer(l as u8, bt)))?);
                    for ch in 0..config.hidden {
                        if !nq.channel_fits(gain.get(ch), bias.get(ch), g) {
                            return Err(QuantLoadError::NormOverflow {
                                tensor: key,
                                channel: ch as u32,
                            });
                        }
                    }
                    *nq_slot = nq;
                    *g_slot = g;
                    if let [gs, bs] = gb_slot {
                        *gs = gain;
                        *bs = bias;
                    }
                }
                if !matches!(config.attention, AttentionKind::Mean) {
                    let dh = (config.hidden / config.heads.max(1)) as f64;
                    let alpha = f64::from(p(LayerPoint::Query).scale)
                        * f64::from(p(LayerPoint::Key).scale)
                        / libm::sqrt(dh);
                    layer.score_rq = softmax_multiplier(alpha)
                        .ok_or(QuantLoadError::IntNormScales { layer: l as u32 })?;
                }
            }
            for (slot, t) in layer.norms.iter_mut().zip(NORM_TENSORS) {
                if int_norm {
                    break;
                }
                let key = QTensor::Values(TensorKey::Layer(l as u8, t));
                let v = LeF32::new(get(key)?).unwrap_or_default();
                for i in 0..v.len() {
                    if !v.at(i).is_finite() {
                        return Err(QuantLoadError::NonFinite {
                            tensor: key,
                            element: i as u32,
                        });
                    }
                }
                *slot = v;
            }
            if !matches!(config.attention, AttentionKind::Mean) {
                let p = |lp| act(ActPoint::Layer(l as u8, lp));
                let real = f64::from(p(LayerPoint::Value).scale)
                    / f64::from(PROB_ONE)
                    / f64::from(p(LayerPoint::Context).scale);
                layer.ctx_requant =
                    quantize_multiplier(real).map_err(|_| QuantLoadError::ScaleRatioTooLarge {
                        tensor: QTensor::Activations,
                    })?;
            }
        }
        Ok(model)
    }

    /// The network's config.
    pub const fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// `true` for an int-norm file ([`Precision::Int8IntNorm`]): integer LayerNorm and softmax.
    pub const fn int_norm(&self) -> bool {
        self.int_norm
    }

    /// Quantization parameters of one activation point.
    pub fn activation(&self, p: ActPoint) -> ActQuant {
        act_at(self.acts, p)
    }

    /// Layer `l`'s validated tensors (`None` past the config's layer count), e.g. to run one
    /// of its linear layers alone through [`LinearQ::requant_i16`].
    pub fn layer(&self, l: usize) -> Option<&QLayer<'a>> {
        self.layers.get(l).filter(|_| l < self.config.layers)
    }
}

fn act_at(acts: LeF32<'_>, p: ActPoint) -> ActQuant {
    let i = ACT_COLS * p.index();
    ActQuant {
        scale: acts.at(i),
        zero_point: acts.at(i + 1) as i32,
        bits: if acts.at(i + 2) == f32::from(BITS_16) {
            BITS_16
        } else {
            BITS_8
        },
    }
}
