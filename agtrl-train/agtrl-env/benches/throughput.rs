//! Raw environment throughput, agent-steps per second, on one core and on all cores.
//!
//! `cargo bench -p agtrl-env --bench throughput` (add `-- --quick` for shorter runs).
//!
//! Each step applies random actions and reads the flat observation of every agent (mpe2's
//! `step` returns observations too, so the comparison is like for like); the last column
//! adds the AGTRL entity view (graph + observation rows). The VecEnv columns run 64
//! copies on a rayon pool of one thread and of all threads. In the same run,
//! `benches/mpe2_rate.py` measures mpe2's own rate on Spread N=3 with the Python in `$MPE2_PYTHON`, else `/tmp/agtrl-mpe2-venv`
//! (created with `pip install mpe2` if missing); if that fails the column is skipped with
//! a loud message.
//!
//! A second table gives SMAX environment steps per second (`smac:5m_vs_6m` and
//! `smac:27m_vs_30m`, heuristic enemy, random available ally actions, one env on one
//! core) beside JaxMARL's `HeuristicEnemySMAX` on CPU (`benches/smax_rate.py`: jit + vmap
//! over 256 envs, random actions) run with the Python in `$JAXMARL_PYTHON` (default
//! `python3`) when it can import jaxmarl; otherwise that column says `skipped`. Each
//! column counts the observation its learner consumes: "agtrl 1 core" is a step, the
//! masks and the flat observations (SMAX's `unit_list`, what JaxMARL's `step` returns);
//! "agtrl 1 core +entity" is what the AGTRL trainer computes per step with the entity
//! view (agtrl-train's `EnvBatch::observe`): a step, the masks, the entity view (graph,
//! rows, allow-masks) and the world state for the critic, without the flat observations,
//! which it does not read.

use std::hint::black_box;
use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use agtrl_core::rng::Rng;
use agtrl_env::vec_env::VecEnv;
use agtrl_env::{EnvOptions, MultiAgentEnv, StepStatus, make_env};

/// What [`single`] computes each step besides the step and the masks.
#[derive(Clone, Copy, PartialEq)]
enum Observe {
    /// The flat observations.
    Flat,
    /// The flat observations and the entity view.
    FlatEntity,
    /// The entity view and the world state (the AGTRL trainer's step with the entity
    /// view).
    Trainer,
}

/// Agent-steps/s of one env on this thread, observing as `observe` says.
fn single(name: &str, opts: &EnvOptions, observe: Observe, budget: Duration) -> f64 {
    let mut env = make_env(name, opts).expect("env");
    env.reset(0);
    let s = env.spec().clone();
    let mut rng = Rng::new(1);
    let mut avail = vec![false; s.n_agents * s.n_actions];
    let mut actions = vec![0usize; s.n_agents];
    let mut rewards = vec![0.0f32; s.n_agents];
    let mut obs = vec![0.0f32; s.n_agents * s.obs_dim];
    let mut state = vec![0.0f32; s.state_dim];
    let mut rows = vec![0.0f32; s.n_agents * s.max_rows * s.feat_dim];
    let mut allow = vec![0u64; s.n_agents * s.max_rows];
    let mut steps = 0u64;
    let mut episode = 0u64;
    let t0 = Instant::now();
    loop {
        for _ in 0..256 {
            env.avail_actions(&mut avail).expect("avail");
            for (i, a) in actions.iter_mut().enumerate() {
                let row = &avail[i * s.n_actions..(i + 1) * s.n_actions];
                let k = rng.below(s.n_actions as u32) as usize;
                *a = if row[k] {
                    k
                } else {
                    row.iter().position(|&b| b).unwrap_or(0)
                };
            }
            let st = env.step_into(&actions, &mut rewards).expect("step");
            if observe != Observe::Trainer {
                env.flat_obs(&mut obs).expect("obs");
            }
            if observe != Observe::Flat {
                env.entity_obs(&mut rows, &mut allow).expect("entity");
            }
            if observe == Observe::Trainer {
                env.state(&mut state).expect("state");
            }
            black_box((&obs, &rows, &state, &rewards));
            steps += 1;
            if st.done() {
                episode += 1;
                env.reset(episode);
            }
        }
        if t0.elapsed() >= budget {
            break;
        }
    }
    (steps * s.n_agents as u64) as f64 / t0.elapsed().as_secs_f64()
}

