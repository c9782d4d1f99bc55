//! The versioned weight container: reader ([`Container`]), writer ([`write_model`]) and the
//! tensor naming scheme ([`TensorKey`]). `FORMAT.md` beside this crate is the normative
//! description for third-party readers; this module is its reference implementation.
//!
//! Layout (all integers little-endian):
//!
//! ```text
//! 0   [u8; 8]  magic  b"AGTRLNET"
//! 8   u16      format version (FORMAT_VERSION)
//! 10  u16      flags (reserved, 0)
//! 12  u32      header_len: bytes of the postcard header that follows the preamble
//! 16  u32      file_len: total bytes of the file
//! 20  u32      CRC-32 (IEEE) of bytes [0, 20) followed by bytes [24, file_len)
//! 24  header   postcard: ModelConfig, Precision, tensor count, then the tensor entries
//! ..  zero padding up to payload_start = align16(24 + header_len)
//! ..  tensor data, each at payload_start + offset (offset a multiple of 16), zero padding
//! ```

use serde::{Deserialize, Serialize};

use crate::config::{AttentionKind, MAX_LAYERS, ModelConfig};
use crate::error::{LoadError, WriteError};
use crate::le::{u16_at, u32_at};

/// The f32 tensor view, defined with the other little-endian views in [`crate::le`].
pub use crate::le::LeF32;

/// The 8 bytes every weight file starts with.
pub const MAGIC: [u8; 8] = *b"AGTRLNET";
/// The newest format version this build writes and reads. Bumping it is a deliberate act: the
/// `format_bytes` test pins the exact bytes of a tiny file. A file is written with the lowest
/// version that can express it ([`Precision::min_version`]), so files without integer norms
/// stay version 2, byte for byte.
pub const FORMAT_VERSION: u16 = 3;
/// The oldest format version this build reads.
pub const FORMAT_VERSION_MIN: u16 = 2;
/// Bytes of the fixed preamble before the postcard header.
pub const PREAMBLE_LEN: usize = 24;
/// Alignment of the payload start and of every tensor's data, in bytes.
pub const ALIGN: usize = 16;
/// Largest tensor rank.
pub const MAX_RANK: usize = 4;

/// Numeric precision of the network a file holds (which kernels run it).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum Precision {
    /// All tensors f32 (postcard tag 0).
    F32,
    /// Int8 weights with per-channel scales (int16 for the embedding), integer biases and
    /// calibrated 8- or 16-bit activation quantization parameters (postcard tag 1); the tensor
    /// set is defined by [`crate::quant`].
    Int8,
    /// [`Precision::Int8`] with integer LayerNorm and softmax (postcard tag 2, format version 3):
    /// LayerNorm parameters stored as I32 fixed-point multipliers, no floating point between
    /// the input quantization and the head (see [`crate::quant::intnorm`]).
    Int8IntNorm,
}

impl Precision {
    /// The first format version that can hold this precision (what the writer stores).
    pub const fn min_version(self) -> u16 {
        match self {
            Self::F32 | Self::Int8 => 2,
            Self::Int8IntNorm => 3,
        }
    }

    /// `true` for the two int8-weight precisions.
    pub const fn is_int8(self) -> bool {
        matches!(self, Self::Int8 | Self::Int8IntNorm)
    }
}

/// Element type of one stored tensor.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[non_exhaustive]
pub enum DType {
    /// IEEE-754 binary32, little-endian (postcard tag 0).
    F32,
    /// Two's-complement signed byte (postcard tag 1).
    I8,
    /// Two's-complement signed 32-bit integer, little-endian (postcard tag 2).
    I32,
    /// Two's-complement signed 16-bit integer, little-endian (postcard tag 3; format v2).
    I16,
    /// Two's-complement signed 64-bit integer, little-endian (postcard tag 4; format v2).
    I64,
}

impl DType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Self::F32 | Self::I32 => 4,
            Self::I8 => 1,
            Self::I16 => 2,
            Self::I64 => 8,
        }
    }
}

/// A tensor shape of rank 1 to [`MAX_RANK`], row-major (PyTorch order: `[out, in]` for a
/// Linear weight).
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Shape {
    rank: u8,
    dims: [u32; MAX_RANK],
}

