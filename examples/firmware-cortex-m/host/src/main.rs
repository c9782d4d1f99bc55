//! Host side of the firmware proof.
//!
//! ```text
//! agtrl-fw-host gen   DIR [--safetensors FILE] export model_f32.agtrl and model_int8.agtrl
//!                                              with agtrl-export and record the observations
//!                                              obs_r8.bin / obs_r16.bin
//! agtrl-fw-host check DIR QEMU_LOG [--size-only] [--expected EXPECTED.md --key TARGET
//!                     [--flash N] [--ram N] [--tolerance 0.25]]
//!                                              recompute every step on the host with agtrl-core
//!                                              and compare with the firmware bit for bit; print
//!                                              instructions per step / per MAC
//! ```
//!
//! The observations are *recorded*: a seeded MPE Spread episode (8 agents, so up to 16 entity
//! rows) driven by the random scripted policy, each step's entity view of one agent built by
//! agtrl-env with agtrl-core's graph and observation builder. The f32 model's weights are drawn
//! from a fixed seed (PyTorch's default `Linear` init range) unless `--safetensors` names a
//! trained checkpoint (e.g. `runs/NAME/model.safetensors`); both model files are written by
//! `agtrl-export` (f32, and int8 calibrated on a *separate* recorded episode set of
//! [`CALIB_STEPS`] steps).
//!
//! `obs_rR.bin` layout (little-endian): `b"AGOB"`, u32 version (1), u32 steps K, u32 rows R,
//! u32 feat_dim F, then K records of `R·F` f32 (row-major; padding rows zero) followed by `R`
//! u64 allow masks.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use agtrl_core::config::ModelConfig;
use agtrl_core::format::expected_tensors;
use agtrl_core::model::Model;
use agtrl_core::policy::step;
use agtrl_core::rng::Rng;
use agtrl_core::scratch::Scratch;
use agtrl_env::mpe::{MpeEnv, SpreadConfig};
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy};
use agtrl_env::{MultiAgentEnv, ObsView};
use agtrl_export::calib::Sample;
use agtrl_export::quantize::QuantOptions;
use agtrl_export::state_dict::{StateDict, Tensor};
use agtrl_export::{Format, export, export_with};

/// Row counts the firmware runs (its instruction counts are reported for these).
const ROW_COUNTS: [usize; 2] = [8, 16];
/// Recorded decision steps per row count.
const STEPS: usize = 8;
/// Agents (= landmarks) in the recorded Spread episode: 16 entities, so R = 16 is reachable.
const SPREAD_AGENTS: usize = 8;
/// Seed of the recorded episode and of the f32 weights.
const SEED: u64 = 20_240_601;
/// Seed and length of the calibration recording (disjoint from the steps the firmware runs).
const CALIB_SEED: u64 = 77;
const CALIB_STEPS: usize = 512;
/// Scratch capacity on the host (matches the firmware's).
const H: usize = 32;
const FFN: usize = 64;
const A: usize = 8;

type Error = Box<dyn std::error::Error>;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        Some("gen") => gen_cmd(&args[1..]),
        Some("check") => check_cmd(&args[1..]),
        _ => Err(
            "usage: agtrl-fw-host gen DIR [--safetensors FILE] | check DIR QEMU_LOG \
                  [--size-only] [--expected FILE --key TARGET [--flash BYTES] [--ram BYTES] \
                  [--tolerance FRACTION]]"
                .into(),
        ),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("agtrl-fw-host: {e}");
            ExitCode::FAILURE
        }
    }
}

/// `--name value` from an argument list.
fn flag<'a>(args: &'a [String], name: &str) -> Option<&'a str> {
    args.windows(2)
        .find(|w| w[0] == name)
        .map(|w| w[1].as_str())
}

// ---------------------------------------------------------------------------------------
// gen

/// The network the firmware runs: the paper's sizes on Spread's entity rows.
fn model_config(feat_dim: usize, n_actions: usize) -> ModelConfig {
    let mut c = ModelConfig::new(feat_dim, n_actions);
    c.max_rows = 16;
    c
}

