//! Run folders: `config.json`, `metrics.csv`, `checkpoint.safetensors`, the final
//! `model.safetensors`, `calib.json`, `eval.json` and `curves.png`; the training loop that
//! fills them ([`train`]: start or resume, update, checkpoint, final evaluation) and the
//! evaluation of a finished run ([`eval`]).
//!
//! Every file is written atomically (temp file + rename). A checkpoint is one safetensors
//! file: the model tensors (policy in PyTorch naming + `critic.*`), the optimiser state as a
//! `U8` tensor `__optimizer__`, and metadata `trainer_state` (JSON), `agtrl_config` and
//! `checksum` (FNV-1a 64 over every tensor's bytes and the state), so a truncated or
//! corrupted checkpoint is refused on `--resume` with a message, never half-loaded.

use std::collections::HashMap;
use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::Serialize;

use crate::config::TrainConfig;
use crate::metrics;
pub use crate::metrics::{CSV_HEADER, MetricsRow, csv_row};
use crate::model::{NamedTensor, PolicyConfig};
use crate::store::{self, StoreError, write_atomic};
use crate::training::{Checkpoint, Learner, TrainError, UpdateStats};

mod driver;
mod eval;

pub use driver::train;
pub use eval::{eval, load_run_actor, load_run_policy};

/// File names inside a run folder.
pub mod files {
    /// The run's configuration.
    pub const CONFIG: &str = "config.json";
    /// One row per update.
    pub const METRICS: &str = "metrics.csv";
    /// The latest resumable state.
    pub const CHECKPOINT: &str = "checkpoint.safetensors";
    /// The final policy (PyTorch naming, `agtrl_config` metadata).
    pub const MODEL: &str = "model.safetensors";
    /// Recorded observations for int8 calibration.
    pub const CALIB: &str = "calib.json";
    /// Learning curves.
    pub const CURVES: &str = "curves.png";
    /// Final greedy evaluation.
    pub const EVAL: &str = "eval.json";
}