impl Shape {
    /// A shape from its dimensions; `None` for rank 0 or above [`MAX_RANK`].
    pub fn new(dims: &[u32]) -> Option<Self> {
        if dims.is_empty() || dims.len() > MAX_RANK {
            return None;
        }
        let mut out = [0u32; MAX_RANK];
        for (o, d) in out.iter_mut().zip(dims) {
            *o = *d;
        }
        Some(Self {
            rank: dims.len() as u8,
            dims: out,
        })
    }

    fn of(dims: &[usize]) -> Option<Self> {
        let mut buf = [0u32; MAX_RANK];
        for (o, d) in buf.iter_mut().zip(dims) {
            *o = u32::try_from(*d).ok()?;
        }
        Self::new(buf.get(..dims.len())?)
    }

    /// The dimensions.
    pub fn dims(&self) -> &[u32] {
        self.dims.get(..usize::from(self.rank)).unwrap_or(&[])
    }

    /// Number of elements, `None` on overflow.
    pub fn numel(&self) -> Option<usize> {
        self.dims()
            .iter()
            .try_fold(1usize, |acc, &d| acc.checked_mul(d as usize))
    }
}

impl core::fmt::Debug for Shape {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        core::fmt::Display::fmt(self, f)
    }
}

impl core::fmt::Display for Shape {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str("[")?;
        for (i, d) in self.dims().iter().enumerate() {
            if i > 0 {
                f.write_str(", ")?;
            }
            write!(f, "{d}")?;
        }
        f.write_str("]")
    }
}

/// One tensor of a layer, named as in PyTorch's `TransformerEncoderLayer` state_dict (plus
/// `message.*` for [`AttentionKind::Mean`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum LayerTensor {
    /// `self_attn.in_proj_weight` `[3H, H]`: packed query, key, value projections.
    InProjWeight,
    /// `self_attn.in_proj_bias` `[3H]`.
    InProjBias,
    /// `self_attn.out_proj.weight` `[H, H]`.
    OutProjWeight,
    /// `self_attn.out_proj.bias` `[H]`.
    OutProjBias,
    /// `message.weight` `[H, H]`: the shared `W` of mean-aggregation message passing.
    MessageWeight,
    /// `message.bias` `[H]`.
    MessageBias,
    /// `linear1.weight` `[FFN, H]`.
    Linear1Weight,
    /// `linear1.bias` `[FFN]`.
    Linear1Bias,
    /// `linear2.weight` `[H, FFN]`.
    Linear2Weight,
    /// `linear2.bias` `[H]`.
    Linear2Bias,
    /// `norm1.weight` `[H]` (LayerNorm gain after the mixing sub-layer).
    Norm1Weight,
    /// `norm1.bias` `[H]`.
    Norm1Bias,
    /// `norm2.weight` `[H]` (LayerNorm gain after the FFN).
    Norm2Weight,
    /// `norm2.bias` `[H]`.
    Norm2Bias,
}

impl LayerTensor {
    const ALL: [Self; 14] = [
        Self::InProjWeight,
        Self::InProjBias,
        Self::OutProjWeight,
        Self::OutProjBias,
        Self::MessageWeight,
        Self::MessageBias,
        Self::Linear1Weight,
        Self::Linear1Bias,
        Self::Linear2Weight,
        Self::Linear2Bias,
        Self::Norm1Weight,
        Self::Norm1Bias,
        Self::Norm2Weight,
        Self::Norm2Bias,
    ];

    /// The name after `layers.L.`.
    pub const fn suffix(self) -> &'static str {
        match self {
            Self::InProjWeight => "self_attn.in_proj_weight",
            Self::InProjBias => "self_attn.in_proj_bias",
            Self::OutProjWeight => "self_attn.out_proj.weight",
            Self::OutProjBias => "self_attn.out_proj.bias",
            Self::MessageWeight => "message.weight",
            Self::MessageBias => "message.bias",
            Self::Linear1Weight => "linear1.weight",
            Self::Linear1Bias => "linear1.bias",
            Self::Linear2Weight => "linear2.weight",
            Self::Linear2Bias => "linear2.bias",
            Self::Norm1Weight => "norm1.weight",
            Self::Norm1Bias => "norm1.bias",
            Self::Norm2Weight => "norm2.weight",
            Self::Norm2Bias => "norm2.bias",
        }
    }

    const fn uses_attention(self) -> Option<bool> {
        match self {
            Self::InProjWeight | Self::InProjBias | Self::OutProjWeight | Self::OutProjBias => {
                Some(true)
            }
            Self::MessageWeight | Self::MessageBias => Some(false),
            _ => None,
        }
    }
}

