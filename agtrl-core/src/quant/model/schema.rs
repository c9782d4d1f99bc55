//! The int8 network's tensor schema: its activation points ([`ActPoint`]), its linear sites
//! ([`LinearSite`], [`linear_sites`]) and the exact set of named tensors an int8 file holds
//! ([`expected_int8_tensors`], [`parse_int8_name`]). The exporter builds the int8 tensors from
//! this list; the loader checks a file against it.

use core::fmt;

use crate::config::{AttentionKind, MAX_LAYERS, ModelConfig};
use crate::format::{DType, LayerTensor, Shape, TensorKey};

/// Name of the `[2 + 9 × layers, 3]` f32 tensor of activation `(scale, zero_point, bits)`
/// triples, in [`ActPoint::index`] order.
pub const ACTIVATIONS: &str = "quant.activations";
/// Name of the `[layers, 2]` I32 tensor of integer-LayerNorm output shifts `g` (norm1, norm2 per
/// layer) of an int-norm file ([`crate::format::Precision::Int8IntNorm`]).
pub const NORM_SHIFTS: &str = "quant.norm_shifts";
/// Columns of [`ACTIVATIONS`]: scale, zero point, bits.
pub const ACT_COLS: usize = 3;
/// Suffix of a weight's per-output-channel f32 scale tensor (`embed.weight.scale`).
pub const SCALE_SUFFIX: &str = ".scale";
/// Suffix of a weight's `[out, 2]` i32 `(multiplier, shift)` tensor (`embed.weight.requant`).
pub const REQUANT_SUFFIX: &str = ".requant";
/// Fixed-point scale of attention probabilities: `p` is carried as `round(p × 2^15)`.
pub const PROB_ONE: i32 = 1 << 15;
/// Activation points per layer.
pub const POINTS_PER_LAYER: usize = 9;

/// A calibrated activation tensor (one `(scale, zero_point)` pair in [`ACTIVATIONS`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ActPoint {
    /// The observation rows as given to the step.
    Input,
    /// `relu(embed(obs))`, the input of layer 0.
    Embed,
    /// A point inside layer `L`.
    Layer(u8, LayerPoint),
}

/// Activation points inside one layer, in storage order.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum LayerPoint {
    /// Attention queries (in_proj rows `0..H`).
    Query,
    /// Attention keys (in_proj rows `H..2H`).
    Key,
    /// Attention values (in_proj rows `2H..3H`).
    Value,
    /// Attention context (heads concatenated, before out_proj); for [`AttentionKind::Mean`] the
    /// aggregate `h_v + mean_{u ∈ N(v)} h_u` fed to `message`.
    Context,
    /// Output of out_proj (or of `relu(message(..))`).
    Mix,
    /// `norm1(x + mix)`.
    Norm1,
    /// `relu(linear1(norm1))`.
    FfnHidden,
    /// `linear2(ffn hidden)`.
    FfnOut,
    /// `norm2(norm1 + ffn out)`, the next layer's input.
    Norm2,
}

impl LayerPoint {
    const ALL: [Self; POINTS_PER_LAYER] = [
        Self::Query,
        Self::Key,
        Self::Value,
        Self::Context,
        Self::Mix,
        Self::Norm1,
        Self::FfnHidden,
        Self::FfnOut,
        Self::Norm2,
    ];
}

impl ActPoint {
    /// Row of this point in [`ACTIVATIONS`].
    pub const fn index(self) -> usize {
        match self {
            Self::Input => 0,
            Self::Embed => 1,
            Self::Layer(l, p) => 2 + POINTS_PER_LAYER * l as usize + p as usize,
        }
    }

    /// The input of layer `l` (the embedding for layer 0, else the previous `norm2`).
    pub const fn layer_input(l: usize) -> Self {
        if l == 0 {
            Self::Embed
        } else {
            Self::Layer((l - 1) as u8, LayerPoint::Norm2)
        }
    }

    /// All points of a network with `layers` layers, in storage order.
    pub fn all(layers: usize) -> impl Iterator<Item = Self> {
        [Self::Input, Self::Embed]
            .into_iter()
            .chain((0..layers.min(MAX_LAYERS)).flat_map(|l| {
                LayerPoint::ALL
                    .into_iter()
                    .map(move |p| Self::Layer(l as u8, p))
            }))
    }
}

/// Number of activation points of a network with `layers` layers.
pub const fn activation_count(layers: usize) -> usize {
    2 + POINTS_PER_LAYER * layers
}

