//! `agtrl train`'s driver: start or resume the run folder, build the learner `--algo`
//! selects, run the update loop with its limits and progress bar, and evaluate the final
//! model.

use std::path::Path;

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};

use super::files;
use crate::config::{Ablation, TrainConfig};
use crate::inference::{Actor, EpisodeSeeds, EvalOverrides, build_envs, evaluate_actor};
use crate::store::write_atomic;
use crate::training::{Checkpoint, Learner, Ppo, TrainError, UpdateStats};
use crate::vd::{Vd, VdConfig};

/// `agtrl train`: trains `cfg` into the run folder `out` (`resume`: continues the run there
/// from its checkpoint). `progress` shows a progress bar; `max_updates` stops this
/// invocation after that many updates with a checkpoint; `time_limit_min` ends the run after
/// that many minutes of wall time.
pub fn train(
    cfg: &TrainConfig,
    out: &Path,
    resume: bool,
    progress: bool,
    max_updates: Option<u64>,
    time_limit_min: Option<f64>,
) -> anyhow::Result<()> {
    if let Some(bc) = &cfg.warm_start {
        bc.validate().map_err(anyhow::Error::msg)?;
        bc.check_env(&cfg.env).map_err(anyhow::Error::msg)?;
        if cfg.algo.is_vd() {
            bail!("--warm-start needs --algo ppo (got {})", cfg.algo);
        }
    }
    if let Some(h) = &cfg.handicap {
        h.validate().map_err(anyhow::Error::msg)?;
        // Refuse an environment without a handicap before anything is written.
        build_envs(cfg, &EvalOverrides::default(), 1)
            .context("cannot build the environment")?
            .set_handicap(h.start)
            .context("--handicap")?;
    }
    let limits = Limits {
        progress,
        max_updates,
        time_limit_min,
    };
    if cfg.algo.is_vd() {
        train_vd(cfg, out, resume, limits)
    } else {
        train_ppo(cfg, out, resume, limits)
    }
}

/// Prepares the run folder (fresh or `resume`) and builds the learner with `build`: from the
/// folder's checkpoint when there is one, else fresh. A resumed run's metrics are cut back
/// to its checkpoint and its `config.json` records the (possibly extended) `--steps`.
/// Returns the learner, the wall time already spent, and whether it starts fresh.
fn start_or_resume<L>(
    out: &Path,
    cfg: &TrainConfig,
    resume: bool,
    build: impl FnOnce(Option<&Checkpoint>) -> Result<L, TrainError>,
    updates: impl FnOnce(&L) -> u64,
) -> anyhow::Result<(L, f64, bool)> {
    match super::prepare(out, cfg, resume)? {
        Some(ck) => {
            let l = build(Some(&ck)).map_err(|e| {
                anyhow::anyhow!(
                    "{}: unusable checkpoint: {e}; the run folder was left as it is",
                    out.join(files::CHECKPOINT).display()
                )
            })?;
            let wall = super::truncate_metrics(out, updates(&l))?;
            // `--steps` may extend a resumed run; record the new target.
            write_atomic(
                &out.join(files::CONFIG),
                serde_json::to_string_pretty(cfg)?.as_bytes(),
            )?;
            Ok((l, wall, false))
        }
        None => {
            if resume {
                super::truncate_metrics(out, 0)?;
            }
            Ok((build(None)?, 0.0, true))
        }
    }
}

