//! A trained MPE policy next to the scripted references on the *same* episodes: the
//! protocol of `agtrl-env`'s `scripted_scores` example ([`agtrl_env::policy::evaluate`]:
//! episode k reset with seed `seed0 + k`, the environment's default prey, every metric as
//! there), with the trained policy acting greedily (argmax Q) on its entity view.
//!
//! `agtrl compare-scripted --run DIR --episodes 1000` prints one row per policy; with
//! `--episodes 1000 --seed 0` the scripted rows are exactly the README's
//! `scripted_scores` numbers (chase-nearest 0.778 on tag).
//!
//! SMAC runs ([`compare_smac`]) play agtrl-env's win-rate protocol instead
//! (`agtrl_env::smac::evaluate`): battle k reset with `seed0 + k`, the trained policy next
//! to SMAX's heuristic playing our side and a random policy, all against SMAX's heuristic
//! enemy.

use agtrl_env::eval::EvalMetrics;
use agtrl_env::mpe::MpeEnv;
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy, evaluate};
use agtrl_env::{EnvError, MultiAgentEnv};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::config::{Ablation, TrainConfig};
use crate::data::{Dims, obs_tensors, to_vec};
use crate::inference::{EvalOverrides, view_for};
use crate::model::Policy;

/// The run's MPE environment (Spread or tag) as an [`MpeEnv`], with the run's view and
/// shaping (which changes no metric).
pub fn mpe_env(cfg: &TrainConfig) -> Result<MpeEnv, EnvError> {
    let mut env = agtrl_env::registry::make_mpe_env(
        &cfg.env,
        &crate::inference::env_options(cfg, &EvalOverrides::default()),
    )?;
    env.set_view(view_for(cfg, &EvalOverrides::default()))?;
    Ok(env)
}

/// Greedy episodes of `policy` with the [`evaluate`] protocol (episode k reset with
/// `seed0 + k`); episodes run `batch` at a time (MPE episodes all last the limit).
pub fn evaluate_policy(
    policy: &Policy,
    cfg: &TrainConfig,
    episodes: usize,
    seed0: u64,
    device: &Device,
) -> Result<EvalMetrics, EnvError> {
    let proto = mpe_env(cfg)?;
    let spec = proto.spec().clone();
    let graph = !cfg.has(Ablation::NoGraph);
    let (r, d) = if graph {
        (spec.max_rows, spec.feat_dim)
    } else {
        (1, spec.obs_dim)
    };
    let (n, na) = (spec.n_agents, spec.n_actions);
    let dims = Dims {
        rows: r,
        feat: d,
        actions: na,
        critic: 0,
        agents: n,
    };
    let batch = 50usize;
    let mut finished = Vec::with_capacity(episodes);
    let mut rows = vec![0.0f32; n * r * d];
    let mut bits = vec![0u64; n * r];
    let mut avail = vec![true; n * na];
    let mut rew = vec![0.0f32; n];
    let mut first = 0usize;
    while first < episodes {
        let k = batch.min(episodes - first);
        let mut envs: Vec<MpeEnv> = (0..k)
            .map(|j| {
                let mut e = proto.clone();
                e.reset(seed0.wrapping_add((first + j) as u64));
                e
            })
            .collect();
        while !envs[0].is_done() {
            let (mut all_rows, mut all_allow, mut all_avail) = (
                Vec::with_capacity(k * n * r * d),
                Vec::with_capacity(k * n * r * r),
                Vec::with_capacity(k * n * na),
            );
            for e in &mut envs {
                if graph {
                    e.entity_obs(&mut rows, &mut bits)?;
                    for mask in &bits {
                        all_allow.extend((0..r).map(|q| (mask >> q) & 1 == 1));
                    }
                } else {
                    e.flat_obs(&mut rows)?;
                    all_allow.extend(std::iter::repeat_n(true, n));
                }
                all_rows.extend_from_slice(&rows);
                e.avail_actions(&mut avail)?;
                all_avail.extend_from_slice(&avail);
            }
            let (o, a) = obs_tensors(all_rows, all_allow, k * n, &dims, device);
            let q = to_vec(policy.forward(o, a));
            for (j, e) in envs.iter_mut().enumerate() {
                let acts: Vec<usize> = (0..n)
                    .map(|i| {
                        let b = j * n + i;
                        let (qs, av) = (&q[b * na..(b + 1) * na], &all_avail[b * na..(b + 1) * na]);
                        let mut best = None;
                        for x in 0..na {
                            if av[x] && best.is_none_or(|y: usize| qs[x] > qs[y]) {
                                best = Some(x);
                            }
                        }
                        best.unwrap_or(0)
                    })
                    .collect();
                e.step_into(&acts, &mut rew)?;
            }
        }
        finished.extend(envs.iter().map(|e| e.episode_metrics()));
        first += k;
    }
    Ok(EvalMetrics::from_episodes(&spec, &finished))
}

