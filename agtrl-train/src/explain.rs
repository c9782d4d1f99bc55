//! Inside a trained AGTRL policy: every layer's attention over each agent's rows along one
//! greedy episode, for the paper's attention heatmap (Fig. 7) and communication-graph
//! (Fig. 8) figures ([`agtrl_study::figures`]); and what any trained policy does: the
//! bodies' paths in one episode, policies side by side (Fig. 9, [`trajectories`]).
//!
//! The episode is evaluation episode 0 of the shared protocol
//! ([`agtrl_env::eval::episode_seed`]`(seed, 0)`), played greedily as `agtrl eval` plays
//! it, so `agtrl explain RUN --seed S` shows the first episode `agtrl eval RUN --seed S`
//! scores.

use std::path::Path;

use agtrl_env::MultiAgentEnv;
use agtrl_study::figures::{AttentionView, RowKind};
use anyhow::{Context, bail};
use burn::tensor::Tensor;
use serde::Serialize;

use crate::data::{ObsBatch, StepReport, obs_tensors, to_vec};
use crate::inference::{EpisodeSeeds, EvalOverrides, build_envs, greedy};
use crate::run::{self, load_run_policy};

/// Which columns of a row hold its relative position and its role flags, found by the
/// environment's feature names (`dx`/`dy`, else `x`/`y`; `AG_IN`/`IS_AG` are the last two
/// columns of every entity row, see [`agtrl_core::obs`]).
#[derive(Clone, Copy, Debug)]
struct Columns {
    x: Option<usize>,
    y: Option<usize>,
    is_ag: usize,
}

fn columns(env: &dyn MultiAgentEnv, feat: usize) -> Columns {
    let names = &env.spec().feature_names;
    let find = |a: &str, b: &str| {
        names
            .iter()
            .position(|n| n == a)
            .or_else(|| names.iter().position(|n| n == b))
    };
    Columns {
        x: find("dx", "x"),
        y: find("dy", "y"),
        is_ag: feat - 1,
    }
}

/// The views of every agent at each of `steps` (episode steps, 0 = the first
/// observation) of the run's greedy evaluation episode 0 for `seed`. Steps past the
/// episode's end are left out. Only graph policies have rows to attend over: a w/o Graph
/// (MLP) run is an error.
pub fn record(run_dir: &Path, seed: u64, steps: &[usize]) -> anyhow::Result<Vec<AttentionView>> {
    let cfg = run::load_config(run_dir)?;
    if cfg.has(crate::config::Ablation::NoGraph) || cfg.algo.flat_obs() {
        bail!(
            "{}: this run's network reads the flat observation; it has no rows to attend over",
            run_dir.display()
        );
    }
    let mut envs = build_envs(&cfg, &EvalOverrides::default(), 1)
        .context("cannot build the evaluation environment")?;
    let device = crate::backend::device();
    let policy = load_run_policy(run_dir, &envs.dims, &device)?;
    let d = envs.dims;
    let cols = columns(envs.env(0).context("no environment")?, d.feat);
    envs.reset(0, EpisodeSeeds::Derived(seed).seed(0));
    let last = steps.iter().copied().max().unwrap_or(0);
    let mut obs = ObsBatch::default();
    let mut report = StepReport::default();
    let mut out = Vec::new();
    for t in 0..=last {
        envs.observe(&mut obs)?;
        let b = envs.batch();
        let (o, allow) = obs_tensors(obs.rows.clone(), obs.allow.clone(), b, &d, &device);
        if steps.contains(&t) {
            let layers: Vec<Vec<f32>> = policy
                .attention(o.clone(), allow.clone())
                .into_iter()
                .map(|w: Tensor<4>| to_vec(w.mean_dim(1)))
                .collect();
            for agent in 0..b {
                out.push(view(&obs, &layers, &d, cols, agent, t));
            }
        }
        let q = to_vec(policy.forward(o, allow));
        let actions = greedy(&q, &obs.avail, b, d.actions);
        envs.step(&actions, &mut report)?;
        if envs.is_done(0) {
            break;
        }
    }
    Ok(out)
}

