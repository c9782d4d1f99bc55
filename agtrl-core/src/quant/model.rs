//! The int8 network: its tensor set, load-time validation ([`QModel::from_container`]) and the
//! forward pass ([`QModel::forward`]).
//!
//! # Where each step runs (and what it needs from the target)
//! "act" is an activation code, 16-bit symmetric or 8-bit affine per point as the file says
//! (the exporter's default: 16 bits everywhere), always held in an `i16`.
//!
//! | step | arithmetic |
//! |---|---|
//! | input quantization (`obs` f32 → act) | f32 divide + round per feature |
//! | embed | **act × int16 weights → int64, TFLite int64 requantization** (`feat_dim × hidden` MACs) |
//! | in_proj, out_proj / message, linear1, linear2 | **act × int8 weights → int32, integer requantization** |
//! | attention scores `q·k` | **act × act → int64** |
//! | softmax over allowed keys | f32 (`libm::expf`), probabilities then rounded to Q15 |
//! | attention-weighted values `p·v` | **Q15 × act → int32, integer requantization** |
//! | residual add + LayerNorm | f32 (dequantize, normalize with `libm::sqrtf`, requantize) |
//! | head | act × int8 → int32, then one f32 multiply per action (Q values are f32) |
//!
//! All MACs of the linear layers and of `q·k`, `p·v` are integer. Softmax, LayerNorm and the
//! input/output conversions are the documented mixed-precision part: `O(rows² · heads)` exps and
//! `O(rows · hidden)` flops per layer, a few percent of the step on a Cortex-M4F. On a target
//! without an FPU (thumbv6m) they run in soft float — correct and identical, only slower.
//!
//! **Bit-identical on host and microcontroller.** The integer parts are exact by construction.
//! The f32 parts use only IEEE-754 operations that are correctly rounded on every target (`+ - * /`),
//! `libm`'s software `expf`/`sqrtf`/`roundf` (the same Rust code everywhere, never a platform
//! libm), a fixed evaluation order, and Rust never contracts `a * b + c` into an FMA. So the same
//! model and inputs give the same bits on x86-64, thumbv7em-none-eabihf and thumbv6m-none-eabi.

use core::fmt;

use core::ops::Range;

use super::fixed::{
    ACC64_LIMIT, MAX_SHIFT, MAX_SHIFT_64, MIN_SHIFT, Multiplier64, QuantizedMultiplier, i64_to_f32,
    quantize_multiplier, round_to_i32,
};
use super::kernels::{I8s, LeI32s, LinearQ, OutCodes, Requant, dot_i16_i64, dot_i16_le_i64};
use super::{ActQuant, BIAS64_LIMIT, BITS_8, BITS_16, acc_fits_i32};
use crate::config::{AttentionKind, MAX_LAYERS, MAX_ROWS, ModelConfig};
use crate::format::{Container, DType, LayerTensor, LeF32, Shape, TensorKey, TensorView};

/// Name of the `[2 + 9 × layers, 3]` f32 tensor of activation `(scale, zero_point, bits)`
/// triples, in [`ActPoint::index`] order.
pub const ACTIVATIONS: &str = "quant.activations";
/// Columns of [`ACTIVATIONS`]: scale, zero point, bits.
pub const ACT_COLS: usize = 3;
/// Suffix of a weight's per-output-channel f32 scale tensor (`embed.weight.scale`).
pub const SCALE_SUFFIX: &str = ".scale";
/// Suffix of a weight's `[out, 2]` i32 `(multiplier, shift)` tensor (`embed.weight.requant`).
pub const REQUANT_SUFFIX: &str = ".requant";
/// Fixed-point scale of attention probabilities: `p` is carried as `round(p × 2^15)`.
pub const PROB_ONE: i32 = 1 << 15;
/// LayerNorm epsilon (PyTorch's default, as in the reference).
pub const LN_EPS: f32 = 1e-5;
/// Attention outputs accumulated per pass over the keys in `p·v`.
const PV_LANES: usize = 8;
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
}

impl fmt::Display for QTensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Values(k) => write!(f, "{k}"),
            Self::Scale(k) => write!(f, "{k}{SCALE_SUFFIX}"),
            Self::Requant(k) => write!(f, "{k}{REQUANT_SUFFIX}"),
            Self::Activations => f.write_str(ACTIVATIONS),
        }
    }
}

/// What is wrong with a scale.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScaleProblem {
    /// The scale is exactly zero.
    Zero,
    /// The scale is negative.
    Negative,
    /// The scale is NaN or infinite.
    NonFinite,
}

