//! `agtrl cost`: what one learner costs on one environment, measured (the paper's Table 6).
//!
//! * **Training**: `agtrl train` runs as a child process for `steps` environment steps with
//!   `RAYON_NUM_THREADS=1` (one core); its wall time, and its CPU time (user + system) and
//!   peak resident set size as the kernel reports them for that process when it is reaped
//!   (`wait4`, Unix), so the numbers include everything the run does: acting, learning,
//!   checkpoints, the final model.
//! * **Inference**: the run's final model, loaded as `agtrl eval` loads it (any learner),
//!   times greedy Q values for one environment step of the whole team (a batch of `N`
//!   agents' observations, on this process's burn device) over `iters` steps of recorded
//!   observations; reported per step and per agent.
//! * **Size**: parameters and FLOPs per forward counted from the layer shapes
//!   ([`crate::vd::cost`], as `agtrl train --dry-run` prints them).
//!
//! Timings depend on the machine and on what else runs: the report names the CPU, and a
//! fair table measures every method in one invocation on an otherwise idle machine.

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, bail};
use serde::Serialize;

use crate::config::{Algo, TrainConfig};
use crate::data::{ObsBatch, StepReport};
use crate::inference::{EpisodeSeeds, EvalOverrides, build_envs, greedy};
use crate::run;

/// One learner's measured cost on one environment.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct CostRow {
    /// Environment (`agtrl train --env`).
    pub env: String,
    /// Learner.
    pub algo: String,
    /// Environment steps trained.
    pub steps: u64,
    /// Training wall time, seconds.
    pub train_wall_s: f64,
    /// Training CPU time (user + system), seconds.
    pub train_cpu_s: f64,
    /// Training wall time scaled to one million environment steps, seconds.
    pub wall_s_per_million: f64,
    /// Environment steps per CPU second.
    pub env_steps_per_cpu_s: f64,
    /// Peak resident set size of the training process, MiB.
    pub peak_rss_mib: f64,
    /// Inference: microseconds per environment step for the whole team (batch = agents).
    pub infer_us_per_step: f64,
    /// Inference: `infer_us_per_step` / agents.
    pub infer_us_per_agent: f64,
    /// Agents (the inference batch).
    pub agents: usize,
    /// Parameters of one agent's network.
    pub agent_params: usize,
    /// FLOPs of one agent's forward.
    pub agent_flops: usize,
    /// Parameters of the training-only centralised part (mixer or critic).
    pub central_params: usize,
    /// FLOPs of one centralised forward.
    pub central_flops: usize,
}

/// What the kernel reports of a child when it is reaped.
struct ChildUsage {
    wall_s: f64,
    cpu_s: f64,
    max_rss_kib: u64,
}

/// Runs the child to its end and reaps it with `wait4`, which returns the child's own
/// resource usage: CPU time (user + system, µs resolution) and peak resident set size,
/// both exact for that one process (no polling, no clock-tick rounding).
#[cfg(unix)]
#[allow(unsafe_code)]
fn run_child(cmd: &mut std::process::Command) -> anyhow::Result<ChildUsage> {
    let t0 = Instant::now();
    let child = cmd.spawn().context("cannot start agtrl train")?;
    let pid = libc::pid_t::try_from(child.id()).context("child pid out of range")?;
    let mut status: libc::c_int = 0;
    // SAFETY: an all-zero `rusage` is a valid value of that plain C struct.
    let mut usage: libc::rusage = unsafe { std::mem::zeroed() };
    let reaped = loop {
        // SAFETY: `pid` is our own unreaped child (std's `Child` never waits on drop), and
        // both pointers are to live, writable locals of the types `wait4` expects.
        let r = unsafe { libc::wait4(pid, &mut status, 0, &mut usage) };
        if r == -1 && std::io::Error::last_os_error().kind() == std::io::ErrorKind::Interrupted {
            continue;
        }
        break r;
    };
    let wall_s = t0.elapsed().as_secs_f64();
    if reaped != pid {
        bail!(
            "cannot wait for agtrl train: {}",
            std::io::Error::last_os_error()
        );
    }
    if !libc::WIFEXITED(status) || libc::WEXITSTATUS(status) != 0 {
        bail!("agtrl train failed (wait status {status:#x})");
    }
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    // `ru_maxrss` is KiB on Linux and the BSDs, bytes on macOS.
    let max_rss_kib = u64::try_from(usage.ru_maxrss).unwrap_or(0);
    #[cfg(target_os = "macos")]
    let max_rss_kib = max_rss_kib / 1024;
    Ok(ChildUsage {
        wall_s,
        cpu_s: secs(usage.ru_utime) + secs(usage.ru_stime),
        max_rss_kib,
    })
}

#[cfg(not(unix))]
fn run_child(_cmd: &mut std::process::Command) -> anyhow::Result<ChildUsage> {
    bail!("agtrl cost reads the training process's resource usage with wait4 (Unix only)")
}

