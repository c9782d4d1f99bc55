//! `agtrl`: train, evaluate and plot AGTRL policies; replay mpe2 and SMAX traces.
//!
//! ```text
//! agtrl train --env spread --steps 200000 --seed 42 --out runs/spread-42
//! agtrl eval --run runs/spread-42 --episodes 100 --comm-dropout 0.4
//! agtrl plot --run runs/spread-42
//! agtrl explain --run runs/smac-42 --steps 2,10,20
//! agtrl summary runs/spread-42 runs/spread-123 runs/spread-456
//! agtrl replay-trace agtrl-train/agtrl-env/tests/fixtures/mpe agtrl-train/agtrl-env/tests/fixtures/smax
//! agtrl study run studies/tiny.toml --shard 0/2 && agtrl study report studies/tiny.toml
//! agtrl stats scores.json
//! ```

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

use agtrl_train::cli;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

#[derive(Parser)]
#[command(
    name = "agtrl",
    version,
    about = "Train and evaluate AGTRL multi-agent policies"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Train a policy into a run folder.
    Train(Box<TrainArgs>),
    /// Greedy evaluation of a run's final model.
    Eval(EvalArgs),
    /// MPE: the run's final model (greedy) next to the scripted policies on the same
    /// episodes (reset seeds SEED..SEED+EPISODES-1, the `scripted_scores` protocol).
    CompareScripted {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// Episodes per policy.
        #[arg(long, default_value_t = 1000)]
        episodes: usize,
        /// First reset seed (SMAC's win-rate table uses 1000).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Removed: SMAC plays SMAX's heuristic enemy only (the flag is an error).
        #[arg(long, hide = true)]
        smac_opponent: Option<String>,
        /// SMAC diagnostics: every row at this curriculum handicap (enemy start-health
        /// fraction in (0, 1]) instead of the real map.
        #[arg(long, value_name = "LEVEL")]
        handicap: Option<f32>,
        /// JSON output (default: RUN/compare-scripted-ep<E>-s<S>.json).
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// The multi-seed table: every `eval*.json` of the given run folders, grouped by
    /// experiment (env, learner, ablations) and evaluation condition, mean ± std over seeds.
    Summary {
        /// Run folders (e.g. `runs/spread-*`).
        #[arg(required = true)]
        runs: Vec<PathBuf>,
        /// Also write the rows as JSON here.
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Draw a run's learning curves (curves.png).
    Plot {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// Output PNG (default: RUN/curves.png).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Attention figures of a trained graph policy along one greedy evaluation episode:
    /// a heatmap per agent and step (Fig. 7), the communication graph at those steps
    /// (Fig. 8), and the weights as JSON.
    Explain {
        /// The run folder.
        #[arg(long)]
        run: PathBuf,
        /// Evaluation seed: the episode is `agtrl eval --seed`'s episode 0.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Episode steps to capture (comma-separated, 0 = the first observation).
        #[arg(long, value_delimiter = ',', default_value = "0,5,10")]
        steps: Vec<usize>,
        /// The observing agent.
        #[arg(long, default_value_t = 0)]
        agent: usize,
        /// The layer whose weights are drawn (0 = first).
        #[arg(long, default_value_t = 0)]
        layer: usize,
        /// Output folder (default: RUN/explain).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Time the selected burn backend (forward at batch 1 / 48, a training step).
    BenchBackend {
        /// Forward iterations.
        #[arg(long, default_value_t = 2000)]
        iters: usize,
        /// Training minibatch size.
        #[arg(long, default_value_t = 600)]
        minibatch: usize,
    },
    /// Replay mpe2 traces (checked to 1e-9) and JaxMARL SMAX traces (per step and
    /// free-running; tolerances in agtrl-env's `trace::smax`), by each file's header.
    ReplayTrace {
        /// Trace files or folders of them.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
    /// Paired statistics of per-seed scores (t-test, exact Wilcoxon, Friedman, Nemenyi,
    /// 95 % CI, IQM, probability of improvement) as JSON.
    Stats {
        /// `{"higher_is_better": true, "scores": {"METHOD": [..], ..}, "reference": "METHOD"}`.
        file: PathBuf,
    },
    /// Studies: grids of runs and evaluations described by `studies/<name>.toml`.
    #[command(subcommand)]
    Study(StudyCmd),
}

#[derive(Subcommand)]
enum StudyCmd {
    /// Every run and evaluation of the study with its state (missing, partial, done).
    Plan(StudyAt),
    /// Train or resume and evaluate what is missing.
    Run {
        #[command(flatten)]
        at: StudyAt,
        /// Only the runs with index mod N = K (0 <= K < N), e.g. a Slurm array task.
        #[arg(long, value_name = "K/N", value_parser = agtrl_study::study::parse_shard)]
        shard: Option<(usize, usize)>,
        /// Start no training chunk, run or evaluation after this many minutes.
        #[arg(long, value_name = "M")]
        time_limit_min: Option<f64>,
        /// Runs trained at the same time (worker threads).
        #[arg(long, value_name = "J", default_value_t = 1)]
        jobs: usize,
    },
    /// Tables (Markdown, CSV, JSON) and PNG figures into RESULTS/<study>/.
    Report {
        #[command(flatten)]
        at: StudyAt,
        /// Results folder.
        #[arg(long, default_value = "results")]
        results: PathBuf,
        /// Regenerate from RESULTS/<study>/summaries.json alone (no run folders needed).
        #[arg(long)]
        from_summaries: bool,
    },
}

#[derive(Args)]
struct StudyAt {
    /// The study file (e.g. studies/tiny.toml).
    study: PathBuf,
    /// Folder holding the studies' run folders (RUNS/<study>/<experiment>/seed-<s>).
    #[arg(long, default_value = "runs")]
    runs: PathBuf,
}

#[derive(Args)]
struct TrainArgs {
    /// Environment: spread, tag or smac:<scenario>.
    #[arg(long)]
    env: String,
    /// Learner: ppo, qmix, vdn, agtrl-vd, agtrl-qmix, qplex, transfqmix, updet (aliases vd,
    /// vd:transformer = agtrl-vd; vd:qmix = agtrl-qmix).
    #[arg(long, default_value = "ppo", value_parser = agtrl_train::config::Algo::parse)]
    algo: agtrl_train::config::Algo,
    /// Ablations (repeatable): no-graph, no-transformer, no-ag-in, no-is-ag, no-dynamic, no-adaptive.
    #[arg(long, value_parser = parse_ablation)]
    ablation: Vec<agtrl_train::config::Ablation>,
    /// Agents (Spread N, tag predators).
    #[arg(long)]
    agents: Option<usize>,
    /// Total environment steps (default: the environment's, e.g. Spread 2 500 000).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Run folder.
    #[arg(long, required_unless_present = "dry_run")]
    out: Option<PathBuf>,
    /// Continue the run in --out from its checkpoint.
    #[arg(long)]
    resume: bool,
    /// Print every learner's parameters and FLOPs per forward on this environment (counted
    /// from the layer shapes) and exit without training.
    #[arg(long)]
    dry_run: bool,
    /// Learning rate.
    #[arg(long)]
    lr: Option<f64>,
    /// Environment copies per rollout.
    #[arg(long)]
    n_envs: Option<usize>,
    /// Steps per copy per rollout.
    #[arg(long)]
    rollout_len: Option<usize>,
    /// PPO epochs per rollout.
    #[arg(long)]
    epochs: Option<usize>,
    /// Minibatches per epoch.
    #[arg(long)]
    minibatches: Option<usize>,
    /// Entropy coefficient.
    #[arg(long)]
    ent_coef: Option<f64>,
    /// Entropy coefficient at the end of the run (linear decay from --ent-coef).
    #[arg(long)]
    ent_coef_end: Option<f64>,
    /// Discount γ.
    #[arg(long)]
    gamma: Option<f64>,
    /// GAE λ.
    #[arg(long)]
    gae_lambda: Option<f64>,
    /// PPO clip range ε.
    #[arg(long)]
    clip: Option<f64>,
    /// Value loss coefficient.
    #[arg(long)]
    vf_coef: Option<f64>,
    /// Scale of the initial policy head.
    #[arg(long)]
    head_gain: Option<f32>,
    /// Value normalisation (running statistics) on or off.
    #[arg(long)]
    value_norm: Option<bool>,
    /// Linear learning-rate decay over the run on or off.
    #[arg(long)]
    lr_decay: Option<bool>,
    /// PPO: how an episode that ends by the time limit enters GAE: `bootstrap` (from the
    /// critic's value of the observation after the last step) or `terminal`.
    #[arg(long, value_parser = agtrl_train::config::Truncation::parse)]
    truncation: Option<agtrl_train::config::Truncation>,
    /// Communication radius (default: the paper's for the env).
    #[arg(long)]
    radius: Option<f32>,
    /// Field of view in degrees.
    #[arg(long)]
    fov: Option<f32>,
    /// Training-time communication dropout.
    #[arg(long)]
    dropout: Option<f32>,
    /// Predator-Prey: distance-shaping coefficient of the predators' reward (mpe2's
    /// `shape = True` is 0.1; 0 = off).
    #[arg(long)]
    tag_shaping: Option<f64>,
    /// SMAC: one-hot enemy-index columns on enemy rows, so the policy can tell which
    /// attack action hits which enemy it sees (off by default).
    #[arg(long)]
    smac_enemy_ids: bool,
    /// Removed: SMAC plays SMAX's heuristic enemy only (the flag is an error).
    #[arg(long, hide = true)]
    smac_opponent: Option<String>,
    /// Curriculum: start training with this handicap level in (0, 1] (SMAC: the enemies'
    /// start-health fraction), rising linearly to 1 (the real task).
    #[arg(long, value_name = "START")]
    handicap: Option<f32>,
    /// Curriculum: share of the run's steps after which the handicap is 1 (default 0.5).
    #[arg(long, value_name = "F", requires = "handicap")]
    handicap_until: Option<f64>,
    /// Warm start the actor by behaviour cloning a teacher before PPO (tag: chase; SMAC:
    /// SMAX's heuristic playing our side).
    #[arg(long, value_parser = ["chase", "heuristic", "scripted", "planner"])]
    warm_start: Option<String>,
    /// Removed with the planner teacher (the flag is an error).
    #[arg(long, hide = true)]
    bc_planner_candidates: Option<usize>,
    /// Warm start: demonstration episodes.
    #[arg(long)]
    bc_episodes: Option<usize>,
    /// Warm start: epochs over the demonstrations.
    #[arg(long)]
    bc_epochs: Option<usize>,
    /// Warm start: probability of executing a random action while recording.
    #[arg(long)]
    bc_noise: Option<f64>,
    /// Warm start: Adam learning rate.
    #[arg(long)]
    bc_lr: Option<f64>,
    /// Checkpoint every N updates.
    #[arg(long)]
    checkpoint_every: Option<usize>,
    /// Greedy evaluation episodes after training (0 = skip).
    #[arg(long)]
    eval_episodes: Option<usize>,
    /// Stop this invocation after N updates with a checkpoint (continue later with --resume).
    #[arg(long)]
    max_updates: Option<u64>,
    /// End the run after this many minutes of wall time (checkpoint, final model, eval).
    #[arg(long)]
    time_limit_min: Option<f64>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    vd: agtrl_train::vd::VdArgs,
}

#[derive(Args)]
struct EvalArgs {
    /// The run folder.
    #[arg(long)]
    run: PathBuf,
    /// Episodes.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Independent communication dropout probability.
    #[arg(long)]
    comm_dropout: Option<f32>,
    /// Drop exactly this many edges per step.
    #[arg(long)]
    drop_edges: Option<usize>,
    /// Number of agents.
    #[arg(long)]
    agents: Option<usize>,
    /// Field of view in degrees.
    #[arg(long)]
    fov: Option<f32>,
    /// Removed: SMAC plays SMAX's heuristic enemy only (the flag is an error).
    #[arg(long, hide = true)]
    smac_opponent: Option<String>,
    /// Diagnostics: evaluate at this curriculum handicap level in (0, 1] instead of the
    /// real task (SMAC: the enemies' start-health fraction).
    #[arg(long, value_name = "LEVEL")]
    handicap: Option<f32>,
    /// Evaluation seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Reset episode k with seed START + k instead of a seed derived from --seed (the
    /// SMAC reference rows of `compare-scripted --seed 1000` use 1000).
    #[arg(long, value_name = "START")]
    episode_seeds: Option<u64>,
    /// JSON output (default: RUN/eval-<settings>.json).
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The error for a flag that belonged to agtrl's former SMAC simulator.
fn removed_smac_flag(flag: &str) -> anyhow::Result<()> {
    anyhow::bail!(
        "{flag} was removed: smac:<map> runs SMAX's rules against SMAX's heuristic \
         enemy (see agtrl-env's SMAC.md)"
    )
}

fn parse_ablation(s: &str) -> Result<agtrl_train::config::Ablation, String> {
    agtrl_train::config::Ablation::parse(s)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.cmd) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

/// Runs one parsed command: `main`, and `agtrl study run` for every `train` and `eval` it
/// needs (so a study's run is exactly the `agtrl train` / `agtrl eval` command line).
fn dispatch(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Train(a) => {
            let out = a.out.clone().unwrap_or_default();
            let mut cfg = agtrl_train::config::TrainConfig::new(
                &a.env,
                a.steps.unwrap_or_else(|| {
                    // `--resume` without `--steps` keeps the run's own target.
                    a.resume
                        .then(|| agtrl_train::run::load_config(&out).ok())
                        .flatten()
                        .map(|c| c.steps)
                        .unwrap_or_else(|| agtrl_train::config::TrainConfig::default_steps(&a.env))
                }),
                a.seed,
            );
            cfg.algo = a.algo;
            cfg.agents = a.agents;
            cfg.ablations = a.ablation;
            cfg.ablations.sort();
            cfg.ablations.dedup();
            let p = &mut cfg.ppo;
            if let Some(v) = a.lr {
                p.lr = v;
            }
            if let Some(v) = a.n_envs {
                p.n_envs = v;
            }
            if let Some(v) = a.rollout_len {
                p.rollout_len = v;
            }
            if let Some(v) = a.epochs {
                p.epochs = v;
            }
            if let Some(v) = a.minibatches {
                p.minibatches = v;
            }
            if let Some(v) = a.ent_coef {
                p.ent_coef = v;
            }
            if a.ent_coef_end.is_some() {
                p.ent_coef_end = a.ent_coef_end;
            }
            if let Some(v) = a.gamma {
                p.gamma = v;
            }
            if let Some(v) = a.gae_lambda {
                p.lambda = v;
            }
            if let Some(v) = a.clip {
                p.clip = v;
            }
            if let Some(v) = a.vf_coef {
                p.vf_coef = v;
            }
            if let Some(v) = a.head_gain {
                p.head_gain = v;
            }
            if let Some(v) = a.value_norm {
                p.value_norm = v;
            }
            if let Some(v) = a.lr_decay {
                p.lr_decay = v;
            }
            if let Some(v) = a.truncation {
                p.truncation = v;
            }
            if cfg.algo.is_vd() {
                if a.truncation.is_some() {
                    anyhow::bail!(
                        "--truncation is PPO's (the value-decomposition learner always bootstraps a truncated episode)"
                    );
                }
                if let Ok(v) = agtrl_train::vd::VdConfig::for_algo(cfg.algo) {
                    cfg.vd = v;
                }
                a.vd.apply(&mut cfg.vd, a.lr, a.gamma, a.n_envs, a.head_gain);
            } else if a.vd.any() {
                anyhow::bail!(
                    "the value-decomposition flags (--buffer-episodes, --td-lambda, ...) need a value-decomposition --algo (qmix, vdn, agtrl-vd, agtrl-qmix, qplex, transfqmix, updet)"
                );
            }
            cfg.view.radius = a.radius;
            if let Some(v) = a.fov {
                cfg.view.fov_deg = v;
            }
            if let Some(v) = a.dropout {
                cfg.view.dropout = v;
            }
            if let Some(v) = a.tag_shaping {
                cfg.tag_shaping = Some(v);
            }
            cfg.smac_enemy_ids = a.smac_enemy_ids;
            if a.smac_opponent.is_some() {
                return removed_smac_flag("--smac-opponent");
            }
            if a.bc_planner_candidates.is_some() {
                return removed_smac_flag("--bc-planner-candidates");
            }
            if let Some(t @ ("scripted" | "planner")) = a.warm_start.as_deref() {
                return removed_smac_flag(&format!(
                    "--warm-start {t} (use --warm-start heuristic)"
                ));
            }
            cfg.handicap = a.handicap.map(|start| agtrl_train::config::Handicap {
                start,
                until: a.handicap_until.unwrap_or(0.5),
            });
            if let Some(t) = a.warm_start {
                let mut bc = agtrl_train::bc::BcConfig {
                    teacher: t,
                    ..Default::default()
                };
                bc.episodes = a.bc_episodes.unwrap_or(bc.episodes);
                bc.epochs = a.bc_epochs.unwrap_or(bc.epochs);
                bc.noise = a.bc_noise.unwrap_or(bc.noise);
                bc.lr = a.bc_lr.unwrap_or(bc.lr);
                cfg.warm_start = Some(bc);
            } else if a.bc_episodes.is_some()
                || a.bc_epochs.is_some()
                || a.bc_noise.is_some()
                || a.bc_lr.is_some()
            {
                anyhow::bail!("--bc-episodes/--bc-epochs/--bc-noise/--bc-lr need --warm-start");
            }
            if let Some(v) = a.checkpoint_every {
                cfg.checkpoint_every = v;
            }
            if let Some(v) = a.eval_episodes {
                cfg.final_eval_episodes = v;
            }
            if a.dry_run {
                let rows = agtrl_train::vd::dry_run(&cfg)?;
                {
                    println!(
                        "{:<11} {:>12} {:>17} {:>14} {:>19}",
                        "algo",
                        "agent params",
                        "agent FLOPs/step",
                        "central params",
                        "central FLOPs/step"
                    );
                    for c in rows {
                        println!(
                            "{:<11} {:>12} {:>17} {:>14} {:>19}",
                            c.algo.name(),
                            c.agent_params,
                            c.agent_flops,
                            c.central_params,
                            c.central_flops
                        );
                    }
                }
                return Ok(());
            }
            cli::train(
                &cfg,
                &out,
                a.resume,
                !a.quiet,
                a.max_updates,
                a.time_limit_min,
            )
        }
        Cmd::Eval(a) => {
            if a.smac_opponent.is_some() {
                return removed_smac_flag("--smac-opponent");
            }
            let ov = agtrl_train::inference::EvalOverrides {
                comm_dropout: a.comm_dropout,
                drop_edges: a.drop_edges,
                agents: a.agents,
                fov: a.fov,
                handicap: a.handicap,
            };
            cli::eval(
                &a.run,
                a.episodes,
                &ov,
                a.seed,
                a.episode_seeds,
                a.json.as_deref(),
            )
        }
        Cmd::CompareScripted {
            run,
            episodes,
            seed,
            smac_opponent,
            handicap,
            json,
        } => {
            if smac_opponent.is_some() {
                return removed_smac_flag("--smac-opponent");
            }
            agtrl_train::compare::run(
                &run,
                episodes,
                seed,
                agtrl_train::compare::SmacSetup { handicap },
                json.as_deref(),
            )
        }
        Cmd::Summary { runs, json } => agtrl_train::summary::print(&runs, json.as_deref()),
        Cmd::Plot { run, out } => cli::plot(&run, out.as_deref()),
        Cmd::Explain {
            run,
            seed,
            steps,
            agent,
            layer,
            out,
        } => agtrl_train::explain::figures(
            &run,
            &agtrl_train::explain::Figures {
                seed,
                steps,
                agent,
                layer,
            },
            out.as_deref(),
        ),
        Cmd::ReplayTrace { files } => cli::replay_trace(&files),
        Cmd::BenchBackend { iters, minibatch } => cli::bench_backend(iters, minibatch),
        Cmd::Stats { file } => agtrl_train::study::stats(&file),
        Cmd::Study(StudyCmd::Plan(a)) => agtrl_train::study::plan(&a.study, &a.runs),
        Cmd::Study(StudyCmd::Run {
            at,
            shard,
            time_limit_min,
            jobs,
        }) => agtrl_train::study::run(
            &at.study,
            &at.runs,
            shard,
            time_limit_min,
            jobs,
            &|(cmd, args): &agtrl_study::runner::Command| {
                let argv = std::iter::once("agtrl")
                    .chain(std::iter::once(*cmd))
                    .map(String::from)
                    .chain(args.iter().cloned());
                let cli = Cli::try_parse_from(argv).map_err(|e| e.to_string())?;
                dispatch(cli.cmd).map_err(|e| format!("{e:#}"))
            },
        ),
        Cmd::Study(StudyCmd::Report {
            at,
            results,
            from_summaries,
        }) => agtrl_train::study::report(&at.study, &at.runs, &results, from_summaries),
    }
}
