//! [`Model`]: a validated, zero-copy view of a weight file (llama2.c's `Weights`).
//!
//! [`Model::from_bytes`] checks everything once (container, config, every tensor's presence,
//! dtype, shape and finiteness) and resolves each tensor to a borrowed byte slice, so the
//! weights can stay in flash and a step has no load-related error paths.

use crate::config::{AttentionKind, MAX_LAYERS, ModelConfig};
use crate::error::LoadError;
use crate::format::{Container, DType, LayerTensor, Precision, TensorKey, expected_tensors};
use crate::le::LeF32;

/// The f32 weights of one layer. Shapes with `H = hidden`, `F = ffn`; PyTorch `[out, in]`.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct LayerF32<'a> {
    /// Query projection, rows `0..H` of `in_proj_weight`: `[H, H]` (empty for Mean).
    pub wq: LeF32<'a>,
    /// Key projection, rows `H..2H` of `in_proj_weight`: `[H, H]` (empty for Mean).
    pub wk: LeF32<'a>,
    /// Value projection, rows `2H..3H` of `in_proj_weight`: `[H, H]` (empty for Mean).
    pub wv: LeF32<'a>,
    /// Query bias `[H]`.
    pub bq: LeF32<'a>,
    /// Key bias `[H]`.
    pub bk: LeF32<'a>,
    /// Value bias `[H]`.
    pub bv: LeF32<'a>,
    /// `self_attn.out_proj.weight` `[H, H]` (Softmax/Uniform) or `message.weight` (Mean).
    pub wo: LeF32<'a>,
    /// `self_attn.out_proj.bias` `[H]` or `message.bias`.
    pub bo: LeF32<'a>,
    /// `linear1.weight` `[F, H]`.
    pub w1: LeF32<'a>,
    /// `linear1.bias` `[F]`.
    pub b1: LeF32<'a>,
    /// `linear2.weight` `[H, F]`.
    pub w2: LeF32<'a>,
    /// `linear2.bias` `[H]`.
    pub b2: LeF32<'a>,
    /// `norm1.weight` `[H]`.
    pub n1_gain: LeF32<'a>,
    /// `norm1.bias` `[H]`.
    pub n1_bias: LeF32<'a>,
    /// `norm2.weight` `[H]`.
    pub n2_gain: LeF32<'a>,
    /// `norm2.bias` `[H]`.
    pub n2_bias: LeF32<'a>,
}

/// All f32 weights of a network.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct F32Weights<'a> {
    /// `embed.weight` `[H, D]`.
    pub embed_w: LeF32<'a>,
    /// `embed.bias` `[H]`.
    pub embed_b: LeF32<'a>,
    /// Layers `0..config.layers`; the rest are empty.
    pub layers: [LayerF32<'a>; MAX_LAYERS],
    /// `head.weight` `[A, H]`.
    pub head_w: LeF32<'a>,
    /// `head.bias` `[A]`.
    pub head_b: LeF32<'a>,
}

/// The weights of one precision. An enum rather than both side by side, so a `Model` (and
/// the loader's stack) holds only the larger of the two; the variants differ in size, but
/// there is no heap to box one into.
#[derive(Clone, Copy, Debug)]
#[allow(clippy::large_enum_variant)]
pub(crate) enum Weights<'a> {
    /// An f32 network.
    F32(F32Weights<'a>),
    /// An int8 network (crate::quant).
    Int8(crate::quant::QModel<'a>),
}

/// A loaded policy network: validated config and borrowed weights.
#[derive(Clone, Copy, Debug)]
pub struct Model<'a> {
    container: Container<'a>,
    config: ModelConfig,
    pub(crate) weights: Weights<'a>,
}

impl<'a> Model<'a> {
    /// Validates a weight file (see `FORMAT.md` §6 for the checks, in order) and borrows its
    /// tensors. Nothing is copied.
    ///
    /// # Errors
    /// The first [`LoadError`] found (for Int8 files, [`LoadError::Int8`] after the container
    /// checks).
    pub fn from_bytes(bytes: &'a [u8]) -> Result<Self, LoadError> {
        let container = Container::parse(bytes)?;
        let config = *container.config();
        config.validate().map_err(LoadError::InvalidConfig)?;
        let weights = match container.precision() {
            Precision::F32 => Weights::F32(load_f32(&container, &config)?),
            Precision::Int8 | Precision::Int8IntNorm => Weights::Int8(
                crate::quant::QModel::from_container(&container).map_err(LoadError::Int8)?,
            ),
        };
        Ok(Self {
            container,
            config,
            weights,
        })
    }