/// Why an int8 weight file does not form a runnable int8 network (a cause of
/// [`crate::error::LoadError`] for files whose header says `Int8`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum QuantLoadError {
    /// A tensor the int8 network needs is absent.
    Missing(QTensor),
    /// A tensor appears twice.
    Duplicate(QTensor),
    /// Table entry `index` is not part of an int8 network with this config.
    Unknown {
        /// Index in the tensor table.
        index: u32,
    },
    /// A tensor has the wrong element type.
    WrongDtype {
        /// The tensor.
        tensor: QTensor,
        /// The type the int8 network needs.
        expected: DType,
        /// The stored type.
        found: DType,
    },
    /// A tensor has the wrong shape for the config.
    ShapeMismatch {
        /// The tensor.
        tensor: QTensor,
        /// The shape the config implies.
        expected: Shape,
        /// The stored shape.
        found: Shape,
    },
    /// A weight or activation scale is zero, negative or not finite.
    BadScale {
        /// The tensor.
        tensor: QTensor,
        /// Flat index of the bad scale.
        element: u32,
        /// What is wrong with it.
        problem: ScaleProblem,
    },
    /// An activation point's width is neither 8 nor 16.
    BadBits {
        /// Row of the activation point in [`ACTIVATIONS`].
        point: u32,
    },
    /// An int8-weight site's int32 accumulator could overflow:
    /// `|bias| + max|code| · Σ_k |w[c][k]| >= 2^31` for this channel.
    AccumulatorOverflow {
        /// The weight tensor.
        tensor: QTensor,
        /// Output channel.
        channel: u32,
    },
    /// An activation zero point is not an integer in `-128..=127` (8 bits) or not `0`
    /// (16 bits).
    BadZeroPoint {
        /// Row of the activation point in [`ACTIVATIONS`].
        point: u32,
    },
    /// A requantization shift is outside `-31..=30` (`-31..=7` for the embedding's 64-bit
    /// requantization) or its multiplier outside `[2^30, 2^31)`.
    BadRequant {
        /// The tensor.
        tensor: QTensor,
        /// Output channel.
        channel: u32,
    },
    /// A stored `(multiplier, shift)` differs from the one the stored scales imply.
    RequantMismatch {
        /// The tensor.
        tensor: QTensor,
        /// Output channel.
        channel: u32,
    },
    /// The embedding's 64-bit bias has a magnitude `>= 2^46`.
    BiasOutOfRange {
        /// The bias tensor.
        tensor: QTensor,
        /// Output channel.
        channel: u32,
    },
    /// A LayerNorm parameter is NaN or infinite.
    NonFinite {
        /// The tensor.
        tensor: QTensor,
        /// Flat index.
        element: u32,
    },
    /// A scale combination has no representable multiplier (ratio `>= 2^30`).
    ScaleRatioTooLarge {
        /// The tensor.
        tensor: QTensor,
    },
}

impl fmt::Display for QuantLoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Missing(t) => write!(f, "int8 tensor {t} is missing"),
            Self::Duplicate(t) => write!(f, "int8 tensor {t} appears twice"),
            Self::Unknown { index } => {
                write!(f, "tensor #{index} is not part of an int8 network")
            }
            Self::WrongDtype {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "int8 tensor {tensor} has dtype {found:?}, expected {expected:?}"
            ),
            Self::ShapeMismatch {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "int8 tensor {tensor} has shape {found}, expected {expected}"
            ),
            Self::BadScale {
                tensor,
                element,
                problem,
            } => {
                let what = match problem {
                    ScaleProblem::Zero => "zero",
                    ScaleProblem::Negative => "negative",
                    ScaleProblem::NonFinite => "not finite",
                };
                write!(f, "scale {element} of {tensor} is {what}")
            }
            Self::BadBits { point } => {
                write!(f, "activation point {point} is neither 8 nor 16 bits wide")
            }
            Self::AccumulatorOverflow { tensor, channel } => write!(
                f,
                "{tensor} channel {channel}: |bias| + max|input| * sum|w| reaches 2^31 (int32 accumulator could overflow)"
            ),
            Self::BadZeroPoint { point } => write!(
                f,
                "activation point {point} has a zero point outside -128..=127 (8 bits) or not 0 (16 bits)"
            ),
            Self::BadRequant { tensor, channel } => write!(
                f,
                "{tensor} channel {channel}: shift outside {MIN_SHIFT}..={MAX_SHIFT} or multiplier not in [2^30, 2^31)"
            ),
            Self::RequantMismatch { tensor, channel } => write!(
                f,
                "{tensor} channel {channel}: stored multiplier/shift disagree with the stored scales"
            ),
            Self::BiasOutOfRange { tensor, channel } => {
                write!(f, "{tensor} channel {channel}: |bias| >= 2^46")
            }
            Self::NonFinite { tensor, element } => {
                write!(f, "{tensor} element {element} is not finite")
            }
            Self::ScaleRatioTooLarge { tensor } => {
                write!(f, "{tensor}: scale ratio has no int32 multiplier (>= 2^30)")
            }
        }
    }
}

impl core::error::Error for QuantLoadError {}

/// One quantized linear layer of a validated model (weights, folded biases, requantization, and
/// the f32 per-channel weight scales).
#[derive(Clone, Copy, Debug, Default)]
pub struct QLinear<'a> {
    /// Kernel view.
    pub linear: LinearQ<'a>,
    /// `[out]` f32 weight scales.
    pub w_scale: LeF32<'a>,
}

/// A borrowed run of little-endian `i16` values stored as raw bytes (any alignment).
#[derive(Clone, Copy, Debug, Default)]
pub struct I16s<'a>(pub &'a [u8]);

impl I16s<'_> {
    /// Number of values.
    #[inline]
    pub fn len(self) -> usize {
        self.0.len() / 2
    }
    /// `true` when empty.
    #[inline]
    pub fn is_empty(self) -> bool {
        self.0.len() < 2
    }
    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(self, i: usize) -> i16 {
        let at = i.wrapping_mul(2);
        match at.checked_add(2).and_then(|end| self.0.get(at..end)) {
            Some(&[a, b]) => i16::from_le_bytes([a, b]),
            _ => 0,
        }
    }
}

/// A borrowed run of little-endian `i64` values stored as raw bytes (any alignment).
#[derive(Clone, Copy, Debug, Default)]
pub struct LeI64s<'a>(pub &'a [u8]);

