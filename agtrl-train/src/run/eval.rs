//! `agtrl eval`: a run folder's final model, greedy, on the run's environment (with
//! evaluation-time overrides), written as `eval*.json` beside it.

use std::path::Path;

use anyhow::{Context, bail};
use serde::Serialize;

use super::files;
use crate::config::Ablation;
use crate::data::Dims;
use crate::inference::{
    Actor, EpisodeSeeds, EvalMetrics, EvalOverrides, build_envs, evaluate_actor,
};
use crate::model::Policy;
use crate::rnn::{RNN_CONFIG_KEY, RnnAgent, RnnConfig};
use crate::store::write_atomic;

#[derive(Serialize)]
struct EvalJson<'a> {
    run: String,
    overrides: &'a EvalOverrides,
    #[serde(flatten)]
    report: &'a EvalMetrics,
}

pub(super) fn write_eval(
    path: &Path,
    run: &Path,
    ov: &EvalOverrides,
    r: &EvalMetrics,
) -> anyhow::Result<()> {
    let j = EvalJson {
        run: run.display().to_string(),
        overrides: ov,
        report: r,
    };
    write_atomic(path, serde_json::to_string_pretty(&j)?.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

pub(super) fn print_report(run: &Path, ov: &EvalOverrides, r: &EvalMetrics) {
    let opt = |v: Option<String>| v.unwrap_or_else(|| "-".into());
    println!("{:<28} {}", "run", run.display());
    println!(
        "{:<28} {}",
        "comm dropout",
        opt(ov.comm_dropout.map(|v| v.to_string()))
    );
    println!(
        "{:<28} {}",
        "drop edges",
        opt(ov.drop_edges.map(|v| v.to_string()))
    );
    println!("{:<28} {}", "agents", opt(ov.agents.map(|v| v.to_string())));
    println!("{:<28} {}", "fov", opt(ov.fov.map(|v| v.to_string())));
    if let Some(h) = ov.handicap {
        println!("{:<28} {h} (not the real task)", "handicap");
    }
    println!("{:<28} {}", "episodes", r.episodes);
    println!(
        "{:<28} {:.3} ± {:.3}",
        "mean per-agent return", r.mean_return, r.std_return
    );
    println!("{:<28} {:.3}", r.success_name, r.success);
    if let Some(c) = r.collisions_per_episode {
        println!("{:<28} {:.3}", "collisions / episode", c);
    }
    if let Some(c) = r.captures_per_episode {
        println!("{:<28} {:.3}", "captures / episode", c);
    }
}

/// A run's final model as an evaluation actor: the AGTRL network, the recurrent agent of
/// `--algo qmix` / `vdn` / `qplex` (its model file carries [`RNN_CONFIG_KEY`]), or the
/// entity agent of `--algo transfqmix` / `updet` ([`crate::transf::ENTITY_CONFIG_KEY`]).
pub fn load_run_actor(
    run_dir: &Path,
    dims: &Dims,
    device: &burn::tensor::Device,
) -> anyhow::Result<Actor> {
    let model_path = run_dir.join(files::MODEL);
    let (tensors, meta) = crate::store::load_tensors(&model_path)?;
    if let Some(json) = meta.get(crate::transf::ENTITY_CONFIG_KEY) {
        let ecfg: crate::transf::EntityConfig = serde_json::from_str(json).with_context(|| {
            format!(
                "{}: {}",
                model_path.display(),
                crate::transf::ENTITY_CONFIG_KEY
            )
        })?;
        if ecfg.feat != dims.feat || ecfg.n_actions != dims.actions {
            bail!(
                "{}: the entity agent reads rows of {} features and has {} actions, but the environment with these settings gives {} and {}",
                model_path.display(),
                ecfg.feat,
                ecfg.n_actions,
                dims.feat,
                dims.actions
            );
        }
        let agent = crate::transf::EntityAgent::from_tensors(&ecfg, &tensors, 1, device)
            .with_context(|| format!("{}", model_path.display()))?;
        return Ok(Actor::entity(agent));
    }
    let Some(json) = meta.get(RNN_CONFIG_KEY) else {
        return Ok(Actor::Policy(Box::new(load_run_policy(
            run_dir, dims, device,
        )?)));
    };
    let rcfg: RnnConfig = serde_json::from_str(json)
        .with_context(|| format!("{}: {}", model_path.display(), RNN_CONFIG_KEY))?;
    if rcfg.obs_dim != dims.rows * dims.feat || rcfg.agents != dims.agents {
        bail!(
            "{}: the recurrent agent reads {} observation values for {} agents, but the environment with these settings gives {} for {} (its input size is fixed)",
            model_path.display(),
            rcfg.obs_dim,
            rcfg.agents,
            dims.rows * dims.feat,
            dims.agents
        );
    }
    let agent = RnnAgent::from_tensors(&rcfg, &tensors, 1, device)
        .with_context(|| format!("{}", model_path.display()))?;
    Ok(Actor::rnn(agent, rcfg))
}

/// `agtrl eval`. With `first_seed`, episode k is reset with seed `first_seed + k` (the
/// reference protocol of agtrl-env's `smac::evaluate`) instead of a seed derived from `seed`.
pub fn eval(
    run_dir: &Path,
    episodes: usize,
    ov: &EvalOverrides,
    seed: u64,
    first_seed: Option<u64>,
    json: Option<&Path>,
) -> anyhow::Result<()> {
    if episodes == 0 {
        bail!("--episodes must be > 0");
    }
    if let Some(p) = ov.comm_dropout
        && !(0.0..=1.0).contains(&p)
    {
        bail!("--comm-dropout must be in [0, 1], got {p}");
    }
    let cfg = super::load_config(run_dir)?;
    if cfg.has(Ablation::NoGraph) && (ov.comm_dropout.is_some() || ov.drop_edges.is_some()) {
        bail!(
            "{}: --comm-dropout and --drop-edges cannot apply to a w/o Graph run: its MLP reads the flat observation, which has no communication graph",
            run_dir.display()
        );
    }
    let mut envs = build_envs(&cfg, ov, episodes.min(25))
        .context("cannot build the evaluation environment")?;
    let device = crate::backend::device();
    let mut actor = load_run_actor(run_dir, &envs.dims, &device)?;
    let seeds = match first_seed {
        Some(s) => EpisodeSeeds::Consecutive(s),
        None => EpisodeSeeds::Derived(seed),
    };
    let report = evaluate_actor(&mut actor, &mut envs, episodes, seeds, &device)?;
    print_report(run_dir, ov, &report);
    let path = match json {
        Some(p) => p.to_path_buf(),
        None => {
            let mut name = eval_name(ov, episodes, seed);
            if let Some(s) = first_seed {
                name = name.replacen(&format!("-s{seed}"), &format!("-seeds{s}"), 1);
            }
            run_dir.join(name)
        }
    };
    write_eval(&path, run_dir, ov, &report)
}

fn eval_name(ov: &EvalOverrides, episodes: usize, seed: u64) -> String {
    let mut s = format!("eval-ep{episodes}-s{seed}");
    if let Some(v) = ov.comm_dropout {
        s.push_str(&format!("-dropout{v}"));
    }
    if let Some(v) = ov.drop_edges {
        s.push_str(&format!("-drop{v}"));
    }
    if let Some(v) = ov.agents {
        s.push_str(&format!("-agents{v}"));
    }
    if let Some(v) = ov.fov {
        s.push_str(&format!("-fov{v}"));
    }
    if let Some(v) = ov.handicap {
        s.push_str(&format!("-handicap{v}"));
    }
    s.push_str(".json");
    s
}

/// A run folder's final model on `device`, checked against the evaluation environment's
/// rows and features (`dims`): a mismatch is an error naming both.
pub fn load_run_policy(
    run_dir: &Path,
    dims: &Dims,
    device: &burn::tensor::Device,
) -> anyhow::Result<Policy> {
    let model_path = run_dir.join(files::MODEL);
    let (pcfg, tensors) = crate::store::load_policy(&model_path, dims.rows)?;
    if pcfg.feat_dim != dims.feat {
        bail!(
            "{}: the policy reads {} features per row, but the environment with these settings gives {}",
            model_path.display(),
            pcfg.feat_dim,
            dims.feat
        );
    }
    Policy::from_tensors(&pcfg, &tensors, device)
        .with_context(|| format!("{}", model_path.display()))
}