/// Seeded f32 weights for every tensor `config` needs, as an agtrl-export state dict.
fn seeded_state_dict(config: &ModelConfig, seed: u64) -> Result<StateDict, Error> {
    let mut rng = Rng::new(seed);
    let mut tensors = BTreeMap::new();
    for key in expected_tensors(config) {
        let shape = key
            .expected_shape(config)
            .ok_or("config gives no shape for a tensor")?;
        let dims: Vec<usize> = shape.dims().iter().map(|&d| d as usize).collect();
        let n = shape.numel().ok_or("tensor too large")?;
        let name = key.to_string();
        // PyTorch's default Linear init: U(-1/sqrt(fan_in), 1/sqrt(fan_in)); LayerNorm gains
        // near 1 and biases near 0, perturbed so that no parameter is trivially 1 or 0.
        let fan_in = if dims.len() == 2 { dims[1] } else { 0 };
        let bound = if fan_in > 0 {
            1.0 / (fan_in as f32).sqrt()
        } else {
            0.1
        };
        let is_norm_gain = name.contains("norm") && name.ends_with(".weight");
        let data = (0..n)
            .map(|_| {
                let u = rng.next_f32() * 2.0 - 1.0;
                if is_norm_gain {
                    1.0 + 0.1 * u
                } else {
                    bound * u
                }
            })
            .collect();
        tensors.insert(name, Tensor { shape: dims, data });
    }
    Ok(StateDict {
        config: *config,
        tensors,
    })
}

/// A recorded step as an agtrl-export calibration sample (valid rows only).
fn to_sample(r: &Record, feat_dim: usize) -> Sample {
    let rows = r.allow.len();
    Sample {
        obs: r.obs.chunks(feat_dim).map(<[f32]>::to_vec).collect(),
        allow: (0..rows)
            .map(|j| (0..rows).map(|k| r.allow[j] >> k & 1 == 1).collect())
            .collect(),
        available: None,
    }
}

/// One recorded decision input: `rows × feat_dim` values and `rows` allow masks.
#[derive(Clone, Debug, PartialEq)]
struct Record {
    obs: Vec<f32>,
    allow: Vec<u64>,
}

/// Records `steps` entity views of agent `step % n` from a seeded Spread episode (random
/// scripted actions; a new episode when one ends).
fn record(rows: usize, steps: usize, seed: u64) -> Result<(usize, usize, Vec<Record>), Error> {
    let mut env = MpeEnv::spread(SpreadConfig {
        n_agents: SPREAD_AGENTS,
        ..SpreadConfig::default()
    })?;
    let mut view = ObsView::with_radius(1.0);
    view.max_rows = rows;
    env.set_view(view)?;
    env.reset(seed);
    let spec = env.spec().clone();
    let (n, f) = (spec.n_agents, spec.feat_dim);
    let mut policy = ScriptedPolicy::new(ScriptedKind::Random, seed ^ 0x5eed);
    let mut all_rows = vec![0f32; n * rows * f];
    let mut all_allow = vec![0u64; n * rows];
    let mut actions = vec![0usize; n];
    let mut out = Vec::with_capacity(steps);
    let mut episode = 0;
    while out.len() < steps {
        if env.is_done() {
            episode += 1;
            env.reset(seed + episode);
        }
        env.entity_obs(&mut all_rows, &mut all_allow)?;
        let a = out.len() % n;
        out.push(Record {
            obs: all_rows[a * rows * f..(a + 1) * rows * f].to_vec(),
            allow: all_allow[a * rows..(a + 1) * rows].to_vec(),
        });
        policy.act(&env, &mut actions)?;
        env.step(&actions)?;
    }
    Ok((f, spec.n_actions, out))
}

fn write_records(path: &Path, rows: usize, feat_dim: usize, recs: &[Record]) -> Result<(), Error> {
    let mut b = Vec::new();
    b.extend_from_slice(b"AGOB");
    for v in [1u32, recs.len() as u32, rows as u32, feat_dim as u32] {
        b.extend_from_slice(&v.to_le_bytes());
    }
    for r in recs {
        for v in &r.obs {
            b.extend_from_slice(&v.to_le_bytes());
        }
        for m in &r.allow {
            b.extend_from_slice(&m.to_le_bytes());
        }
    }
    std::fs::write(path, b).map_err(|e| format!("writing {}: {e}", path.display()))?;
    Ok(())
}

