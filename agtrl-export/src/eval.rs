//! Evaluate exported weight files in the environments, deployed decentralised (each agent its
//! own observation, scratch and `agtrl_core::policy::step`; see `agtrl_env::deploy`), and
//! compare an int8 file against its f32 original on the f32 policy's own rollouts.
//!
//! CLI: `agtrl-export eval model.agtrl --env spread --episodes 100` and
//! `agtrl-export compare f32.agtrl int8.agtrl --env spread --episodes 100`.
//!
//! ```
//! use agtrl_core::{config::ModelConfig, model::Model};
//! use agtrl_export::eval::{EnvSetup, compare_models, evaluate_model};
//! use agtrl_export::{Format, calib, export};
//!
//! // An untrained Spread-shaped model (seeded random weights) and its int8 export.
//! let mut c = ModelConfig::new(7, 5);
//! c.max_rows = 6;
//! let f32_bytes = agtrl_env::deploy::random_model(&c, 1)?;
//! let setup = EnvSetup::new("spread");
//! let f = Model::from_bytes(&f32_bytes)?;
//! let report = evaluate_model(&f, &setup, 2, 0, None)?;
//! assert_eq!(report.metrics.episodes, 2);
//!
//! let sd = agtrl_export::eval::state_dict_of(&f).expect("an f32 model");
//! let int8 = export(&sd, Format::Int8, &calib::synthetic(&c, 64, 1))?;
//! let q = Model::from_bytes(&int8.bytes)?;
//! let cmp = compare_models(&f, &q, &setup, 2, 0, 0)?;
//! assert_eq!(cmp.accuracy.samples, 2 * 25 * 3);
//! assert!((0.0..=1.0).contains(&cmp.accuracy.greedy_agreement));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::path::{Path, PathBuf};

use agtrl_core::model::Model;
use agtrl_env::deploy::{self, ActionMode, DeployError, EvalConfig, EvalReport, Recorder};
use agtrl_env::{EnvError, EnvOptions, MultiAgentEnv, ObsView, make_env};
use anyhow::{Context, anyhow};
use serde::{Deserialize, Serialize};

use crate::calib::Sample;
use crate::state_dict::{StateDict, Tensor};
use crate::{Accuracy, Runner, compare};

/// Which environment and which view changes to evaluate under.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EnvSetup {
    /// `spread`, `tag` or `smac:<scenario>`.
    pub env: String,
    /// Number of agents (Spread / tag; SMAC maps fix it).
    pub agents: Option<usize>,
    /// Communication radius (default: the env's paper default).
    pub radius: Option<f32>,
    /// Field of view in degrees (default 120).
    pub fov: Option<f32>,
    /// Independent edge dropout probability.
    pub comm_dropout: Option<f32>,
    /// Drop exactly this many edges per step (`usize::MAX` = all).
    pub drop_edges: Option<usize>,
    /// Freeze the graph at reset ("w/o Dynamic").
    pub static_graph: bool,
    /// Switch the AG_IN column off ("w/o AG_IN").
    pub no_ag_in: bool,
    /// Switch the IS_AG column off ("w/o IS_AG").
    pub no_is_ag: bool,
    /// Rows per agent (default: every entity, capped at 64).
    pub max_rows: Option<usize>,
    /// Sample actions with this seed instead of acting greedily.
    pub sample_seed: Option<u64>,
    /// SMAC: the enemy-id columns in the entity view (runs trained with
    /// `agtrl train --smac-enemy-ids`).
    #[serde(default)]
    pub smac_enemy_ids: bool,
}

impl EnvSetup {
    /// `env` with its default view, greedy actions.
    pub fn new(env: &str) -> Self {
        Self {
            env: env.to_string(),
            ..Self::default()
        }
    }