/// `agtrl train --algo ppo`, with the optional behaviour-cloning warm start of a fresh run.
fn train_ppo(cfg: &TrainConfig, out: &Path, resume: bool, limits: Limits) -> anyhow::Result<()> {
    check_config(cfg)?;
    let envs = build_envs(cfg, &EvalOverrides::default(), cfg.ppo.n_envs)
        .context("cannot build the environment")?;
    let d = envs.dims;
    let policy_cfg = cfg.policy(d.feat, d.rows, d.actions);
    policy_cfg.validate().map_err(anyhow::Error::msg)?;
    let (mut learner, wall0, fresh) = start_or_resume(
        out,
        cfg,
        resume,
        |ck| match ck {
            Some(ck) => Ppo::resume(cfg.ppo.clone(), policy_cfg, envs, cfg.seed, cfg.steps, ck),
            None => Ppo::new(cfg.ppo.clone(), policy_cfg, envs, cfg.seed, cfg.steps),
        },
        |l| l.state().updates,
    )?;
    if fresh && let Some(bc) = &cfg.warm_start {
        let r = crate::bc::warm_start(&mut learner, cfg, bc)?;
        println!(
            "warm start ({} demonstration samples, {:.0} s): held-out agreement with {} {:.3} -> {:.3}",
            r.train_samples,
            r.wall_s,
            bc.teacher,
            r.heldout_agreement_before,
            r.heldout_agreement_after
        );
        write_atomic(
            &out.join(crate::bc::REPORT_FILE),
            serde_json::to_string_pretty(&r)?.as_bytes(),
        )?;
    }
    let mut last = (f64::NAN, f64::NAN);
    let message = move |s: &UpdateStats| {
        if s.mean_return.is_finite() {
            last = (s.mean_return, s.success);
        }
        format!(
            "return {:.2} success {:.2} entropy {:.3}",
            last.0, last.1, s.entropy
        )
    };
    drive(out, cfg, &mut learner, wall0, limits, message, |l: &Ppo| {
        Actor::Policy(Box::new(l.policy()))
    })
}

/// `agtrl train --algo qmix|vdn|agtrl-vd|agtrl-qmix|qplex|transfqmix|updet`: the same run folder, progress bar,
/// metrics, checkpoints, final model and greedy evaluation as PPO's, with the
/// hyperparameters of `cfg.vd` (the agent and mixer `--algo` names win over `cfg.vd`'s).
fn train_vd(cfg: &TrainConfig, out: &Path, resume: bool, limits: Limits) -> anyhow::Result<()> {
    let mut vd = cfg.vd.clone();
    let want = VdConfig::for_algo(cfg.algo).map_err(anyhow::Error::msg)?;
    (vd.agent, vd.mixer) = (want.agent, want.mixer);
    vd.validate().map_err(anyhow::Error::msg)?;
    if vd.agent == crate::config::AgentKind::Entity && cfg.has(crate::config::Ablation::NoGraph) {
        bail!(
            "--algo {} reads entity tokens; the w/o Graph ablation (one flat row) cannot apply",
            cfg.algo
        );
    }
    if cfg.steps == 0 {
        bail!("--steps must be > 0");
    }
    let envs = build_envs(cfg, &EvalOverrides::default(), vd.n_envs)
        .context("cannot build the environment")?;
    let d = envs.dims;
    let policy_cfg = cfg.policy(d.feat, d.rows, d.actions);
    policy_cfg.validate().map_err(anyhow::Error::msg)?;
    let (mut learner, wall0, _) = start_or_resume(
        out,
        cfg,
        resume,
        |ck| {
            match ck {
                Some(ck) => Vd::resume(vd, policy_cfg, envs, cfg.seed, ck),
                None => Vd::new(vd, policy_cfg, envs, cfg.seed),
            }
            .map(|mut l| {
                l.set_total_steps(cfg.steps);
                l
            })
        },
        |l| l.state().updates,
    )?;
    let message = |s: &UpdateStats| {
        format!(
            "return {:.2} success {:.2} eps {:.3} td {:.4}",
            s.mean_return, s.success, s.entropy, s.policy_loss
        )
    };
    drive(out, cfg, &mut learner, wall0, limits, message, Vd::actor)
}

