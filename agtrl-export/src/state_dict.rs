//! Reading a PyTorch `state_dict` saved as safetensors by the reference's `save_safetensors`
//! (PyTorch parameter names, config JSON under the metadata key `agtrl_config`).

use std::collections::BTreeMap;
use std::path::Path;

use agtrl_core::config::{ConfigError, ModelConfig};
use agtrl_core::format::{TensorKey, expected_tensors};

/// The metadata key agtrl-train writes instead of [`CONFIG_KEY`] for the host-only
/// recurrent agent of `--algo qmix` / `vdn` (refused with [`ImportError::RecurrentAgent`]).
pub const RNN_AGENT_KEY: &str = "agtrl_rnn_agent";

/// The metadata key agtrl-train writes for the host-only entity transformer agent of
/// `--algo transfqmix` / `updet` (refused with [`ImportError::EntityAgent`]).
pub const ENTITY_AGENT_KEY: &str = "agtrl_entity_agent";

/// The metadata key holding the model config JSON.
pub const CONFIG_KEY: &str = "agtrl_config";

/// One f32 tensor of a state_dict.
#[derive(Clone, Debug, PartialEq)]
pub struct Tensor {
    /// Row-major shape (PyTorch order).
    pub shape: Vec<usize>,
    /// Values, `shape.iter().product()` of them.
    pub data: Vec<f32>,
}

/// A validated f32 network: its config and exactly the tensors that config needs, each with the
/// right shape and finite values.
#[derive(Clone, Debug, PartialEq)]
pub struct StateDict {
    /// The model config (from `agtrl_config`).
    pub config: ModelConfig,
    /// Tensors by PyTorch name.
    pub tensors: BTreeMap<String, Tensor>,
}

/// Why a safetensors file is not an importable AGTRL state_dict.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ImportError {
    /// The file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The cause.
        source: std::io::Error,
    },
    /// The bytes are not a safetensors file.
    #[error("not a safetensors file: {0}")]
    NotSafetensors(String),
    /// The metadata has no `agtrl_config` entry.
    #[error(
        "safetensors metadata has no \"agtrl_config\" key (save with agtrl_reference.save_safetensors)"
    )]
    MissingConfig,
    /// The file holds pymarl2's recurrent (GRU) agent of `agtrl train --algo qmix` / `vdn`
    /// (metadata key `agtrl_rnn_agent`), which runs on the host only.
    #[error(
        "this model is the recurrent (GRU) agent of a qmix/vdn run (metadata \"agtrl_rnn_agent\"); it runs on the host only — agtrl-export exports the AGTRL network (ppo, agtrl-vd, agtrl-qmix runs)"
    )]
    RecurrentAgent,
    /// The file holds the recurrent entity transformer of `agtrl train --algo transfqmix` /
    /// `updet` (metadata key `agtrl_entity_agent`), which runs on the host only.
    #[error(
        "this model is the recurrent entity-transformer agent of a transfqmix/updet run (metadata \"agtrl_entity_agent\"); it runs on the host only — agtrl-export exports the AGTRL network (ppo, agtrl-vd, agtrl-qmix runs)"
    )]
    EntityAgent,
    /// `agtrl_config` is not valid config JSON.
    #[error("invalid agtrl_config JSON: {0}")]
    BadConfigJson(String),
    /// The config does not describe a runnable network.
    #[error("invalid model config: {0}")]
    InvalidConfig(ConfigError),
    /// A tensor the config needs is absent.
    #[error("missing tensor {0}")]
    MissingTensor(String),
    /// A tensor the config does not use is present.
    #[error("unexpected tensor {0} (not part of a network with this config)")]
    ExtraTensor(String),
    /// A tensor's shape disagrees with the config.
    #[error("tensor {name} has shape {found:?}, the config implies {expected:?}")]
    WrongShape {
        /// Tensor name.
        name: String,
        /// Shape the config implies.
        expected: Vec<usize>,
        /// Shape stored.
        found: Vec<usize>,
    },
    /// A tensor is not stored as F32 (or F64 / F16 / BF16, which are converted).
    #[error("tensor {name} has unsupported dtype {dtype}")]
    UnsupportedDtype {
        /// Tensor name.
        name: String,
        /// Its dtype.
        dtype: String,
    },
    /// A weight is NaN or infinite.
    #[error("tensor {name} element {index} is not finite")]
    NonFinite {
        /// Tensor name.
        name: String,
        /// Flat index.
        index: usize,
    },
    /// The run folder's `config.json` disagrees with the model's `agtrl_config`.
    #[error("config.json says {field} = {run}, but the model's agtrl_config says {model}")]
    ConfigMismatch {
        /// Field name.
        field: &'static str,
        /// Value in config.json.
        run: String,
        /// Value in the model.
        model: String,
    },
    /// `config.json` of a run folder is missing or not JSON.
    #[error("run folder: {0}")]
    BadRun(String),
}