/// Agent-steps/s of a 64-env VecEnv on a rayon pool of `threads` threads.
fn vectorised(
    name: &str,
    opts: &EnvOptions,
    entity: bool,
    budget: Duration,
    threads: usize,
) -> f64 {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool")
        .install(|| vectorised_here(name, opts, entity, budget))
}

fn vectorised_here(name: &str, opts: &EnvOptions, entity: bool, budget: Duration) -> f64 {
    let n_envs = 64;
    let mut venv = VecEnv::from_fn(n_envs, |_| make_env(name, opts)).expect("venv");
    venv.reset(0);
    let s = venv.spec().clone();
    let na = n_envs * s.n_agents;
    let mut rng = Rng::new(1);
    let mut avail = vec![false; na * s.n_actions];
    let mut actions = vec![0usize; na];
    let mut rewards = vec![0.0f32; na];
    let mut status = vec![StepStatus::default(); n_envs];
    let mut obs = vec![0.0f32; na * s.obs_dim];
    let mut rows = vec![0.0f32; na * s.max_rows * s.feat_dim];
    let mut allow = vec![0u64; na * s.max_rows];
    venv.avail_actions(&mut avail).expect("avail");
    let mut steps = 0u64;
    let t0 = Instant::now();
    loop {
        for _ in 0..16 {
            for (i, a) in actions.iter_mut().enumerate() {
                let row = &avail[i * s.n_actions..(i + 1) * s.n_actions];
                let k = rng.below(s.n_actions as u32) as usize;
                *a = if row[k] {
                    k
                } else {
                    row.iter().position(|&b| b).unwrap_or(0)
                };
            }
            // One parallel pass: step, auto-reset, flat obs and next masks.
            venv.step_observe(
                &actions,
                &mut rewards,
                &mut status,
                Some(&mut obs),
                Some(&mut avail),
            )
            .expect("step");
            if entity {
                venv.entity_obs(&mut rows, &mut allow).expect("entity");
            }
            black_box((&obs, &rows));
            steps += 1;
        }
        if t0.elapsed() >= budget {
            break;
        }
    }
    (steps * na as u64) as f64 / t0.elapsed().as_secs_f64()
}

/// mpe2's agent-steps/s on Spread N=3, or why it could not be measured.
fn mpe2_rate(seconds: f64) -> Result<f64, String> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/mpe2_rate.py");
    let python = match std::env::var("MPE2_PYTHON") {
        Ok(p) => p,
        Err(_) => {
            let venv = Path::new("/tmp/agtrl-mpe2-venv");
            let py = venv.join("bin/python");
            if !py.exists() {
                eprintln!("creating {} and installing mpe2 (once) ...", venv.display());
                let ok = Command::new("python3")
                    .args(["-m", "venv"])
                    .arg(venv)
                    .status()
                    .map_err(|e| format!("python3 -m venv: {e}"))?
                    .success()
                    && Command::new(&py)
                        .args(["-m", "pip", "install", "-q", "mpe2"])
                        .status()
                        .map_err(|e| format!("pip install mpe2: {e}"))?
                        .success();
                if !ok {
                    return Err("could not create the venv or pip-install mpe2".into());
                }
            }
            py.to_string_lossy().into_owned()
        }
    };
    let out = Command::new(&python)
        .arg(&script)
        .args(["--N", "3", "--seconds", &seconds.to_string()])
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "{python} {}: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let text = String::from_utf8_lossy(&out.stdout);
    text.split_whitespace()
        .find_map(|w| w.strip_prefix("agent_steps_per_s="))
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| format!("unexpected output: {text}"))
}