/// One row of the comparison: a policy and its metrics on the comparison's episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    /// `trained` or the scripted policy's name.
    pub policy: String,
    /// What it scored (unshaped rewards).
    #[serde(flatten)]
    pub metrics: EvalMetrics,
}

impl Row {
    fn new(policy: &str, metrics: EvalMetrics) -> Self {
        Row {
            policy: policy.into(),
            metrics,
        }
    }
}

/// The comparison: the trained policy, then every scripted policy, on episodes
/// `seed0 .. seed0 + episodes`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Comparison {
    /// Environment.
    pub env: String,
    /// Episodes per row.
    pub episodes: usize,
    /// First reset seed.
    pub seed0: u64,
    /// Rows.
    pub rows: Vec<Row>,
}

/// Runs the comparison (scripted policies with policy seed 1, as `scripted_scores`).
pub fn compare(
    policy: &Policy,
    cfg: &TrainConfig,
    episodes: usize,
    seed0: u64,
    device: &Device,
) -> Result<Comparison, EnvError> {
    let mut rows = vec![Row::new(
        "trained",
        evaluate_policy(policy, cfg, episodes, seed0, device)?,
    )];
    for kind in ScriptedKind::references(&cfg.env) {
        let mut env = mpe_env(cfg)?;
        let s = evaluate(&mut env, &mut ScriptedPolicy::new(kind, 1), episodes, seed0)?;
        rows.push(Row::new(kind.name(), s));
    }
    Ok(Comparison {
        env: cfg.env.clone(),
        episodes,
        seed0,
        rows,
    })
}

impl std::fmt::Display for Comparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let o = |x: Option<f64>| x.map_or("-".to_string(), |v| format!("{v:.3}"));
        writeln!(
            f,
            "{} episodes per row, reset seeds {}..{}, greedy trained policy",
            self.episodes,
            self.seed0,
            self.seed0 + self.episodes as u64 - 1
        )?;
        let success = self
            .rows
            .first()
            .map_or("success", |r| r.metrics.success_name.as_str());
        writeln!(
            f,
            "| {} | policy | per-agent return | {success} | collisions/ep | captures/ep |",
            self.env
        )?;
        writeln!(f, "|---|---|---|---|---|---|")?;
        for r in &self.rows {
            let m = &r.metrics;
            writeln!(
                f,
                "| {} | {} | {:.2} | {:.3} | {} | {} |",
                self.env,
                r.policy,
                m.mean_return,
                m.success,
                o(m.collisions_per_episode),
                o(m.captures_per_episode)
            )?;
        }
        Ok(())
    }
}

/// One row of a SMAC comparison.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SmacRow {
    /// `trained` or the reference policy's name.
    pub policy: String,
    /// Battles won.
    pub wins: usize,
    /// Share of battles won.
    pub win_rate: f64,
    /// Mean (scaled, SMAC) episode return, shared by the team.
    pub mean_return: f64,
}

/// A SMAC run's trained policy next to the reference policies on the *same* battles:
/// battle k reset with seed `seed0 + k` (agtrl-env's `smac::evaluate` protocol), all
/// against SMAX's heuristic enemy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SmacComparison {
    /// Environment (`smac:<scenario>`).
    pub env: String,
    /// The curriculum handicap every row played at (`None`: the real map).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handicap: Option<f32>,
    /// Battles per row.
    pub episodes: usize,
    /// First reset seed.
    pub seed0: u64,
    /// Rows: trained, heuristic (SMAX's, seed 1), random (seed 7).
    pub rows: Vec<SmacRow>,
}

/// What a SMAC comparison plays: `None` keeps the real map.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct SmacSetup {
    /// A curriculum handicap level instead of the real map (diagnostics).
    pub handicap: Option<f32>,
}

/// Runs the SMAC comparison at `setup`'s handicap.
pub fn compare_smac(
    policy: &Policy,
    cfg: &TrainConfig,
    episodes: usize,
    seed0: u64,
    setup: SmacSetup,
    device: &Device,
) -> Result<SmacComparison, EnvError> {
    use agtrl_env::smac::{HeuristicPolicy, RandomPolicy, SmacPolicy, evaluate};
    let scenario = cfg
        .env
        .strip_prefix("smac:")
        .ok_or(EnvError::InvalidParam {
            name: "env",
            reason: format!("a SMAC comparison needs smac:<scenario>, not {}", cfg.env),
        })?;
    let ov = EvalOverrides {
        handicap: setup.handicap,
        ..EvalOverrides::default()
    };
    let mut envs = crate::inference::build_envs(cfg, &ov, episodes.min(25))?;
    let t = crate::inference::evaluate_seeded(
        policy,
        &mut envs,
        episodes,
        crate::inference::EpisodeSeeds::Consecutive(seed0),
        device,
    )?;
    let mut rows = vec![SmacRow {
        policy: "trained".into(),
        wins: (t.success * episodes as f64).round() as usize,
        win_rate: t.success,
        mean_return: t.mean_return,
    }];
    let refs: [(&str, Box<dyn SmacPolicy>); 2] = [
        ("heuristic", Box::new(HeuristicPolicy::new(1))),
        ("random", Box::new(RandomPolicy::new(7))),
    ];
    let mut env = agtrl_env::make_smac_env(scenario, &crate::inference::env_options(cfg, &ov))?;
    env.set_handicap(setup.handicap.unwrap_or(1.0))?;
    for (name, mut p) in refs {
        let s = evaluate(&mut env, p.as_mut(), episodes, seed0)?;
        rows.push(SmacRow {
            policy: name.into(),
            wins: s.wins,
            win_rate: s.win_rate(),
            mean_return: s.mean_return,
        });
    }
    Ok(SmacComparison {
        env: cfg.env.clone(),
        handicap: setup.handicap,
        episodes,
        seed0,
        rows,
    })
}