impl LeI64s<'_> {
    /// Number of values.
    #[inline]
    pub fn len(self) -> usize {
        self.0.len() / 8
    }
    /// `true` when empty.
    #[inline]
    pub fn is_empty(self) -> bool {
        self.0.len() < 8
    }
    /// Value `i`, or `0` past the end (never reached on a validated model).
    #[inline]
    pub fn get(self, i: usize) -> i64 {
        let at = i.wrapping_mul(8);
        match at
            .checked_add(8)
            .and_then(|end| self.0.get(at..end))
            .and_then(|b| <[u8; 8]>::try_from(b).ok())
        {
            Some(b) => i64::from_le_bytes(b),
            None => 0,
        }
    }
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
        let row = self
            .weights
            .0
            .get(2 * c * k..2 * (c + 1) * k)
            .unwrap_or(&[]);
        let (w, _) = row.as_chunks::<2>();
        x.iter()
            .take(k)
            .zip(w)
            .fold(self.bias.get(c), |acc, (xi, wi)| {
                acc + i64::from(*xi) * i64::from(i16::from_le_bytes(*wi))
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
}

/// A validated zero-copy view of an int8 network (built once at load).
#[derive(Clone, Copy, Debug)]
pub struct QModel<'a> {
    config: ModelConfig,
    acts: LeF32<'a>,
    embed: QEmbed<'a>,
    layers: [QLayer<'a>; MAX_LAYERS],
    head: QLinear<'a>,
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

fn sites(config: &ModelConfig) -> impl Iterator<Item = Site> + '_ {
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

const NORM_TENSORS: [LayerTensor; 4] = [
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
                    DType::F32,
                    shape(&[config.hidden]),
                )
            })
        }))
    });
    // Rank 1 and 2 shapes always exist, so the filter never drops an entry.
    acts.chain(linear).filter_map(|(t, d, s)| Some((t, d, s?)))
}

/// Parse a stored name into a [`QTensor`] (`None` if it cannot be an int8 tensor at all).
pub fn parse_int8_name(name: &str) -> Option<QTensor> {
    if name == ACTIVATIONS {
        return Some(QTensor::Activations);
    }
    if let Some(base) = name.strip_suffix(SCALE_SUFFIX) {
        return TensorKey::parse(base).map(QTensor::Scale);
    }
    if let Some(base) = name.strip_suffix(REQUANT_SUFFIX) {
        return TensorKey::parse(base).map(QTensor::Requant);
    }
    TensorKey::parse(name).map(QTensor::Values)
}