/// Errors of the run folder.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// File system error.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: PathBuf,
        /// The error.
        source: std::io::Error,
    },
    /// `--out` already holds a run and `--resume` was not given.
    #[error(
        "{0} already holds a run (config.json); pass --resume to continue it, or choose another --out"
    )]
    Exists(PathBuf),
    /// `--out` holds a run with a different configuration.
    #[error(
        "{path} holds a different run: {what} differs (folder: {theirs}, requested: {ours}); choose another --out"
    )]
    Different {
        /// The folder.
        path: PathBuf,
        /// Which field differs.
        what: String,
        /// Value in the folder.
        theirs: String,
        /// Value requested.
        ours: String,
    },
    /// `--out` is a non-empty folder that is not a run.
    #[error("{0} exists and is not an agtrl run folder (no config.json); choose another --out")]
    NotARun(PathBuf),
    /// `--resume` on a folder without a run.
    #[error("{0} holds no run to resume (no config.json)")]
    NothingToResume(PathBuf),
    /// The config file is unreadable.
    #[error("{path}: invalid config.json: {reason}")]
    Config {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// The checkpoint is truncated, corrupted or from another run.
    #[error("{path}: unusable checkpoint: {reason}; the run folder was left as it is")]
    Checkpoint {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Weight file error.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// Training failed.
    #[error(transparent)]
    Train(#[from] TrainError),
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> RunError + '_ {
    move |source| RunError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// FNV-1a 64.
pub fn fnv1a(h: &mut u64, bytes: &[u8]) {
    for &b in bytes {
        *h ^= b as u64;
        *h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
}

const OPT_TENSOR: &str = "__optimizer__";
const STATE_KEY: &str = "trainer_state";
const SUM_KEY: &str = "checksum";

/// Serialises a checkpoint (see the module docs).
pub fn checkpoint_bytes(ckpt: &Checkpoint, policy: &PolicyConfig) -> Result<Vec<u8>, String> {
    let mut raw: Vec<(String, Vec<usize>, Vec<u8>, Dtype)> = ckpt
        .tensors
        .iter()
        .map(|t| {
            (
                t.name.clone(),
                t.shape.clone(),
                t.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                Dtype::F32,
            )
        })
        .collect();
    raw.push((
        OPT_TENSOR.into(),
        vec![ckpt.optimizer.len()],
        ckpt.optimizer.clone(),
        Dtype::U8,
    ));
    raw.sort_by(|a, b| a.0.cmp(&b.0));
    let mut h = 0xCBF2_9CE4_8422_2325u64;
    for (name, _, bytes, _) in &raw {
        fnv1a(&mut h, name.as_bytes());
        fnv1a(&mut h, bytes);
    }
    fnv1a(&mut h, ckpt.state.as_bytes());
    let mut views = Vec::new();
    for (name, shape, bytes, dt) in &raw {
        views.push((
            name.clone(),
            TensorView::new(*dt, shape.clone(), bytes).map_err(|e| e.to_string())?,
        ));
    }
    let meta = HashMap::from([
        (STATE_KEY.to_string(), ckpt.state.clone()),
        (store::CONFIG_KEY.to_string(), store::config_json(policy)),
        (SUM_KEY.to_string(), format!("{h:016x}")),
    ]);
    safetensors::tensor::serialize(views, Some(meta)).map_err(|e| e.to_string())
}

/// Parses and verifies a checkpoint.
pub fn parse_checkpoint(bytes: &[u8]) -> Result<Checkpoint, String> {
    let (_, meta) =
        SafeTensors::read_metadata(bytes).map_err(|e| format!("not a safetensors file ({e})"))?;
    let st =
        SafeTensors::deserialize(bytes).map_err(|e| format!("not a safetensors file ({e})"))?;
    let meta = meta.metadata().clone().unwrap_or_default();
    let state = meta
        .get(STATE_KEY)
        .ok_or("metadata `trainer_state` missing")?
        .clone();
    let want = meta
        .get(SUM_KEY)
        .ok_or("metadata `checksum` missing")?
        .clone();
    let mut names: Vec<String> = st.names().iter().map(|s| s.to_string()).collect();
    names.sort();
    let mut h = 0xCBF2_9CE4_8422_2325u64;
    let mut tensors = Vec::new();
    let mut optimizer = None;
    for name in names {
        let v = st.tensor(&name).map_err(|e| e.to_string())?;
        fnv1a(&mut h, name.as_bytes());
        fnv1a(&mut h, v.data());
        if name == OPT_TENSOR {
            optimizer = Some(v.data().to_vec());
        } else {
            if v.dtype() != Dtype::F32 {
                return Err(format!("tensor `{name}` is {:?}, expected F32", v.dtype()));
            }
            tensors.push(NamedTensor {
                name,
                shape: v.shape().to_vec(),
                data: v
                    .data()
                    .chunks_exact(4)
                    .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                    .collect(),
            });
        }
    }
    fnv1a(&mut h, state.as_bytes());
    if format!("{h:016x}") != want {
        return Err(format!(
            "checksum mismatch (stored {want}, computed {h:016x})"
        ));
    }
    Ok(Checkpoint {
        tensors,
        optimizer: optimizer.ok_or("optimizer state missing")?,
        state,
    })
}

/// Reads the run folder's `metrics.csv` (missing file = no rows).
pub fn read_metrics(dir: &Path) -> Result<Vec<MetricsRow>, RunError> {
    let path = dir.join(files::METRICS);
    match fs::read_to_string(&path) {
        Ok(text) => Ok(metrics::parse(&text)),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
        Err(e) => Err(io(&path)(e)),
    }
}

/// Draws the run folder's `curves.png` from its `metrics.csv` (written to a temporary file
/// first, then renamed into place).
pub fn draw_curves(dir: &Path) -> Result<(), String> {
    let rows = read_metrics(dir).map_err(|e| e.to_string())?;
    let tmp = dir.join(".curves.tmp.png");
    crate::plot::curves_to(&rows, &tmp, &dir.display().to_string())?;
    fs::rename(&tmp, dir.join(files::CURVES)).map_err(|e| e.to_string())
}

/// Loads `config.json` of a run folder.
pub fn load_config(dir: &Path) -> Result<TrainConfig, RunError> {
    let path = dir.join(files::CONFIG);
    let text = fs::read_to_string(&path).map_err(io(&path))?;
    let value: serde_json::Value = serde_json::from_str(&text).map_err(|e| RunError::Config {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    if value.get("smac_opponent").is_some() {
        return Err(RunError::Config {
            path,
            reason: "`smac_opponent` belongs to agtrl's former SMAC simulator; smac:<map> now \
                     plays SMAX's rules against its heuristic enemy, so this run cannot be \
                     evaluated or resumed (train it again)"
                .into(),
        });
    }
    serde_json::from_value(value).map_err(|e| RunError::Config {
        path,
        reason: e.to_string(),
    })
}

/// Compares two configs (ignoring `steps`, which `--resume` may extend); names the first
/// differing field.
fn first_difference(a: &TrainConfig, b: &TrainConfig) -> Option<(String, String, String)> {
    let (va, vb) = (serde_json::to_value(a).ok()?, serde_json::to_value(b).ok()?);
    let (oa, ob) = (va.as_object()?, vb.as_object()?);
    for (k, x) in oa {
        if k == "steps" {
            continue;
        }
        let y = ob.get(k).cloned().unwrap_or_default();
        if *x != y {
            return Some((k.clone(), x.to_string(), y.to_string()));
        }
    }
    None
}

/// Prepares `dir` for a run: creates it (fresh) or validates it and loads its checkpoint
/// (`resume`). Nothing in an existing folder is modified on error.
pub fn prepare(
    dir: &Path,
    cfg: &TrainConfig,
    resume: bool,
) -> Result<Option<Checkpoint>, RunError> {
    let cfg_path = dir.join(files::CONFIG);
    if !resume {
        if cfg_path.exists() {
            return Err(RunError::Exists(dir.to_path_buf()));
        }
        if dir.exists() && fs::read_dir(dir).map_err(io(dir))?.next().is_some() {
            return Err(RunError::NotARun(dir.to_path_buf()));
        }
        fs::create_dir_all(dir).map_err(io(dir))?;
        let json = serde_json::to_string_pretty(cfg).map_err(|e| RunError::Config {
            path: cfg_path.clone(),
            reason: e.to_string(),
        })?;
        write_atomic(&cfg_path, json.as_bytes())?;
        write_atomic(
            &dir.join(files::METRICS),
            format!("{CSV_HEADER}\n").as_bytes(),
        )?;
        return Ok(None);
    }
    if !cfg_path.exists() {
        return Err(RunError::NothingToResume(dir.to_path_buf()));
    }
    let theirs = load_config(dir)?;
    if let Some((what, a, b)) = first_difference(&theirs, cfg) {
        return Err(RunError::Different {
            path: dir.to_path_buf(),
            what,
            theirs: a,
            ours: b,
        });
    }
    let ck_path = dir.join(files::CHECKPOINT);
    if !ck_path.exists() {
        return Ok(None);
    }
    let bytes = fs::read(&ck_path).map_err(io(&ck_path))?;
    let ckpt = parse_checkpoint(&bytes).map_err(|reason| RunError::Checkpoint {
        path: ck_path.clone(),
        reason,
    })?;
    Ok(Some(ckpt))
}

/// Keeps the metrics rows up to `update` (a killed run may have logged past its last
/// checkpoint); returns the wall time of the last kept row.
pub fn truncate_metrics(dir: &Path, update: u64) -> Result<f64, RunError> {
    let path = dir.join(files::METRICS);
    let text = fs::read_to_string(&path).unwrap_or_default();
    let mut out = format!("{CSV_HEADER}\n");
    let mut wall = 0.0;
    for line in text.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let u: u64 = f.first().and_then(|x| x.parse().ok()).unwrap_or(u64::MAX);
        if u <= update {
            wall = f.get(3).and_then(|x| x.parse().ok()).unwrap_or(wall);
            out.push_str(line);
            out.push('\n');
        }
    }
    write_atomic(&path, out.as_bytes())?;
    Ok(wall)
}

/// Calibration record (`calib.json`).
#[derive(Serialize)]
struct Calib<'a> {
    samples: Vec<CalibSample<'a>>,
}

#[derive(Serialize)]
struct CalibSample<'a> {
    obs: &'a [Vec<f32>],
    allow: &'a [Vec<bool>],
}

/// Progress callback: (stats, wall seconds).
pub type OnUpdate<'a> = dyn FnMut(&UpdateStats, f64) + 'a;

/// Trains `learner` until `steps` environment steps, logging and checkpointing into `dir`.
/// `wall0` is the wall time already spent (resume). On a non-finite loss the function
/// returns the error with the last checkpoint untouched.
pub fn train_loop(
    dir: &Path,
    learner: &mut dyn Learner,
    cfg: &TrainConfig,
    wall0: f64,
    on_update: &mut OnUpdate<'_>,
) -> Result<(), RunError> {
    train_loop_limited(dir, learner, cfg, wall0, None, None, on_update).map(|_| ())
}

/// [`train_loop`] that can stop early. With `max_updates`, stops after that
/// many updates with a checkpoint and returns `Ok(false)` (the run continues with
/// `--resume`); `Ok(true)` when the run is complete. On a non-finite loss the function
/// returns the error with the last checkpoint untouched.
pub fn train_loop_limited(
    dir: &Path,
    learner: &mut dyn Learner,
    cfg: &TrainConfig,
    wall0: f64,
    max_updates: Option<u64>,
    time_limit_s: Option<f64>,
    on_update: &mut OnUpdate<'_>,
) -> Result<bool, RunError> {
    let start = Instant::now();
    let metrics_path = dir.join(files::METRICS);
    let mut done_here = 0u64;
    while learner.env_steps() < cfg.steps {
        if max_updates.is_some_and(|m| done_here >= m) {
            save_checkpoint(dir, learner)?;
            return Ok(false);
        }
        if time_limit_s.is_some_and(|t| wall0 + start.elapsed().as_secs_f64() >= t) {
            // Out of wall time: the run ends here (checkpoint + final model).
            save_checkpoint(dir, learner)?;
            break;
        }
        done_here += 1;
        if let Some(h) = &cfg.handicap {
            learner.set_handicap(h.level(learner.env_steps(), cfg.steps))?;
        }
        let stats = learner.update()?;
        let wall = wall0 + start.elapsed().as_secs_f64();
        let mut f = fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(&metrics_path)
            .map_err(io(&metrics_path))?;
        writeln!(f, "{}", csv_row(&stats, wall)).map_err(io(&metrics_path))?;
        on_update(&stats, wall);
        let last = learner.env_steps() >= cfg.steps;
        if last || stats.update % cfg.checkpoint_every.max(1) as u64 == 0 {
            save_checkpoint(dir, learner)?;
            if let Err(e) = draw_curves(dir) {
                eprintln!("warning: could not draw {}: {e}", files::CURVES);
            }
        }
    }
    finish(dir, learner)?;
    Ok(true)
}

/// Writes the checkpoint atomically.
pub fn save_checkpoint(dir: &Path, learner: &dyn Learner) -> Result<(), RunError> {
    let ck = learner.checkpoint()?;
    let path = dir.join(files::CHECKPOINT);
    let bytes =
        checkpoint_bytes(&ck, learner.policy_config()).map_err(|reason| RunError::Checkpoint {
            path: path.clone(),
            reason,
        })?;
    write_atomic(&path, &bytes)?;
    Ok(())
}

/// Writes the final model and the calibration record.
pub fn finish(dir: &Path, learner: &dyn Learner) -> Result<(), RunError> {
    match learner.model_metadata() {
        Some((key, json)) => store::save_tensors(
            &dir.join(files::MODEL),
            std::collections::HashMap::from([(key, json)]),
            &learner.policy_tensors(),
        )?,
        None => store::save_policy(
            &dir.join(files::MODEL),
            learner.policy_config(),
            &learner.policy_tensors(),
        )?,
    }
    let calib = Calib {
        samples: learner
            .calibration()
            .iter()
            .map(|(o, a)| CalibSample { obs: o, allow: a })
            .collect(),
    };
    let path = dir.join(files::CALIB);
    let json = serde_json::to_string(&calib).map_err(|e| RunError::Config {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    write_atomic(&path, json.as_bytes())?;
    Ok(())
}

/// `agtrl plot`: the run's learning curves into `out` (default `RUN/curves.png`).
pub fn plot(run_dir: &std::path::Path, out: Option<&std::path::Path>) -> anyhow::Result<()> {
    let rows = read_metrics(run_dir)?;
    if rows.is_empty() {
        anyhow::bail!(
            "{}: no metrics rows to plot",
            run_dir.join(files::METRICS).display()
        );
    }
    let out = out.map_or_else(|| run_dir.join(files::CURVES), std::path::Path::to_path_buf);
    crate::plot::curves_to(&rows, &out, &run_dir.display().to_string())
        .map_err(anyhow::Error::msg)?;
    println!("wrote {}", out.display());
    Ok(())
}
