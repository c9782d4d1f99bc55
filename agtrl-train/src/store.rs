//! Weights on disk: safetensors with the PyTorch reference's state_dict names.
//!
//! A policy file is exactly what `agtrl_reference.py`'s `save_safetensors` writes: f32
//! tensors named as `AgtrlPolicy.state_dict()` (Linear weights `[out, in]`, the packed
//! attention `in_proj_weight` `[3H, H]`), and the config as JSON under the metadata key
//! `agtrl_config`. agtrl-export and agtrl-core read that; so do PyTorch and this crate.
//!
//! Files are written atomically (temp file in the same folder, fsync, rename), so a killed
//! process never leaves a half-written file under the final name.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::model::{NamedTensor, PolicyConfig};

/// Metadata key of the policy config (as the PyTorch reference writes it).
pub const CONFIG_KEY: &str = "agtrl_config";

/// Errors reading or writing weight files.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StoreError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The bytes are not a valid safetensors file.
    #[error("{path}: not a valid safetensors file: {reason}")]
    Format {
        /// The file.
        path: PathBuf,
        /// What the parser said.
        reason: String,
    },
    /// A tensor is not f32.
    #[error("{path}: tensor `{name}` has dtype {dtype}, expected F32")]
    Dtype {
        /// The file.
        path: PathBuf,
        /// Tensor name.
        name: String,
        /// The dtype found.
        dtype: String,
    },
    /// The `agtrl_config` metadata is missing or not a valid config.
    #[error("{path}: metadata `agtrl_config`: {reason}")]
    Config {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
}

/// The config JSON as written under `agtrl_config`: the reference's six keys plus
/// `max_rows`, `attention` and `graph` (readers that only know the six ignore the rest).
#[derive(serde::Serialize, serde::Deserialize)]
struct ConfigJson {
    feat_dim: usize,
    hidden: usize,
    heads: usize,
    layers: usize,
    ffn: usize,
    n_actions: usize,
    #[serde(default)]
    max_rows: Option<usize>,
    #[serde(default)]
    attention: Option<crate::model::Attention>,
    #[serde(default)]
    graph: Option<bool>,
}

/// The `agtrl_config` JSON of a policy config.
pub fn config_json(cfg: &PolicyConfig) -> String {
    let c = ConfigJson {
        feat_dim: cfg.feat_dim,
        hidden: cfg.hidden,
        heads: cfg.heads,
        layers: cfg.layers,
        ffn: cfg.ffn,
        n_actions: cfg.n_actions,
        max_rows: Some(cfg.max_rows),
        attention: Some(cfg.attention),
        graph: Some(cfg.graph),
    };
    serde_json::to_string(&c).unwrap_or_default()
}

/// Parses an `agtrl_config` JSON; `default_rows` fills a missing `max_rows`.
pub fn parse_config(json: &str, default_rows: usize) -> Result<PolicyConfig, String> {
    let c: ConfigJson = serde_json::from_str(json).map_err(|e| e.to_string())?;
    let cfg = PolicyConfig {
        feat_dim: c.feat_dim,
        hidden: c.hidden,
        heads: c.heads,
        layers: c.layers,
        ffn: c.ffn,
        n_actions: c.n_actions,
        max_rows: c.max_rows.unwrap_or(default_rows),
        attention: c.attention.unwrap_or_default(),
        graph: c.graph.unwrap_or(true),
    };
    cfg.validate()?;
    Ok(cfg)
}