fn check_config(cfg: &TrainConfig) -> anyhow::Result<()> {
    if cfg.steps == 0 {
        bail!("--steps must be > 0");
    }
    if cfg.has(Ablation::NoGraph) && cfg.view.dropout > 0.0 {
        bail!(
            "--dropout cannot apply to --ablation no-graph: the w/o Graph MLP reads the flat observation, which has no communication graph to drop edges from"
        );
    }
    let p = &cfg.ppo;
    if p.n_envs == 0 || p.rollout_len == 0 || p.epochs == 0 || p.minibatches == 0 {
        bail!("--n-envs, --rollout-len, --epochs and --minibatches must all be > 0");
    }
    if !(p.lr.is_finite() && p.lr > 0.0) {
        bail!("--lr must be a positive finite number, got {}", p.lr);
    }
    if !(p.ent_coef.is_finite() && p.ent_coef >= 0.0) {
        bail!("--ent-coef must be finite and >= 0, got {}", p.ent_coef);
    }
    if let Some(e) = p.ent_coef_end
        && !(e.is_finite() && e >= 0.0)
    {
        bail!("--ent-coef-end must be finite and >= 0, got {e}");
    }
    for (name, v) in [("--gamma", p.gamma), ("--gae-lambda", p.lambda)] {
        if !(v.is_finite() && (0.0..=1.0).contains(&v)) {
            bail!("{name} must be in [0, 1], got {v}");
        }
    }
    if !(p.clip.is_finite() && p.clip > 0.0) {
        bail!("--clip must be a positive finite number, got {}", p.clip);
    }
    if !(p.vf_coef.is_finite() && p.vf_coef >= 0.0) {
        bail!("--vf-coef must be finite and >= 0, got {}", p.vf_coef);
    }
    if !(p.head_gain.is_finite() && p.head_gain > 0.0) {
        bail!(
            "--head-gain must be a positive finite number, got {}",
            p.head_gain
        );
    }
    Ok(())
}

/// How long `train` runs in this invocation and whether it shows a progress bar.
#[derive(Clone, Copy, Debug)]
struct Limits {
    /// Show the progress bar (steps/s, return, ETA).
    pub progress: bool,
    /// Stop this invocation after this many updates (with a checkpoint).
    pub max_updates: Option<u64>,
    /// End the run after this many minutes of wall time.
    pub time_limit_min: Option<f64>,
}

/// What `agtrl train` does once its learner (PPO or VD) is built or resumed: the progress
/// bar, the update loop with checkpoints and limits, and the final greedy evaluation
/// (`eval.json`). `message` is the progress bar's text after each update.
fn drive<L: Learner>(
    out: &Path,
    cfg: &TrainConfig,
    learner: &mut L,
    wall0: f64,
    limits: Limits,
    mut message: impl FnMut(&UpdateStats) -> String,
    actor: impl FnOnce(&L) -> Actor,
) -> anyhow::Result<()> {
    let bar = if limits.progress {
        ProgressBar::new(cfg.steps)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} steps {per_sec} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    bar.set_position(learner.env_steps());
    let mut on_update = |s: &UpdateStats, _wall: f64| {
        bar.set_position(s.env_steps);
        bar.set_message(message(s));
    };
    let finished = super::train_loop_limited(
        out,
        learner,
        cfg,
        wall0,
        limits.max_updates,
        limits.time_limit_min.map(|m| m * 60.0),
        &mut on_update,
    )?;
    bar.finish();
    if !finished {
        println!(
            "stopped after {} updates with a checkpoint in {}; continue with --resume",
            limits.max_updates.unwrap_or(0),
            out.display()
        );
        return Ok(());
    }
    if cfg.final_eval_episodes > 0 {
        let device = crate::backend::device();
        let mut actor = actor(learner);
        let mut envs = build_envs(
            cfg,
            &EvalOverrides::default(),
            cfg.final_eval_episodes.min(25),
        )?;
        let report = evaluate_actor(
            &mut actor,
            &mut envs,
            cfg.final_eval_episodes,
            EpisodeSeeds::Derived(1),
            &device,
        )?;
        super::eval::print_report(out, &EvalOverrides::default(), &report);
        super::eval::write_eval(
            &out.join(files::EVAL),
            out,
            &EvalOverrides::default(),
            &report,
        )?;
    }
    println!("run folder: {}", out.display());
    Ok(())
}
