//! The core's f32 forward pass against the PyTorch reference fixtures
//! (`fixtures/gen_fixtures.py` runs `fixtures/agtrl_reference.py`): Q values must agree
//! to 1e-5 max abs on every sample. Also checks the two ablation kinds against the script's
//! torch implementation of our reading of them (`variant_*.json`).

mod policy_support;

use agtrl_core::config::{AttentionKind, ModelConfig};
use agtrl_core::model::Model;
use agtrl_core::policy::step;
use agtrl_core::scratch::Scratch;
use policy_support::{Tensors, masks, write};
use serde_json::Value;

const TOLERANCE: f32 = 1e-5;

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap() as f32)
        .collect()
}

struct Report {
    samples: usize,
    max_q_err: f32,
    max_prob_err: f32,
}

/// Loads a fixture, writes its tensors with the core's writer, and steps every sample.
fn check_fixture(file: &str, expect_kind: AttentionKind) -> Report {
    let path = format!("{}/fixtures/{file}", env!("CARGO_MANIFEST_DIR"));
    let doc: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    let config: ModelConfig = serde_json::from_value(doc["config"].clone()).unwrap();
    assert_eq!(config.attention, expect_kind);
    let tensors: Tensors = doc["tensors"]
        .as_object()
        .unwrap()
        .iter()
        .map(|(name, t)| {
            let shape = t["shape"]
                .as_array()
                .unwrap()
                .iter()
                .map(|d| d.as_u64().unwrap() as u32)
                .collect();
            (name.clone(), shape, floats(&t["values"]))
        })
        .collect();
    let bytes = write(&config, &tensors);
    let model = Model::from_bytes(&bytes).unwrap();
    let mut scratch = Box::new(Scratch::<16, 32, 64, 9>::new());
    let mut report = Report {
        samples: 0,
        max_q_err: 0.0,
        max_prob_err: 0.0,
    };
    for case in doc["cases"].as_array().unwrap() {
        let rows = case["rows"].as_u64().unwrap() as usize;
        for sample in case["samples"].as_array().unwrap() {
            let obs: Vec<f32> = sample["obs"]
                .as_array()
                .unwrap()
                .iter()
                .flat_map(floats)
                .collect();
            let allow: Vec<Vec<bool>> = serde_json::from_value(sample["allow"].clone()).unwrap();
            assert_eq!(allow.len(), rows);
            let want_q = floats(&sample["q"]);
            let want_p = floats(&sample["probs"]);
            let out = step(&model, &obs, &masks(&allow), None, &mut scratch).unwrap();
            assert_eq!(out.q.len(), want_q.len());
            let q_err = out
                .q
                .iter()
                .zip(&want_q)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            let p_err = out
                .probs
                .iter()
                .zip(&want_p)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(
                q_err <= TOLERANCE,
                "{file} rows {rows}: max |ΔQ| = {q_err:e} > {TOLERANCE:e}\n core {:?}\n torch {want_q:?}",
                out.q
            );
            assert!(
                p_err <= TOLERANCE,
                "{file} rows {rows}: max |Δπ| = {p_err:e}"
            );
            // Greedy agrees with the reference argmax unless the top two are within tolerance.
            let mut sorted = want_q.clone();
            sorted.sort_by(|a, b| b.total_cmp(a));
            if sorted[0] - sorted[1] > 2.0 * TOLERANCE {
                let best = want_q.iter().position(|&q| q == sorted[0]).unwrap();
                assert_eq!(out.greedy, best, "{file} rows {rows}");
            }
            report.samples += 1;
            report.max_q_err = report.max_q_err.max(q_err);
            report.max_prob_err = report.max_prob_err.max(p_err);
        }
    }
    println!(
        "{file}: {} samples, max |ΔQ| = {:.3e}, max |Δπ| = {:.3e}",
        report.samples, report.max_q_err, report.max_prob_err
    );
    report
}

#[test]
fn matches_pytorch_reference_d4() {
    assert_eq!(
        check_fixture("ref_d4.json", AttentionKind::Softmax).samples,
        12
    );
}

#[test]
fn matches_pytorch_reference_d7() {
    assert_eq!(
        check_fixture("ref_d7.json", AttentionKind::Softmax).samples,
        12
    );
}

#[test]
fn matches_pytorch_reference_d12() {
    assert_eq!(
        check_fixture("ref_d12.json", AttentionKind::Softmax).samples,
        12
    );
}

#[test]
fn matches_pytorch_reference_odd_config() {
    assert_eq!(
        check_fixture("ref_odd.json", AttentionKind::Softmax).samples,
        9
    );
}

#[test]
fn matches_torch_uniform_variant() {
    assert_eq!(
        check_fixture("variant_uniform.json", AttentionKind::Uniform).samples,
        12
    );
}

#[test]
fn matches_torch_mean_variant() {
    assert_eq!(
        check_fixture("variant_mean.json", AttentionKind::Mean).samples,
        12
    );
}

/// The `.safetensors` fixtures (the importer's input) hold exactly the JSON fixtures' weights,
/// and their `agtrl_config` metadata (the reference's six fields) deserializes into
/// `ModelConfig` with the documented defaults (`max_rows` 16, softmax attention).
#[test]
fn safetensors_fixtures_match_json() {
    for name in ["ref_d4", "ref_d7", "ref_d12", "ref_odd"] {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures");
        let st = std::fs::read(format!("{dir}/{name}.safetensors")).unwrap();
        let n = u64::from_le_bytes(st[..8].try_into().unwrap()) as usize;
        let header: Value = serde_json::from_slice(&st[8..8 + n]).unwrap();
        let data = &st[8 + n..];
        let meta = header["__metadata__"]["agtrl_config"].as_str().unwrap();
        let from_meta: ModelConfig = serde_json::from_str(meta).unwrap();
        let doc: Value =
            serde_json::from_str(&std::fs::read_to_string(format!("{dir}/{name}.json")).unwrap())
                .unwrap();
        let from_json: ModelConfig = serde_json::from_value(doc["config"].clone()).unwrap();
        assert_eq!(from_meta, from_json, "{name}");
        assert_eq!(from_meta.max_rows, agtrl_core::config::DEFAULT_MAX_ROWS);
        let tensors = doc["tensors"].as_object().unwrap();
        assert_eq!(tensors.len() + 1, header.as_object().unwrap().len());
        for (tname, t) in tensors {
            let h = &header[tname.as_str()];
            assert_eq!(h["dtype"], "F32");
            assert_eq!(h["shape"], t["shape"], "{name} {tname}");
            let off: Vec<usize> = serde_json::from_value(h["data_offsets"].clone()).unwrap();
            let want: Vec<u8> = floats(&t["values"])
                .iter()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            assert_eq!(&data[off[0]..off[1]], &want[..], "{name} {tname}");
        }
    }
}