/// The name of one f32 network tensor, in PyTorch state_dict naming
/// (`embed.weight`, `layers.0.self_attn.in_proj_weight`, …, `head.bias`).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[non_exhaustive]
pub enum TensorKey {
    /// `embed.weight` `[H, feat_dim]`.
    EmbedWeight,
    /// `embed.bias` `[H]`.
    EmbedBias,
    /// `layers.L.<suffix>`.
    Layer(u8, LayerTensor),
    /// `head.weight` `[n_actions, H]`.
    HeadWeight,
    /// `head.bias` `[n_actions]`.
    HeadBias,
}

impl core::fmt::Display for TensorKey {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            Self::EmbedWeight => f.write_str("embed.weight"),
            Self::EmbedBias => f.write_str("embed.bias"),
            Self::Layer(l, t) => write!(f, "layers.{l}.{}", t.suffix()),
            Self::HeadWeight => f.write_str("head.weight"),
            Self::HeadBias => f.write_str("head.bias"),
        }
    }
}

impl TensorKey {
    /// Parses a canonical name (no leading zeros or signs in the layer index); `None` for any
    /// other string.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "embed.weight" => return Some(Self::EmbedWeight),
            "embed.bias" => return Some(Self::EmbedBias),
            "head.weight" => return Some(Self::HeadWeight),
            "head.bias" => return Some(Self::HeadBias),
            _ => {}
        }
        let rest = name.strip_prefix("layers.")?;
        let (index, suffix) = rest.split_once('.')?;
        let canonical = !index.is_empty()
            && index.bytes().all(|b| b.is_ascii_digit())
            && (index == "0" || !index.starts_with('0'))
            && index.len() <= 3;
        if !canonical {
            return None;
        }
        let layer: u8 = index.parse().ok()?;
        let tensor = LayerTensor::ALL
            .into_iter()
            .find(|t| t.suffix() == suffix)?;
        Some(Self::Layer(layer, tensor))
    }

    /// The f32 shape this tensor has in a network with `config`; `None` when the network
    /// has no such tensor (layer index out of range, or a tensor of the other attention kind).
    pub fn expected_shape(&self, config: &ModelConfig) -> Option<Shape> {
        let (d, h, f, a) = (config.feat_dim, config.hidden, config.ffn, config.n_actions);
        match *self {
            Self::EmbedWeight => Shape::of(&[h, d]),
            Self::EmbedBias => Shape::of(&[h]),
            Self::HeadWeight => Shape::of(&[a, h]),
            Self::HeadBias => Shape::of(&[a]),
            Self::Layer(l, t) => {
                if usize::from(l) >= config.layers {
                    return None;
                }
                let attention = !matches!(config.attention, AttentionKind::Mean);
                if t.uses_attention().is_some_and(|needs| needs != attention) {
                    return None;
                }
                match t {
                    LayerTensor::InProjWeight => Shape::of(&[3 * h, h]),
                    LayerTensor::InProjBias => Shape::of(&[3 * h]),
                    LayerTensor::OutProjWeight | LayerTensor::MessageWeight => Shape::of(&[h, h]),
                    LayerTensor::Linear1Weight => Shape::of(&[f, h]),
                    LayerTensor::Linear1Bias => Shape::of(&[f]),
                    LayerTensor::Linear2Weight => Shape::of(&[h, f]),
                    LayerTensor::OutProjBias
                    | LayerTensor::MessageBias
                    | LayerTensor::Linear2Bias
                    | LayerTensor::Norm1Weight
                    | LayerTensor::Norm1Bias
                    | LayerTensor::Norm2Weight
                    | LayerTensor::Norm2Bias => Shape::of(&[h]),
                }
            }
        }
    }
}

