//! int8 against f32 (both through agtrl-core's step) and against the PyTorch reference's own
//! outputs, on observations the calibration did not see: calibrate on the first half of each
//! fixture's observations, measure on the second half.
//!
//! Run `cargo test -p agtrl-export --release --test accuracy -- --nocapture` to print the
//! numbers agtrl-export/README.md records.

use agtrl_core::model::Model;
use agtrl_export::calib::{Sample, parse_samples};
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Format, Runner, compare, export};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");
const CORE_FIXTURES: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../agtrl-core/fixtures");

struct Measured {
    agreement: f64,
    max_err: f32,
    mean_err: f32,
    max_err_vs_torch: f32,
    f32_bytes: usize,
    int8_bytes: usize,
}

fn measure(name: &str, sd: &StateDict, samples: &[Sample], torch_q: &[Vec<f32>]) -> Measured {
    let half = samples.len() / 2;
    let (calib, eval) = samples.split_at(half);
    let f = export(sd, Format::F32, &[]).unwrap();
    let q = export(sd, Format::Int8, calib).unwrap();
    let fm = Model::from_bytes(&f.bytes).unwrap();
    let qm = Model::from_bytes(&q.bytes).unwrap();
    let acc = compare(&fm, &qm, eval).unwrap();
    let mut runner = Runner::new();
    let mut max_vs_torch = 0f32;
    for (s, tq) in eval.iter().zip(&torch_q[half..]) {
        let out = runner.run(&qm, s).unwrap();
        for (a, b) in out.q.iter().zip(tq) {
            max_vs_torch = max_vs_torch.max((a - b).abs());
        }
    }
    println!(
        "{name}: {} held-out observations (calibrated on {}): greedy agreement {:.2}%, max |dQ| {:.4}, mean |dQ| {:.4}, mean Q spread {:.3}; max |Q_int8 - Q_torch| {:.4}; f32 {} B, int8 {} B",
        acc.samples,
        calib.len(),
        100.0 * acc.greedy_agreement,
        acc.max_logit_error,
        acc.mean_logit_error,
        acc.mean_q_spread,
        max_vs_torch,
        f.bytes.len(),
        q.bytes.len()
    );
    println!(
        "  f32 top-2 Q gap where the greedy actions differ: {:?}",
        acc.disagreement_gaps
    );
    Measured {
        agreement: acc.greedy_agreement,
        max_err: acc.max_logit_error,
        mean_err: acc.mean_logit_error,
        max_err_vs_torch: max_vs_torch,
        f32_bytes: f.bytes.len(),
        int8_bytes: q.bytes.len(),
    }
}

fn torch_q(json: &str) -> Vec<Vec<f32>> {
    let v: serde_json::Value = serde_json::from_str(json).unwrap();
    v["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| serde_json::from_value(s["q"].clone()).unwrap())
        .collect()
}

#[test]
fn paper_sized_policy_int8_agrees_with_f32() {
    let sd = StateDict::from_file(format!("{DIR}/policy.safetensors").as_ref()).unwrap();
    let json = std::fs::read_to_string(format!("{DIR}/policy_io.json")).unwrap();
    let samples = parse_samples(&json, &sd.config).unwrap();
    let m = measure(
        "policy (D=10, H=32, 4 heads, 2 layers)",
        &sd,
        &samples,
        &torch_q(&json),
    );
    assert!(m.agreement >= 0.99, "agreement {}", m.agreement);
    // Tolerances: a few percent of the mean Q spread (~1.4 here).
    assert!(m.max_err < 0.15, "max error {}", m.max_err);
    assert!(m.mean_err < 0.03, "mean error {}", m.mean_err);
    assert!(m.max_err_vs_torch < 0.15);
    assert!(m.int8_bytes * 2 < m.f32_bytes, "int8 is not smaller");
}

/// The core's reference fixtures (`agtrl-core/fixtures/ref_*.{safetensors,json}`, made by
/// `agtrl-core/fixtures/gen_fixtures.py`): every case's observations, pooled, half for
/// calibration and half for evaluation.
#[test]
fn core_reference_fixtures_int8_agrees_with_f32() {
    let mut pooled_agree = 0f64;
    let mut pooled_n = 0usize;
    for name in ["ref_d4", "ref_d7", "ref_d12", "ref_odd"] {
        let st = format!("{CORE_FIXTURES}/{name}.safetensors");
        let Ok(sd) = StateDict::from_file(st.as_ref()) else {
            panic!("{st} does not import");
        };
        let json: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(format!("{CORE_FIXTURES}/{name}.json")).unwrap(),
        )
        .unwrap();
        let mut samples = Vec::new();
        let mut qs = Vec::new();
        for case in json["cases"].as_array().unwrap() {
            for s in case["samples"].as_array().unwrap() {
                samples.push(serde_json::json!({"obs": s["obs"], "allow": s["allow"]}));
                qs.push(serde_json::from_value::<Vec<f32>>(s["q"].clone()).unwrap());
            }
        }
        // Interleave so both halves hold every row count.
        let order: Vec<usize> = (0..samples.len())
            .step_by(2)
            .chain((1..samples.len()).step_by(2))
            .collect();
        let samples_json =
            serde_json::Value::Array(order.iter().map(|&i| samples[i].clone()).collect());
        let qs: Vec<Vec<f32>> = order.iter().map(|&i| qs[i].clone()).collect();
        let parsed = parse_samples(&samples_json.to_string(), &sd.config).unwrap();
        let m = measure(name, &sd, &parsed, &qs);
        pooled_agree += m.agreement * (parsed.len() - parsed.len() / 2) as f64;
        pooled_n += parsed.len() - parsed.len() / 2;
        // Only ~6 calibration observations per model here, so held-out rows can exceed the
        // calibrated ranges; the bound is loose on purpose (the policy fixture above is the
        // accuracy measurement).
        assert!(m.max_err < 0.5, "{name}: max error {}", m.max_err);
    }
    let agreement = pooled_agree / pooled_n as f64;
    println!(
        "core fixtures pooled: {pooled_n} held-out observations, greedy agreement {:.2}%",
        100.0 * agreement
    );
    // 23 of 23 measured; with 4-6 calibration observations per model this is a smoke test.
    assert!(agreement >= 0.9, "pooled agreement {agreement}");
}
