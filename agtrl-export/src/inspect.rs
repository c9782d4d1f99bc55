//! `inspect`: what a weight file holds, after the core loader has validated it.

use std::fmt::Write as _;

use agtrl_core::format::{DType, LeF32, Precision};
use agtrl_core::model::Model;
use agtrl_core::quant::model::{ActPoint, QTensor, parse_int8_name};
use serde::Serialize;

use crate::quantize::TensorError;

/// One tensor table entry.
#[derive(Clone, Debug, Serialize)]
pub struct TensorInfo {
    /// Stored name.
    pub name: String,
    /// Element type (`F32`, `I8`, `I32`).
    pub dtype: String,
    /// Shape.
    pub shape: Vec<u32>,
    /// Data bytes.
    pub bytes: usize,
    /// For an int8 (or int16 embedding) weight: the largest per-channel scale / 2, half the
    /// coarsest grid step — the rounding bound `|w − q·s| ≤ s/2` of round-to-nearest (GPTQ
    /// rounding may exceed it per weight; the export log has the measured maximum).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_rounding_error: Option<f32>,
}

/// Everything `inspect` reports.
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The model config.
    pub config: agtrl_core::config::ModelConfig,
    /// `f32`, `int8` or `int8-int-norm`.
    pub precision: String,
    /// The file's format version.
    pub version: u16,
    /// File length.
    pub file_bytes: usize,
    /// Sum of tensor data bytes.
    pub payload_bytes: usize,
    /// Stored (verified) CRC-32.
    pub checksum: String,
    /// The tensor table.
    pub tensors: Vec<TensorInfo>,
    /// int8: `(point, scale, zero_point, bits)` of every activation.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub activations: Vec<(String, f32, i32, u8)>,
    /// Measured errors from the export sidecar (`<file>.quant.json`), when present.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub measured: Option<serde_json::Value>,
}

/// Builds the report of a model the core has loaded.
pub fn report(model: &Model<'_>, sidecar: Option<serde_json::Value>) -> Report {
    let c = model.container();
    let mut tensors = Vec::new();
    for t in c.tensors() {
        let max_rounding_error = match (t.dtype, parse_int8_name(t.name)) {
            (DType::I8 | DType::I16, Some(QTensor::Values(key))) => {
                let scale_name = QTensor::Scale(key).to_string();
                c.tensor(&scale_name).map(|s| {
                    let v = LeF32::new(s.data).unwrap_or_default();
                    v.iter().fold(0f32, f32::max) / 2.0
                })
            }
            _ => None,
        };
        tensors.push(TensorInfo {
            name: t.name.to_string(),
            dtype: format!("{:?}", t.dtype),
            shape: t.shape.dims().to_vec(),
            bytes: t.data.len(),
            max_rounding_error,
        });
    }
    let mut activations = Vec::new();
    if model.precision().is_int8()
        && let Some(a) = c.tensor(agtrl_core::quant::model::ACTIVATIONS)
    {
        let v = LeF32::new(a.data).unwrap_or_default();
        let cols = agtrl_core::quant::model::ACT_COLS;
        for (i, p) in ActPoint::all(model.config().layers).enumerate() {
            let at = cols * i;
            activations.push((
                format!("{p:?}"),
                v.at(at),
                v.at(at + 1) as i32,
                v.at(at + 2) as u8,
            ));
        }
    }
    Report {
        config: *model.config(),
        precision: match model.precision() {
            Precision::Int8 => "int8".into(),
            Precision::Int8IntNorm => "int8-int-norm".into(),
            _ => "f32".into(),
        },
        version: c.version(),
        file_bytes: c.bytes().len(),
        payload_bytes: tensors.iter().map(|t| t.bytes).sum(),
        checksum: format!("{:#010x}", c.checksum()),
        tensors,
        activations,
        measured: sidecar,
    }
}

/// The report as text.
pub fn render(r: &Report) -> String {
    let mut s = String::new();
    let c = &r.config;
    let _ = writeln!(s, "format     agtrl v{} ({})", r.version, r.precision);
    let _ = writeln!(
        s,
        "config     feat_dim {} hidden {} heads {} layers {} ffn {} n_actions {} max_rows {} attention {:?}",
        c.feat_dim, c.hidden, c.heads, c.layers, c.ffn, c.n_actions, c.max_rows, c.attention
    );
    let _ = writeln!(
        s,
        "size       {} bytes ({} bytes of tensor data)",
        r.file_bytes, r.payload_bytes
    );
    let _ = writeln!(s, "checksum   CRC-32 {} (verified)", r.checksum);
    let _ = writeln!(s, "tensors    {}", r.tensors.len());
    for t in &r.tensors {
        let shape: Vec<String> = t.shape.iter().map(u32::to_string).collect();
        let _ = write!(
            s,
            "  {:<42} {:<4} [{}] {} B",
            t.name,
            t.dtype,
            shape.join(", "),
            t.bytes
        );
        if let Some(e) = t.max_rounding_error {
            let _ = write!(s, "  grid step/2 {e:.3e}");
        }
        let _ = writeln!(s);
    }
    if !r.activations.is_empty() {
        let _ = writeln!(s, "activations (bits, scale, zero point)");
        for (p, scale, zp, bits) in &r.activations {
            let _ = writeln!(s, "  {p:<32} {bits:>2}  {scale:.6e} {zp}");
        }
    }
    if let Some(m) = &r.measured {
        let _ = writeln!(s, "quantization error measured at export:");
        if let Some(list) = m.get("tensors").and_then(|t| t.as_array()) {
            for t in list {
                if let Ok(e) = serde_json::from_value::<TensorError>(t.clone()) {
                    let _ = writeln!(
                        s,
                        "  {:<42} max |w - q*s| = {:.3e} (max |w| {:.3})",
                        e.name, e.max_abs_error, e.max_abs
                    );
                }
            }
        }
        if let Some(acc) = m.get("accuracy") {
            let _ = writeln!(s, "  int8 vs f32: {acc}");
        }
    }
    s
}