/// The tensors an f32 network with `config` needs, in PyTorch state_dict order (the order the
/// exporter writes them).
pub fn expected_tensors(config: &ModelConfig) -> impl Iterator<Item = TensorKey> + '_ {
    let layers = config.layers.min(MAX_LAYERS);
    let per_layer = (0..layers).flat_map(move |l| {
        let order = [
            LayerTensor::InProjWeight,
            LayerTensor::InProjBias,
            LayerTensor::OutProjWeight,
            LayerTensor::OutProjBias,
            LayerTensor::MessageWeight,
            LayerTensor::MessageBias,
            LayerTensor::Linear1Weight,
            LayerTensor::Linear1Bias,
            LayerTensor::Linear2Weight,
            LayerTensor::Linear2Bias,
            LayerTensor::Norm1Weight,
            LayerTensor::Norm1Bias,
            LayerTensor::Norm2Weight,
            LayerTensor::Norm2Bias,
        ];
        order
            .into_iter()
            .map(move |t| TensorKey::Layer(l as u8, t))
            .filter(move |k| k.expected_shape(config).is_some())
    });
    [TensorKey::EmbedWeight, TensorKey::EmbedBias]
        .into_iter()
        .chain(per_layer)
        .chain([TensorKey::HeadWeight, TensorKey::HeadBias])
}

// ---------------------------------------------------------------------------------------
// CRC-32 (IEEE 802.3: reflected polynomial 0xEDB88320, init and final xor 0xFFFFFFFF).

#[allow(clippy::indexing_slicing)] // const evaluation: an out-of-range index fails the build
const CRC_TABLE: [u32; 256] = {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        table[i] = c;
        i += 1;
    }
    table
};

/// Running CRC-32 state: `Crc32::new().update(a).update(b).finish()` equals the CRC of `a ++ b`.
#[derive(Clone, Copy, Debug)]
pub struct Crc32(u32);

impl Default for Crc32 {
    fn default() -> Self {
        Self::new()
    }
}

impl Crc32 {
    /// A fresh state.
    pub const fn new() -> Self {
        Self(0xFFFF_FFFF)
    }

    /// Feeds bytes.
    #[must_use]
    pub fn update(mut self, bytes: &[u8]) -> Self {
        if cfg!(feature = "small") {
            // Code size first: bit by bit, the table's own recurrence (no 1 KiB table).
            for &b in bytes {
                self.0 ^= u32::from(b);
                for _ in 0..8 {
                    self.0 = if self.0 & 1 != 0 {
                        0xEDB8_8320 ^ (self.0 >> 1)
                    } else {
                        self.0 >> 1
                    };
                }
            }
            return self;
        }
        for &b in bytes {
            let idx = ((self.0 ^ u32::from(b)) & 0xFF) as usize;
            self.0 = CRC_TABLE.get(idx).copied().unwrap_or(0) ^ (self.0 >> 8);
        }
        self
    }

    /// The checksum.
    pub const fn finish(self) -> u32 {
        self.0 ^ 0xFFFF_FFFF
    }
}

/// CRC-32 (IEEE) of `bytes`; `crc32(b"123456789") == 0xCBF43926`.
pub fn crc32(bytes: &[u8]) -> u32 {
    Crc32::new().update(bytes).finish()
}

fn file_checksum(file: &[u8]) -> u32 {
    Crc32::new()
        .update(file.get(..20).unwrap_or(&[]))
        .update(file.get(PREAMBLE_LEN..).unwrap_or(&[]))
        .finish()
}

// ---------------------------------------------------------------------------------------
// Header records.

#[derive(Serialize, Deserialize)]
struct HeaderHead {
    config: ModelConfig,
    precision: Precision,
    tensor_count: u32,
}

#[derive(Serialize)]
struct EntryOut<'t> {
    name: &'t str,
    dtype: DType,
    shape: &'t [u32],
    offset: u32,
    len: u32,
}

#[derive(Deserialize)]
struct EntryIn<'a> {
    #[serde(borrow)]
    name: &'a str,
    dtype: DType,
    shape: heapless::Vec<u32, MAX_RANK>,
    offset: u32,
    len: u32,
}