fn read_records(path: &Path) -> Result<(usize, usize, Vec<Record>), Error> {
    let b = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let u32_at = |i: usize| -> Result<u32, Error> {
        let s = b.get(i..i + 4).ok_or("truncated observation file")?;
        Ok(u32::from_le_bytes(s.try_into()?))
    };
    if b.get(..4) != Some(b"AGOB") || u32_at(4)? != 1 {
        return Err(format!("{}: not an AGOB v1 observation file", path.display()).into());
    }
    let (k, rows, f) = (
        u32_at(8)? as usize,
        u32_at(12)? as usize,
        u32_at(16)? as usize,
    );
    let mut at = 20;
    let mut recs = Vec::with_capacity(k);
    for _ in 0..k {
        let mut obs = Vec::with_capacity(rows * f);
        for _ in 0..rows * f {
            obs.push(f32::from_bits(u32_at(at)?));
            at += 4;
        }
        let mut allow = Vec::with_capacity(rows);
        for _ in 0..rows {
            let s = b.get(at..at + 8).ok_or("truncated observation file")?;
            allow.push(u64::from_le_bytes(s.try_into()?));
            at += 8;
        }
        recs.push(Record { obs, allow });
    }
    if at != b.len() {
        return Err(format!("{}: trailing bytes", path.display()).into());
    }
    Ok((rows, f, recs))
}

fn gen_cmd(args: &[String]) -> Result<(), Error> {
    let dir = PathBuf::from(args.first().ok_or("gen: missing DIR")?);
    std::fs::create_dir_all(&dir)?;
    let mut feat_and_actions = None;
    for rows in ROW_COUNTS {
        let (f, a, recs) = record(rows, STEPS, SEED)?;
        write_records(&dir.join(format!("obs_r{rows}.bin")), rows, f, &recs)?;
        // The size-only image embeds the first step only.
        let first = dir.join(format!("obs_r{rows}_first.bin"));
        write_records(&first, rows, f, &recs[..1])?;
        feat_and_actions = Some((f, a));
    }
    let (f, a) = feat_and_actions.ok_or("no row counts")?;
    let mut sd = match flag(args, "--safetensors") {
        Some(path) => StateDict::from_file(Path::new(path))?,
        None => seeded_state_dict(&model_config(f, a), SEED)?,
    };
    let rows_needed = ROW_COUNTS.iter().copied().max().unwrap_or(1);
    if sd.config.max_rows < rows_needed {
        // max_rows is a deployment capacity, not part of the weights: raise it so the model
        // runs at every row count the firmware measures.
        println!(
            "gen: model max_rows {} raised to {rows_needed} (the firmware runs R = {ROW_COUNTS:?})",
            sd.config.max_rows
        );
        sd.config.max_rows = rows_needed;
    }
    if sd.config.feat_dim != f {
        return Err(format!(
            "the model takes {} features per row, the recorded Spread rows have {f}",
            sd.config.feat_dim
        )
        .into());
    }
    let (_, _, calib) = record(16, CALIB_STEPS, CALIB_SEED)?;
    let samples: Vec<Sample> = calib.iter().map(|r| to_sample(r, f)).collect();
    let f32_model = export(&sd, Format::F32, &samples)?;
    std::fs::write(dir.join("model_f32.agtrl"), &f32_model.bytes)?;
    let int8_model = export(&sd, Format::Int8, &samples)?;
    std::fs::write(dir.join("model_int8.agtrl"), &int8_model.bytes)?;
    // The same weights and calibration with integer LayerNorm and softmax (`--int-norm`).
    let opts = QuantOptions {
        int_norm: true,
        ..QuantOptions::default()
    };
    let int_norm_model = export_with(&sd, Format::Int8, &samples, &opts)?;
    std::fs::write(dir.join("model_intnorm.agtrl"), &int_norm_model.bytes)?;
    println!(
        "gen: {} (feat_dim {f}, {a} actions; f32 model {} bytes, int8 model {} bytes calibrated \
         on {CALIB_STEPS} recorded steps; {STEPS} recorded steps for R = {ROW_COUNTS:?})",
        dir.display(),
        f32_model.bytes.len(),
        int8_model.bytes.len(),
    );
    Ok(())
}

// ---------------------------------------------------------------------------------------
// check

/// Multiply-accumulates of one step of `config` on `rows` rows, counted densely (every row
/// through every layer, attention scores and weighted sums over all `rows` keys): the
/// reference network's work. The head runs on row 0 only.
fn macs(c: &ModelConfig, rows: usize) -> usize {
    let (d, h, f, a) = (c.feat_dim, c.hidden, c.ffn, c.n_actions);
    let embed = rows * d * h;
    let attention = 4 * rows * h * h + 2 * rows * rows * h;
    let ffn = 2 * rows * h * f;
    embed + c.layers * (attention + ffn) + h * a
}

