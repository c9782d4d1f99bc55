//! The `agtrl` commands as library functions (the binary only parses flags).

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;

use crate::config::TrainConfig;
use crate::inference::{
    Actor, EpisodeSeeds, EvalMetrics, EvalOverrides, build_envs, evaluate_actor, load_run_policy,
};
use crate::model::Policy;
use crate::run::{self, files};
use crate::store::write_atomic;
use crate::training::{Learner, Ppo};

fn check_config(cfg: &TrainConfig) -> anyhow::Result<()> {
    if cfg.steps == 0 {
        bail!("--steps must be > 0");
    }
    if cfg.has(crate::config::Ablation::NoGraph) && cfg.view.dropout > 0.0 {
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

/// `agtrl train`.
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
    if cfg.algo.is_vd() {
        return crate::vd::cli_train(cfg, out, resume, progress, max_updates, time_limit_min);
    }
    check_config(cfg)?;
    let envs = build_envs(cfg, &EvalOverrides::default(), cfg.ppo.n_envs)
        .context("cannot build the environment")?;
    let d = envs.dims;
    let policy_cfg = cfg.policy(d.feat, d.rows, d.actions);
    policy_cfg.validate().map_err(anyhow::Error::msg)?;
    let ckpt = run::prepare(out, cfg, resume)?;
    let (mut learner, wall0) = match ckpt {
        Some(ck) => {
            let l = Ppo::resume(cfg.ppo.clone(), policy_cfg, envs, cfg.seed, cfg.steps, &ck)
                .map_err(|e| {
                    anyhow::anyhow!(
                        "{}: unusable checkpoint: {e}; the run folder was left as it is",
                        out.join(files::CHECKPOINT).display()
                    )
                })?;
            let wall = run::truncate_metrics(out, l.state().updates)?;
            // `--steps` may extend a resumed run; record the new target.
            write_atomic(
                &out.join(files::CONFIG),
                serde_json::to_string_pretty(cfg)?.as_bytes(),
            )?;
            (l, wall)
        }
        None => {
            if resume {
                run::truncate_metrics(out, 0)?;
            }
            let mut ppo = Ppo::new(cfg.ppo.clone(), policy_cfg, envs, cfg.seed, cfg.steps)?;
            if let Some(bc) = &cfg.warm_start {
                let r = crate::bc::warm_start(&mut ppo, cfg, bc)?;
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
            (ppo, 0.0)
        }
    };
    let mut last = (f64::NAN, f64::NAN);
    let message = move |s: &crate::training::UpdateStats| {
        if s.mean_return.is_finite() {
            last = (s.mean_return, s.success);
        }
        format!(
            "return {:.2} success {:.2} entropy {:.3}",
            last.0, last.1, s.entropy
        )
    };
    let limits = Limits {
        progress,
        max_updates,
        time_limit_min,
    };
    drive(out, cfg, &mut learner, wall0, limits, message, |l: &Ppo| {
        Actor::Policy(Box::new(l.policy()))
    })
}

/// How long `train` runs in this invocation and whether it shows a progress bar.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Limits {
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
pub(crate) fn drive<L: Learner>(
    out: &Path,
    cfg: &TrainConfig,
    learner: &mut L,
    wall0: f64,
    limits: Limits,
    mut message: impl FnMut(&crate::training::UpdateStats) -> String,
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
    let mut on_update = |s: &crate::training::UpdateStats, _wall: f64| {
        bar.set_position(s.env_steps);
        bar.set_message(message(s));
    };
    let finished = run::train_loop_limited(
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
        print_report(out, &EvalOverrides::default(), &report);
        write_eval(
            &out.join(files::EVAL),
            out,
            &EvalOverrides::default(),
            &report,
        )?;
    }
    println!("run folder: {}", out.display());
    Ok(())
}

#[derive(Serialize)]
struct EvalJson<'a> {
    run: String,
    overrides: &'a EvalOverrides,
    #[serde(flatten)]
    report: &'a EvalMetrics,
}

fn write_eval(path: &Path, run: &Path, ov: &EvalOverrides, r: &EvalMetrics) -> anyhow::Result<()> {
    let j = EvalJson {
        run: run.display().to_string(),
        overrides: ov,
        report: r,
    };
    write_atomic(path, serde_json::to_string_pretty(&j)?.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn print_report(run: &Path, ov: &EvalOverrides, r: &EvalMetrics) {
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
/// `--algo qmix` / `vdn` / `qplex` (its model file carries [`crate::vd::RNN_CONFIG_KEY`]),
/// or the entity agent of `--algo transfqmix` / `updet` ([`crate::vd::ENTITY_CONFIG_KEY`]).
pub(crate) fn load_run_actor(
    run_dir: &Path,
    dims: &crate::data::Dims,
    device: &burn::tensor::Device,
) -> anyhow::Result<Actor> {
    let model_path = run_dir.join(files::MODEL);
    let (tensors, meta) = crate::store::load_tensors(&model_path)?;
    if let Some(json) = meta.get(crate::vd::ENTITY_CONFIG_KEY) {
        let ecfg: crate::vd::EntityConfig = serde_json::from_str(json).with_context(|| {
            format!("{}: {}", model_path.display(), crate::vd::ENTITY_CONFIG_KEY)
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
        let agent = crate::vd::EntityAgent::from_tensors(&ecfg, &tensors, 1, device)
            .with_context(|| format!("{}", model_path.display()))?;
        return Ok(Actor::entity(agent));
    }
    let Some(json) = meta.get(crate::vd::RNN_CONFIG_KEY) else {
        return Ok(Actor::Policy(Box::new(load_run_policy(
            run_dir, dims, device,
        )?)));
    };
    let rcfg: crate::vd::RnnConfig = serde_json::from_str(json)
        .with_context(|| format!("{}: {}", model_path.display(), crate::vd::RNN_CONFIG_KEY))?;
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
    let agent = crate::vd::RnnAgent::from_tensors(&rcfg, &tensors, 1, device)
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
    let cfg = run::load_config(run_dir)?;
    if cfg.has(crate::config::Ablation::NoGraph)
        && (ov.comm_dropout.is_some() || ov.drop_edges.is_some())
    {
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

/// `agtrl plot`.
pub fn plot(run_dir: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let rows = run::read_metrics(run_dir)?;
    if rows.is_empty() {
        bail!(
            "{}: no metrics rows to plot",
            run_dir.join(files::METRICS).display()
        );
    }
    let out: PathBuf = out
        .map(Path::to_path_buf)
        .unwrap_or_else(|| run_dir.join(files::CURVES));
    crate::plot::curves_to(&rows, &out, &run_dir.display().to_string())
        .map_err(anyhow::Error::msg)?;
    println!("wrote {}", out.display());
    Ok(())
}

/// `agtrl replay-trace`: replays every file (folders expand to their `*.json`), mpe2 or
/// SMAX by the file's header, prints the errors per field and file, fails when any file
/// is malformed or deviates beyond its tolerances.
pub fn replay_trace(paths: &[PathBuf]) -> anyhow::Result<()> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let v = agtrl_env::trace::json_files_in(p)?;
            if v.is_empty() {
                bail!("no .json traces in {}", p.display());
            }
            files.extend(v);
        } else {
            files.push(p.clone());
        }
    }
    let mut failed = Vec::new();
    for f in &files {
        match agtrl_env::trace::replay_file(f).and_then(|r| {
            println!("{r}");
            r.check()
        }) {
            Ok(()) => {}
            Err(e) => {
                eprintln!("error: {e}");
                failed.push(f.display().to_string());
            }
        }
    }
    println!("{} trace(s), {} failed", files.len(), failed.len());
    if !failed.is_empty() {
        bail!("{} trace(s) failed: {}", failed.len(), failed.join(", "));
    }
    Ok(())
}

/// `agtrl bench-backend`: times the selected backend on a Spread-sized policy (R = 6 rows,
/// D = 7 features, paper sizes): forward at batch 1 and 48 (no autodiff), and a full PPO-style
/// training step (forward + backward + Adam) on a minibatch of `mb` samples. Prints one
/// JSON line.
pub fn bench_backend(iters: usize, mb: usize) -> anyhow::Result<()> {
    // CPU time of this thread (ns, Linux schedstat): robust to other load on shared cores.
    fn cpu_ns() -> f64 {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| {
                s.split_whitespace()
                    .next()
                    .and_then(|x| x.parse::<f64>().ok())
            })
            .unwrap_or(f64::NAN)
    }
    use crate::data::{mat_tensor, to_vec};
    use crate::model::{ActorCritic, Critic, SplitMix, critic_names, init_tensors, param_names};
    use burn::module::Module;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Bool, Tensor, TensorData};
    use std::time::Instant;
    let (r, d, a, c) = (6usize, 7usize, 5usize, 22usize);
    let pcfg = crate::model::PolicyConfig::paper(d, r, a);
    let mut rng = SplitMix::new(1);
    let mut tensors = init_tensors(&param_names(&pcfg), &mut rng, 1.0);
    tensors.extend(init_tensors(&critic_names(c, 64, 2), &mut rng, 1.0));
    let inputs = |b: usize, rng: &mut SplitMix, dev: &burn::tensor::Device| {
        let obs: Vec<f32> = (0..b * r * d).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
        let allow: Vec<bool> = (0..b * r * r)
            .map(|i| (i % (r + 1) == 0) || rng.next_f32() < 0.6)
            .collect();
        (
            Tensor::<3>::from_data(TensorData::new(obs, [b, r, d]), dev),
            Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, r, r]), dev),
        )
    };
    let dev = crate::backend::device();
    let policy = Policy::from_tensors(&pcfg, &tensors, &dev)?;
    let mut fwd = |b: usize| -> (f64, f64) {
        let (o, al) = inputs(b, &mut rng, &dev);
        let _ = to_vec(policy.forward(o.clone(), al.clone()));
        let (t, c) = (Instant::now(), cpu_ns());
        for _ in 0..iters {
            let _ = to_vec(policy.forward(o.clone(), al.clone()));
        }
        (
            t.elapsed().as_secs_f64() / iters as f64,
            (cpu_ns() - c) * 1e-9 / iters as f64,
        )
    };
    let f1 = fwd(1);
    let f48 = fwd(48);
    let adev = dev.clone().autodiff();
    let mut model = ActorCritic {
        policy: Policy::from_tensors(&pcfg, &tensors, &adev)?,
        critic: Critic::from_tensors(c, 64, 2, &tensors, 1000, &adev)?,
    };
    let mut optim = AdamConfig::new().init();
    let steps = (iters / 50).max(5);
    let mut rng = SplitMix::new(2);
    let mut step = |model: ActorCritic, optim: &mut burn::optim::ModuleOptimizer| -> ActorCritic {
        let (o, al) = inputs(mb, &mut rng, &adev);
        let crit = mat_tensor((0..mb * c).map(|_| rng.next_f32()).collect(), mb, c, &adev);
        let q = model.policy.forward(o, al);
        let loss = burn::tensor::activation::log_softmax(q, 1).mean()
            + model.critic.forward(crit).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        optim.step(1e-4, model, grads)
    };
    model = step(model, &mut optim);
    let (t, c) = (Instant::now(), cpu_ns());
    for _ in 0..steps {
        model = step(model, &mut optim);
    }
    let train = t.elapsed().as_secs_f64() / steps as f64;
    let train_cpu = (cpu_ns() - c) * 1e-9 / steps as f64;
    let _ = model.num_params();
    println!(
        "{{\"backend\": \"{}\", \"simd\": {}, \"attn_gemm\": {}, \"forward_b1_us\": {:.1}, \"forward_b1_cpu_us\": {:.1}, \"forward_b48_us\": {:.1}, \"forward_b48_cpu_us\": {:.1}, \"train_step_mb{}_ms\": {:.2}, \"train_step_cpu_ms\": {:.2}, \"train_cpu_us_per_sample\": {:.1}}}",
        crate::backend::selected(),
        cfg!(feature = "simd"),
        std::env::var("AGTRL_ATTN_MATMUL").is_ok_and(|v| v == "1"),
        f1.0 * 1e6,
        f1.1 * 1e6,
        f48.0 * 1e6,
        f48.1 * 1e6,
        mb,
        train * 1e3,
        train_cpu * 1e3,
        train_cpu * 1e6 / mb as f64
    );
    Ok(())
}