    /// The environment and training view of an agtrl-train run folder's `config.json`
    /// (`env`, `agents`, `view.radius`, `view.fov_deg`, `smac_enemy_ids`, and the
    /// `no-dynamic` / `no-ag-in` / `no-is-ag` ablations), greedy, without the training
    /// dropout. A `smac_opponent` (agtrl's former SMAC simulator) is an error: SMAC runs
    /// play SMAX's heuristic enemy.
    ///
    /// Read as plain JSON so agtrl-export does not depend on the trainer; a missing or
    /// mistyped field is an error naming it.
    pub fn from_run_config(json: &str) -> Result<Self, RunConfigError> {
        use serde_json::Value;
        let v: Value = serde_json::from_str(json).map_err(|e| RunConfigError(e.to_string()))?;
        let field = |name: &str| {
            v.get(name)
                .ok_or_else(|| RunConfigError(format!("no `{name}`")))
        };
        let env = field("env")?
            .as_str()
            .ok_or_else(|| RunConfigError("`env` is not a string".into()))?
            .to_string();
        let opt_num = |x: Option<&Value>, name: &str| -> Result<Option<f64>, RunConfigError> {
            match x {
                None | Some(Value::Null) => Ok(None),
                Some(n) => n
                    .as_f64()
                    .map(Some)
                    .ok_or_else(|| RunConfigError(format!("`{name}` is not a number"))),
            }
        };
        let agents = match opt_num(v.get("agents"), "agents")? {
            None => None,
            Some(n) if n >= 1.0 && n.fract() == 0.0 && n <= 1e6 => Some(n as usize),
            Some(n) => return Err(RunConfigError(format!("`agents` = {n} is not a count"))),
        };
        let view = v.get("view");
        let radius = opt_num(view.and_then(|w| w.get("radius")), "view.radius")?.map(|r| r as f32);
        let fov = opt_num(view.and_then(|w| w.get("fov_deg")), "view.fov_deg")?.map(|r| r as f32);
        let ablations: Vec<&str> = match v.get("ablations") {
            None | Some(Value::Null) => Vec::new(),
            Some(Value::Array(a)) => a.iter().filter_map(Value::as_str).collect(),
            Some(_) => return Err(RunConfigError("`ablations` is not a list".into())),
        };
        let smac_enemy_ids = match v.get("smac_enemy_ids") {
            None | Some(Value::Null) => false,
            Some(Value::Bool(b)) => *b,
            Some(_) => return Err(RunConfigError("`smac_enemy_ids` is not a bool".into())),
        };
        if v.get("smac_opponent").is_some() {
            return Err(RunConfigError(
                "`smac_opponent` belongs to agtrl's former SMAC simulator; smac:<map> now plays \
                 SMAX's rules against its heuristic enemy (train the run again)"
                    .into(),
            ));
        }
        Ok(Self {
            env,
            agents,
            radius,
            fov,
            smac_enemy_ids,
            static_graph: ablations.contains(&"no-dynamic"),
            no_ag_in: ablations.contains(&"no-ag-in"),
            no_is_ag: ablations.contains(&"no-is-ag"),
            ..Self::default()
        })
    }

    /// Builds the environment and sets its view.
    pub fn build(&self) -> Result<Box<dyn MultiAgentEnv + Send>, EnvError> {
        let opts = EnvOptions {
            n_agents: self.agents,
            smac_enemy_ids: self.smac_enemy_ids.then_some(true),
            ..EnvOptions::default()
        };
        let mut env = make_env(&self.env, &opts)?;
        let d = env.view();
        let view = ObsView {
            radius: self.radius.unwrap_or(d.radius),
            fov_deg: self.fov.unwrap_or(d.fov_deg),
            dropout: self.comm_dropout.unwrap_or(d.dropout),
            drop_edges: self.drop_edges.or(d.drop_edges),
            static_graph: self.static_graph || d.static_graph,
            ag_in: d.ag_in && !self.no_ag_in,
            is_ag: d.is_ag && !self.no_is_ag,
            max_rows: self.max_rows.unwrap_or(d.max_rows),
        };
        env.set_view(view)?;
        Ok(env)
    }

    fn mode(&self) -> ActionMode {
        self.sample_seed
            .map_or(ActionMode::Greedy, |seed| ActionMode::Sampled { seed })
    }

    /// One line describing the view, for tables.
    pub fn describe(&self, env: &dyn MultiAgentEnv) -> String {
        let v = env.view();
        let drop = match v.drop_edges {
            None => "none".to_string(),
            Some(usize::MAX) => "all".to_string(),
            Some(k) => k.to_string(),
        };
        format!(
            "{} ({} agents, {} rows × {} features), radius {}, FOV {}°, dropout {}, drop-edges {drop}{}{}{}{}, {}",
            self.env,
            env.spec().n_agents,
            env.spec().max_rows,
            env.spec().feat_dim,
            v.radius,
            v.fov_deg,
            v.dropout,
            if v.static_graph { ", static graph" } else { "" },
            if v.ag_in { "" } else { ", AG_IN off" },
            if v.is_ag { "" } else { ", IS_AG off" },
            if self.smac_enemy_ids {
                ", enemy ids"
            } else {
                ""
            },
            match self.mode() {
                ActionMode::Greedy => "greedy".to_string(),
                ActionMode::Sampled { seed } => format!("sampled (seed {seed})"),
            }
        )
    }
}