fn half_to_f32(bits: u16) -> f32 {
    let sign = u32::from(bits >> 15) << 31;
    let exp = u32::from((bits >> 10) & 0x1f);
    let frac = u32::from(bits & 0x3ff);
    let v = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: normalize.
            let mut e = 127 - 15 + 1;
            let mut f = f;
            while f & 0x400 == 0 {
                f <<= 1;
                e -= 1;
            }
            sign | (e << 23) | ((f & 0x3ff) << 13)
        }
        (31, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 127 - 15) << 23) | (f << 13),
    };
    f32::from_bits(v)
}

fn to_f32(name: &str, view: &safetensors::tensor::TensorView<'_>) -> Result<Vec<f32>, ImportError> {
    use safetensors::Dtype;
    let b = view.data();
    Ok(match view.dtype() {
        Dtype::F32 => b
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F64 => b
            .chunks_exact(8)
            .map(|c| {
                let mut a = [0u8; 8];
                a.copy_from_slice(c);
                f64::from_le_bytes(a) as f32
            })
            .collect(),
        Dtype::F16 => b
            .chunks_exact(2)
            .map(|c| half_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Dtype::BF16 => b
            .chunks_exact(2)
            .map(|c| f32::from_bits(u32::from(u16::from_le_bytes([c[0], c[1]])) << 16))
            .collect(),
        other => {
            return Err(ImportError::UnsupportedDtype {
                name: name.to_string(),
                dtype: format!("{other:?}"),
            });
        }
    })
}

/// Parses a config JSON (the reference's six fields; `max_rows` and `attention` optional).
pub fn parse_config(json: &str) -> Result<ModelConfig, ImportError> {
    let config: ModelConfig =
        serde_json::from_str(json).map_err(|e| ImportError::BadConfigJson(e.to_string()))?;
    config.validate().map_err(ImportError::InvalidConfig)?;
    Ok(config)
}

impl StateDict {
    /// Reads and validates safetensors bytes: config from metadata, then every tensor the config
    /// needs (no more, no fewer), shapes, finiteness.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, ImportError> {
        let (_, meta) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| ImportError::NotSafetensors(e.to_string()))?;
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| ImportError::NotSafetensors(e.to_string()))?;
        let entries = meta.metadata().as_ref();
        if entries.is_some_and(|m| m.contains_key(RNN_AGENT_KEY)) {
            return Err(ImportError::RecurrentAgent);
        }
        if entries.is_some_and(|m| m.contains_key(ENTITY_AGENT_KEY)) {
            return Err(ImportError::EntityAgent);
        }
        let json = entries
            .and_then(|m| m.get(CONFIG_KEY))
            .ok_or(ImportError::MissingConfig)?;
        let config = parse_config(json)?;
        let expected: Vec<TensorKey> = expected_tensors(&config).collect();
        let mut names: Vec<String> = st.names().into_iter().map(str::to_string).collect();
        names.sort();
        for name in &names {
            let known = TensorKey::parse(name).filter(|k| expected.contains(k));
            if known.is_none() {
                return Err(ImportError::ExtraTensor(name.clone()));
            }
        }
        let mut tensors = BTreeMap::new();
        for key in &expected {
            let name = key.to_string();
            let view = st
                .tensor(&name)
                .map_err(|_| ImportError::MissingTensor(name.clone()))?;
            let shape_expected: Vec<usize> = key
                .expected_shape(&config)
                .map(|s| s.dims().iter().map(|d| *d as usize).collect())
                .unwrap_or_default();
            if view.shape() != shape_expected.as_slice() {
                return Err(ImportError::WrongShape {
                    name,
                    expected: shape_expected,
                    found: view.shape().to_vec(),
                });
            }
            let data = to_f32(&name, &view)?;
            if let Some(index) = data.iter().position(|v| !v.is_finite()) {
                return Err(ImportError::NonFinite { name, index });
            }
            tensors.insert(
                name,
                Tensor {
                    shape: shape_expected,
                    data,
                },
            );
        }
        Ok(Self { config, tensors })
    }

    /// Reads a safetensors file.
    pub fn from_file(path: &Path) -> Result<Self, ImportError> {
        let bytes = std::fs::read(path).map_err(|source| ImportError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_safetensors(&bytes)
    }

    /// The values of tensor `key` (present by construction).
    pub fn get(&self, key: TensorKey) -> &[f32] {
        self.tensors
            .get(&key.to_string())
            .map(|t| t.data.as_slice())
            .unwrap_or(&[])
    }
}