fn find<'a>(c: &Container<'a>, t: QTensor) -> Option<TensorView<'a>> {
    c.tensors().find(|v| parse_int8_name(v.name) == Some(t))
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
    /// Validates an int8 container (its precision tag already read as `Int8` and its config
    /// already validated): the exact tensor set, every dtype and shape, every scale (finite,
    /// `> 0`), every zero point, every `(multiplier, shift)` (canonical and equal to what the
    /// stored scales give), every bias bound and every LayerNorm parameter.
    ///
    /// # Errors
    /// The first [`QuantLoadError`] found.
    pub fn from_container(c: &Container<'a>) -> Result<Self, QuantLoadError> {
        let config = *c.config();
        // 1. The table holds exactly the expected set: no unknown names, no duplicates.
        for (index, v) in c.tensors().enumerate() {
            let known = parse_int8_name(v.name)
                .filter(|t| expected_int8_tensors(&config).any(|(e, _, _)| e == *t));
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
        for (t, dtype, shape) in expected_int8_tensors(&config) {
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
            layers: [QLayer::default(); MAX_LAYERS],
            head: QLinear::default(),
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
                    if LeI64s(b).get(ch).unsigned_abs() >= BIAS64_LIMIT as u64 {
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
                    weights: I16s(w),
                    bias: LeI64s(b),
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
            .take(config.layers.min(MAX_LAYERS))
        {
            for (slot, t) in layer.norms.iter_mut().zip(NORM_TENSORS) {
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

    /// Quantization parameters of one activation point.
    pub fn activation(&self, p: ActPoint) -> ActQuant {
        act_at(self.acts, p)
    }

    /// Layer `l`'s validated tensors (`None` past the config's layer count), e.g. to run one
    /// of its linear layers alone through [`LinearQ::requant_i16`].
    pub fn layer(&self, l: usize) -> Option<&QLayer<'a>> {
        self.layers.get(l).filter(|_| l < self.config.layers)
    }

    /// The forward pass: `rows` observation rows (`obs` is `rows × feat_dim`, row 0 = self),
    /// `allow[j]` bit `k` ⇔ row `j` may attend to row `k`, into `q_out[..n_actions]` (f32 Q
    /// values). `residual` are two f32 `[R][H]` buffers (the f32 scratch's, unused by int8
    /// models) that carry the residual stream in f32: every LayerNorm reads its residual input
    /// exactly and writes its output both in f32 (the next residual) and as activation codes
    /// (the next matrix multiply's input). After the call `residual.0[r]` is row `r`'s final
    /// hidden state. The caller (the step API) has validated the inputs; this function stays
    /// total regardless (short buffers are treated as zero-padded, never indexed out of bounds).
    ///
    /// # Errors
    /// [`ScratchShortfall`] when the scratch's const dimensions are smaller than the model.
    pub fn forward<const R: usize, const H: usize, const F: usize>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        residual: (&mut [[f32; H]; R], &mut [[f32; H]; R]),
        q_out: &mut [f32],
    ) -> Result<(), ScratchShortfall> {
        self.forward_probed(obs, allow, s, residual, q_out, &mut |_| {})
    }

    /// [`QModel::forward`] with `probe(phase)` called each time the pass enters a
    /// [`Phase`] (a profiler's hook: the firmware brackets each phase with instruction-count
    /// markers). The same arithmetic in the same order, so the same bits; with a no-op probe
    /// (what `forward` passes) the calls compile away.
    ///
    /// # Errors
    /// As [`QModel::forward`].
    pub fn forward_probed<const R: usize, const H: usize, const F: usize>(
        &self,
        obs: &[f32],
        allow: &[u64],
        s: &mut Int8Scratch<R, H, F>,
        residual: (&mut [[f32; H]; R], &mut [[f32; H]; R]),
        q_out: &mut [f32],
        probe: &mut impl FnMut(Phase),
    ) -> Result<(), ScratchShortfall> {
        let cfg = &self.config;
        let (d, h) = (cfg.feat_dim, cfg.hidden);
        let rows = allow.len().min(MAX_ROWS);
        if rows > R {
            return Err(ScratchShortfall::Rows { needed: rows });
        }
        if h > H {
            return Err(ScratchShortfall::Hidden { needed: h });
        }
        if cfg.ffn > F || d > F {
            return Err(ScratchShortfall::Ffn {
                needed: cfg.ffn.max(d),
            });
        }
        let heads = cfg.heads.max(1);
        let dh = h / heads;
        // Flat views of the scratch, each `rows × width`, row stride = the *model* width.
        let Int8Scratch {
            x,
            q,
            k,
            v,
            ctx,
            ffn,
            row_f32,
        } = s;
        let (res_a, res_b) = residual;
        let x = x.as_flattened_mut();
        let q = q.as_flattened_mut();
        let k = k.as_flattened_mut();
        let v = v.as_flattened_mut();
        let ctx = ctx.as_flattened_mut();
        let ffn = ffn.as_flattened_mut();

        // 1. Quantize the observation rows (staged in the FFN buffer, as many rows as it
        //    holds), then per channel, with its weights, bias, requantization and residual scale
        //    read once: embed + ReLU of every staged row. One int64 accumulator feeds both the
        //    activation code (integer requantization, fused ReLU) and the f32 residual.
        probe(Phase::Embed);
        let a_in = self.activation(ActPoint::Input);
        let a_emb = self.activation(ActPoint::Embed);
        let emb = &self.embed;
        let per_block = (ffn.len() / d.max(1)).max(1);
        for r0 in (0..rows).step_by(per_block) {
            let n = (rows - r0).min(per_block);
            for (i, dst) in ffn.iter_mut().enumerate().take(n * d) {
                *dst = a_in.quantize(obs.get(r0 * d + i).copied().unwrap_or(0.0)) as i16;
            }
            let staged = ffn.get(..n * d).unwrap_or(&[]);
            // The code range after the fused ReLU ([`store`] with `relu`), read once.
            let (zp, hi) = (a_emb.zero_point, a_emb.qmax());
            let zp16 = zp == 0 && hi == 32767;
            let x_rows = x.get_mut(r0 * h..).unwrap_or(&mut []);
            let res_rows = res_a.get_mut(r0..).unwrap_or(&mut []);
            for c in 0..h {
                let wrow = emb.weights.0.get(2 * c * d..2 * (c + 1) * d).unwrap_or(&[]);
                let bias = emb.bias.get(c);
                let rq = Multiplier64::new(emb.requant.get(2 * c), emb.requant.get(2 * c + 1));
                let scale = a_in.scale * emb.w_scale.at(c);
                let rows_out = x_rows.chunks_exact_mut(h.max(1)).zip(res_rows.iter_mut());
                for (xin, (xrow, rrow)) in staged.chunks_exact(d.max(1)).zip(rows_out) {
                    let acc = dot_i16_le_i64(xin, wrow, bias);
                    if let Some(slot) = xrow.get_mut(c) {
                        let y = rq.apply(acc);
                        // The default 16-bit point (zero point 0): one `USAT`.
                        *slot = if zp16 {
                            y.clamp(0, 32767)
                        } else {
                            y.saturating_add(zp).clamp(zp, hi)
                        } as i16;
                    }
                    if let Some(slot) = rrow.get_mut(c) {
                        // `.max(0.0)` as libm's `fmaxf` gives it, without the call.
                        let y = i64_to_f32(acc) * scale;
                        *slot = if y.is_nan() || y < 0.0 { 0.0 } else { y };
                    }
                }
            }
        }

        for (l, layer) in self.layers.iter().enumerate().take(cfg.layers) {
            let pt = |p| self.activation(ActPoint::Layer(l as u8, p));
            let (a_ctx, a_mix) = (pt(LayerPoint::Context), pt(LayerPoint::Mix));
            // The head reads row 0 only, so the last layer updates row 0 only (keys and values
            // still come from every row); earlier layers update every row.
            let out_rows = if l + 1 == cfg.layers { 1 } else { rows };
            // 2. Mixing sub-layer → `q` holds `mix` afterwards.
            match cfg.attention {
                AttentionKind::Mean => {
                    // a_v = h_v + mean_{u ∈ N(v)} h_u (f32), quantized to the context point.
                    for (i, mask) in allow.iter().enumerate().take(out_rows) {
                        let others = mask & !(1u64 << i) & row_mask(rows);
                        let n = others.count_ones();
                        for c in 0..h {
                            let own = res_at(res_a, i, c);
                            let mut sum = 0f32;
                            for j in (0..rows).filter(|j| others >> j & 1 == 1) {
                                sum += res_at(res_a, j, c);
                            }
                            let mean = if n == 0 { 0.0 } else { sum / n as f32 };
                            set(ctx, i * h + c, a_ctx.quantize(own + mean) as i16);
                        }
                    }
                    probe(Phase::Dense);
                    linear_rows(
                        &layer.mix_in.linear,
                        ctx,
                        out_rows,
                        0..h,
                        (q, h),
                        a_mix,
                        true,
                    );
                }
                AttentionKind::Softmax | AttentionKind::Uniform => {
                    let (a_q, a_k, a_v) = (
                        pt(LayerPoint::Query),
                        pt(LayerPoint::Key),
                        pt(LayerPoint::Value),
                    );
                    // in_proj: one linear, three output points; queries only for the rows this
                    // layer updates, keys and values for every row.
                    probe(Phase::Dense);
                    in_proj(
                        &layer.mix_in.linear,
                        x,
                        (out_rows, rows),
                        h,
                        [q, k, v],
                        [a_q, a_k, a_v],
                    );
                    probe(Phase::Attention);
                    let alpha = a_q.scale * a_k.scale / libm::sqrtf(dh as f32);
                    let uniform = matches!(cfg.attention, AttentionKind::Uniform);
                    // 16-bit query and key points (zero point 0): the scores run on SMLALD.
                    let zp0 = a_q.zero_point == 0 && a_k.zero_point == 0;
                    let QuantizedMultiplier { multiplier, shift } = layer.ctx_requant;
                    let ctx_rq = Requant::new(multiplier, shift);
                    let mut probs = [0i32; MAX_ROWS];
                    let mut z = [0f32; MAX_ROWS];
                    for hd in 0..heads {
                        let off = hd * dh;
                        for (i, mask) in allow.iter().enumerate().take(out_rows) {
                            let mask = mask & row_mask(rows);
                            let qi = window(q, i * h + off, dh);
                            attention_probs(
                                mask,
                                rows,
                                uniform,
                                |j| {
                                    // |codes| <= 2^16 after the zero points: int64.
                                    let kj = window(k, j * h + off, dh);
                                    let acc = if let (true, Ok(a), Ok(b)) =
                                        (zp0, <&[i16; 8]>::try_from(qi), <&[i16; 8]>::try_from(kj))
                                    {
                                        // The paper's head size: four SMLALD, unrolled.
                                        dot_i16_i64(a, b)
                                    } else if zp0 {
                                        dot_i16_i64(qi, kj)
                                    } else {
                                        let mut acc = 0i64;
                                        for (a, b) in qi.iter().zip(kj) {
                                            acc += i64::from(i32::from(*a) - a_q.zero_point)
                                                * i64::from(i32::from(*b) - a_k.zero_point);
                                        }
                                        acc
                                    };
                                    i64_to_f32(acc) * alpha
                                },
                                &mut z,
                                &mut probs,
                                probe,
                            );
                            // p·v, PV_LANES outputs of the head per pass over the keys (the
                            // same sums in the same key order as one output at a time).
                            // Σ_j P_j <= 2^15 + rows/2 and |v - zp| <= 2^15 + 255: the sum
                            // stays below 2^31.
                            for t0 in (0..dh).step_by(PV_LANES) {
                                let n = (dh - t0).min(PV_LANES);
                                let mut acc = [0i32; PV_LANES];
                                let at = (h, off + t0, n);
                                pv_accumulate(&probs, mask, v, at, a_v.zero_point, &mut acc);
                                let at = i * h + off + t0;
                                let acc = acc.get(..n).unwrap_or(&[]);
                                store_ctx(acc, ctx_rq, a_ctx, ctx.get_mut(at..at + n));
                            }
                        }
                    }
                    let lin = &layer.out_proj.linear;
                    probe(Phase::Dense);
                    linear_rows(lin, ctx, out_rows, 0..h, (q, h), a_mix, false);
                }
            }
            // 3. norm1(x + mix) → `k`.
            let a_n1 = pt(LayerPoint::Norm1);
            probe(Phase::Norm);
            layer_norm_rows(
                res_a,
                (q, a_mix),
                (layer.norms[0], layer.norms[1]),
                (res_b, k, a_n1),
                out_rows,
                h,
                row_f32,
            );
            // 4. FFN: relu(linear1) → a hidden buffer, linear2 → `v`, several rows per kernel
            // call (so the kernel's row tiles reuse every weight word and each channel's set-up
            // is paid once per call). The hidden rows go to the context buffer, which is dead
            // until the next layer's attention, when it holds more rows than the FFN buffer
            // (R·H / F: 8 rows for R = 16, H = 32, F = 64); else to the FFN buffer, FFN_ROWS
            // at a time. Each row is computed alone, so the chunking does not change a bit.
            let (a_fh, a_fo) = (pt(LayerPoint::FfnHidden), pt(LayerPoint::FfnOut));
            let f = cfg.ffn;
            let per = ctx.len().checked_div(f).unwrap_or(0).max(FFN_ROWS);
            probe(Phase::Dense);
            for r in (0..out_rows).step_by(per) {
                let n = (out_rows - r).min(per);
                let hidden: &mut [i16] = if n > FFN_ROWS { &mut *ctx } else { &mut *ffn };
                let n1 = k.get(r * h..(r + n) * h).unwrap_or(&[]);
                linear_rows(&layer.linear1.linear, n1, n, 0..f, (hidden, f), a_fh, true);
                let out = v.get_mut(r * h..(r + n) * h).unwrap_or(&mut []);
                let hid = hidden.get(..n * f).unwrap_or(&[]);
                linear_rows(&layer.linear2.linear, hid, n, 0..h, (out, h), a_fo, false);
            }
            // 5. norm2(norm1 + ffn) → `x`, the next layer's input.
            probe(Phase::Norm);
            layer_norm_rows(
                res_b,
                (v, a_fo),
                (layer.norms[2], layer.norms[3]),
                (res_a, x, pt(LayerPoint::Norm2)),
                out_rows,
                h,
                row_f32,
            );
        }
        // 6. Head on row 0: int32 accumulators, dequantized per action in f32.
        probe(Phase::Dense);
        let a_last = self.activation(ActPoint::layer_input(cfg.layers));
        let row0 = x.get(..h).unwrap_or(&[]);
        let n = cfg.n_actions;
        self.head
            .linear
            .for_each_acc_i16(row0, 1, 0..n, |_, c, acc| {
                if let Some(out) = q_out.get_mut(c) {
                    *out = acc as f32 * (a_last.scale * self.head.w_scale.at(c));
                }
            });
        probe(Phase::Rest);
        Ok(())
    }
}

/// The portable scalar definition of [`LinearQ::for_each_acc_i16`] (same visits, same
/// values; in row-major order). Both wrap on overflow; the loader has proven that none
/// happens on a validated model ([`acc_fits_i32`]).
pub fn for_each_acc_i16_reference(
    lin: &LinearQ<'_>,
    input: &[i16],
    rows: usize,
    channels: Range<usize>,
    mut sink: impl FnMut(usize, usize, i32),
) {
    let k = lin.in_features;
    let end = channels.end.min(lin.out_features);
    for r in 0..rows {
        let Some(x) = input.get(r * k..r * k + k) else {
            return;
        };
        for c in channels.start..end {
            let w = lin.weights.window(c * k, k);
            let mut acc = lin.bias.get(c);
            for (a, b) in x.iter().zip(w) {
                acc = acc.wrapping_add(i32::from(*a) * i32::from(*b as i8));
            }
            sink(r, c, acc);
        }
    }
}

/// in_proj: one int8-weight linear with three output points (query, key, value) written to
/// three buffers; queries only for the first `q_rows` rows, keys and values for all `rows`.
fn in_proj(
    lin: &LinearQ<'_>,
    x: &[i16],
    (q_rows, rows): (usize, usize),
    h: usize,
    [q, k, v]: [&mut [i16]; 3],
    acts: [ActQuant; 3],
) {
    for (part, (dst, a, n)) in [(q, acts[0], q_rows), (k, acts[1], rows), (v, acts[2], rows)]
        .into_iter()
        .enumerate()
    {
        lin.requant_i16(
            x,
            n,
            part * h..(part + 1) * h,
            &mut out_codes(dst, h, a, false),
        );
    }
}

/// `rows` rows of one int8-weight linear layer, channels `channels`, requantized to the
/// activation point `a` (fused ReLU when `relu`) into `out` (row stride `out.1`, channel
/// `channels.start` at column 0).
fn linear_rows(
    lin: &LinearQ<'_>,
    input: &[i16],
    rows: usize,
    channels: Range<usize>,
    (out, stride): (&mut [i16], usize),
    a: ActQuant,
    relu: bool,
) {
    lin.requant_i16(input, rows, channels, &mut out_codes(out, stride, a, relu));
}

/// The kernel's view of an output buffer at activation point `a`: the point's zero point and
/// code range (from below the zero point after a ReLU), as [`store`] clamps.
fn out_codes(buf: &mut [i16], stride: usize, a: ActQuant, relu: bool) -> OutCodes<'_> {
    OutCodes {
        buf,
        stride,
        zero_point: a.zero_point,
        lo: if relu { a.zero_point } else { a.qmin() },
        hi: a.qmax(),
    }
}

/// A requantized value plus the point's zero point, clamped to its code range (and from below
/// to the zero point after a ReLU).
#[inline]
fn store(y: i32, a: ActQuant, relu: bool) -> i16 {
    let lo = if relu { a.zero_point } else { a.qmin() };
    y.saturating_add(a.zero_point).clamp(lo, a.qmax()) as i16
}

/// The set bits of a 64-bit mask in ascending order (the keys a query may attend to): the
/// low word first, each bit found with one count-trailing-zeros, so blocked keys cost nothing.
struct MaskBits {
    lo: u32,
    hi: u32,
}

impl MaskBits {
    #[inline(always)]
    fn new(mask: u64) -> Self {
        Self {
            lo: mask as u32,
            hi: (mask >> 32) as u32,
        }
    }
}

impl Iterator for MaskBits {
    type Item = usize;
    #[inline(always)]
    fn next(&mut self) -> Option<usize> {
        if self.lo != 0 {
            let j = self.lo.trailing_zeros();
            self.lo &= self.lo - 1;
            Some(j as usize)
        } else if self.hi != 0 {
            let j = self.hi.trailing_zeros();
            self.hi &= self.hi - 1;
            Some(32 + j as usize)
        } else {
            None
        }
    }
}

/// The context outputs `acc` of one head requantized (`rq`) and stored as codes of point `a`
/// into `out` (`None`: out of range, dropped). Armv7E-M, 16-bit point with zero point 0 and a
/// right shift: the `asm!` store loop ([`super::dsp::requant_store_i16`], the same bits);
/// else one output at a time.
#[inline(always)]
fn store_ctx(acc: &[i32], rq: Requant, a: ActQuant, out: Option<&mut [i16]>) {
    let Some(out) = out else {
        return;
    };
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    if let Some(p) = rq.right_shift()
        && a.zero_point == 0
        && a.qmin() == -32768
        && a.qmax() == 32767
    {
        super::dsp::requant_store_i16(acc, p, super::dsp::Clamp16::Full, out, 1);
        return;
    }
    for (slot, v) in out.iter_mut().zip(acc) {
        *slot = store(rq.apply(*v), a, false);
    }
}

/// `acc[t] += Σ_j p_j·(v[j·h + base + t] − zp)` for `t < n` over the keys `j` of `mask` with
/// `p_j ≠ 0`, wrapping (the caller bounds the sum below 2^31).
///
/// On Armv7E-M, for a 16-bit value point (zero point 0) and [`PV_LANES`] outputs, a key whose
/// probability is below `2^15` (an int16 lane) has its values read as four int16 pairs and
/// multiplied by `SMLAD` with `(p, 0)` and `(0, p)`: one instruction per MAC instead of a
/// load, a subtraction and a multiply-add. The same products, wrapping, so the same bits; any
/// other key (and every other target) takes the plain loop.
#[inline(always)]
fn pv_accumulate(
    probs: &[i32; MAX_ROWS],
    mask: u64,
    v: &[i16],
    (h, base, n): (usize, usize, usize),
    zp: i32,
    acc: &mut [i32; PV_LANES],
) {
    #[cfg(agtrl_dsp)]
    let pairs = n == PV_LANES && zp == 0;
    for j in MaskBits::new(mask) {
        let Some(p) = probs.get(j) else {
            break;
        };
        if *p == 0 {
            continue;
        }
        #[cfg(agtrl_dsp)]
        if pairs && *p < PROB_ONE {
            let start = j * h + base;
            let Some(vj) = v
                .get(start..start + PV_LANES)
                .and_then(|s| <&[i16; PV_LANES]>::try_from(s).ok())
            else {
                continue;
            };
            let bytes: [[u8; 4]; PV_LANES / 2] = bytemuck::cast(*vj);
            let (plo, phi) = (*p as u32, (*p as u32) << 16);
            for (a, w) in acc.as_chunks_mut::<2>().0.iter_mut().zip(bytes) {
                let w = u32::from_le_bytes(w);
                a[0] = super::dsp::smlad(plo, w, a[0]);
                a[1] = super::dsp::smlad(phi, w, a[1]);
            }
            continue;
        }
        let vj = window(v, j * h + base, n);
        for (a, x) in acc.iter_mut().zip(vj) {
            let x = i32::from(*x) - zp;
            *a = a.wrapping_add(p * x);
        }
    }
}

/// Attention probabilities of one query row as Q15 integers: `probs[j] = round(p_j × 2^15)` for
/// allowed keys `j`, exactly `0` for blocked ones (entries `j >= rows` are left as they are). Softmax in f32 (max-subtracted, `libm::expf`,
/// keys in ascending order), or `1/n` for uniform attention.
fn attention_probs(
    mask: u64,
    rows: usize,
    uniform: bool,
    score: impl Fn(usize) -> f32,
    z: &mut [f32; MAX_ROWS],
    probs: &mut [i32; MAX_ROWS],
    probe: &mut impl FnMut(Phase),
) {
    // Only the first `rows` entries are read (here and by the caller's `p·v`).
    for p in probs.iter_mut().take(rows) {
        *p = 0;
    }
    let n = mask.count_ones();
    if n == 0 {
        return;
    }
    // Only the allowed keys are visited (their bits, in ascending order, as before).
    let mask = mask & row_mask(rows);
    if uniform {
        let p = (PROB_ONE + (n as i32) / 2) / n as i32;
        for j in MaskBits::new(mask) {
            if let Some(pj) = probs.get_mut(j) {
                *pj = p;
            }
        }
        return;
    }
    let mut max = f32::NEG_INFINITY;
    for j in MaskBits::new(mask) {
        if let Some(zj) = z.get_mut(j) {
            *zj = score(j);
            // `f32::max` without the libm call: the same result for every non-NaN score, and a
            // NaN score leaves `max` alone in both.
            if *zj > max {
                max = *zj;
            }
        }
    }
    probe(Phase::Softmax);
    let mut sum = 0f32;
    for j in MaskBits::new(mask) {
        if let Some(zj) = z.get_mut(j) {
            *zj = libm::expf(*zj - max);
            sum += *zj;
        }
    }
    for j in MaskBits::new(mask) {
        if let (Some(pj), Some(zj)) = (probs.get_mut(j), z.get(j)) {
            // In [0, 2^15]: `round_to_i32` is `roundf` there.
            *pj = round_to_i32(zj / sum * PROB_ONE as f32);
        }
    }
    probe(Phase::Attention);
}

/// `y = LayerNorm(residual + deq(b)) * gain + bias` per row, in f32; written to `out_f32` (the
/// next residual) and quantized to the output point (the next matmul's input codes).
fn layer_norm_rows<const R: usize, const H: usize>(
    residual: &[[f32; H]; R],
    b: (&[i16], ActQuant),
    (gain, bias): (LeF32<'_>, LeF32<'_>),
    out: (&mut [[f32; H]; R], &mut [i16], ActQuant),
    rows: usize,
    h: usize,
    tmp: &mut [f32; H],
) {
    let (out_f32, out, a_out) = out;
    // Fast path: every buffer long enough and the parameters aligned (always, for a validated
    // model in an aligned buffer): plain slices, the same operations in the same order.
    let n = rows * h;
    if let (Some(g), Some(bs), Some(codes), Some(out), Some(res), Some(res_out), true) = (
        gain.as_f32s().and_then(|g| g.get(..h)),
        bias.as_f32s().and_then(|v| v.get(..h)),
        b.0.get(..n),
        out.get_mut(..n),
        residual.get(..rows),
        out_f32.get_mut(..rows),
        h <= H && h > 0,
    ) {
        let (scale, zp) = (b.1.scale, b.1.zero_point);
        let rows_in = res.iter().zip(codes.chunks_exact(h));
        for ((row_in, codes), (row_out, out)) in
            rows_in.zip(res_out.iter_mut().zip(out.chunks_exact_mut(h)))
        {
            let mut mean = 0f32;
            for ((t, x), q) in tmp.iter_mut().zip(row_in).zip(codes) {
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
            let inv = 1.0 / libm::sqrtf(var + LN_EPS);
            let outs = row_out.iter_mut().zip(out.iter_mut());
            let rows = tmp.iter().zip(g).zip(bs).zip(outs);
            if a_out.zero_point == 0 && a_out.bits == BITS_16 {
                // The 16-bit point with zero point 0 (the exporter's default) spelled out, so
                // that its clamp is one `SSAT`: the same `quantize`.
                let a16 = ActQuant {
                    zero_point: 0,
                    bits: BITS_16,
                    ..a_out
                };
                for (((t, gc), bc), (slot, code)) in rows {
                    let y = (*t - mean) * inv * gc + bc;
                    *slot = y;
                    *code = a16.quantize(y) as i16;
                }
            } else {
                for (((t, gc), bc), (slot, code)) in rows {
                    let y = (*t - mean) * inv * gc + bc;
                    *slot = y;
                    *code = a_out.quantize(y) as i16;
                }
            }
        }
        return;
    }
    for r in 0..rows {
        let mut mean = 0f32;
        for (c, t) in tmp.iter_mut().enumerate().take(h) {
            *t = res_at(residual, r, c) + b.1.dequantize(i32::from(at(b.0, r * h + c)));
            mean += *t;
        }
        mean /= h as f32;
        let mut var = 0f32;
        for t in tmp.iter().take(h) {
            let d = *t - mean;
            var += d * d;
        }
        var /= h as f32;
        let inv = 1.0 / libm::sqrtf(var + LN_EPS);
        let row: &mut [f32] = out_f32.get_mut(r).map(|x| &mut x[..]).unwrap_or_default();
        for (c, t) in tmp.iter().enumerate().take(h) {
            let y = (*t - mean) * inv * gain.at(c) + bias.at(c);
            if let Some(slot) = row.get_mut(c) {
                *slot = y;
            }
            set(out, r * h + c, a_out.quantize(y) as i16);
        }
    }
}

#[inline]
fn res_at<const R: usize, const H: usize>(res: &[[f32; H]; R], r: usize, c: usize) -> f32 {
    res.get(r)
        .and_then(|row| row.get(c))
        .copied()
        .unwrap_or(0.0)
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

#[inline]
fn row_mask(rows: usize) -> u64 {
    if rows >= 64 {
        u64::MAX
    } else {
        (1u64 << rows) - 1
    }
}

/// `buf[start..start + len]`, empty when out of range.
#[inline]
fn window(buf: &[i16], start: usize, len: usize) -> &[i16] {
    buf.get(start..start.saturating_add(len)).unwrap_or(&[])
}

#[inline]
fn at(buf: &[i16], i: usize) -> i16 {
    buf.get(i).copied().unwrap_or(0)
}

#[inline]
fn set(buf: &mut [i16], i: usize, v: i16) {
    if let Some(slot) = buf.get_mut(i) {
        *slot = v;
    }
}

/// Which const dimension of an [`Int8Scratch`] is too small for the model.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScratchShortfall {
    /// `R` is below the number of rows given.
    Rows {
        /// Rows needed.
        needed: usize,
    },
    /// `H` is below the model's hidden size.
    Hidden {
        /// Hidden size needed.
        needed: usize,
    },
    /// `F` is below the model's FFN size or feature count (the quantized input is staged in the
    /// FFN buffer).
    Ffn {
        /// Width needed.
        needed: usize,
    },
}

/// The parts of [`QModel::forward_probed`]'s pass, as its probe reports them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum Phase {
    /// Input quantization and the embedding (int16 weights, int64 accumulators) with the f32
    /// residual.
    Embed,
    /// The int8-weight linear layers (in_proj / message, out_proj, linear1, linear2, head):
    /// the dense kernel, requantization and store.
    Dense,
    /// Attention scores `q·k` and the weighted values `p·v` (with their requantization).
    Attention,
    /// Softmax: `expf`, the sum and the Q15 probabilities (entered once per query row and
    /// head, from the attention).
    Softmax,
    /// LayerNorm (f32) and its requantization.
    Norm,
    /// After the head: the pass returns.
    Rest,
}

/// Rows of the FFN buffer: the FFN runs this many rows per kernel call, the kernel's row tile.
pub const FFN_ROWS: usize = 4;

/// Caller-owned buffers of one int8-weight step, sized by const generics: `R` rows, `H` hidden,
/// `F` FFN width (also `>= feat_dim`: the quantized input row is staged in the FFN buffer, which
/// holds [`FFN_ROWS`] rows so the FFN runs that many rows per kernel call). Activation codes are
/// `i16` (16-bit points, and 8-bit points widened). `size_of` is `2·(5·R·H + 4·F) + 4·H` bytes
/// ([`Int8Scratch::SIZE_BYTES`]; R = 16, H = 32, F = 64: 5 760 bytes).
#[derive(Clone, Debug)]
pub struct Int8Scratch<const R: usize, const H: usize, const F: usize> {
    x: [[i16; H]; R],
    q: [[i16; H]; R],
    k: [[i16; H]; R],
    v: [[i16; H]; R],
    ctx: [[i16; H]; R],
    ffn: [[i16; F]; FFN_ROWS],
    row_f32: [f32; H],
}

impl<const R: usize, const H: usize, const F: usize> Int8Scratch<R, H, F> {
    /// `size_of::<Self>()`: `⌈2·(5·R·H + 4·F)⌉₄ + 4·H` bytes (the i16 buffers rounded up to the
    /// f32 row's alignment).
    pub const SIZE_BYTES: usize = (2 * (5 * R * H + FFN_ROWS * F)).div_ceil(4) * 4 + 4 * H;

    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            x: [[0; H]; R],
            q: [[0; H]; R],
            k: [[0; H]; R],
            v: [[0; H]; R],
            ctx: [[0; H]; R],
            ffn: [[0; F]; FFN_ROWS],
            row_f32: [0.0; H],
        }
    }
}

impl<const R: usize, const H: usize, const F: usize> Default for Int8Scratch<R, H, F> {
    fn default() -> Self {
        Self::new()
    }
}
