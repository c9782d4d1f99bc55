//! agtrl-export: from a PyTorch checkpoint or an agtrl-train run folder to the versioned agtrl
//! weight format (f32 or int8) that `agtrl-core` loads, plus inspection, inference and firmware
//! embedding helpers. The CLI `agtrl-export` is a thin layer over this library.
//!
//! ```
//! use agtrl_export::{Format, calib, export, state_dict::StateDict};
//!
//! let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/tiny.safetensors")).unwrap();
//! let sd = StateDict::from_safetensors(&bytes).unwrap();
//! let samples = calib::synthetic(&sd.config, 64, 1);
//! let out = export(&sd, Format::Int8, &samples).unwrap();
//!
//! // The core loads it and runs a step through the same API as f32.
//! let model = agtrl_core::model::Model::from_bytes(&out.bytes).unwrap();
//! let mut scratch = agtrl_core::scratch::Scratch::<16, 8, 16, 4>::new();
//! let s = &samples[0];
//! let step = agtrl_core::policy::step(&model, &s.obs_flat(), &s.allow_bits(), None, &mut scratch).unwrap();
//! assert!(step.greedy < 4);
//! ```
#![deny(missing_docs)]

pub mod calib;
pub mod embed;
pub mod eval;
pub mod inspect;
pub mod quantize;
pub mod reference;
pub mod run;
pub mod state_dict;

use agtrl_core::format::{
    Precision, TensorData, TensorSpec, expected_tensors, required_len, write_model,
};

use agtrl_core::error::WriteError;

use crate::calib::Sample;
use crate::quantize::{Data, OwnedTensor, QuantizeError, TensorError};
use crate::state_dict::StateDict;

/// Output precision.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Format {
    /// All tensors f32.
    F32,
    /// int8 weights (int16 for the embedding) and 16- or 8-bit activations (see
    /// `agtrl_core::quant`; the activation width is a [`quantize::QuantOptions`] choice).
    Int8,
}

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ExportError {
    /// Quantization failed.
    #[error(transparent)]
    Quantize(#[from] QuantizeError),
    /// The writer rejected the tensors.
    #[error("writing the weight file: {0}")]
    Write(WriteError),
    /// The written file does not load back (a bug, reported rather than hidden).
    #[error("the written file does not load back: {0}")]
    Reload(agtrl_core::error::LoadError),
}

/// An exported weight file and what the export measured.
#[derive(Clone, Debug)]
pub struct Exported {
    /// The file bytes.
    pub bytes: Vec<u8>,
    /// Per weight tensor, the largest quantization error (empty for f32).
    pub errors: Vec<TensorError>,
    /// Calibrated activation `(scale, zero_point, bits)` triples (empty for f32).
    pub activations: Vec<(f32, i32, u8)>,
}

/// Serializes owned tensors into the agtrl format.
pub fn write_tensors(
    config: &agtrl_core::config::ModelConfig,
    precision: Precision,
    tensors: &[OwnedTensor],
) -> Result<Vec<u8>, WriteError> {
    let specs: Vec<TensorSpec<'_>> = tensors
        .iter()
        .map(|t| TensorSpec {
            name: &t.name,
            shape: &t.shape,
            data: match &t.data {
                Data::F32(v) => TensorData::F32(v),
                Data::I8(v) => TensorData::I8(v),
                Data::I32(v) => TensorData::I32(v),
                Data::I16(v) => TensorData::I16(v),
                Data::I64(v) => TensorData::I64(v),
            },
        })
        .collect();
    let mut out = vec![0u8; required_len(config, precision, &specs)?];
    let n = write_model(&mut out, config, precision, &specs)?;
    out.truncate(n);
    Ok(out)
}

/// The f32 tensors of `sd` in state_dict order.
pub fn f32_tensors(sd: &StateDict) -> Vec<OwnedTensor> {
    expected_tensors(&sd.config)
        .map(|key| {
            let shape = key
                .expected_shape(&sd.config)
                .map(|s| s.dims().to_vec())
                .unwrap_or_default();
            OwnedTensor {
                name: key.to_string(),
                shape,
                data: Data::F32(sd.get(key).to_vec()),
            }
        })
        .collect()
}

/// Exports `sd` as `format`; int8 is calibrated on `samples` (ignored for f32) with the default
/// [`quantize::QuantOptions`]. The result is loaded back with
/// `agtrl_core::model::Model::from_bytes` before it is returned.
pub fn export(sd: &StateDict, format: Format, samples: &[Sample]) -> Result<Exported, ExportError> {
    export_with(sd, format, samples, &quantize::QuantOptions::default())
}

/// [`export`] with explicit int8 quantization options.
pub fn export_with(
    sd: &StateDict,
    format: Format,
    samples: &[Sample],
    opts: &quantize::QuantOptions,
) -> Result<Exported, ExportError> {
    let (bytes, errors, activations) = match format {
        Format::F32 => (
            write_tensors(&sd.config, Precision::F32, &f32_tensors(sd))
                .map_err(ExportError::Write)?,
            Vec::new(),
            Vec::new(),
        ),
        Format::Int8 => {
            let q = quantize::quantize_with(sd, samples, opts)?;
            let precision = if opts.int_norm {
                Precision::Int8IntNorm
            } else {
                Precision::Int8
            };
            let bytes =
                write_tensors(&sd.config, precision, &q.tensors).map_err(ExportError::Write)?;
            let acts = q
                .activations
                .iter()
                .map(|a| (a.scale, a.zero_point, a.bits))
                .collect();
            (bytes, q.errors, acts)
        }
    };
    agtrl_core::model::Model::from_bytes(&bytes).map_err(ExportError::Reload)?;
    Ok(Exported {
        bytes,
        errors,
        activations,
    })
}

/// Result of one step through agtrl-core, as `infer` prints it.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Inference {
    /// Q values.
    pub q: Vec<f32>,
    /// Policy probabilities (unavailable actions 0).
    pub probs: Vec<f32>,
    /// Greedy action.
    pub greedy: usize,
}

