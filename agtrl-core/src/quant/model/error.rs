//! Why an int8 file does not load ([`QuantLoadError`], [`ScaleProblem`]) and why a scratch
//! cannot run a model ([`ScratchShortfall`]).

use core::fmt;

use super::QTensor;
use crate::format::{DType, Shape};
use crate::quant::fixed::{MAX_SHIFT, MIN_SHIFT};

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
        /// Row of the activation point in [`super::ACTIVATIONS`].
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
        /// Row of the activation point in [`super::ACTIVATIONS`].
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
    /// Int-norm file: an integer LayerNorm channel could overflow int32
    /// (`|G_i|·N_max + |B_i| + 2^(g−1) >= 2^31`) or its shift `g` is outside `0..=30`.
    NormOverflow {
        /// The LayerNorm weight tensor.
        tensor: QTensor,
        /// Channel.
        channel: u32,
    },
    /// Int-norm file: a layer's activation scales give no integer LayerNorm or softmax
    /// constants (see [`crate::quant::intnorm`]).
    IntNormScales {
        /// Layer.
        layer: u32,
    },
    /// Int-norm file with [`crate::config::AttentionKind::Mean`], which the integer scheme does
    /// not cover (its mean aggregation runs on the f32 residual).
    IntNormMean,
    /// The config has more layers than the [`super::QModel`]'s capacity `L`
    /// ([`super::QModel::from_container_with_capacity`]).
    TooManyLayers {
        /// Layers in the config.
        layers: u32,
        /// Layer slots of the model type.
        capacity: u32,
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
            Self::NormOverflow { tensor, channel } => write!(
                f,
                "{tensor} channel {channel}: integer LayerNorm could overflow int32 (or its shift is outside 0..=30)"
            ),
            Self::IntNormScales { layer } => write!(
                f,
                "layer {layer}: activation scales give no integer LayerNorm / softmax constants"
            ),
            Self::IntNormMean => {
                f.write_str("integer LayerNorm / softmax is not available for mean attention")
            }
            Self::TooManyLayers { layers, capacity } => write!(
                f,
                "the model has {layers} layers, more than the {capacity} this QModel holds"
            ),
        }
    }
}

impl core::error::Error for QuantLoadError {}

/// Which const dimension of an [`super::Int8Scratch`] is too small for the model.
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
    /// [`super::QModel::forward_int_norm`] was given a float-norm model (or a mean-attention
    /// one, which no int-norm file is), which needs the f32 residual buffers of
    /// [`super::QModel::forward`].
    Residual,
}