/// The MACs a path actually computes when its last layer updates row 0 only (the head's
/// input; agtrl-core's f32 and int8 paths do this): keys and values of every row, then one query,
/// one attention row, one output projection and one FFN row.
fn macs_last_row0(c: &ModelConfig, rows: usize) -> usize {
    let (h, f) = (c.hidden, c.ffn);
    let full_layer = 4 * rows * h * h + 2 * rows * rows * h + 2 * rows * h * f;
    let last_row0 = 2 * rows * h * h + 2 * h * h + 2 * rows * h + 2 * h * f;
    macs(c, rows) - full_layer + last_row0
}

/// MACs each precision's path computes: both agtrl-core paths (f32 and int8) skip the
/// non-head rows of the last layer.
fn macs_computed(_prec: &str, c: &ModelConfig, rows: usize) -> usize {
    if c.layers > 0 {
        macs_last_row0(c, rows)
    } else {
        macs(c, rows)
    }
}

/// One parsed firmware step line.
#[derive(Debug)]
struct FwStep {
    region: u64,
    greedy: usize,
    q_bits: Vec<u32>,
}

fn parse_kv(line: &str) -> BTreeMap<&str, &str> {
    line.split_whitespace()
        .filter_map(|t| t.split_once('='))
        .collect()
}

/// Host computation of one step through agtrl-core's loader and step (f32 and int8 models
/// alike): (greedy action, Q value bits).
fn host_step(model: &Model<'_>, r: &Record) -> Result<(usize, Vec<u32>), Error> {
    let mut s: Box<Scratch<64, H, FFN, A>> = Box::default();
    let out = step(model, &r.obs, &r.allow, None, &mut s).map_err(|e| format!("host step: {e}"))?;
    Ok((out.greedy, out.q.iter().map(|v| v.to_bits()).collect()))
}