/// Checks a run folder's `config.json` against the model config: the trainer's fields `hidden`,
/// `heads`, `layers`, `ffn` (top level, or under `"model"`), and any `feat_dim` / `n_actions`
/// it records, must agree.
pub fn check_run_config(json: &str, config: &ModelConfig) -> Result<(), ImportError> {
    let v: serde_json::Value =
        serde_json::from_str(json).map_err(|e| ImportError::BadRun(format!("config.json: {e}")))?;
    let obj = v
        .get("model")
        .filter(|m| m.is_object())
        .unwrap_or(&v)
        .as_object()
        .ok_or_else(|| ImportError::BadRun("config.json is not a JSON object".into()))?;
    let fields: [(&'static str, usize); 6] = [
        ("feat_dim", config.feat_dim),
        ("hidden", config.hidden),
        ("heads", config.heads),
        ("layers", config.layers),
        ("ffn", config.ffn),
        ("n_actions", config.n_actions),
    ];
    for (field, model) in fields {
        if let Some(run) = obj.get(field)
            && run.as_u64() != Some(model as u64)
        {
            return Err(ImportError::ConfigMismatch {
                field,
                run: run.to_string(),
                model: model.to_string(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn file_with_metadata(key: &str) -> Vec<u8> {
        let data: Vec<u8> = [1.0f32, 2.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &data)
            .expect("view");
        let meta = std::collections::HashMap::from([(key.to_string(), "{}".to_string())]);
        safetensors::tensor::serialize([("fc1.bias", view)], Some(meta)).expect("serialize")
    }

    #[test]
    fn recurrent_agent_is_refused_by_name() {
        let err = StateDict::from_safetensors(&file_with_metadata(RNN_AGENT_KEY)).unwrap_err();
        assert!(matches!(err, ImportError::RecurrentAgent), "{err}");
        assert!(err.to_string().contains("host only"), "{err}");
        let err = StateDict::from_safetensors(&file_with_metadata(ENTITY_AGENT_KEY)).unwrap_err();
        assert!(matches!(err, ImportError::EntityAgent), "{err}");
        assert!(err.to_string().contains("host only"), "{err}");
        // A file with neither key is the generic missing-config error.
        let err = StateDict::from_safetensors(&file_with_metadata("other")).unwrap_err();
        assert!(matches!(err, ImportError::MissingConfig), "{err}");
    }
}
