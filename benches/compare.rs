//! One table, one run: the same seeded weights through agtrl-core f32 and int8 (one agent per
//! step), burn at batch 1 and batch 64, and — when a Python with `torch` is found — the
//! normative PyTorch reference (`agtrl-core/fixtures/agtrl_reference.py`) eager and
//! TorchScript at batch 1 and 64 on one thread (`benches/compare_torch.py`).
//!
//! Inputs: the R = 16 entity views of 64 agents of a synthetic team (padding rows included,
//! the protocol of `benches/burn.rs`). Every implementation's Q values are compared with
//! agtrl-core f32's before timing (burn and torch within 1e-4; int8 is printed, not checked:
//! it is a quantized network). Times are per agent: for agtrl-core the median of single
//! steps over the 64 views in turn, for burn and torch the median of repeated forward calls
//! divided by the batch; the ratio column is each row's time over agtrl-core f32's.
//!
//! The Python is `$AGTRL_PYTHON` if set, else `python3`; "skipped" when it has no `torch`.
//!
//! ```text
//! cargo bench -p agtrl-suite --bench compare
//! ```

#[path = "common/burn_side.rs"]
mod burn_side;
mod common;

use std::io::Write;
use std::process::{Command, Stdio};

use agtrl_core::model::Model;
use agtrl_core::policy::step;
use agtrl_core::scratch::Scratch;
use burn_side::{Inputs, R, burn_batch, burn_policy, core_batch, inputs};
use common::{A, F, FFN, H, N_ACTIONS, median_time};
use serde_json::{Value, json};

/// Agents in the batched rows.
const BATCH: usize = 64;

/// One table row: what, batch size, seconds per agent, a note.
struct Row {
    what: String,
    batch: usize,
    per_agent: Option<f64>,
    note: String,
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0f32, f32::max)
}

/// The torch job: config, tensors, and per batch size the inputs and core's Q values.
fn torch_job(sd: &agtrl_export::state_dict::StateDict, x: &Inputs, q: &[f32]) -> Value {
    let c = sd.config;
    let tensors: serde_json::Map<String, Value> = sd
        .tensors
        .iter()
        .map(|(n, t)| (n.clone(), json!({"shape": t.shape, "values": t.data})))
        .collect();
    let batch = |b: usize, runs: usize| {
        let obs: Vec<Vec<Vec<f32>>> = (0..b)
            .map(|i| {
                (0..R)
                    .map(|r| x.rows[(i * R + r) * F..(i * R + r + 1) * F].to_vec())
                    .collect()
            })
            .collect();
        let allow: Vec<Vec<Vec<bool>>> = (0..b)
            .map(|i| {
                (0..R)
                    .map(|r| x.allow[(i * R + r) * R..(i * R + r + 1) * R].to_vec())
                    .collect()
            })
            .collect();
        let q: Vec<Vec<f32>> = (0..b)
            .map(|i| q[i * N_ACTIONS..(i + 1) * N_ACTIONS].to_vec())
            .collect();
        json!({"obs": obs, "allow": allow, "q": q, "runs": runs})
    };
    json!({
        "config": {"feat_dim": c.feat_dim, "hidden": c.hidden, "heads": c.heads,
                   "layers": c.layers, "ffn": c.ffn, "n_actions": c.n_actions},
        "tensors": tensors,
        "batches": [batch(1, 2000), batch(BATCH, 200)],
    })
}