/// A run folder's `config.json` that does not describe an environment setup.
#[derive(Debug, thiserror::Error)]
#[error("not an agtrl-train run config: {0}")]
pub struct RunConfigError(pub String);

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum EvalError {
    /// The environment could not be built or rejected a call.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// The model does not fit the environment, or a deployed step failed.
    #[error(transparent)]
    Deploy(#[from] DeployError),
    /// Running the recorded observations through a model failed.
    #[error("replaying recorded observations: {0}")]
    Step(agtrl_core::error::StepError),
    /// The two models of a comparison have different configs (other than precision).
    #[error("the models differ: {0}")]
    ConfigMismatch(String),
}

/// Evaluates `model` for `episodes` episodes from `seed` in `setup`'s environment, recording
/// observations into `recorder` when given.
pub fn evaluate_model(
    model: &Model<'_>,
    setup: &EnvSetup,
    episodes: usize,
    seed: u64,
    recorder: Option<&mut Recorder>,
) -> Result<EvalReport, EvalError> {
    let mut env = setup.build()?;
    let cfg = EvalConfig {
        episodes,
        seed,
        mode: setup.mode(),
    };
    Ok(deploy::evaluate(&mut *env, model, &cfg, recorder)?)
}

/// int8 (or any candidate) against f32 (the reference), measured on the reference's own
/// rollouts.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CompareReport {
    /// The environment and view.
    pub setup: EnvSetup,
    /// Episodes per model.
    pub episodes: usize,
    /// Episode seed base.
    pub seed: u64,
    /// The reference (normally f32) evaluation.
    pub reference: EvalReport,
    /// The candidate (normally int8) evaluation on the same episode seeds.
    pub candidate: EvalReport,
    /// Greedy agreement and Q errors on the observations the reference's agents saw.
    pub accuracy: Accuracy,
    /// `(candidate − reference) / |reference|` of the mean per-agent return.
    pub return_gap_rel: f64,
    /// Episodes whose mean per-agent return is bit-identical between the two.
    pub identical_episodes: usize,
    /// Where the greedy actions differ: how close the reference's own Q values of the two
    /// actions were (`Q_ref[ref greedy] − Q_ref[candidate greedy]`, ≥ 0). Small margins mean
    /// the disagreements are near-ties, not wrong decisions.
    pub disagreement_margins: Margins,
}

/// Summary of the reference-Q margins at greedy disagreements.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Margins {
    /// Observations where the greedy actions differ.
    pub count: usize,
    /// Largest margin.
    pub max: f32,
    /// Mean margin.
    pub mean: f32,
    /// Median over the reference's observations of its top-2 Q margin (for scale).
    pub median_top2: f32,
}

/// Runs both models over `samples` and summarises the reference-Q margins where their greedy
/// actions differ.
pub fn disagreement_margins(
    reference: &Model<'_>,
    candidate: &Model<'_>,
    samples: &[Sample],
) -> Result<Margins, agtrl_core::error::StepError> {
    let mut runner = Runner::new();
    let (mut count, mut max, mut sum) = (0usize, 0f32, 0f64);
    let mut top2 = Vec::with_capacity(samples.len());
    for s in samples {
        let a = runner.run(reference, s)?;
        let b = runner.run(candidate, s)?;
        let avail = |k: usize| s.available.as_ref().is_none_or(|m| m[k]);
        let mut qs: Vec<f32> = (0..a.q.len())
            .filter(|&k| avail(k))
            .map(|k| a.q[k])
            .collect();
        qs.sort_by(|x, y| y.total_cmp(x));
        top2.push(qs.get(1).map_or(f32::INFINITY, |second| qs[0] - second));
        if a.greedy != b.greedy {
            let m = a.q[a.greedy] - a.q[b.greedy];
            count += 1;
            max = max.max(m);
            sum += f64::from(m);
        }
    }
    top2.sort_by(f32::total_cmp);
    Ok(Margins {
        count,
        max,
        mean: (sum / count.max(1) as f64) as f32,
        median_top2: top2.get(top2.len() / 2).copied().unwrap_or(0.0),
    })
}