/// JaxMARL SMAX env steps/s on CPU for `map`, or why it was skipped.
fn jaxmarl_rate(map: &str, seconds: f64) -> Result<f64, String> {
    let python = std::env::var("JAXMARL_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/smax_rate.py");
    let probe = Command::new(&python)
        .args(["-c", "import jaxmarl"])
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !probe.status.success() {
        return Err(format!("{python} cannot import jaxmarl"));
    }
    let out = Command::new(&python)
        .arg(&script)
        .args([
            "--map",
            map,
            "--envs",
            "256",
            "--seconds",
            &seconds.to_string(),
        ])
        .env("JAX_PLATFORMS", "cpu")
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    text.split_whitespace()
        .find_map(|w| w.strip_prefix("env_steps_per_s="))
        .and_then(|v| v.parse().ok())
        .ok_or_else(|| {
            format!(
                "unexpected output: {text} {}",
                String::from_utf8_lossy(&out.stderr)
            )
        })
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let budget = Duration::from_millis(if quick { 300 } else { 1500 });
    let threads = rayon::current_num_threads();
    let mut cases: Vec<(&str, String, EnvOptions)> = vec![
        ("spread", "Spread N=3".into(), EnvOptions::default()),
        (
            "spread",
            "Spread N=30".into(),
            EnvOptions {
                n_agents: Some(30),
                ..Default::default()
            },
        ),
        ("tag", "Tag 3v1, 2 obstacles".into(), EnvOptions::default()),
    ];
    for smac in ["smac:5m_vs_6m", "smac:27m_vs_30m"] {
        match make_env(smac, &EnvOptions::default()) {
            Ok(_) => cases.push((smac, smac.to_string(), EnvOptions::default())),
            Err(e) => eprintln!("!!! skipping {smac}: {e}"),
        }
    }
    let mpe2 = mpe2_rate(if quick { 1.0 } else { 3.0 });
    let mpe2 = match mpe2 {
        Ok(r) => Some(r),
        Err(e) => {
            eprintln!("!!! mpe2 column SKIPPED: {e}");
            None
        }
    };
    println!(
        "agent-steps/s (step + flat obs; +entity = also the AGTRL entity view); VecEnv = 64 envs"
    );
    println!();
    println!(
        "| env | 1 core | VecEnv 1 thread | VecEnv {threads} threads | 1 core +entity | VecEnv {threads} threads +entity | 1 core / mpe2 |"
    );
    println!("|---|---|---|---|---|---|---|");
    for (name, label, opts) in &cases {
        let one = single(name, opts, Observe::Flat, budget);
        let vec1 = vectorised(name, opts, false, budget, 1);
        let all = vectorised(name, opts, false, budget, threads);
        let one_e = single(name, opts, Observe::FlatEntity, budget);
        let all_e = vectorised(name, opts, true, budget, threads);
        let ratio = match (mpe2, label.as_str()) {
            (Some(m), "Spread N=3") => format!("{:.0}×", one / m),
            _ => "-".into(),
        };
        println!(
            "| {label} | {:.3e} | {:.3e} | {:.3e} | {:.3e} | {:.3e} | {ratio} |",
            one, vec1, all, one_e, all_e
        );
    }
    match mpe2 {
        Some(m) => println!("| mpe2 Spread N=3 (python, 1 core) | {m:.3e} | - | - | - | - | 1× |"),
        None => println!("| mpe2 Spread N=3 | SKIPPED (see stderr) | | | | | |"),
    }
    // SMAX: env steps/s per core beside JaxMARL on CPU.
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!();
    println!(
        "SMAX env steps/s: agtrl one env on 1 core (step + masks + flat obs; +entity = the AGTRL trainer's step: step + masks + entity view + state, no flat obs); jaxmarl HeuristicEnemySMAX step (with its flat obs) jit + vmap 256 envs on all {cores} cores (per core = / {cores})"
    );
    println!();
    println!(
        "| map | agtrl 1 core | agtrl 1 core +entity | jaxmarl all cores | jaxmarl per core | agtrl / jaxmarl per core | agtrl +entity / jaxmarl per core |"
    );
    println!("|---|---|---|---|---|---|---|");
    for map in ["5m_vs_6m", "27m_vs_30m"] {
        let name = format!("smac:{map}");
        let n = make_env(&name, &EnvOptions::default())
            .expect("env")
            .spec()
            .n_agents as f64;
        let plain = single(&name, &EnvOptions::default(), Observe::Flat, budget) / n;
        let ent = single(&name, &EnvOptions::default(), Observe::Trainer, budget) / n;
        match jaxmarl_rate(map, if quick { 2.0 } else { 5.0 }) {
            Ok(j) => {
                let per_core = j / cores as f64;
                println!(
                    "| {map} | {plain:.3e} | {ent:.3e} | {j:.3e} | {per_core:.3e} | {:.1}× | {:.1}× |",
                    plain / per_core,
                    ent / per_core
                );
            }
            Err(e) => {
                eprintln!("jaxmarl column skipped: {e}");
                println!("| {map} | {plain:.3e} | {ent:.3e} | skipped | skipped | - | - |");
            }
        }
    }
}