/// Serialises named f32 tensors (+ metadata) to safetensors bytes.
pub fn to_bytes(
    tensors: &[NamedTensor],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, String> {
    let raw: Vec<(String, Vec<usize>, Vec<u8>)> = tensors
        .iter()
        .map(|t| {
            let bytes = t.data.iter().flat_map(|v| v.to_le_bytes()).collect();
            (t.name.clone(), t.shape.clone(), bytes)
        })
        .collect();
    let mut views = Vec::with_capacity(raw.len());
    for (name, shape, bytes) in &raw {
        let view = TensorView::new(Dtype::F32, shape.clone(), bytes).map_err(|e| e.to_string())?;
        views.push((name.clone(), view));
    }
    safetensors::tensor::serialize(views, Some(metadata)).map_err(|e| e.to_string())
}

/// Parses safetensors bytes into named f32 tensors (file order) and the metadata.
pub fn from_bytes(
    bytes: &[u8],
    path: &Path,
) -> Result<(Vec<NamedTensor>, HashMap<String, String>), StoreError> {
    let fmt = |reason: String| StoreError::Format {
        path: path.to_path_buf(),
        reason,
    };
    let (_, meta) = SafeTensors::read_metadata(bytes).map_err(|e| fmt(e.to_string()))?;
    let st = SafeTensors::deserialize(bytes).map_err(|e| fmt(e.to_string()))?;
    let mut out = Vec::new();
    let mut names: Vec<String> = st.names().iter().map(|s| s.to_string()).collect();
    names.sort();
    for name in names {
        let view = st.tensor(&name).map_err(|e| fmt(e.to_string()))?;
        if view.dtype() != Dtype::F32 {
            return Err(StoreError::Dtype {
                path: path.to_path_buf(),
                name,
                dtype: format!("{:?}", view.dtype()),
            });
        }
        let data = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        out.push(NamedTensor {
            name,
            shape: view.shape().to_vec(),
            data,
        });
    }
    Ok((out, meta.metadata().clone().unwrap_or_default()))
}

/// Writes `bytes` to `path` atomically: a temp file beside it, fsync, then rename.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let io = |source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    };
    let dir = path
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("file");
    let tmp = dir.join(format!(".{name}.tmp.{}", std::process::id()));
    {
        let mut f = fs::File::create(&tmp).map_err(io)?;
        f.write_all(bytes).map_err(io)?;
        f.sync_all().map_err(io)?;
    }
    fs::rename(&tmp, path).map_err(io)?;
    Ok(())
}

/// Saves a policy as the PyTorch reference does (`agtrl_config` metadata), atomically.
pub fn save_policy(
    path: &Path,
    cfg: &PolicyConfig,
    tensors: &[NamedTensor],
) -> Result<(), StoreError> {
    let meta = HashMap::from([(CONFIG_KEY.to_string(), config_json(cfg))]);
    let bytes = to_bytes(tensors, meta).map_err(|reason| StoreError::Format {
        path: path.to_path_buf(),
        reason,
    })?;
    write_atomic(path, &bytes)
}

/// Saves named tensors with the given metadata, atomically (a model that is not the AGTRL
/// network, e.g. the recurrent agent of `--algo qmix`).
pub fn save_tensors(
    path: &Path,
    metadata: HashMap<String, String>,
    tensors: &[NamedTensor],
) -> Result<(), StoreError> {
    let bytes = to_bytes(tensors, metadata).map_err(|reason| StoreError::Format {
        path: path.to_path_buf(),
        reason,
    })?;
    write_atomic(path, &bytes)
}

/// Reads a weight file's tensors and metadata.
pub fn load_tensors(
    path: &Path,
) -> Result<(Vec<NamedTensor>, HashMap<String, String>), StoreError> {
    let bytes = fs::read(path).map_err(|source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    from_bytes(&bytes, path)
}

/// Loads a policy file: its config and its tensors. `default_rows` is used when the config
/// has no `max_rows` (files written by the PyTorch reference).
pub fn load_policy(
    path: &Path,
    default_rows: usize,
) -> Result<(PolicyConfig, Vec<NamedTensor>), StoreError> {
    let bytes = fs::read(path).map_err(|source| StoreError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let (tensors, meta) = from_bytes(&bytes, path)?;
    let json = meta.get(CONFIG_KEY).ok_or_else(|| StoreError::Config {
        path: path.to_path_buf(),
        reason: "missing".into(),
    })?;
    let cfg = parse_config(json, default_rows).map_err(|reason| StoreError::Config {
        path: path.to_path_buf(),
        reason,
    })?;
    Ok((cfg, tensors))
}
