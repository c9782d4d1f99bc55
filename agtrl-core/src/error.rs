//! Error types of the loader, the step API and the weight-file writer.
//!
//! Every error is a small `Copy` enum, `#[non_exhaustive]`, with `Display` and
//! [`core::error::Error`], so firmware can match on it and std code can `?` it.

use core::fmt;

use crate::config::ConfigError;
use crate::format::{DType, Precision, Shape, TensorKey};

/// Why a byte slice is not a valid weight file ([`crate::model::Model::from_bytes`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum LoadError {
    /// The slice ends before the fixed 24-byte preamble, the header or the declared file length.
    Truncated,
    /// The first 8 bytes are not `b"AGTRLNET"`.
    BadMagic,
    /// The format version is not one this build reads.
    UnsupportedVersion(u16),
    /// The reserved flags field is not zero.
    UnsupportedFlags(u16),
    /// The slice is longer than the declared file length (trailing bytes).
    TrailingBytes {
        /// File length from the preamble.
        declared: u32,
        /// Length of the slice given.
        actual: usize,
    },
    /// The CRC-32 over the file does not match the stored one.
    ChecksumMismatch {
        /// Checksum stored in the preamble.
        stored: u32,
        /// Checksum computed over the bytes.
        computed: u32,
    },
    /// The postcard header (config, precision, tensor table) does not decode.
    MalformedHeader,
    /// The header decodes but does not fill exactly its declared length.
    HeaderLengthMismatch,
    /// The stored [`crate::config::ModelConfig`] is not a runnable network.
    InvalidConfig(ConfigError),
    /// The precision tag is valid but this build cannot run it (reserved for future precisions;
    /// F32 and Int8 are both supported).
    UnsupportedPrecision(Precision),
    /// A table entry has rank 0, more than 4 dimensions, or a zero dimension.
    InvalidShape {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A table entry's byte length differs from `numel × dtype size`.
    BadTensorLength {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A table entry's offset is not a multiple of the payload alignment (16).
    MisalignedTensor {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A table entry's data lies (partly) outside the payload.
    TensorOutOfBounds {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A table entry starts before the previous entry's data ends.
    OverlappingTensors {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A table entry's name is not a tensor of this model's precision and attention kind.
    UnknownTensor {
        /// Index of the entry in the tensor table.
        index: u32,
    },
    /// A tensor appears twice in the table.
    DuplicateTensor(TensorKey),
    /// A tensor the config requires is missing.
    MissingTensor(TensorKey),
    /// A tensor has the wrong element type.
    WrongDtype {
        /// The tensor.
        tensor: TensorKey,
        /// The type the model needs.
        expected: DType,
        /// The type stored.
        found: DType,
    },
    /// A tensor has the wrong shape for the config.
    ShapeMismatch {
        /// The tensor.
        tensor: TensorKey,
        /// The shape the config implies.
        expected: Shape,
        /// The shape stored.
        found: Shape,
    },
    /// A weight is NaN or infinite.
    NonFiniteWeight {
        /// The tensor.
        tensor: TensorKey,
        /// Flat (row-major) index of the first bad element.
        element: u32,
    },
    /// The header says Int8 but the tensors do not form a valid int8 network: missing, extra or
    /// misshapen tensors, zero / negative / non-finite scales, bad zero points, shifts out of
    /// range, requantization parameters that disagree with the scales, or biases out of range.
    Int8(crate::quant::QuantLoadError),
}

impl fmt::Display for LoadError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Truncated => f.write_str("weight file is truncated"),
            Self::BadMagic => f.write_str("not an agtrl weight file (bad magic)"),
            Self::UnsupportedVersion(v) if v < crate::format::FORMAT_VERSION_MIN => write!(
                f,
                "format version {v} is older than this build's versions {}..={}: re-export the model with this agtrl-export",
                crate::format::FORMAT_VERSION_MIN,
                crate::format::FORMAT_VERSION
            ),
            Self::UnsupportedVersion(v) => write!(
                f,
                "unsupported format version {v} (this build reads versions {}..={})",
                crate::format::FORMAT_VERSION_MIN,
                crate::format::FORMAT_VERSION
            ),
            Self::UnsupportedFlags(v) => write!(f, "unsupported header flags {v:#06x}"),
            Self::TrailingBytes { declared, actual } => write!(
                f,
                "file is {actual} bytes but its header declares {declared}"
            ),
            Self::ChecksumMismatch { stored, computed } => write!(
                f,
                "checksum mismatch: stored {stored:#010x}, computed {computed:#010x}"
            ),
            Self::MalformedHeader => f.write_str("malformed header"),
            Self::HeaderLengthMismatch => f.write_str("header length does not match its content"),
            Self::InvalidConfig(e) => write!(f, "invalid model config: {e}"),
            Self::UnsupportedPrecision(p) => {
                write!(f, "precision {p:?} is not supported by this build")
            }
            Self::InvalidShape { index } => write!(f, "tensor #{index} has an invalid shape"),
            Self::BadTensorLength { index } => {
                write!(f, "tensor #{index} byte length does not match its shape")
            }
            Self::MisalignedTensor { index } => write!(f, "tensor #{index} is not 16-byte aligned"),
            Self::TensorOutOfBounds { index } => write!(f, "tensor #{index} lies outside the file"),
            Self::OverlappingTensors { index } => {
                write!(f, "tensor #{index} overlaps the previous tensor")
            }
            Self::UnknownTensor { index } => write!(f, "tensor #{index} is not part of this model"),
            Self::DuplicateTensor(t) => write!(f, "tensor {t} appears twice"),
            Self::MissingTensor(t) => write!(f, "tensor {t} is missing"),
            Self::WrongDtype {
                tensor,
                expected,
                found,
            } => write!(
                f,
                "tensor {tensor} has dtype {found:?}, expected {expected:?}"
            ),
            Self::ShapeMismatch {
                tensor,
                expected,
                found,
            } => write!(f, "tensor {tensor} has shape {found}, expected {expected}"),
            Self::NonFiniteWeight { tensor, element } => {
                write!(f, "tensor {tensor} element {element} is not finite")
            }
            Self::Int8(e) => write!(f, "int8 model: {e}"),
        }
    }
}

impl core::error::Error for LoadError {}

/// Why one policy step was refused. After a successful load these are the only ways a step
/// can fail: bad input or too little scratch capacity.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum StepError {
    /// No observation rows were given (`allow` is empty).
    NoRows,
    /// More rows than the model's `max_rows`, the scratch capacity `R`, or 64.
    TooManyRows {
        /// Rows given.
        rows: usize,
        /// Largest row count accepted.
        capacity: usize,
    },
    /// The observation slice is not `rows × feat_dim` long.
    FeatureMismatch {
        /// Expected length (`allow.len() × feat_dim`).
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// An observation value is NaN or infinite.
    NonFiniteInput {
        /// Row of the bad value.
        row: usize,
        /// Column (feature) of the bad value.
        col: usize,
    },
    /// A row's allow mask permits no row at all.
    EmptyAllowRow {
        /// The row.
        row: usize,
    },
    /// A row's allow mask has a bit set at or beyond the number of rows.
    AllowOutOfRange {
        /// The row.
        row: usize,
    },
    /// The scratch's const dimensions are smaller than the model needs.
    ScratchTooSmall {
        /// Which scratch dimension is too small.
        dim: ScratchDim,
        /// What the model needs.
        needed: usize,
        /// What the scratch has.
        capacity: usize,
    },
    /// The available-action mask is not `n_actions` long.
    ActionMaskLength {
        /// `n_actions` of the model.
        expected: usize,
        /// Length given.
        found: usize,
    },
    /// The available-action mask permits no action.
    NoAvailableAction,
    /// The forward pass produced a non-finite Q value (inputs finite but far too large).
    NonFiniteOutput,
    /// The uniform given to sampling is not in `[0, 1)`.
    BadUniform,
    /// The probability vector given to sampling is empty or has no positive entry.
    BadProbabilities,
}

/// A const dimension of [`crate::scratch::Scratch`], named in [`StepError::ScratchTooSmall`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum ScratchDim {
    /// `H`, the hidden size.
    Hidden,
    /// `FFN`, the feed-forward inner size.
    Ffn,
    /// `A`, the action count.
    Actions,
}