/// Runs `reference` for `episodes` episodes from `seed`, recording every agent's observation
/// (at most `max_samples`, `0` = all), replays those observations through both models
/// (agreement of the greedy action under the recorded action mask, max and mean |ΔQ|), and
/// evaluates `candidate` on the same episode seeds.
pub fn compare_models(
    reference: &Model<'_>,
    candidate: &Model<'_>,
    setup: &EnvSetup,
    episodes: usize,
    seed: u64,
    max_samples: usize,
) -> Result<CompareReport, EvalError> {
    let (a, b) = (reference.config(), candidate.config());
    if a != b {
        return Err(EvalError::ConfigMismatch(format!("{a:?} vs {b:?}")));
    }
    let mut rec = Recorder::new(max_samples);
    let ref_report = evaluate_model(reference, setup, episodes, seed, Some(&mut rec))?;
    let samples = to_samples(rec);
    let accuracy = compare(reference, candidate, &samples).map_err(EvalError::Step)?;
    let disagreement_margins =
        disagreement_margins(reference, candidate, &samples).map_err(EvalError::Step)?;
    let cand_report = evaluate_model(candidate, setup, episodes, seed, None)?;
    let (r, c) = (
        ref_report.metrics.mean_return,
        cand_report.metrics.mean_return,
    );
    let identical_episodes = ref_report
        .metrics
        .episode_returns
        .iter()
        .zip(&cand_report.metrics.episode_returns)
        .filter(|(x, y)| x.to_bits() == y.to_bits())
        .count();
    Ok(CompareReport {
        setup: setup.clone(),
        episodes,
        seed,
        return_gap_rel: (c - r) / r.abs().max(f64::MIN_POSITIVE),
        reference: ref_report,
        candidate: cand_report,
        accuracy,
        identical_episodes,
        disagreement_margins,
    })
}

/// The f32 tensors of an f32 model as a [`StateDict`] (to quantize a `.agtrl` file, e.g.
/// an untrained random one); `None` for an int8 model.
pub fn state_dict_of(model: &Model<'_>) -> Option<StateDict> {
    if model.precision() != agtrl_core::format::Precision::F32 {
        return None;
    }
    let tensors = model
        .container()
        .tensors()
        .map(|t| {
            let data = t.f32s().map(|v| v.iter().collect()).unwrap_or_default();
            let shape = t.shape.dims().iter().map(|&d| d as usize).collect();
            (t.name.to_string(), Tensor { shape, data })
        })
        .collect();
    Some(StateDict {
        config: *model.config(),
        tensors,
    })
}

/// Recorded observations as calibration / `infer` samples (with their action masks).
pub fn to_samples(rec: Recorder) -> Vec<Sample> {
    rec.samples
        .into_iter()
        .map(|s| Sample {
            obs: s.obs,
            allow: s.allow,
            available: Some(s.available),
        })
        .collect()
}

/// The table `agtrl-export eval` prints.
pub fn render_eval(rows: &[(&str, &EvalReport)], view: &str, seed: u64) -> String {
    let mut out = String::new();
    let episodes = rows.first().map_or(0, |(_, r)| r.metrics.episodes);
    out.push_str(&format!(
        "{view}\n{episodes} episodes, episode k reset with episode_seed({seed}, k)\n\n"
    ));
    let success = rows
        .first()
        .map_or("success", |(_, r)| r.metrics.success_name.as_str());
    out.push_str(&format!(
        "{:<28} {:>9} {:>22} {:>12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>12}\n",
        "model",
        "precision",
        "return/agent (mean±std)",
        success,
        "coll/ep",
        "capt/ep",
        "step µs",
        "p50 µs",
        "p99 µs",
        "team µs/step"
    ));
    let opt = |v: Option<f64>| v.map_or("-".to_string(), |x| format!("{x:.3}"));
    for (name, r) in rows {
        let m = &r.metrics;
        out.push_str(&format!(
            "{:<28} {:>9} {:>22} {:>12.3} {:>10} {:>10} {:>10.2} {:>10.2} {:>10.2} {:>12.2}\n",
            name,
            r.precision,
            format!("{:.3} ± {:.3}", m.mean_return, m.std_return),
            m.success,
            opt(m.collisions_per_episode),
            opt(m.captures_per_episode),
            r.latency.mean_us,
            r.latency.p50_us,
            r.latency.p99_us,
            r.latency.team_decision_mean_us,
        ));
    }
    out
}