const fn align_up(x: usize) -> Option<usize> {
    match x.checked_add(ALIGN - 1) {
        Some(v) => Some(v & !(ALIGN - 1)),
        None => None,
    }
}

/// One tensor of a validated [`Container`]: its name, type, shape and borrowed data bytes.
#[derive(Clone, Copy, Debug)]
pub struct TensorView<'a> {
    /// Name as stored (PyTorch state_dict naming for network tensors).
    pub name: &'a str,
    /// Element type.
    pub dtype: DType,
    /// Shape.
    pub shape: Shape,
    /// Little-endian element bytes, exactly `numel × dtype.size()` long.
    pub data: &'a [u8],
}

impl<'a> TensorView<'a> {
    /// The data as f32 values, when the dtype is F32.
    pub fn f32s(&self) -> Option<LeF32<'a>> {
        match self.dtype {
            DType::F32 => LeF32::new(self.data),
            _ => None,
        }
    }
}

/// A weight file whose preamble, checksum, header and tensor table have been validated
/// (what any precision's loader builds on). It does not check that the tensors form a
/// network; [`crate::model::Model::from_bytes`] does.
#[derive(Clone, Copy, Debug)]
pub struct Container<'a> {
    file: &'a [u8],
    version: u16,
    config: ModelConfig,
    precision: Precision,
    checksum: u32,
    table: &'a [u8],
    tensor_count: u32,
    payload_start: usize,
}

impl<'a> Container<'a> {
    /// Validates the container: magic, version, flags, length, CRC-32, postcard header, and
    /// for every table entry a valid shape, a byte length equal to `numel × dtype size`, an
    /// aligned offset, data inside the file and no overlap with the previous entry.
    ///
    /// # Errors
    /// The first [`LoadError`] found, in the order listed.
    pub fn parse(file: &'a [u8]) -> Result<Self, LoadError> {
        let preamble = file.get(..PREAMBLE_LEN).ok_or(LoadError::Truncated)?;
        if preamble.get(..8) != Some(&MAGIC[..]) {
            return Err(LoadError::BadMagic);
        }
        let version = u16_at(preamble, 8).ok_or(LoadError::Truncated)?;
        if !(FORMAT_VERSION_MIN..=FORMAT_VERSION).contains(&version) {
            return Err(LoadError::UnsupportedVersion(version));
        }
        let flags = u16_at(preamble, 10).ok_or(LoadError::Truncated)?;
        if flags != 0 {
            return Err(LoadError::UnsupportedFlags(flags));
        }
        let header_len = u32_at(preamble, 12).ok_or(LoadError::Truncated)? as usize;
        let file_len_u32 = u32_at(preamble, 16).ok_or(LoadError::Truncated)?;
        let file_len = file_len_u32 as usize;
        if file.len() < file_len {
            return Err(LoadError::Truncated);
        }
        if file.len() > file_len {
            return Err(LoadError::TrailingBytes {
                declared: file_len_u32,
                actual: file.len(),
            });
        }
        let stored = u32_at(preamble, 20).ok_or(LoadError::Truncated)?;
        let computed = file_checksum(file);
        if stored != computed {
            return Err(LoadError::ChecksumMismatch { stored, computed });
        }
        let header_end = PREAMBLE_LEN
            .checked_add(header_len)
            .ok_or(LoadError::MalformedHeader)?;
        let header = file
            .get(PREAMBLE_LEN..header_end)
            .ok_or(LoadError::MalformedHeader)?;
        let payload_start = align_up(header_end).ok_or(LoadError::MalformedHeader)?;
        let (head, table) = postcard::take_from_bytes::<HeaderHead>(header)
            .map_err(|_| LoadError::MalformedHeader)?;

        // Walk the table once: geometry of every entry.
        let mut rest = table;
        let mut prev_end = payload_start;
        for index in 0..head.tensor_count {
            let (entry, next) = postcard::take_from_bytes::<EntryIn<'a>>(rest)
                .map_err(|_| LoadError::MalformedHeader)?;
            rest = next;
            let shape = Shape::new(&entry.shape).ok_or(LoadError::InvalidShape { index })?;
            let numel = shape.numel().ok_or(LoadError::InvalidShape { index })?;
            if shape.dims().contains(&0) {
                return Err(LoadError::InvalidShape { index });
            }
            let len = entry.len as usize;
            if numel.checked_mul(entry.dtype.size()) != Some(len) {
                return Err(LoadError::BadTensorLength { index });
            }
            if !(entry.offset as usize).is_multiple_of(ALIGN) {
                return Err(LoadError::MisalignedTensor { index });
            }
            let start = payload_start
                .checked_add(entry.offset as usize)
                .ok_or(LoadError::TensorOutOfBounds { index })?;
            let end = start
                .checked_add(len)
                .ok_or(LoadError::TensorOutOfBounds { index })?;
            if end > file_len {
                return Err(LoadError::TensorOutOfBounds { index });
            }
            if start < prev_end {
                return Err(LoadError::OverlappingTensors { index });
            }
            prev_end = end;
        }
        if !rest.is_empty() {
            return Err(LoadError::HeaderLengthMismatch);
        }
        // A precision newer than the file's version cannot be in it.
        if head.precision.min_version() > version {
            return Err(LoadError::UnsupportedPrecision(head.precision));
        }
        Ok(Self {
            version,
            file,
            config: head.config,
            precision: head.precision,
            checksum: stored,
            table,
            tensor_count: head.tensor_count,
            payload_start,
        })
    }

