//! The `agtrl` command line: its flags (clap), how they become a [`TrainConfig`] (one
//! `overrides!` declaration per config struct: a flag is declared and applied in one line),
//! and the dispatch to the commands in [`crate::run`] (`train`, `eval`), [`crate::compare`],
//! [`crate::summary`], [`crate::study`] and [`crate::backend`]. The `agtrl` binary calls
//! [`main`].

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::bail;
use clap::{Args, Parser, Subcommand};

use crate::bc::BcConfig;
use crate::config::{Ablation, Algo, Handicap, PpoConfig, TrainConfig, Truncation, ViewConfig};
use crate::run;
use crate::vd::VdConfig;

/// Parses the process's arguments and runs the command; errors are printed to stderr.
pub fn main() -> ExitCode {
    let cli = Cli::parse();
    match dispatch(cli.cmd) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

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
    /// Draw one greedy episode of each run, side by side on the same episode (the paper's
    /// Fig. 9): every agent's path and the other bodies; writes OUT (PNG) and OUT's .json
    /// (the positions).
    Trajectories {
        /// A run folder (repeat for panels side by side; any learner).
        #[arg(long, required = true)]
        run: Vec<PathBuf>,
        /// A panel label per run (default: the run's algo).
        #[arg(long)]
        label: Vec<String>,
        /// Evaluation seed: the episode is `agtrl eval --seed`'s episode 0.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// The figure (PNG).
        #[arg(long)]
        out: PathBuf,
    },
    /// Measure each learner's cost on one environment (the paper's Table 6): train it in a
    /// child process on one core (wall and CPU time, peak RSS), time its final model's
    /// greedy inference, count parameters and FLOPs.
    Cost {
        /// Environment: spread, tag or smac:<scenario>.
        #[arg(long)]
        env: String,
        /// Learners to measure (repeatable; default every learner).
        #[arg(long, value_parser = Algo::parse)]
        algo: Vec<Algo>,
        /// Environment steps each learner trains.
        #[arg(long, default_value_t = 50_000)]
        steps: u64,
        /// Team steps timed for inference.
        #[arg(long, default_value_t = 500)]
        iters: usize,
        /// Folder for the measured runs (one per learner; must not hold them yet).
        #[arg(long)]
        out: PathBuf,
        /// Write the rows as JSON.
        #[arg(long)]
        json: Option<PathBuf>,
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
    /// Every run and evaluation of the study with its state (missing, partial, done, kept).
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
    /// Results folder (RESULTS/<study>/): the last report's summaries keep finished runs
    /// whose folders are gone.
    #[arg(long, default_value = "results")]
    results: PathBuf,
}

/// A flag's value written into a config field: the value itself, or `Some(value)` for an
/// optional field.
trait SetFlag<T> {
    fn set_flag(&mut self, v: T);
}

impl<T> SetFlag<T> for T {
    fn set_flag(&mut self, v: T) {
        *self = v;
    }
}

impl<T> SetFlag<T> for Option<T> {
    fn set_flag(&mut self, v: T) {
        *self = Some(v);
    }
}

/// Declares a clap [`Args`] struct of optional `--flag`s, each overriding one config field
/// (`flag: Type => field.path`), with one `apply` method per named config type (writes the
/// flags given) and `any` (whether any is given). A new flag is one line here.
macro_rules! overrides {
    ($(#[$m:meta])* struct $name:ident { $($apply:ident: $cfg:ty),+ $(,)? } $body:tt) => {
        overrides!(@struct $(#[$m])* $name $body);
        $(overrides!(@apply $name $apply $cfg $body);)+
    };
    (@struct $(#[$m:meta])* $name:ident {
        $($(#[$fm:meta])* $flag:ident: $t:ty => $($field:ident).+),* $(,)?
    }) => {
        $(#[$m])*
        #[derive(Args, Clone, Debug, Default)]
        struct $name {
            $($(#[$fm])* #[arg(long)] $flag: Option<$t>,)*
        }

        impl $name {
            /// Whether any of these flags is given.
            #[allow(dead_code)]
            fn any(&self) -> bool {
                false $(|| self.$flag.is_some())*
            }
        }
    };
    (@apply $name:ident $apply:ident $cfg:ty {
        $($(#[$fm:meta])* $flag:ident: $t:ty => $($field:ident).+),* $(,)?
    }) => {
        impl $name {
            /// Writes the flags given into the config.
            fn $apply(&self, c: &mut $cfg) {
                $(if let Some(v) = self.$flag {
                    c.$($field).+.set_flag(v);
                })*
            }
        }
    };
}

overrides! {
    /// Flags shared by both learners: PPO's, and the value-decomposition learner's when
    /// `--algo` selects one.
    struct SharedArgs { apply_ppo: PpoConfig, apply_vd: VdConfig } {
        /// Learning rate.
        lr: f64 => lr,
        /// Environment copies per rollout.
        n_envs: usize => n_envs,
        /// Discount γ.
        gamma: f64 => gamma,
        /// Scale of the initial policy head.
        head_gain: f32 => head_gain,
        /// Linear learning-rate decay over the run on or off (PPO: on by default;
        /// value decomposition: off).
        lr_decay: bool => lr_decay,
    }
}

overrides! {
    /// PPO's flags.
    struct PpoArgs { apply: PpoConfig } {
        /// Steps per copy per rollout.
        rollout_len: usize => rollout_len,
        /// PPO epochs per rollout.
        epochs: usize => epochs,
        /// Minibatches per epoch.
        minibatches: usize => minibatches,
        /// Entropy coefficient.
        ent_coef: f64 => ent_coef,
        /// Entropy coefficient at the end of the run (linear decay from --ent-coef).
        ent_coef_end: f64 => ent_coef_end,
        /// GAE λ.
        gae_lambda: f64 => lambda,
        /// PPO clip range ε.
        clip: f64 => clip,
        /// Value loss coefficient.
        vf_coef: f64 => vf_coef,
        /// Value normalisation (running statistics) on or off.
        value_norm: bool => value_norm,
    }
}

overrides! {
    /// How a time-limit episode end enters the learner's targets.
    struct TruncationArgs { apply: PpoConfig, apply_vd: VdConfig } {
        /// How an episode that ends by the time limit enters the targets (PPO's GAE, the
        /// value-decomposition TD targets): `bootstrap` (from the value of the observation
        /// after the last step) or `terminal` (PPO's default; value decomposition bootstraps
        /// by default).
        #[arg(value_parser = Truncation::parse)]
        truncation: Truncation => truncation,
    }
}

overrides! {
    /// The value-decomposition flags (each overrides one [`VdConfig`] field; an error with
    /// `--algo ppo`).
    struct VdArgs { apply: VdConfig } {
        /// VD: replay buffer capacity in episodes (Table 3: 5000).
        buffer_episodes: usize => buffer_episodes,
        /// VD: episodes per gradient step (Table 3: 32).
        batch_episodes: usize => batch_episodes,
        /// VD: copy the target networks every this many episodes (Table 3: 200).
        target_every_episodes: u64 => target_every_episodes,
        /// VD: environment steps over which ε anneals (Table 3: 100000).
        eps_anneal_steps: u64 => eps_anneal_steps,
        /// VD: final ε.
        eps_end: f64 => eps_end,
        /// VD: λ of the TD(λ) targets (0 = one-step TD).
        td_lambda: f64 => td_lambda,
        /// VD: Adam weight decay (Table 3: 1e-8).
        weight_decay: f64 => weight_decay,
        /// VD: dropout on the agent network's activations (Table 3: 0.01).
        vd_dropout: f64 => dropout,
        /// VD: finished episodes collected per update.
        episodes_per_update: usize => episodes_per_update,
        /// VD: gradient steps per update.
        train_steps_per_update: usize => train_steps_per_update,
        /// VD: per-parameter gradient-norm clip (0 = off).
        max_grad_norm: f64 => max_grad_norm,
        /// VD: standardise the team reward in the TD targets with running batch statistics
        /// (EPyMARL's `standardise_rewards`).
        standardise_rewards: bool => standardise_rewards,
    }
}

overrides! {
    /// The entity view's flags.
    struct ViewArgs { apply: ViewConfig } {
        /// Communication radius (default: the paper's for the env).
        radius: f32 => radius,
        /// Field of view in degrees.
        fov: f32 => fov_deg,
        /// Training-time communication dropout.
        dropout: f32 => dropout,
    }
}

overrides! {
    /// The run's own settings.
    struct RunArgs { apply: TrainConfig } {
        /// Agents (Spread N, tag predators).
        agents: usize => agents,
        /// Predator-Prey: distance-shaping coefficient of the predators' reward (mpe2's
        /// `shape = True` is 0.1; 0 = off).
        tag_shaping: f64 => tag_shaping,
        /// Checkpoint every N updates.
        checkpoint_every: usize => checkpoint_every,
        /// Greedy evaluation episodes after training (0 = skip).
        eval_episodes: usize => final_eval_episodes,
    }
}

overrides! {
    /// The AGTRL network's sizes (`--algo ppo`, `agtrl-vd`, `agtrl-qmix`; an error with a
    /// baseline's agent).
    struct ModelArgs { apply: TrainConfig } {
        /// Width of the entity embedding and of every attention layer (the paper: 32).
        hidden: usize => hidden,
        /// Attention heads (the paper: 4; must divide --hidden).
        heads: usize => heads,
        /// Transformer layers (the paper: 2; the depth sweep varies it).
        layers: usize => layers,
        /// Width of each layer's feed-forward block (default 64).
        ffn: usize => ffn,
    }
}

overrides! {
    /// The behaviour-cloning warm start's settings (an error without `--warm-start`).
    struct BcArgs { apply: BcConfig } {
        /// Warm start: demonstration episodes.
        bc_episodes: usize => episodes,
        /// Warm start: epochs over the demonstrations.
        bc_epochs: usize => epochs,
        /// Warm start: probability of executing a random action while recording.
        bc_noise: f64 => noise,
        /// Warm start: Adam learning rate.
        bc_lr: f64 => lr,
    }
}

#[derive(Args)]
struct TrainArgs {
    /// Environment: spread, tag or smac:<scenario>.
    #[arg(long)]
    env: String,
    /// Learner: ppo, qmix, vdn, agtrl-vd, agtrl-qmix, qplex, transfqmix, updet (aliases vd,
    /// vd:transformer = agtrl-vd; vd:qmix = agtrl-qmix).
    #[arg(long, default_value = "ppo", value_parser = Algo::parse)]
    algo: Algo,
    /// Ablations (repeatable): no-graph, no-transformer, no-ag-in, no-is-ag, no-dynamic, no-adaptive.
    #[arg(long, value_parser = Ablation::parse)]
    ablation: Vec<Ablation>,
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
    #[command(flatten)]
    run: RunArgs,
    #[command(flatten)]
    shared: SharedArgs,
    #[command(flatten)]
    ppo: PpoArgs,
    #[command(flatten)]
    truncation: TruncationArgs,
    #[command(flatten)]
    view: ViewArgs,
    #[command(flatten)]
    model: ModelArgs,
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
    #[command(flatten)]
    bc: BcArgs,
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
    vd: VdArgs,
}

impl TrainArgs {
    /// The run's configuration: the environment's defaults with the flags given; a flag that
    /// cannot apply to this run is an error.
    fn config(&self) -> anyhow::Result<TrainConfig> {
        let out = self.out.clone().unwrap_or_default();
        let steps = self.steps.unwrap_or_else(|| {
            // `--resume` without `--steps` keeps the run's own target.
            self.resume
                .then(|| run::load_config(&out).ok())
                .flatten()
                .map(|c| c.steps)
                .unwrap_or_else(|| TrainConfig::default_steps(&self.env))
        });
        let mut cfg = TrainConfig::new(&self.env, steps, self.seed);
        cfg.algo = self.algo;
        cfg.ablations = self.ablation.clone();
        cfg.ablations.sort();
        cfg.ablations.dedup();
        self.shared.apply_ppo(&mut cfg.ppo);
        self.ppo.apply(&mut cfg.ppo);
        self.truncation.apply(&mut cfg.ppo);
        if cfg.algo.is_vd() {
            if self.ppo.any() {
                bail!(
                    "PPO's flags (--rollout-len, --epochs, --minibatches, --ent-coef, --clip, --gae-lambda, --vf-coef, ...) cannot apply to --algo {}",
                    cfg.algo
                );
            }
            if let Ok(v) = VdConfig::for_algo(cfg.algo) {
                cfg.vd = v;
            }
            self.shared.apply_vd(&mut cfg.vd);
            self.truncation.apply_vd(&mut cfg.vd);
            self.vd.apply(&mut cfg.vd);
        } else if self.vd.any() {
            bail!(
                "the value-decomposition flags (--buffer-episodes, --td-lambda, ...) need a value-decomposition --algo (qmix, vdn, agtrl-vd, agtrl-qmix, qplex, transfqmix, updet)"
            );
        }
        self.view.apply(&mut cfg.view);
        self.run.apply(&mut cfg);
        if self.model.any() && !cfg.algo.uses_agtrl_agent() {
            bail!(
                "--hidden/--heads/--layers/--ffn size the AGTRL network (--algo ppo, agtrl-vd, agtrl-qmix), not --algo {}'s agent",
                cfg.algo
            );
        }
        self.model.apply(&mut cfg);
        cfg.policy(1, 1, 1)
            .validate()
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        cfg.smac_enemy_ids = self.smac_enemy_ids;
        if self.smac_opponent.is_some() {
            return Err(removed_smac_flag("--smac-opponent"));
        }
        if self.bc_planner_candidates.is_some() {
            return Err(removed_smac_flag("--bc-planner-candidates"));
        }
        if let Some(t @ ("scripted" | "planner")) = self.warm_start.as_deref() {
            return Err(removed_smac_flag(&format!(
                "--warm-start {t} (use --warm-start heuristic)"
            )));
        }
        cfg.handicap = self.handicap.map(|start| Handicap {
            start,
            until: self.handicap_until.unwrap_or(0.5),
        });
        if let Some(t) = &self.warm_start {
            let mut bc = BcConfig {
                teacher: t.clone(),
                ..Default::default()
            };
            self.bc.apply(&mut bc);
            cfg.warm_start = Some(bc);
        } else if self.bc.any() {
            bail!("--bc-episodes/--bc-epochs/--bc-noise/--bc-lr need --warm-start");
        }
        Ok(cfg)
    }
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
fn removed_smac_flag(flag: &str) -> anyhow::Error {
    anyhow::anyhow!(
        "{flag} was removed: smac:<map> runs SMAX's rules against SMAX's heuristic \
         enemy (see agtrl-env's SMAC.md)"
    )
}

/// Runs one parsed command: `main`, and `agtrl study run` for every `train` and `eval` it
/// needs (so a study's run is exactly the `agtrl train` / `agtrl eval` command line).
fn dispatch(cmd: Cmd) -> anyhow::Result<()> {
    match cmd {
        Cmd::Train(a) => {
            let cfg = a.config()?;
            if a.dry_run {
                return print_dry_run(&cfg);
            }
            crate::run::train(
                &cfg,
                &a.out.clone().unwrap_or_default(),
                a.resume,
                !a.quiet,
                a.max_updates,
                a.time_limit_min,
            )
        }
        Cmd::Eval(a) => {
            if a.smac_opponent.is_some() {
                return Err(removed_smac_flag("--smac-opponent"));
            }
            let ov = crate::inference::EvalOverrides {
                comm_dropout: a.comm_dropout,
                drop_edges: a.drop_edges,
                agents: a.agents,
                fov: a.fov,
                handicap: a.handicap,
            };
            crate::run::eval(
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
                return Err(removed_smac_flag("--smac-opponent"));
            }
            crate::compare::run(
                &run,
                episodes,
                seed,
                crate::compare::SmacSetup { handicap },
                json.as_deref(),
            )
        }
        Cmd::Summary { runs, json } => crate::summary::print(&runs, json.as_deref()),
        Cmd::Plot { run, out } => run::plot(&run, out.as_deref()),
        Cmd::Explain {
            run,
            seed,
            steps,
            agent,
            layer,
            out,
        } => crate::explain::figures(
            &run,
            &crate::explain::Figures {
                seed,
                steps,
                agent,
                layer,
            },
            out.as_deref(),
        ),
        Cmd::Trajectories {
            run,
            label,
            seed,
            out,
        } => crate::explain::trajectories(&run, &label, seed, &out),
        Cmd::Cost {
            env,
            algo,
            steps,
            iters,
            out,
            json,
        } => {
            let algos = if algo.is_empty() {
                Algo::ALL.iter().map(|&(a, _)| a).collect()
            } else {
                algo
            };
            crate::cost::cli(&env, &algos, steps, iters, &out, json.as_ref())
        }
        Cmd::ReplayTrace { files } => {
            agtrl_env::trace::replay_cli(&files).map_err(anyhow::Error::msg)?;
            Ok(())
        }
        Cmd::BenchBackend { iters, minibatch } => crate::backend::bench(iters, minibatch),
        Cmd::Stats { file } => crate::study::stats(&file),
        Cmd::Study(StudyCmd::Plan(a)) => crate::study::plan(&a.study, &a.runs, &a.results),
        Cmd::Study(StudyCmd::Run {
            at,
            shard,
            time_limit_min,
            jobs,
        }) => crate::study::run(
            &at.study,
            &at.runs,
            &at.results,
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
        Cmd::Study(StudyCmd::Report { at, from_summaries }) => {
            crate::study::report(&at.study, &at.runs, &at.results, from_summaries)
        }
    }
}

/// `agtrl train --dry-run`: every learner's parameters and FLOPs on the run's environment.
fn print_dry_run(cfg: &TrainConfig) -> anyhow::Result<()> {
    let rows = crate::vd::dry_run(cfg)?;
    println!(
        "{:<11} {:>12} {:>17} {:>14} {:>19}",
        "algo", "agent params", "agent FLOPs/step", "central params", "central FLOPs/step"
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
    Ok(())
}