/// Runs `benches/compare_torch.py`; `Err(reason)` when Python or torch is missing.
fn run_torch(job: &Value) -> Result<Value, String> {
    let python = std::env::var("AGTRL_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_torch = Command::new(&python)
        .args(["-c", "import torch"])
        .stderr(Stdio::null())
        .status()
        .map_err(|e| format!("{python}: {e}"))?;
    if !has_torch.success() {
        return Err(format!("{python} has no torch"));
    }
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/benches/compare_torch.py");
    let mut child = Command::new(&python)
        .arg(script)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .map_err(|e| format!("{python}: {e}"))?;
    child
        .stdin
        .take()
        .expect("stdin")
        .write_all(job.to_string().as_bytes())
        .map_err(|e| e.to_string())?;
    let out = child.wait_with_output().map_err(|e| e.to_string())?;
    if !out.status.success() {
        return Err(format!("{script} failed ({})", out.status));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
}

fn fmt_time(secs: f64) -> String {
    if secs >= 1e-3 {
        format!("{:.3} ms", secs * 1e3)
    } else {
        format!("{:.2} µs", secs * 1e6)
    }
}

fn main() {
    // Criterion-style flags (e.g. `--bench`) are accepted and ignored.
    let (f32_file, int8_file) = common::model_files(R);
    let sd = common::seeded_state_dict(&common::config(R), 42);
    let f32_model = Model::from_bytes(&f32_file).expect("f32 model");
    let int8_model = Model::from_bytes(&int8_file).expect("int8 model");
    let x = inputs(&f32_model, BATCH);
    let mut scratch: Box<Scratch<R, H, FFN, A>> = Box::default();
    let mut q = vec![0.0; BATCH * N_ACTIONS];
    core_batch(&f32_model, &x, BATCH, &mut scratch, &mut q);
    let mut q8 = vec![0.0; BATCH * N_ACTIONS];
    core_batch(&int8_model, &x, BATCH, &mut scratch, &mut q8);

    let mut rows = Vec::new();
    let kernels = agtrl_core::simd::active();
    for (name, model, note) in [
        ("agtrl-core f32", &f32_model, String::new()),
        (
            "agtrl-core int8",
            &int8_model,
            format!("max abs ΔQ vs f32 = {:.2e}", max_diff(&q8, &q)),
        ),
    ] {
        // The median over single steps (each one agent's view, in turn): a sample as short
        // as one step is rarely cut by the scheduler on a shared machine, where a whole
        // 64-agent pass often is.
        let mut times = Vec::with_capacity(300 * BATCH);
        for _ in 0..300 {
            for i in 0..BATCH {
                let t0 = std::time::Instant::now();
                let out = step(
                    model,
                    &x.rows[i * R * F..(i + 1) * R * F],
                    &x.masks[i * R..(i + 1) * R],
                    None,
                    &mut scratch,
                )
                .expect("core step");
                std::hint::black_box(out.greedy);
                times.push(t0.elapsed());
            }
        }
        times.sort();
        let t = times[times.len() / 2].mul_f64(BATCH as f64);
        rows.push(Row {
            what: format!("{name} ({kernels}), one agent per step"),
            batch: 1,
            per_agent: Some(t.as_secs_f64() / BATCH as f64),
            note,
        });
    }

    let device = agtrl_train::backend::device();
    let policy = burn_policy(&sd, &device);
    for (b, runs) in [(1, 300), (BATCH, 100)] {
        let qb = burn_batch(&policy, &x, b, &device);
        let diff = max_diff(&qb, &q[..b * N_ACTIONS]);
        assert!(diff <= 1e-4, "burn and core disagree by {diff}");
        let t = median_time(5, runs, || {
            std::hint::black_box(burn_batch(&policy, &x, b, &device));
        });
        rows.push(Row {
            what: format!("burn ({})", agtrl_train::backend::selected()),
            batch: b,
            per_agent: Some(t.as_secs_f64() / b as f64),
            note: format!("max abs ΔQ = {diff:.2e}"),
        });
    }

    match run_torch(&torch_job(&sd, &x, &q)) {
        Ok(v) => {
            let version = v["torch"].as_str().unwrap_or("?").to_string();
            for b in v["batches"].as_array().expect("batches") {
                let n = b["batch"].as_u64().expect("batch") as usize;
                let diff = b["max_diff"].as_f64().expect("max_diff");
                assert!(diff <= 1e-4, "torch and core disagree by {diff}");
                for (what, key) in [("eager", "eager_s"), ("TorchScript", "torchscript_s")] {
                    let per_agent = b[key].as_f64().map(|s| s / n as f64);
                    let note = match (per_agent, b["torchscript_skip"].as_str()) {
                        (None, Some(why)) => format!("skipped: {why}"),
                        _ => format!("max abs ΔQ = {diff:.2e}"),
                    };
                    rows.push(Row {
                        what: format!("PyTorch {version} {what}, 1 thread"),
                        batch: n,
                        per_agent,
                        note,
                    });
                }
            }
        }
        Err(why) => {
            for what in ["PyTorch eager", "PyTorch TorchScript"] {
                rows.push(Row {
                    what: what.into(),
                    batch: 1,
                    per_agent: None,
                    note: format!("skipped: {why}"),
                });
            }
        }
    }

    let base = rows[0].per_agent.expect("core f32 time");
    println!("same weights, R = {R} rows per agent, {BATCH} agents' views; times per agent");
    println!();
    println!("| implementation | batch | time per agent | × agtrl-core f32 | Q check |");
    println!("|---|---|---|---|---|");
    for r in &rows {
        let (t, ratio) = match r.per_agent {
            Some(s) => (fmt_time(s), format!("{:.1}×", s / base)),
            None => ("skipped".into(), "-".into()),
        };
        println!("| {} | {} | {t} | {ratio} | {} |", r.what, r.batch, r.note);
    }
}