    /// The stored config (not yet validated as a network).
    pub const fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The file's format version (2 or 3).
    pub const fn version(&self) -> u16 {
        self.version
    }

    /// The precision tag.
    pub const fn precision(&self) -> Precision {
        self.precision
    }

    /// The stored (and verified) CRC-32.
    pub const fn checksum(&self) -> u32 {
        self.checksum
    }

    /// Number of tensor table entries.
    pub const fn tensor_count(&self) -> u32 {
        self.tensor_count
    }

    /// The whole file.
    pub const fn bytes(&self) -> &'a [u8] {
        self.file
    }

    /// The tensors in table order.
    pub fn tensors(&self) -> Tensors<'a> {
        Tensors {
            file: self.file,
            rest: self.table,
            remaining: self.tensor_count,
            payload_start: self.payload_start,
        }
    }

    /// The first tensor named `name`.
    pub fn tensor(&self, name: &str) -> Option<TensorView<'a>> {
        self.tensors().find(|t| t.name == name)
    }
}

/// Iterator over a [`Container`]'s tensors.
#[derive(Clone, Debug)]
pub struct Tensors<'a> {
    file: &'a [u8],
    rest: &'a [u8],
    remaining: u32,
    payload_start: usize,
}

impl<'a> Iterator for Tensors<'a> {
    type Item = TensorView<'a>;

    fn next(&mut self) -> Option<TensorView<'a>> {
        // Every step below succeeded in `Container::parse`; a failure here ends the iteration.
        self.remaining = self.remaining.checked_sub(1)?;
        let (entry, next) = postcard::take_from_bytes::<EntryIn<'a>>(self.rest).ok()?;
        self.rest = next;
        let start = self.payload_start.checked_add(entry.offset as usize)?;
        let data = self
            .file
            .get(start..start.checked_add(entry.len as usize)?)?;
        Some(TensorView {
            name: entry.name,
            dtype: entry.dtype,
            shape: Shape::new(&entry.shape)?,
            data,
        })
    }
}

// ---------------------------------------------------------------------------------------
// Writer.