impl fmt::Display for StepError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::NoRows => f.write_str("no observation rows"),
            Self::TooManyRows { rows, capacity } => {
                write!(
                    f,
                    "{rows} observation rows exceed the capacity of {capacity}"
                )
            }
            Self::FeatureMismatch { expected, found } => write!(
                f,
                "observation has {found} values, expected rows × feat_dim = {expected}"
            ),
            Self::NonFiniteInput { row, col } => {
                write!(
                    f,
                    "observation value at row {row}, column {col} is not finite"
                )
            }
            Self::EmptyAllowRow { row } => write!(f, "row {row} may attend to no row"),
            Self::AllowOutOfRange { row } => {
                write!(f, "row {row} allows a row beyond the observation")
            }
            Self::ScratchTooSmall {
                dim,
                needed,
                capacity,
            } => write!(f, "scratch {dim:?} is {capacity}, the model needs {needed}"),
            Self::ActionMaskLength { expected, found } => write!(
                f,
                "available-action mask has {found} entries, expected {expected}"
            ),
            Self::NoAvailableAction => f.write_str("no action is available"),
            Self::NonFiniteOutput => f.write_str("forward pass produced a non-finite Q value"),
            Self::BadUniform => f.write_str("uniform sample is not in [0, 1)"),
            Self::BadProbabilities => f.write_str("probabilities have no positive entry"),
        }
    }
}

impl core::error::Error for StepError {}

/// Why [`crate::format::write_model`] could not write a file.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[non_exhaustive]
pub enum WriteError {
    /// The output buffer is smaller than [`crate::format::required_len`].
    BufferTooSmall {
        /// Bytes needed.
        needed: usize,
        /// Bytes available.
        available: usize,
    },
    /// A tensor's data length differs from the product of its shape.
    DataLength {
        /// Index of the tensor in the list given.
        index: usize,
    },
    /// A tensor's shape has rank 0, rank above 4, or a zero or too-large dimension.
    InvalidShape {
        /// Index of the tensor in the list given.
        index: usize,
    },
    /// The file would exceed 4 GiB (offsets are `u32`).
    TooLarge,
    /// postcard could not encode the header.
    Encode,
}

impl fmt::Display for WriteError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::BufferTooSmall { needed, available } => write!(
                f,
                "output buffer holds {available} bytes, the file needs {needed}"
            ),
            Self::DataLength { index } => {
                write!(f, "tensor #{index} data length does not match its shape")
            }
            Self::InvalidShape { index } => write!(f, "tensor #{index} has an invalid shape"),
            Self::TooLarge => f.write_str("file would exceed 4 GiB"),
            Self::Encode => f.write_str("header could not be encoded"),
        }
    }
}

impl core::error::Error for WriteError {}