impl std::fmt::Display for SmacComparison {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(
            f,
            "{} battles per row, reset seeds {}..{}, SMAX heuristic enemy{}, greedy trained policy",
            self.episodes,
            self.seed0,
            self.seed0 + self.episodes as u64 - 1,
            match self.handicap {
                Some(h) => format!(
                    ", handicap {h} (enemies start with that health share; not the real map)"
                ),
                None => String::new(),
            }
        )?;
        writeln!(f, "| {} | policy | win rate | wins | return |", self.env)?;
        writeln!(f, "|---|---|---|---|---|")?;
        for r in &self.rows {
            writeln!(
                f,
                "| {} | {} | {:.3} | {}/{} | {:.2} |",
                self.env, r.policy, r.win_rate, r.wins, self.episodes, r.mean_return
            )?;
        }
        Ok(())
    }
}

/// `agtrl compare-scripted`: loads a run's final model, runs [`compare`] (SMAC:
/// [`compare_smac`]), prints the table and writes it as JSON (default
/// `RUN/compare-scripted-ep<E>-s<S>[-handicap<H>].json`).
pub fn run(
    run_dir: &std::path::Path,
    episodes: usize,
    seed0: u64,
    smac: SmacSetup,
    json: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    if episodes == 0 {
        anyhow::bail!("--episodes must be > 0");
    }
    let cfg = crate::run::load_config(run_dir)?;
    let family = agtrl_env::registry::training_defaults(&cfg.env).map(|d| d.family);
    if family.ok() == Some(agtrl_env::registry::EnvFamily::Smac) {
        return run_smac(run_dir, &cfg, episodes, seed0, smac, json);
    }
    if smac != SmacSetup::default() {
        anyhow::bail!("--handicap needs a SMAC run, not {}", cfg.env);
    }
    let env = mpe_env(&cfg).context("cannot build the evaluation environment")?;
    let rows = if cfg.has(Ablation::NoGraph) {
        1
    } else {
        env.spec().max_rows
    };
    let model_path = run_dir.join(crate::run::files::MODEL);
    let (pcfg, tensors) = crate::store::load_policy(&model_path, rows)?;
    let device = crate::backend::device();
    let policy = Policy::from_tensors(&pcfg, &tensors, &device)
        .with_context(|| format!("{}", model_path.display()))?;
    let c = compare(&policy, &cfg, episodes, seed0, &device)?;
    print!("{c}");
    let path = json
        .map(std::path::Path::to_path_buf)
        .unwrap_or_else(|| run_dir.join(format!("compare-scripted-ep{episodes}-s{seed0}.json")));
    crate::store::write_atomic(&path, serde_json::to_string_pretty(&c)?.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}

fn run_smac(
    run_dir: &std::path::Path,
    cfg: &TrainConfig,
    episodes: usize,
    seed0: u64,
    setup: SmacSetup,
    json: Option<&std::path::Path>,
) -> anyhow::Result<()> {
    use anyhow::Context;
    let envs = crate::inference::build_envs(cfg, &EvalOverrides::default(), 1)
        .context("cannot build the evaluation environment")?;
    let device = crate::backend::device();
    let policy = crate::run::load_run_policy(run_dir, &envs.dims, &device)?;
    let c = compare_smac(&policy, cfg, episodes, seed0, setup, &device)?;
    print!("{c}");
    let mut suffix = String::new();
    if let Some(h) = setup.handicap {
        suffix.push_str(&format!("-handicap{h}"));
    }
    let path = json.map(std::path::Path::to_path_buf).unwrap_or_else(|| {
        run_dir.join(format!(
            "compare-scripted-ep{episodes}-s{seed0}{suffix}.json"
        ))
    });
    crate::store::write_atomic(&path, serde_json::to_string_pretty(&c)?.as_bytes())?;
    println!("wrote {}", path.display());
    Ok(())
}