/// Element data of a tensor to write.
#[derive(Clone, Copy, Debug)]
#[non_exhaustive]
pub enum TensorData<'t> {
    /// f32 values.
    F32(&'t [f32]),
    /// i8 values.
    I8(&'t [i8]),
    /// i32 values.
    I32(&'t [i32]),
    /// i16 values.
    I16(&'t [i16]),
    /// i64 values.
    I64(&'t [i64]),
}

impl TensorData<'_> {
    const fn dtype(&self) -> DType {
        match self {
            Self::F32(_) => DType::F32,
            Self::I8(_) => DType::I8,
            Self::I32(_) => DType::I32,
            Self::I16(_) => DType::I16,
            Self::I64(_) => DType::I64,
        }
    }

    const fn len(&self) -> usize {
        match self {
            Self::F32(v) => v.len(),
            Self::I8(v) => v.len(),
            Self::I32(v) => v.len(),
            Self::I16(v) => v.len(),
            Self::I64(v) => v.len(),
        }
    }
}

/// A named tensor to write: PyTorch state_dict name, row-major shape, data.
#[derive(Clone, Copy, Debug)]
pub struct TensorSpec<'t> {
    /// Name, e.g. `layers.0.linear1.weight`.
    pub name: &'t str,
    /// Shape, rank 1 to 4.
    pub shape: &'t [u32],
    /// Data, `shape` product elements.
    pub data: TensorData<'t>,
}

struct Layout {
    header_len: usize,
    payload_start: usize,
    file_len: usize,
}

/// Offsets of `tensors` relative to the payload start, fed to `f` in order; returns the
/// payload length.
fn for_each_offset(
    tensors: &[TensorSpec<'_>],
    mut f: impl FnMut(usize, &TensorSpec<'_>, u32, u32) -> Result<(), WriteError>,
) -> Result<usize, WriteError> {
    let mut cursor = 0usize;
    for (index, t) in tensors.iter().enumerate() {
        let shape = Shape::new(t.shape).ok_or(WriteError::InvalidShape { index })?;
        if shape.dims().contains(&0) {
            return Err(WriteError::InvalidShape { index });
        }
        let numel = shape.numel().ok_or(WriteError::InvalidShape { index })?;
        if numel != t.data.len() {
            return Err(WriteError::DataLength { index });
        }
        let len = numel
            .checked_mul(t.data.dtype().size())
            .ok_or(WriteError::TooLarge)?;
        let offset = align_up(cursor).ok_or(WriteError::TooLarge)?;
        cursor = offset.checked_add(len).ok_or(WriteError::TooLarge)?;
        let offset32 = u32::try_from(offset).map_err(|_| WriteError::TooLarge)?;
        let len32 = u32::try_from(len).map_err(|_| WriteError::TooLarge)?;
        f(index, t, offset32, len32)?;
    }
    Ok(cursor)
}

fn entry_out<'t>(t: &TensorSpec<'t>, offset: u32, len: u32) -> EntryOut<'t> {
    EntryOut {
        name: t.name,
        dtype: t.data.dtype(),
        shape: t.shape,
        offset,
        len,
    }
}

fn head_of(
    config: &ModelConfig,
    precision: Precision,
    tensors: &[TensorSpec<'_>],
) -> Result<HeaderHead, WriteError> {
    Ok(HeaderHead {
        config: *config,
        precision,
        tensor_count: u32::try_from(tensors.len()).map_err(|_| WriteError::TooLarge)?,
    })
}

fn layout(
    config: &ModelConfig,
    precision: Precision,
    tensors: &[TensorSpec<'_>],
) -> Result<Layout, WriteError> {
    let head = head_of(config, precision, tensors)?;
    let mut header_len =
        postcard::experimental::serialized_size(&head).map_err(|_| WriteError::Encode)?;
    let payload_len = for_each_offset(tensors, |_, t, offset, len| {
        let n = postcard::experimental::serialized_size(&entry_out(t, offset, len))
            .map_err(|_| WriteError::Encode)?;
        header_len = header_len.checked_add(n).ok_or(WriteError::TooLarge)?;
        Ok(())
    })?;
    let payload_start = PREAMBLE_LEN
        .checked_add(header_len)
        .and_then(align_up)
        .ok_or(WriteError::TooLarge)?;
    let file_len = payload_start
        .checked_add(payload_len)
        .ok_or(WriteError::TooLarge)?;
    if u32::try_from(file_len).is_err() {
        return Err(WriteError::TooLarge);
    }
    Ok(Layout {
        header_len,
        payload_start,
        file_len,
    })
}

/// Bytes [`write_model`] needs for these tensors (size the output buffer with it).
///
/// # Errors
/// [`WriteError`] if a tensor's shape and data disagree or the file would exceed 4 GiB.
pub fn required_len(
    config: &ModelConfig,
    precision: Precision,
    tensors: &[TensorSpec<'_>],
) -> Result<usize, WriteError> {
    Ok(layout(config, precision, tensors)?.file_len)
}

/// Writes a weight file holding `config`, `precision` and `tensors` (in the order given) into
/// the front of `out`; returns the file length. Writing the same inputs always gives the same
/// bytes. The writer does not check that the tensors form a network; the loader does.
///
/// # Errors
/// [`WriteError::BufferTooSmall`] when `out` is shorter than [`required_len`], or a shape,
/// data or size problem.
pub fn write_model(
    out: &mut [u8],
    config: &ModelConfig,
    precision: Precision,
    tensors: &[TensorSpec<'_>],
) -> Result<usize, WriteError> {
    let lay = layout(config, precision, tensors)?;
    let available = out.len();
    let file = out
        .get_mut(..lay.file_len)
        .ok_or(WriteError::BufferTooSmall {
            needed: lay.file_len,
            available,
        })?;
    file.fill(0);
    let (preamble, body) = file
        .split_at_mut_checked(PREAMBLE_LEN)
        .ok_or(WriteError::Encode)?;
    // Header: config, precision, count, then the entries.
    let mut pos = 0usize;
    let head = head_of(config, precision, tensors)?;
    pos += postcard::to_slice(&head, body.get_mut(pos..).ok_or(WriteError::Encode)?)
        .map_err(|_| WriteError::Encode)?
        .len();
    for_each_offset(tensors, |_, t, offset, len| {
        let dst = body.get_mut(pos..).ok_or(WriteError::Encode)?;
        pos += postcard::to_slice(&entry_out(t, offset, len), dst)
            .map_err(|_| WriteError::Encode)?
            .len();
        Ok(())
    })?;
    if pos != lay.header_len {
        return Err(WriteError::Encode);
    }
    // Payload.
    let payload_at = lay.payload_start - PREAMBLE_LEN;
    for_each_offset(tensors, |_, t, offset, len| {
        let start = payload_at + offset as usize;
        let dst = body
            .get_mut(start..start + len as usize)
            .ok_or(WriteError::Encode)?;
        match t.data {
            TensorData::F32(v) => {
                for (c, x) in dst.chunks_exact_mut(4).zip(v) {
                    for (d, b) in c.iter_mut().zip(x.to_le_bytes()) {
                        *d = b;
                    }
                }
            }
            TensorData::I8(v) => {
                for (c, x) in dst.iter_mut().zip(v) {
                    *c = x.to_le_bytes()[0];
                }
            }
            TensorData::I32(v) => {
                for (c, x) in dst.chunks_exact_mut(4).zip(v) {
                    for (d, b) in c.iter_mut().zip(x.to_le_bytes()) {
                        *d = b;
                    }
                }
            }
            TensorData::I16(v) => {
                for (c, x) in dst.chunks_exact_mut(2).zip(v) {
                    for (d, b) in c.iter_mut().zip(x.to_le_bytes()) {
                        *d = b;
                    }
                }
            }
            TensorData::I64(v) => {
                for (c, x) in dst.chunks_exact_mut(8).zip(v) {
                    for (d, b) in c.iter_mut().zip(x.to_le_bytes()) {
                        *d = b;
                    }
                }
            }
        }
        Ok(())
    })?;
    // Preamble, then the checksum over everything but its own 4 bytes.
    let header_len = u32::try_from(lay.header_len).map_err(|_| WriteError::TooLarge)?;
    let file_len = u32::try_from(lay.file_len).map_err(|_| WriteError::TooLarge)?;
    let version = precision.min_version().to_le_bytes();
    let (h, n) = (header_len.to_le_bytes(), file_len.to_le_bytes());
    let fixed: [u8; 20] = [
        MAGIC[0], MAGIC[1], MAGIC[2], MAGIC[3], MAGIC[4], MAGIC[5], MAGIC[6], MAGIC[7], version[0],
        version[1], 0, 0, h[0], h[1], h[2], h[3], n[0], n[1], n[2], n[3],
    ];
    let crc = Crc32::new().update(&fixed).update(body).finish();
    for (dst, src) in preamble
        .iter_mut()
        .zip(fixed.iter().chain(&crc.to_le_bytes()))
    {
        *dst = *src;
    }
    Ok(lay.file_len)
}