/// One int8 tensor, for error messages: a weight or bias by its PyTorch name, or one of the
/// quantization tensors that accompany a weight.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QTensor {
    /// A network tensor under its PyTorch name (i8 weight, i32 bias or f32 LayerNorm parameter).
    Values(TensorKey),
    /// `<weight>.scale`: f32 per-output-channel weight scales.
    Scale(TensorKey),
    /// `<weight>.requant`: i32 `(multiplier, shift)` per output channel.
    Requant(TensorKey),
    /// [`ACTIVATIONS`].
    Activations,
    /// [`NORM_SHIFTS`] (int-norm files only).
    NormShifts,
}

impl fmt::Display for QTensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Values(k) => write!(f, "{k}"),
            Self::Scale(k) => write!(f, "{k}{SCALE_SUFFIX}"),
            Self::Requant(k) => write!(f, "{k}{REQUANT_SUFFIX}"),
            Self::Activations => f.write_str(ACTIVATIONS),
            Self::NormShifts => f.write_str(NORM_SHIFTS),
        }
    }
}

/// One quantized linear layer of the int8 network: which tensors it uses and where its input
/// and output quantization live (the exporter builds the int8 tensors from this list).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LinearSite {
    /// The weight (PyTorch name).
    pub weight: TensorKey,
    /// The bias (PyTorch name).
    pub bias: TensorKey,
    /// Output features.
    pub out: usize,
    /// Input features.
    pub inp: usize,
    /// Activation point of the input.
    pub in_point: ActPoint,
    /// `true` for the embedding: int16 weights, int64 bias and accumulator, 64-bit
    /// requantization. Every other site has int8 weights, an int32 bias and accumulator.
    pub wide: bool,
    /// Output points: `None` for the head (dequantized in f32), else the point of output
    /// channel `c` is `out_points[c / hidden]` (in_proj maps its thirds to Q, K, V; every other
    /// site has three equal entries).
    pub out_points: Option<[ActPoint; 3]>,
}

impl LinearSite {
    /// The activation point output channel `c` is quantized to (`None` for the head).
    pub fn out_point(&self, c: usize, hidden: usize) -> Option<ActPoint> {
        let points = self.out_points?;
        points.get(c / hidden.max(1)).copied().or(Some(points[0]))
    }
}

use LinearSite as Site;

/// The linear sites of an int8 network with `config`, in PyTorch state_dict order.
pub fn linear_sites(config: &ModelConfig) -> impl Iterator<Item = LinearSite> + '_ {
    sites(config)
}

fn layer_key(l: usize, t: LayerTensor) -> TensorKey {
    TensorKey::Layer(l as u8, t)
}

pub(super) fn sites(config: &ModelConfig) -> impl Iterator<Item = Site> + '_ {
    let (d, h, f, a) = (config.feat_dim, config.hidden, config.ffn, config.n_actions);
    let layers = config.layers.min(MAX_LAYERS);
    let mean = matches!(config.attention, AttentionKind::Mean);
    let embed = Site {
        weight: TensorKey::EmbedWeight,
        bias: TensorKey::EmbedBias,
        out: h,
        inp: d,
        in_point: ActPoint::Input,
        wide: true,
        out_points: Some([ActPoint::Embed; 3]),
    };
    let per_layer = (0..layers).flat_map(move |l| {
        let p = |lp| ActPoint::Layer(l as u8, lp);
        let mix = if mean {
            Site {
                weight: layer_key(l, LayerTensor::MessageWeight),
                bias: layer_key(l, LayerTensor::MessageBias),
                out: h,
                inp: h,
                in_point: p(LayerPoint::Context),
                wide: false,
                out_points: Some([p(LayerPoint::Mix); 3]),
            }
        } else {
            Site {
                weight: layer_key(l, LayerTensor::InProjWeight),
                bias: layer_key(l, LayerTensor::InProjBias),
                out: 3 * h,
                inp: h,
                in_point: ActPoint::layer_input(l),
                wide: false,
                out_points: Some([
                    p(LayerPoint::Query),
                    p(LayerPoint::Key),
                    p(LayerPoint::Value),
                ]),
            }
        };
        let out_proj = (!mean).then_some(Site {
            weight: layer_key(l, LayerTensor::OutProjWeight),
            bias: layer_key(l, LayerTensor::OutProjBias),
            out: h,
            inp: h,
            in_point: p(LayerPoint::Context),
            wide: false,
            out_points: Some([p(LayerPoint::Mix); 3]),
        });
        let l1 = Site {
            weight: layer_key(l, LayerTensor::Linear1Weight),
            bias: layer_key(l, LayerTensor::Linear1Bias),
            out: f,
            inp: h,
            in_point: p(LayerPoint::Norm1),
            wide: false,
            out_points: Some([p(LayerPoint::FfnHidden); 3]),
        };
        let l2 = Site {
            weight: layer_key(l, LayerTensor::Linear2Weight),
            bias: layer_key(l, LayerTensor::Linear2Bias),
            out: h,
            inp: f,
            in_point: p(LayerPoint::FfnHidden),
            wide: false,
            out_points: Some([p(LayerPoint::FfnOut); 3]),
        };
        [Some(mix), out_proj, Some(l1), Some(l2)]
            .into_iter()
            .flatten()
    });
    let head = Site {
        weight: TensorKey::HeadWeight,
        bias: TensorKey::HeadBias,
        out: a,
        inp: h,
        in_point: ActPoint::layer_input(layers),
        wide: false,
        out_points: None,
    };
    core::iter::once(embed)
        .chain(per_layer)
        .chain(core::iter::once(head))
}