fn check_cmd(args: &[String]) -> Result<(), Error> {
    let dir = PathBuf::from(args.first().ok_or("check: missing DIR")?);
    let log_path = args.get(1).ok_or("check: missing QEMU_LOG")?;
    let log = std::fs::read_to_string(log_path).map_err(|e| format!("reading {log_path}: {e}"))?;
    let f32_bytes = std::fs::read(dir.join("model_f32.agtrl"))?;
    let f32_model = Model::from_bytes(&f32_bytes).map_err(|e| format!("f32 model: {e}"))?;
    let int8_bytes = std::fs::read(dir.join("model_int8.agtrl")).ok();
    let int8_model = match &int8_bytes {
        Some(b) => Some(Model::from_bytes(b).map_err(|e| format!("int8 model: {e}"))?),
        None => None,
    };
    let int_norm_bytes = std::fs::read(dir.join("model_intnorm.agtrl")).ok();
    let int_norm_model = match &int_norm_bytes {
        Some(b) => Some(Model::from_bytes(b).map_err(|e| format!("int-norm model: {e}"))?),
        None => None,
    };
    let config = *f32_model.config();

    // Plugin counts, by region index.
    let mut counts = BTreeMap::new();
    for line in log.lines() {
        if let Some(rest) = line.strip_prefix("insn-count region ") {
            let mut it = rest.split_whitespace();
            let (Some(i), Some(n)) = (it.next(), it.next()) else {
                return Err(format!("bad plugin line: {line}").into());
            };
            counts.insert(i.parse::<u64>()?, n.parse::<u64>()?);
        }
        if line.starts_with("insn-count error") {
            return Err(format!("plugin: {line}").into());
        }
    }
    if !log.lines().any(|l| l.trim() == "AGTRL done ok") {
        return Err("the firmware did not print 'AGTRL done ok' (crash, panic or timeout?)".into());
    }
    let overhead = log
        .lines()
        .filter(|l| l.starts_with("AGTRL overhead"))
        .find_map(|l| {
            parse_kv(l)
                .get("region")
                .and_then(|r| r.parse::<u64>().ok())
        })
        .and_then(|r| counts.get(&r).copied());

    // Firmware steps grouped by (precision, rows).
    let mut steps: BTreeMap<(String, usize), Vec<FwStep>> = BTreeMap::new();
    let mut stacks: BTreeMap<(String, usize), u64> = BTreeMap::new();
    for line in log.lines() {
        let kv = parse_kv(line);
        if line.starts_with("AGTRL step ") {
            let get = |k: &str| {
                kv.get(k)
                    .copied()
                    .ok_or(format!("'{k}' missing in: {line}"))
            };
            let prec = get("prec")?.to_string();
            let rows: usize = get("rows")?.parse()?;
            let q_bits = get("q")?
                .split(',')
                .map(|h| u32::from_str_radix(h, 16))
                .collect::<Result<Vec<_>, _>>()?;
            steps.entry((prec, rows)).or_default().push(FwStep {
                region: get("region")?.parse()?,
                greedy: get("greedy")?.parse()?,
                q_bits,
            });
        } else if line.starts_with("AGTRL stack ")
            && let (Some(p), Some(r), Some(b)) = (kv.get("prec"), kv.get("rows"), kv.get("bytes"))
        {
            stacks.insert((p.to_string(), r.parse()?), b.parse()?);
        }
    }
    if steps.is_empty() {
        return Err("no 'AGTRL step' lines in the QEMU log".into());
    }
    // The size-only image runs the int-norm model alone.
    let size_only = args.iter().any(|a| a == "--size-only");
    if !size_only && int8_bytes.is_some() && !steps.keys().any(|(p, _)| p == "int8") {
        return Err("an int8 model was generated but the firmware ran no int8 step".into());
    }
    if int_norm_bytes.is_some() && !steps.keys().any(|(p, _)| p == "int8n") {
        return Err("an int-norm model was generated but the firmware ran no int8n step".into());
    }

    let mut mismatches = 0usize;
    let mut report = String::new();
    let mut summary = Vec::new();
    for ((prec, rows), fw) in &steps {
        let (_, _, mut recs) = read_records(&dir.join(format!("obs_r{rows}.bin")))?;
        if size_only {
            // The size-only image runs the first recorded step(s) only.
            recs.truncate(fw.len());
        }
        if fw.len() != recs.len() {
            return Err(format!(
                "{prec} R={rows}: firmware ran {} steps, {} were recorded",
                fw.len(),
                recs.len()
            )
            .into());
        }
        let mut insns = Vec::new();
        for (k, (s, r)) in fw.iter().zip(&recs).enumerate() {
            let (greedy, q_bits) = match prec.as_str() {
                "f32" => host_step(&f32_model, r)?,
                "int8" => host_step(int8_model.as_ref().ok_or("int8 step but no int8 model")?, r)?,
                "int8n" => host_step(
                    int_norm_model
                        .as_ref()
                        .ok_or("int-norm step but no int-norm model")?,
                    r,
                )?,
                other => return Err(format!("unknown precision '{other}'").into()),
            };
            if greedy != s.greedy || q_bits != s.q_bits {
                mismatches += 1;
                writeln!(
                    report,
                    "MISMATCH {prec} R={rows} step {k}: firmware greedy {} q {:08x?}, host greedy \
                     {greedy} q {q_bits:08x?}",
                    s.greedy, s.q_bits
                )?;
            }
            if let Some(n) = counts.get(&s.region) {
                insns.push(n.saturating_sub(overhead.unwrap_or(0)));
            }
        }
        if insns.len() == fw.len() {
            let mean = insns.iter().sum::<u64>() as f64 / insns.len() as f64;
            let (min, max) = (insns.iter().min().copied(), insns.iter().max().copied());
            let m = macs_computed(prec, &config, *rows);
            summary.push((
                prec.clone(),
                *rows,
                mean,
                min.unwrap_or(0),
                max.unwrap_or(0),
                m,
            ));
        }
    }
    // The kernel-only regions and the phase profile (int8 images only).
    let kernels = kernel_report(&log, &counts, overhead.unwrap_or(0), int8_model.as_ref())?;
    let mut phase_metrics = Vec::new();
    for (prec, m) in [("int8", &int8_model), ("int8n", &int_norm_model)] {
        if let Some(q) = m {
            phase_metrics.extend(phase_report(
                &log,
                &counts,
                overhead.unwrap_or(0),
                (prec, q),
                &dir,
                &steps,
            )?);
        }
    }
    print!("{report}");
    println!(
        "check: {} steps compared bit for bit (greedy action and every Q value), {mismatches} \
         mismatches",
        steps.values().map(Vec::len).sum::<usize>()
    );
    if let Some(o) = overhead {
        println!("marker overhead (empty region, subtracted): {o} instructions");
    }
    println!(
        "| precision | rows R | instructions/step (mean) | min..max | MACs/step (dense) | MACs \
         computed | instr/MAC computed | ms at 168 MHz (1 instr/cycle) | stack of a step (bytes) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (prec, rows, mean, min, max, m) in &summary {
        let stack = stacks
            .get(&(prec.clone(), *rows))
            .map_or("-".to_string(), u64::to_string);
        println!(
            "| {prec} | {rows} | {mean:.0} | {min}..{max} | {} | {m} | {:.3} | {:.3} | {stack} |",
            macs(&config, *rows),
            mean / *m as f64,
            mean / 168e3
        );
    }
    if counts.is_empty() {
        println!("(no instruction counts: QEMU ran without the insn_count plugin)");
    }
    if mismatches != 0 {
        return Err(format!("{mismatches} firmware steps differ from the host").into());
    }
    if let Some(path) = flag(args, "--expected") {
        let key = flag(args, "--key").ok_or("--expected needs --key TARGET (e.g. thumbv7em)")?;
        let tol: f64 = flag(args, "--tolerance").unwrap_or("0.25").parse()?;
        let mut measured = BTreeMap::new();
        for (prec, rows, mean, _, _, _) in &summary {
            measured.insert(format!("insns {key} {prec} {rows}"), *mean);
        }
        for (name, insns) in &kernels {
            measured.insert(format!("insns {key} kernel {name}"), *insns as f64);
        }
        for (name, insns) in &phase_metrics {
            measured.insert(format!("insns {key} {name}"), *insns as f64);
        }
        for ((prec, rows), bytes) in &stacks {
            measured.insert(format!("stack {key} {prec} {rows}"), *bytes as f64);
        }
        let total = log
            .lines()
            .filter(|l| l.starts_with("AGTRL stack-total"))
            .find_map(|l| parse_kv(l).get("bytes").and_then(|b| b.parse::<f64>().ok()));
        if let Some(t) = total {
            measured.insert(format!("stack-total {key}"), t);
        }
        for metric in ["flash", "ram"] {
            if let Some(v) = flag(args, &format!("--{metric}")) {
                measured.insert(format!("{metric} {key}"), v.parse()?);
            }
        }
        // The lines to paste into EXPECTED.md when re-recording.
        for (name, v) in &measured {
            println!("measured: {name} {v:.0}");
        }
        compare_expected(Path::new(path), key, &measured, tol)?;
    }
    Ok(())
}