/// The scratch the host tools use: up to 64 rows, hidden 256, FFN 1024, 256 actions (larger
/// configs get agtrl-core's `ScratchTooSmall` error, not a wrong answer).
pub type HostScratch = agtrl_core::scratch::Scratch<64, 256, 1024, 256>;

/// Runs samples through agtrl-core's step API, reusing one heap-allocated scratch.
#[derive(Debug)]
pub struct Runner {
    scratch: Box<HostScratch>,
}

impl Default for Runner {
    fn default() -> Self {
        Self::new()
    }
}

impl Runner {
    /// A runner with a zeroed scratch.
    pub fn new() -> Self {
        Self {
            scratch: Box::new(HostScratch::new()),
        }
    }

    /// One validated sample through `agtrl_core::policy::step`.
    pub fn run(
        &mut self,
        model: &agtrl_core::model::Model<'_>,
        s: &Sample,
    ) -> Result<Inference, agtrl_core::error::StepError> {
        let out = agtrl_core::policy::step(
            model,
            &s.obs_flat(),
            &s.allow_bits(),
            s.available.as_deref(),
            &mut self.scratch,
        )?;
        Ok(Inference {
            q: out.q.to_vec(),
            probs: out.probs.to_vec(),
            greedy: out.greedy,
        })
    }
}

/// int8 against f32 on the same observations.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Accuracy {
    /// Observations compared.
    pub samples: usize,
    /// Share of observations where both greedy actions are equal, in `[0, 1]`.
    pub greedy_agreement: f64,
    /// `max |Q_int8 − Q_f32|` over observations and actions.
    pub max_logit_error: f32,
    /// Mean of `|Q_int8 − Q_f32|` over observations and actions.
    pub mean_logit_error: f32,
    /// Mean `max_a Q_f32 − min_a Q_f32` (the spread the errors compare against).
    pub mean_q_spread: f32,
    /// For each disagreement, the f32 model's gap between its best and second-best Q value
    /// (how close to a tie the observation was).
    pub disagreement_gaps: Vec<f32>,
}

/// Runs both models over `samples` through agtrl-core's step and compares Q values and greedy
/// actions.
pub fn compare(
    f32_model: &agtrl_core::model::Model<'_>,
    int8_model: &agtrl_core::model::Model<'_>,
    samples: &[Sample],
) -> Result<Accuracy, agtrl_core::error::StepError> {
    let mut runner = Runner::new();
    let mut gaps = Vec::new();
    let (mut agree, mut max_err, mut sum_err, mut n_err, mut spread) =
        (0usize, 0f32, 0f64, 0usize, 0f64);
    for s in samples {
        let a = runner.run(f32_model, s)?;
        let b = runner.run(int8_model, s)?;
        agree += usize::from(a.greedy == b.greedy);
        if a.greedy != b.greedy {
            let best = a.q[a.greedy];
            let second =
                a.q.iter()
                    .enumerate()
                    .filter(|(i, _)| *i != a.greedy)
                    .fold(f32::NEG_INFINITY, |m, (_, v)| m.max(*v));
            gaps.push(best - second);
        }
        for (x, y) in a.q.iter().zip(&b.q) {
            let e = (x - y).abs();
            max_err = max_err.max(e);
            sum_err += f64::from(e);
            n_err += 1;
        }
        let (lo, hi) =
            a.q.iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), v| {
                    (l.min(*v), h.max(*v))
                });
        spread += f64::from(hi - lo);
    }
    let n = samples.len().max(1);
    Ok(Accuracy {
        samples: samples.len(),
        greedy_agreement: agree as f64 / n as f64,
        max_logit_error: max_err,
        mean_logit_error: (sum_err / n_err.max(1) as f64) as f32,
        mean_q_spread: (spread / n as f64) as f32,
        disagreement_gaps: gaps,
    })
}