/// One agent's [`AttentionView`] from a step's batch and its per-layer head-mean weights
/// (`[B, 1, R, R]` each, row-major).
fn view(
    obs: &ObsBatch,
    layers: &[Vec<f32>],
    d: &crate::data::Dims,
    cols: Columns,
    agent: usize,
    step: usize,
) -> AttentionView {
    let (r, f) = (d.rows, d.feat);
    let allow = &obs.allow[agent * r * r..(agent + 1) * r * r];
    let rows = &obs.rows[agent * r * f..(agent + 1) * r * f];
    // Row 0 allows exactly the valid rows (agtrl_core::obs).
    let n = allow[..r].iter().filter(|&&a| a).count().max(1);
    let kinds = (0..n)
        .map(|j| match j {
            0 => RowKind::Me,
            _ if rows[j * f + cols.is_ag] > 0.5 => RowKind::Teammate,
            _ => RowKind::Entity,
        })
        .collect();
    let pos = (0..n)
        .map(|j| match (j, cols.x, cols.y) {
            (0, _, _) | (_, None, _) | (_, _, None) => [0.0, 0.0],
            (_, Some(x), Some(y)) => [rows[j * f + x], rows[j * f + y]],
        })
        .collect();
    let sub = |m: &[f32]| -> Vec<f32> {
        let m = &m[agent * r * r..(agent + 1) * r * r];
        (0..n)
            .flat_map(|j| (0..n).map(move |k| m[j * r + k]))
            .collect()
    };
    AttentionView {
        step,
        agent,
        kinds,
        pos,
        allow: (0..n)
            .flat_map(|j| (0..n).map(move |k| allow[j * r + k]))
            .collect(),
        weights: layers.iter().map(|m| sub(m)).collect(),
    }
}

/// What `agtrl explain` draws.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Figures {
    /// Evaluation seed (episode 0 of `agtrl eval --seed`).
    pub seed: u64,
    /// Episode steps to capture.
    pub steps: Vec<usize>,
    /// The observing agent.
    pub agent: usize,
    /// The layer drawn.
    pub layer: usize,
}

/// `agtrl explain`: `attention-agent{A}-step{T}.png` per step (Fig. 7),
/// `comm-graph-agent{A}.png` over the steps (Fig. 8) and `attention.json` (every agent,
/// every layer) into `out` (default `RUN/explain`).
pub fn figures(run_dir: &Path, fig: &Figures, out: Option<&Path>) -> anyhow::Result<()> {
    if fig.steps.is_empty() {
        bail!("--steps needs at least one step");
    }
    let cfg = run::load_config(run_dir)?;
    let views = record(run_dir, fig.seed, &fig.steps)?;
    let n_agents = views.iter().map(|v| v.agent + 1).max().unwrap_or(0);
    if fig.agent >= n_agents {
        bail!(
            "--agent {} but the environment has {n_agents} agents",
            fig.agent
        );
    }
    let layers = views.first().map_or(0, |v| v.weights.len());
    if fig.layer >= layers {
        bail!("--layer {} but the policy has {layers} layers", fig.layer);
    }
    let dir = out.map_or_else(|| run_dir.join("explain"), Path::to_path_buf);
    std::fs::create_dir_all(&dir).with_context(|| format!("{}", dir.display()))?;
    let entity =
        agtrl_env::registry::training_defaults(&cfg.env).map_or("entity", |d| d.entity_name);
    let mine: Vec<AttentionView> = views
        .iter()
        .filter(|v| v.agent == fig.agent)
        .cloned()
        .collect();
    for v in &mine {
        let path = dir.join(format!("attention-agent{}-step{}.png", v.agent, v.step));
        let title = format!(
            "{}: agent {}, step {}, layer {} (mean over heads)",
            cfg.env, v.agent, v.step, fig.layer
        );
        agtrl_study::figures::attention_heatmap(v, fig.layer, entity, &title, &path)
            .map_err(anyhow::Error::msg)?;
        println!("wrote {}", path.display());
    }
    let path = dir.join(format!("comm-graph-agent{}.png", fig.agent));
    let title = format!(
        "{}: agent {}'s graph, layer {} weights, relative positions (blue: me, green: allies, red: {entity} rows)",
        cfg.env, fig.agent, fig.layer
    );
    agtrl_study::figures::comm_graph(&mine, fig.layer, &title, &path)
        .map_err(anyhow::Error::msg)?;
    println!("wrote {}", path.display());
    let path = dir.join("attention.json");
    std::fs::write(&path, serde_json::to_vec_pretty(&views)?)
        .with_context(|| format!("{}", path.display()))?;
    println!("wrote {}", path.display());
    Ok(())
}

/// One greedy episode of a run's final model: the bodies' positions at every step.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Trajectory {
    /// The run folder.
    pub run: String,
    /// The panel label.
    pub label: String,
    /// The learner.
    pub algo: String,
    /// Mean per-agent return of the episode (as `agtrl eval` scores it).
    pub mean_return: f64,
    /// The environment's success metric for the episode (Spread: POL), if it has one.
    pub success: Option<f64>,
    /// Each controlled agent's position per step (step 0 = after the reset).
    pub agents: Vec<Vec<[f32; 2]>>,
    /// Every other body's positions per step and its kind.
    pub others: Vec<(Vec<[f32; 2]>, String)>,
}