/// The summary `agtrl-export compare` prints after the table.
pub fn render_compare(c: &CompareReport) -> String {
    let a = &c.accuracy;
    format!(
        "\non {} observations recorded from the reference's own rollouts:\n  greedy-action agreement {:.2}%\n  max |ΔQ| {:.5}, mean |ΔQ| {:.5} (mean Q spread max-min {:.4})\n  at the {} disagreements the reference's Q margin between the two actions: max {:.5}, mean {:.5} (median top-2 margin over all observations {:.5})\nmean return/agent: reference {:.4}, candidate {:.4}, relative gap {:+.3}%\nepisodes with bit-identical return: {}/{}\n",
        a.samples,
        100.0 * a.greedy_agreement,
        a.max_logit_error,
        a.mean_logit_error,
        a.mean_q_spread,
        c.disagreement_margins.count,
        c.disagreement_margins.max,
        c.disagreement_margins.mean,
        c.disagreement_margins.median_top2,
        c.reference.metrics.mean_return,
        c.candidate.metrics.mean_return,
        100.0 * c.return_gap_rel,
        c.identical_episodes,
        c.episodes
    )
}

// -------------------------------------------------------------------------------------------
// CLI (flattened into `agtrl-export`'s subcommands).

/// Parses `--drop-edges`: a number or `all`.
fn parse_drop(s: &str) -> Result<usize, String> {
    if s == "all" {
        Ok(usize::MAX)
    } else {
        s.parse()
            .map_err(|_| format!("`{s}` is not a number of edges or `all`"))
    }
}

/// Environment and view options shared by `eval` and `compare`.
#[derive(Clone, Debug, clap::Args)]
pub struct EnvArgs {
    /// Environment: spread, tag or `smac:<scenario>` (or from `--run`).
    #[arg(long, required_unless_present = "run")]
    pub env: Option<String>,
    /// An agtrl-train run folder: environment, agents and the training view (radius, field
    /// of view, the AG_IN / IS_AG / static-graph ablation switches) come from its
    /// `config.json`, so the model is evaluated under the view it was trained with; flags
    /// given as well override it. The training dropout is not carried over.
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Episodes to run.
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Episode seed base (episode k is reset with `agtrl_env::eval::episode_seed(seed, k)`, as `agtrl eval` does).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Independent communication-edge dropout probability.
    #[arg(long)]
    pub comm_dropout: Option<f32>,
    /// Drop exactly k edges per step (the paper's #drop protocol), or `all`.
    #[arg(long, value_parser = parse_drop)]
    pub drop_edges: Option<usize>,
    /// Field of view in degrees (default: the run's with `--run`, else the env's 120;
    /// 360 = omnidirectional).
    #[arg(long)]
    pub fov: Option<f32>,
    /// Communication radius (default: the run's with `--run`, else the paper's: 1.0 Spread,
    /// 2.0 tag, 15 SMAC).
    #[arg(long)]
    pub radius: Option<f32>,
    /// Number of agents (Spread, tag).
    #[arg(long)]
    pub agents: Option<usize>,
    /// Rows per agent (default: every entity; must not exceed the model's max_rows).
    #[arg(long)]
    pub max_rows: Option<usize>,
    /// Freeze the communication graph at reset ("w/o Dynamic" models).
    #[arg(long)]
    pub static_graph: bool,
    /// AG_IN column off ("w/o AG_IN" models).
    #[arg(long)]
    pub no_ag_in: bool,
    /// IS_AG column off ("w/o IS_AG" models).
    #[arg(long)]
    pub no_is_ag: bool,
    /// SMAC: enemy-id columns in the entity view (models trained with them).
    #[arg(long)]
    pub smac_enemy_ids: bool,
    /// Sample actions from the policy with this seed (default: greedy).
    #[arg(long)]
    pub sample: Option<u64>,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

impl EnvArgs {
    /// The setup these options describe: the run folder's training setup (when `--run` is
    /// given) with every explicitly given flag on top.
    pub fn setup(&self) -> anyhow::Result<EnvSetup> {
        let base = match &self.run {
            Some(dir) => {
                let path = dir.join(crate::run::files::CONFIG);
                let text = std::fs::read_to_string(&path)
                    .with_context(|| format!("cannot read {}", path.display()))?;
                EnvSetup::from_run_config(&text).with_context(|| format!("{}", path.display()))?
            }
            None => EnvSetup::default(),
        };
        Ok(EnvSetup {
            env: self.env.clone().unwrap_or(base.env),
            agents: self.agents.or(base.agents),
            radius: self.radius.or(base.radius),
            fov: self.fov.or(base.fov),
            comm_dropout: self.comm_dropout,
            drop_edges: self.drop_edges,
            static_graph: self.static_graph || base.static_graph,
            no_ag_in: self.no_ag_in || base.no_ag_in,
            no_is_ag: self.no_is_ag || base.no_is_ag,
            max_rows: self.max_rows,
            sample_seed: self.sample,
            smac_enemy_ids: self.smac_enemy_ids || base.smac_enemy_ids,
        })
    }
}

/// The deployment subcommands of `agtrl-export`.
#[derive(Debug, clap::Subcommand)]
pub enum DeployCommand {
    /// Run a weight file decentralised (each agent its own observation and step) for N
    /// episodes and print return, POL / capture / win rate and host step latency.
    Eval {
        /// The weight file (f32 or int8).
        model: PathBuf,
        /// Environment and view.
        #[command(flatten)]
        env: EnvArgs,
        /// Save the observations the agents saw as calib.json here.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Keep at most this many recorded observations (0 = all).
        #[arg(long, default_value_t = 20_000)]
        record_limit: usize,
    },
    /// int8 vs f32 on the f32 policy's own rollouts: greedy agreement, Q errors, and both
    /// policies' returns on the same seeds.
    Compare {
        /// The reference weight file (normally f32).
        reference: PathBuf,
        /// The candidate weight file (normally the int8 export of the reference).
        candidate: PathBuf,
        /// Environment and view.
        #[command(flatten)]
        env: EnvArgs,
        /// Compare on at most this many recorded observations (0 = all).
        #[arg(long, default_value_t = 100_000)]
        max_samples: usize,
    },
}

fn load(path: &Path) -> anyhow::Result<Vec<u8>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Model::from_bytes(&bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    Ok(bytes)
}

fn write_json(path: &Path, value: &impl Serialize) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)? + "\n";
    std::fs::write(path, text).with_context(|| format!("cannot write {}", path.display()))
}

