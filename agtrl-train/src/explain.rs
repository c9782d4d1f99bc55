//! Inside a trained AGTRL policy: every layer's attention over each agent's rows along one
//! greedy episode, for the paper's attention heatmap (Fig. 7) and communication-graph
//! (Fig. 8) figures ([`agtrl_study::figures`]).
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

use crate::data::{ObsBatch, StepReport, obs_tensors, to_vec};
use crate::inference::{EpisodeSeeds, EvalOverrides, build_envs};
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
        let actions: Vec<usize> = (0..b)
            .map(|i| {
                let (qs, av) = (
                    &q[i * d.actions..(i + 1) * d.actions],
                    &obs.avail[i * d.actions..(i + 1) * d.actions],
                );
                (0..d.actions)
                    .filter(|&k| av[k])
                    .fold(None, |best: Option<usize>, k| match best {
                        Some(j) if qs[j] >= qs[k] => Some(j),
                        _ => Some(k),
                    })
                    .unwrap_or(0)
            })
            .collect();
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