/// Seed and rows of the firmware's kernel-only measurement (`profile_int8` in src/main.rs).
const KERNEL_SEED: u64 = 4242;
const PROFILE_ROWS: usize = 16;

/// FNV-1a over the codes, as the firmware prints it.
fn fnv(codes: &[i16]) -> u32 {
    codes.iter().fold(0x811c_9dc5u32, |h, c| {
        c.to_le_bytes()
            .iter()
            .fold(h, |h, b| (h ^ u32::from(*b)).wrapping_mul(0x0100_0193))
    })
}

/// The firmware's `AGTRL kernel` lines: each kernel call's instructions (marker overhead
/// subtracted) and instructions per MAC, with its output recomputed on the host (same seeded
/// activations, same `LinearQ::requant_i16`) and compared by fingerprint. Returns
/// `(name-RxINxOUT, instructions)`.
fn kernel_report(
    log: &str,
    counts: &BTreeMap<u64, u64>,
    overhead: u64,
    model: Option<&Model<'_>>,
) -> Result<Vec<(String, u64)>, Error> {
    use agtrl_core::quant::{ActPoint, LayerPoint, OutCodes};
    let mut out = Vec::new();
    let lines: Vec<_> = log
        .lines()
        .filter(|l| l.starts_with("AGTRL kernel "))
        .collect();
    if lines.is_empty() {
        return Ok(out);
    }
    let q = model
        .and_then(|m| m.int8())
        .ok_or("kernel lines but no int8 model")?;
    let layer = q.layer(0).ok_or("int8 model without layer 0")?;
    let mut rng = Rng::new(KERNEL_SEED);
    let x: Vec<i16> = (0..PROFILE_ROWS * FFN)
        .map(|_| rng.next_u32() as i16)
        .collect();
    println!(
        "| kernel (layer 0, LinearQ::requant_i16) | rows × in → out | MACs | instructions | instr/MAC | output vs host |"
    );
    println!("|---|---|---|---|---|---|");
    for line in lines {
        let kv = parse_kv(line);
        let get = |k: &str| {
            kv.get(k)
                .copied()
                .ok_or(format!("'{k}' missing in: {line}"))
        };
        let name = get("name")?;
        let (rows, k, n): (usize, usize, usize) = (
            get("rows")?.parse()?,
            get("in")?.parse()?,
            get("out")?.parse()?,
        );
        let macs: u64 = get("macs")?.parse()?;
        let region: u64 = get("region")?.parse()?;
        let (lin, point, relu) = match name {
            "linear1" => (&layer.linear1.linear, LayerPoint::FfnHidden, true),
            "linear2" => (&layer.linear2.linear, LayerPoint::FfnOut, false),
            other => return Err(format!("unknown kernel '{other}'").into()),
        };
        let a = q.activation(ActPoint::Layer(0, point));
        let mut y = vec![0i16; PROFILE_ROWS * FFN];
        let mut codes = OutCodes {
            buf: &mut y,
            stride: n,
            zero_point: a.zero_point,
            lo: if relu { a.zero_point } else { a.qmin() },
            hi: a.qmax(),
        };
        lin.requant_i16(&x[..rows * k], rows, 0..n, &mut codes);
        let same = format!("{:08x}", fnv(&y[..rows * n])) == get("sum")?;
        let insns = counts
            .get(&region)
            .map(|c| c.saturating_sub(overhead))
            .ok_or(format!("no count for kernel region {region}"))?;
        println!(
            "| {name} | {rows} × {k} → {n} | {macs} | {insns} | {:.3} | {} |",
            insns as f64 / macs as f64,
            if same { "equal" } else { "DIFFERENT" }
        );
        if !same {
            return Err(format!("kernel {name}: firmware output differs from the host's").into());
        }
        out.push((format!("{name}-{rows}x{k}x{n}"), insns));
    }
    Ok(out)
}