fn print(text: &str) -> anyhow::Result<()> {
    use std::io::Write as _;
    match std::io::stdout().lock().write_all(text.as_bytes()) {
        Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
        _ => Ok(()),
    }
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map_or_else(|| p.display().to_string(), |n| n.to_string_lossy().into())
}

impl DeployCommand {
    /// Runs the subcommand; errors carry the file or option that was wrong.
    pub fn run(self) -> anyhow::Result<()> {
        match self {
            Self::Eval {
                model,
                env,
                record,
                record_limit,
            } => {
                let bytes = load(&model)?;
                let m = Model::from_bytes(&bytes).map_err(|e| anyhow!("{e}"))?;
                let setup = env.setup()?;
                let built = setup.build()?;
                let view = setup.describe(&*built);
                let mut rec = record.as_ref().map(|_| Recorder::new(record_limit));
                let report = evaluate_model(&m, &setup, env.episodes, env.seed, rec.as_mut())
                    .with_context(|| format!("{} in {}", model.display(), setup.env))?;
                print(&render_eval(
                    &[(&file_name(&model), &report)],
                    &view,
                    env.seed,
                ))?;
                if let (Some(path), Some(rec)) = (&record, &rec) {
                    rec.save(path)
                        .with_context(|| format!("cannot write {}", path.display()))?;
                    eprintln!(
                        "recorded {} observations to {}",
                        rec.samples.len(),
                        path.display()
                    );
                }
                if let Some(path) = &env.json {
                    write_json(path, &report)?;
                }
                Ok(())
            }
            Self::Compare {
                reference,
                candidate,
                env,
                max_samples,
            } => {
                let (rb, cb) = (load(&reference)?, load(&candidate)?);
                let r = Model::from_bytes(&rb).map_err(|e| anyhow!("{e}"))?;
                let c = Model::from_bytes(&cb).map_err(|e| anyhow!("{e}"))?;
                let setup = env.setup()?;
                let built = setup.build()?;
                let view = setup.describe(&*built);
                let report = compare_models(&r, &c, &setup, env.episodes, env.seed, max_samples)
                    .with_context(|| {
                        format!(
                            "{} vs {} in {}",
                            reference.display(),
                            candidate.display(),
                            setup.env
                        )
                    })?;
                let mut text = render_eval(
                    &[
                        (&file_name(&reference), &report.reference),
                        (&file_name(&candidate), &report.candidate),
                    ],
                    &view,
                    env.seed,
                );
                text.push_str(&render_compare(&report));
                print(&text)?;
                if let Some(path) = &env.json {
                    write_json(path, &report)?;
                }
                Ok(())
            }
        }
    }
}