/// Plays evaluation episode 0 of `seed` ([`EpisodeSeeds::Derived`], as `agtrl eval --seed
/// S` plays it) greedily with the run's final model — any learner's — and records where
/// everything is at each step. Errors for an environment without a
/// [`agtrl_env::Layout`].
pub fn trajectory(run_dir: &Path, seed: u64, label: &str) -> anyhow::Result<Trajectory> {
    let cfg = run::load_config(run_dir)?;
    let mut envs = build_envs(&cfg, &EvalOverrides::default(), 1)
        .context("cannot build the evaluation environment")?;
    let device = crate::backend::device();
    let mut actor = run::load_run_actor(run_dir, &envs.dims, &device)?;
    let d = envs.dims;
    envs.reset(0, EpisodeSeeds::Derived(seed).seed(0));
    let layout = |envs: &crate::data::EnvBatch| -> anyhow::Result<agtrl_env::Layout> {
        envs.env(0)
            .context("no environment")?
            .layout()
            .with_context(|| format!("{} does not expose positions to draw", cfg.env))
    };
    let mut frames = vec![layout(&envs)?];
    let mut obs = ObsBatch::default();
    let mut report = StepReport::default();
    while !envs.is_done(0) {
        envs.observe(&mut obs)?;
        let q = actor.q_values(&obs, &d, &device);
        let actions = greedy(&q, &obs.avail, envs.batch(), d.actions);
        envs.step(&actions, &mut report)?;
        frames.push(layout(&envs)?);
    }
    let m = envs.env(0).context("no environment")?.episode_metrics();
    let first = &frames[0];
    Ok(Trajectory {
        run: run_dir.display().to_string(),
        label: label.to_string(),
        algo: cfg.algo.to_string(),
        mean_return: m.mean_agent_return(),
        success: m.success(),
        agents: (0..first.agents.len())
            .map(|i| frames.iter().map(|f| f.agents[i]).collect())
            .collect(),
        others: (0..first.others.len())
            .map(|i| {
                (
                    frames.iter().map(|f| f.others[i].0).collect(),
                    first.others[i].1.to_string(),
                )
            })
            .collect(),
    })
}

/// `agtrl trajectories`: one panel per run (`labels[k]`, default the run's algo), every
/// run on the same episode; writes `out` (PNG) and the positions beside it (`out` with
/// the extension `json`).
pub fn trajectories(
    runs: &[std::path::PathBuf],
    labels: &[String],
    seed: u64,
    out: &Path,
) -> anyhow::Result<()> {
    if runs.is_empty() {
        bail!("--run needs at least one run folder");
    }
    if !labels.is_empty() && labels.len() != runs.len() {
        bail!(
            "{} --label for {} --run: give one per run or none",
            labels.len(),
            runs.len()
        );
    }
    let mut env = None;
    let mut all = Vec::new();
    for (k, r) in runs.iter().enumerate() {
        let cfg = run::load_config(r)?;
        match &env {
            None => env = Some(cfg.env.clone()),
            Some(e) if *e != cfg.env => bail!(
                "{} plays {} but the first run plays {e}: one episode needs one environment",
                r.display(),
                cfg.env
            ),
            Some(_) => {}
        }
        let label = labels
            .get(k)
            .cloned()
            .unwrap_or_else(|| cfg.algo.to_string());
        all.push(trajectory(r, seed, &label)?);
    }
    let panels: Vec<agtrl_study::figures::TrajectoryPanel> = all
        .iter()
        .map(|t| agtrl_study::figures::TrajectoryPanel {
            title: match t.success {
                Some(s) => format!("{}: return {:.2}, success {:.2}", t.label, t.mean_return, s),
                None => format!("{}: return {:.2}", t.label, t.mean_return),
            },
            agents: t.agents.clone(),
            others: t.others.clone(),
        })
        .collect();
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("{}", dir.display()))?;
    }
    let title = format!(
        "{}: evaluation episode 0 of seed {seed}",
        env.unwrap_or_default()
    );
    agtrl_study::figures::trajectories(&panels, &title, out).map_err(anyhow::Error::msg)?;
    let json = out.with_extension("json");
    std::fs::write(&json, serde_json::to_string_pretty(&all)? + "\n")
        .with_context(|| format!("{}", json.display()))?;
    println!("wrote {} and {}", out.display(), json.display());
    Ok(())
}
