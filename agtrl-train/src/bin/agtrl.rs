//! `agtrl`: train, evaluate and plot AGTRL policies; replay mpe2 traces.
//!
//! ```text
//! agtrl train --env spread --steps 200000 --seed 42 --out runs/spread-42
//! agtrl eval --run runs/spread-42 --episodes 100 --comm-dropout 0.4
//! agtrl plot --run runs/spread-42
//! agtrl summary runs/spread-42 runs/spread-123 runs/spread-456
//! agtrl replay-trace shared/fixtures/mpe/*.json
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
        /// SMAC: play every row against this built-in opponent (default: the run's).
        #[arg(long, value_parser = parse_opponent)]
        smac_opponent: Option<agtrl_env::smac::OpponentAi>,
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
    /// Time the selected burn backend (forward at batch 1 / 48, a training step).
    BenchBackend {
        /// Forward iterations.
        #[arg(long, default_value_t = 2000)]
        iters: usize,
        /// Training minibatch size.
        #[arg(long, default_value_t = 600)]
        minibatch: usize,
    },
    /// Replay mpe2 traces and check them to 1e-9.
    ReplayTrace {
        /// Trace files or folders of them.
        #[arg(required = true)]
        files: Vec<PathBuf>,
    },
}

#[derive(Args)]
struct TrainArgs {
    /// Environment: spread, tag or smac:<scenario>.
    #[arg(long)]
    env: String,
    /// Learner: ppo, qmix, vdn, agtrl-vd, agtrl-qmix (aliases vd, vd:transformer = agtrl-vd;
    /// vd:qmix = agtrl-qmix).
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
    /// SMAC: the built-in opponent to train against (default: focus-fire).
    #[arg(long, value_parser = parse_opponent)]
    smac_opponent: Option<agtrl_env::smac::OpponentAi>,
    /// Curriculum: start training with this handicap level in (0, 1] (SMAC: the enemies'
    /// start-health fraction), rising linearly to 1 (the real task).
    #[arg(long, value_name = "START")]
    handicap: Option<f32>,
    /// Curriculum: share of the run's steps after which the handicap is 1 (default 0.5).
    #[arg(long, value_name = "F", requires = "handicap")]
    handicap_until: Option<f64>,
    /// Warm start the actor by behaviour cloning a teacher before PPO (tag: chase; SMAC:
    /// scripted focus fire or the blind look-ahead planner).
    #[arg(long, value_parser = ["chase", "scripted", "planner"])]
    warm_start: Option<String>,
    /// Warm start with `planner`: perturbed joint actions tried (and played out) per step.
    #[arg(long)]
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
    /// SMAC: evaluate against this built-in opponent (default: the run's).
    #[arg(long, value_parser = parse_opponent)]
    smac_opponent: Option<agtrl_env::smac::OpponentAi>,
    /// Diagnostics: evaluate at this curriculum handicap level in (0, 1] instead of the
    /// real task (SMAC: the enemies' start-health fraction).
    #[arg(long, value_name = "LEVEL")]
    handicap: Option<f32>,
    /// Evaluation seed.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Reset episode k with seed START + k instead of a seed derived from --seed (the
    /// scripted SMAC win rates use 1000: agtrl-env `smac_winrates`).
    #[arg(long, value_name = "START")]
    episode_seeds: Option<u64>,
    /// JSON output (default: RUN/eval-<settings>.json).
    #[arg(long)]
    json: Option<PathBuf>,
}

fn parse_opponent(s: &str) -> Result<agtrl_env::smac::OpponentAi, String> {
    s.parse().map_err(|e: agtrl_env::EnvError| e.to_string())
}

fn parse_ablation(s: &str) -> Result<agtrl_train::config::Ablation, String> {
    agtrl_train::config::Ablation::parse(s)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.cmd {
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
            if cfg.algo.is_vd() {
                if let Ok(v) = agtrl_train::vd::VdConfig::for_algo(cfg.algo) {
                    cfg.vd = v;
                }
                a.vd.apply(&mut cfg.vd, a.lr, a.gamma, a.n_envs, a.head_gain);
            } else if a.vd.any() {
                eprintln!(
                    "error: the value-decomposition flags (--buffer-episodes, --td-lambda, ...) need a value-decomposition --algo (qmix, vdn, agtrl-vd, agtrl-qmix)"
                );
                return ExitCode::FAILURE;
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
            cfg.smac_opponent = a.smac_opponent;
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
                bc.planner_candidates = a.bc_planner_candidates.unwrap_or(bc.planner_candidates);
                cfg.warm_start = Some(bc);
            } else if a.bc_planner_candidates.is_some()
                || a.bc_episodes.is_some()
                || a.bc_epochs.is_some()
                || a.bc_noise.is_some()
                || a.bc_lr.is_some()
            {
                eprintln!("error: --bc-episodes/--bc-epochs/--bc-noise/--bc-lr need --warm-start");
                return ExitCode::FAILURE;
            }
            if let Some(v) = a.checkpoint_every {
                cfg.checkpoint_every = v;
            }
            if let Some(v) = a.eval_episodes {
                cfg.final_eval_episodes = v;
            }
            if a.dry_run {
                return match agtrl_train::vd::dry_run(&cfg) {
                    Ok(rows) => {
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
                        ExitCode::SUCCESS
                    }
                    Err(e) => {
                        eprintln!("error: {e:#}");
                        ExitCode::FAILURE
                    }
                };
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
            let ov = agtrl_train::inference::EvalOverrides {
                comm_dropout: a.comm_dropout,
                drop_edges: a.drop_edges,
                agents: a.agents,
                fov: a.fov,
                smac_opponent: a.smac_opponent,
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
        } => agtrl_train::compare::run(
            &run,
            episodes,
            seed,
            agtrl_train::compare::SmacSetup {
                opponent: smac_opponent,
                handicap,
            },
            json.as_deref(),
        ),
        Cmd::Summary { runs, json } => agtrl_train::summary::print(&runs, json.as_deref()),
        Cmd::Plot { run, out } => cli::plot(&run, out.as_deref()),
        Cmd::ReplayTrace { files } => cli::replay_trace(&files),
        Cmd::BenchBackend { iters, minibatch } => cli::bench_backend(iters, minibatch),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