    /// The int8 network (quantization parameters, e.g. for an inspector), when the precision
    /// is Int8.
    pub const fn int8(&self) -> Option<&crate::quant::QModel<'a>> {
        match &self.weights {
            Weights::Int8(q) => Some(q),
            Weights::F32(_) => None,
        }
    }

    /// The network's hyperparameters.
    pub const fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// The precision of the weights.
    pub const fn precision(&self) -> Precision {
        self.container.precision()
    }

    /// The validated container (tensor table, checksum, raw bytes), e.g. for an inspector.
    pub const fn container(&self) -> &Container<'a> {
        &self.container
    }
}

/// Which slot of [`F32Weights`] a tensor fills.
fn slot<'w, 'a>(w: &'w mut F32Weights<'a>, key: TensorKey) -> Option<&'w mut LeF32<'a>> {
    Some(match key {
        TensorKey::EmbedWeight => &mut w.embed_w,
        TensorKey::EmbedBias => &mut w.embed_b,
        TensorKey::HeadWeight => &mut w.head_w,
        TensorKey::HeadBias => &mut w.head_b,
        TensorKey::Layer(l, t) => {
            let layer = w.layers.get_mut(usize::from(l))?;
            match t {
                // in_proj is split after the loop; park the packed tensors in wq / bq.
                LayerTensor::InProjWeight => &mut layer.wq,
                LayerTensor::InProjBias => &mut layer.bq,
                LayerTensor::OutProjWeight | LayerTensor::MessageWeight => &mut layer.wo,
                LayerTensor::OutProjBias | LayerTensor::MessageBias => &mut layer.bo,
                LayerTensor::Linear1Weight => &mut layer.w1,
                LayerTensor::Linear1Bias => &mut layer.b1,
                LayerTensor::Linear2Weight => &mut layer.w2,
                LayerTensor::Linear2Bias => &mut layer.b2,
                LayerTensor::Norm1Weight => &mut layer.n1_gain,
                LayerTensor::Norm1Bias => &mut layer.n1_bias,
                LayerTensor::Norm2Weight => &mut layer.n2_gain,
                LayerTensor::Norm2Bias => &mut layer.n2_bias,
            }
        }
    })
}

#[inline(never)]
fn load_f32<'a>(c: &Container<'a>, config: &ModelConfig) -> Result<F32Weights<'a>, LoadError> {
    let mut w = F32Weights::default();
    let mut seen = [false; 2 + 2 + 14 * MAX_LAYERS];
    let seen_index = |key: TensorKey| -> usize {
        match key {
            TensorKey::EmbedWeight => 0,
            TensorKey::EmbedBias => 1,
            TensorKey::HeadWeight => 2,
            TensorKey::HeadBias => 3,
            TensorKey::Layer(l, t) => 4 + usize::from(l) * 14 + t as usize,
        }
    };
    for (i, t) in c.tensors().enumerate() {
        let index = u32::try_from(i).unwrap_or(u32::MAX);
        let unknown = LoadError::UnknownTensor { index };
        let key = TensorKey::parse(t.name).ok_or(unknown)?;
        let expected = key.expected_shape(config).ok_or(unknown)?;
        let flag = seen.get_mut(seen_index(key)).ok_or(unknown)?;
        if *flag {
            return Err(LoadError::DuplicateTensor(key));
        }
        *flag = true;
        if t.dtype != DType::F32 {
            return Err(LoadError::WrongDtype {
                tensor: key,
                expected: DType::F32,
                found: t.dtype,
            });
        }
        if t.shape != expected {
            return Err(LoadError::ShapeMismatch {
                tensor: key,
                expected,
                found: t.shape,
            });
        }
        let values = t.f32s().ok_or(unknown)?;
        if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
            return Err(LoadError::NonFiniteWeight {
                tensor: key,
                element: u32::try_from(bad).unwrap_or(u32::MAX),
            });
        }
        *slot(&mut w, key).ok_or(unknown)? = values;
    }
    for key in expected_tensors(config) {
        if !seen.get(seen_index(key)).copied().unwrap_or(false) {
            return Err(LoadError::MissingTensor(key));
        }
    }
    // Split the packed in_proj into query, key and value blocks of H rows each.
    if !matches!(config.attention, AttentionKind::Mean) {
        let h = config.hidden;
        for layer in w.layers.iter_mut().take(config.layers) {
            let (packed_w, packed_b) = (layer.wq, layer.bq);
            let missing = LoadError::MissingTensor(TensorKey::Layer(0, LayerTensor::InProjWeight));
            let block = |v: LeF32<'a>, i: usize, n: usize| v.slice(i * n, n).ok_or(missing);
            layer.wq = block(packed_w, 0, h * h)?;
            layer.wk = block(packed_w, 1, h * h)?;
            layer.wv = block(packed_w, 2, h * h)?;
            layer.bq = block(packed_b, 0, h)?;
            layer.bk = block(packed_b, 1, h)?;
            layer.bv = block(packed_b, 2, h)?;
        }
    }
    Ok(w)
}