/// The firmware's `AGTRL phases` line: one int8 forward pass of the first R = 16 record with
/// each phase between its own markers. Prints instructions and share per phase (marker
/// overhead subtracted per region) and checks the pass's Q values against the host's step.
fn phase_report(
    log: &str,
    counts: &BTreeMap<u64, u64>,
    overhead: u64,
    (prec, model): (&str, &Model<'_>),
    dir: &Path,
    steps: &BTreeMap<(String, usize), Vec<FwStep>>,
) -> Result<Vec<(String, u64)>, Error> {
    // Lines without `prec=` are the float-norm int8 model's.
    let Some(line) = log.lines().find(|l| {
        l.starts_with("AGTRL phases ") && parse_kv(l).get("prec").copied().unwrap_or("int8") == prec
    }) else {
        return Ok(Vec::new());
    };
    let kv = parse_kv(line);
    let get = |k: &str| {
        kv.get(k)
            .copied()
            .ok_or(format!("'{k}' missing in: {line}"))
    };
    let first: u64 = get("first")?.parse()?;
    let seq = get("seq")?;
    let rows: usize = get("rows")?.parse()?;
    let (_, _, recs) = read_records(&dir.join(format!("obs_r{rows}.bin")))?;
    let rec = recs.first().ok_or("no record for the phase profile")?;
    let (_, want) = host_step(model, rec)?;
    let q_bits = get("q")?
        .split(',')
        .map(|h| u32::from_str_radix(h, 16))
        .collect::<Result<Vec<_>, _>>()?;
    if q_bits != want {
        return Err("phase profile: the probed forward's Q values differ from the host's".into());
    }
    let names = [
        ('D', "dense (int8 linear layers: MACs, requantize, store)"),
        ('A', "attention (q·k scores, p·v, their requantization)"),
        (
            'S',
            "softmax (expf or integer exp2, sum, Q15 probabilities)",
        ),
        ('N', "LayerNorm (f32 or integer) + requantize"),
        ('E', "input quantization + embedding"),
        ('R', "rest (entry, exit)"),
    ];
    let mut sum = BTreeMap::new();
    for (i, c) in seq.chars().enumerate() {
        let n = counts
            .get(&(first + i as u64))
            .map(|v| v.saturating_sub(overhead))
            .ok_or("phase region without a count")?;
        *sum.entry(c).or_insert(0u64) += n;
    }
    let total: u64 = sum.values().sum();
    let plain = steps
        .get(&(prec.to_string(), rows))
        .and_then(|s| s.first())
        .and_then(|s| counts.get(&s.region))
        .map(|c| c.saturating_sub(overhead));
    println!(
        "phase profile: one {prec} forward, R = {rows}, record 0 ({} regions, Q values equal the host's); sum {total} instructions (the plain step of record 0: {})",
        seq.len(),
        plain.map_or("-".to_string(), |p| p.to_string())
    );
    // MACs per phase: dense = every int8-weight linear layer but the embedding; attention =
    // q·k and p·v; embedding = feat_dim × hidden per row.
    let c = model.config();
    let all = macs_computed(prec, c, rows);
    let embed_macs = rows * c.feat_dim * c.hidden;
    let (h, l) = (c.hidden, c.layers);
    let attn_macs = if l > 0 {
        (l - 1) * 2 * rows * rows * h + 2 * rows * h
    } else {
        0
    };
    let dense_macs = all - embed_macs - attn_macs;
    println!("| phase | instructions | share | MACs | instr/MAC |");
    println!("|---|---:|---:|---:|---:|");
    for (ch, name) in names {
        let n = sum.get(&ch).copied().unwrap_or(0);
        let m = match ch {
            'D' => dense_macs,
            'A' => attn_macs,
            'E' => embed_macs,
            _ => 0,
        };
        let per = if m > 0 {
            format!("{:.3}", n as f64 / m as f64)
        } else {
            "-".into()
        };
        println!(
            "| {name} | {n} | {:.1} % | {m} | {per} |",
            100.0 * n as f64 / total.max(1) as f64
        );
    }
    // The recorded phase totals (checked against EXPECTED.md like the step counts).
    let mut out = Vec::new();
    for (ch, tag) in [
        ('D', "dense"),
        ('A', "attention"),
        ('S', "softmax"),
        ('N', "norm"),
        ('E', "embed"),
    ] {
        out.push((
            format!("phase {prec} {rows} {tag}"),
            sum.get(&ch).copied().unwrap_or(0),
        ));
    }
    Ok(out)
}

/// Compares measured numbers with the recorded lines `METRIC KEY [QUALIFIERS..] VALUE` of
/// `path` whose KEY is `key` (METRIC: `insns`, `stack`, `stack-total`, `flash`, `ram`; other
/// lines are prose).
/// More than `tol` above the record fails (a regression); more than `tol` below prints a
/// request to update the record but passes, so an optimisation never breaks CI.
fn compare_expected(
    path: &Path,
    key: &str,
    measured: &BTreeMap<String, f64>,
    tol: f64,
) -> Result<(), Error> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
    let mut failures = Vec::new();
    let mut compared = 0;
    for line in text.lines() {
        let t: Vec<&str> = line.split_whitespace().collect();
        let [metric, k, .., value] = t.as_slice() else {
            continue;
        };
        if !["insns", "stack", "stack-total", "flash", "ram"].contains(metric) || *k != key {
            continue;
        }
        let Ok(want) = value.parse::<f64>() else {
            continue;
        };
        let name = t[..t.len() - 1].join(" ");
        let Some(&got) = measured.get(&name) else {
            failures.push(format!(
                "{name}: recorded in {} but not measured",
                path.display()
            ));
            continue;
        };
        compared += 1;
        let ratio = got / want;
        if ratio > 1.0 + tol {
            failures.push(format!(
                "{name}: {got:.0}, {:.1}% above the recorded {want:.0} (regression beyond \
                 ±{:.0}%)",
                (ratio - 1.0) * 100.0,
                tol * 100.0
            ));
        } else if ratio < 1.0 - tol {
            println!(
                "expected: {name}: {got:.0} is {:.1}% below the recorded {want:.0} — an \
                 improvement; please update {}",
                (1.0 - ratio) * 100.0,
                path.display()
            );
        }
    }
    if compared == 0 {
        return Err(format!("{}: no recorded lines for key '{key}'", path.display()).into());
    }
    if !failures.is_empty() {
        return Err(failures.join("\n").into());
    }
    println!(
        "expected: {compared} recorded numbers for {key} checked (fail above +{:.0}%) against {}",
        tol * 100.0,
        path.display()
    );
    Ok(())
}