pub(super) const NORM_TENSORS: [LayerTensor; 4] = [
    LayerTensor::Norm1Weight,
    LayerTensor::Norm1Bias,
    LayerTensor::Norm2Weight,
    LayerTensor::Norm2Bias,
];

/// Every int8 tensor a network with `config` needs, with its dtype and shape, in the order the
/// exporter writes them: `quant.activations`, then per linear site (PyTorch order) weight, bias,
/// `.scale`, `.requant` (no `.requant` for the head), with each layer's four LayerNorm tensors
/// after its linear sites. The embedding's weight is I16 and its bias I64; every other weight
/// I8 with an I32 bias.
pub fn expected_int8_tensors(
    config: &ModelConfig,
) -> impl Iterator<Item = (QTensor, DType, Shape)> + '_ {
    expected_int8_tensors_for(config, false)
}

/// [`expected_int8_tensors`] of either int8 scheme: with `int_norm`
/// ([`crate::format::Precision::Int8IntNorm`]) [`NORM_SHIFTS`] follows `quant.activations` and
/// the LayerNorm weights and biases are I32 (the fixed-point `G_i`, `B_i` of
/// [`crate::quant::intnorm`]) instead of F32.
pub fn expected_int8_tensors_for(
    config: &ModelConfig,
    int_norm: bool,
) -> impl Iterator<Item = (QTensor, DType, Shape)> + '_ {
    let shape = |dims: &[usize]| {
        let mut buf = [0u32; 2];
        for (b, d) in buf.iter_mut().zip(dims) {
            *b = u32::try_from(*d).unwrap_or(u32::MAX);
        }
        buf.get(..dims.len()).and_then(Shape::new)
    };
    let acts = core::iter::once((
        QTensor::Activations,
        DType::F32,
        shape(&[activation_count(config.layers.min(MAX_LAYERS)), ACT_COLS]),
    ));
    let layers = config.layers.min(MAX_LAYERS);
    let shifts = int_norm
        .then(|| (QTensor::NormShifts, DType::I32, shape(&[layers, 2])))
        .into_iter();
    let norm_dtype = if int_norm { DType::I32 } else { DType::F32 };
    let linear = sites(config).flat_map(move |s| {
        let requant = s
            .out_points
            .map(|_| (QTensor::Requant(s.weight), DType::I32, shape(&[s.out, 2])));
        let after_l2 = match s.weight {
            TensorKey::Layer(l, LayerTensor::Linear2Weight) if usize::from(l) < layers => Some(l),
            _ => None,
        };
        let (wt, bt) = if s.wide {
            (DType::I16, DType::I64)
        } else {
            (DType::I8, DType::I32)
        };
        [
            Some((QTensor::Values(s.weight), wt, shape(&[s.out, s.inp]))),
            Some((QTensor::Values(s.bias), bt, shape(&[s.out]))),
            Some((QTensor::Scale(s.weight), DType::F32, shape(&[s.out]))),
            requant,
        ]
        .into_iter()
        .flatten()
        .chain(after_l2.into_iter().flat_map(move |l| {
            NORM_TENSORS.into_iter().map(move |t| {
                (
                    QTensor::Values(TensorKey::Layer(l, t)),
                    norm_dtype,
                    shape(&[config.hidden]),
                )
            })
        }))
    });
    // Rank 1 and 2 shapes always exist, so the filter never drops an entry.
    acts.chain(shifts)
        .chain(linear)
        .filter_map(|(t, d, s)| Some((t, d, s?)))
}

/// Parse a stored name into a [`QTensor`] (`None` if it cannot be an int8 tensor at all).
pub fn parse_int8_name(name: &str) -> Option<QTensor> {
    if name == ACTIVATIONS {
        return Some(QTensor::Activations);
    }
    if name == NORM_SHIFTS {
        return Some(QTensor::NormShifts);
    }
    if let Some(base) = name.strip_suffix(SCALE_SUFFIX) {
        return TensorKey::parse(base).map(QTensor::Scale);
    }
    if let Some(base) = name.strip_suffix(REQUANT_SUFFIX) {
        return TensorKey::parse(base).map(QTensor::Requant);
    }
    TensorKey::parse(name).map(QTensor::Values)
}