/// Trains `algo` on `env` for `steps` steps in a child `agtrl train` (one core) into
/// `out`, then times the final model's inference over `iters` steps and counts its size.
/// `train_args` are further `agtrl train` flags. `out` must not hold a run.
pub fn measure(
    env: &str,
    algo: Algo,
    steps: u64,
    train_args: &[String],
    iters: usize,
    out: &Path,
) -> anyhow::Result<CostRow> {
    if steps == 0 || iters == 0 {
        bail!("--steps and --iters must be > 0");
    }
    if out.join(crate::run::files::CONFIG).exists() {
        bail!(
            "{} already holds a run: agtrl cost measures a fresh one (choose another --out)",
            out.display()
        );
    }
    let exe = std::env::current_exe().context("cannot find the agtrl binary")?;
    let mut cmd = std::process::Command::new(exe);
    cmd.args(["train", "--env", env, "--algo", algo.name(), "--steps"])
        .arg(steps.to_string())
        .args(["--seed", "42", "--quiet", "--eval-episodes", "0", "--out"])
        .arg(out)
        .args(train_args)
        .env("RAYON_NUM_THREADS", "1")
        .stdout(std::process::Stdio::null());
    let usage = run_child(&mut cmd)?;
    let cfg = run::load_config(out)?;
    let (us_step, agents) = time_inference(out, &cfg, iters)?;
    let size = crate::vd::dry_run(&cfg)?
        .into_iter()
        .find(|c| c.algo == algo)
        .with_context(|| format!("no size count for {algo}"))?;
    Ok(CostRow {
        env: env.to_string(),
        algo: algo.name().to_string(),
        steps,
        train_wall_s: usage.wall_s,
        train_cpu_s: usage.cpu_s,
        wall_s_per_million: usage.wall_s * 1e6 / steps as f64,
        env_steps_per_cpu_s: steps as f64 / usage.cpu_s.max(1e-9),
        peak_rss_mib: usage.max_rss_kib as f64 / 1024.0,
        infer_us_per_step: us_step,
        infer_us_per_agent: us_step / agents.max(1) as f64,
        agents,
        agent_params: size.agent_params,
        agent_flops: size.agent_flops,
        central_params: size.central_params,
        central_flops: size.central_flops,
    })
}

/// Microseconds per greedy team step of the run's final model (observations recorded from
/// greedy episodes first, so only the network is timed), and the team size.
fn time_inference(dir: &Path, cfg: &TrainConfig, iters: usize) -> anyhow::Result<(f64, usize)> {
    let mut envs = build_envs(cfg, &EvalOverrides::default(), 1)?;
    let device = crate::backend::device();
    let mut actor = run::load_run_actor(dir, &envs.dims, &device)?;
    let d = envs.dims;
    let mut recorded = Vec::with_capacity(iters);
    let mut obs = ObsBatch::default();
    let mut report = StepReport::default();
    let mut episode = 0u64;
    envs.reset(0, EpisodeSeeds::Derived(1).seed(episode));
    while recorded.len() < iters {
        envs.observe(&mut obs)?;
        let q = actor.q_values(&obs, &d, &device);
        envs.step(
            &greedy(&q, &obs.avail, envs.batch(), d.actions),
            &mut report,
        )?;
        recorded.push(obs.clone());
        if envs.is_done(0) {
            episode += 1;
            envs.reset(0, EpisodeSeeds::Derived(1).seed(episode));
            actor.reset_copy(0, d.agents);
        }
    }
    // Warm up (allocator, caches), then time.
    for o in recorded.iter().take(iters.min(50)) {
        std::hint::black_box(actor.q_values(o, &d, &device));
    }
    let t0 = Instant::now();
    for o in &recorded {
        std::hint::black_box(actor.q_values(o, &d, &device));
    }
    Ok((t0.elapsed().as_secs_f64() * 1e6 / iters as f64, d.agents))
}

/// `agtrl cost`: measures each of `algos` on `env` (one after the other, runs in
/// `dir/<algo>`), prints a table and writes the rows as JSON to `json` if given.
pub fn cli(
    env: &str,
    algos: &[Algo],
    steps: u64,
    iters: usize,
    dir: &Path,
    json: Option<&PathBuf>,
) -> anyhow::Result<()> {
    if algos.is_empty() {
        bail!("--algo needs at least one learner");
    }
    let mut rows = Vec::new();
    println!(
        "{:<11} {:>9} {:>10} {:>12} {:>11} {:>9} {:>11} {:>11} {:>12} {:>12}",
        "algo",
        "steps",
        "wall s",
        "s / 1M steps",
        "steps/CPU s",
        "peak MiB",
        "µs / step",
        "µs / agent",
        "agent params",
        "agent FLOPs"
    );
    for &a in algos {
        let row = measure(env, a, steps, &[], iters, &dir.join(a.name()))
            .with_context(|| format!("{env} {a}"))?;
        println!(
            "{:<11} {:>9} {:>10.1} {:>12.0} {:>11.0} {:>9.1} {:>11.1} {:>11.1} {:>12} {:>12}",
            row.algo,
            row.steps,
            row.train_wall_s,
            row.wall_s_per_million,
            row.env_steps_per_cpu_s,
            row.peak_rss_mib,
            row.infer_us_per_step,
            row.infer_us_per_agent,
            row.agent_params,
            row.agent_flops
        );
        rows.push(row);
    }
    if let Some(p) = json {
        std::fs::write(p, serde_json::to_string_pretty(&rows)? + "\n")
            .with_context(|| format!("{}", p.display()))?;
    }
    Ok(())
}
