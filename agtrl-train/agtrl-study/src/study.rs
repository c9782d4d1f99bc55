//! Studies: a grid of training runs and evaluations described by a TOML file.
//!
//! A study file (`studies/<name>.toml`; the study's name is the file stem) lists
//! experiments, seeds and evaluation conditions:
//!
//! ```toml
//! description = "AGTRL vs the mean-aggregation baseline on Spread"
//! seeds = [42, 123]                  # default: 42 123 456 789 1010 (the paper's)
//! reference = "agtrl"                # optional: the experiment `report` tests the others against
//!
//! [[experiments]]
//! name = "agtrl"                     # folder name: letters, digits, `-`, `_`, `.`
//! env = "spread"
//! algo = "ppo"                       # default "ppo"; passed to `agtrl train --algo` as is
//! ablations = []                     # `--ablation` values
//! agents = 3                         # optional `--agents`
//! steps = 2000                       # `--steps`
//! view = { radius = 0.5, fov = 360.0, dropout = 0.0 }   # optional `--radius/--fov/--dropout`
//! train_args = ["--n-envs", "2"]     # any other `agtrl train` flags
//!
//! [evaluation]
//! episodes = 20                      # `agtrl eval --episodes`
//! seed = 1                           # `agtrl eval --seed`: the same episodes for every method
//! drop_edges = [1, 3]                # one condition per value
//! comm_dropout = [0.1, 0.2]
//! agents = [5]
//! ```
//!
//! Unknown keys are errors. [`Study::plan`] expands the file into runs (experiment × seed,
//! experiments in file order, seeds in file order; run `i` of that list has *index* `i`)
//! with the run folder `<runs>/<study>/<experiment>/seed-<seed>`, and evaluations
//! (run × condition). The conditions are `base` (no perturbation) and one per listed value,
//! one factor at a time (`drop_edges=3`, `comm_dropout=0.1`, `agents=5`), each written to the
//! file `agtrl eval` names by default (`eval-ep20-s1-drop3.json`).
//!
//! **Sharding.** `--shard K/N` (0 ≤ K < N) keeps the runs whose index `i` has
//! `i mod N = K`, with all of their evaluations: N workers started with K = 0 … N−1 cover
//! every run exactly once, whatever order they run in.
//!
//! **States**, read from the run folder: a run is `missing` (no `config.json`), `partial`
//! (a run was started: `config.json`, maybe a checkpoint, but no final `model.safetensors`
//! or fewer logged steps than `config.json`'s target) or `done`. An evaluation is
//! `missing` (no file or not a finished evaluation) or `done`. A run whose folder is not
//! complete is `kept` when the study's last report (`results/<study>/summaries.json`) holds
//! it with every evaluation, for the same experiment settings and evaluation episodes
//! ([`crate::report::kept`]): `agtrl study run` leaves it alone and the next report keeps
//! it, so a study can be finished over several checkouts or machines that share `results/`.
//!
//! ```
//! use agtrl_study::study::Study;
//! use std::path::Path;
//!
//! let s = Study::parse("demo", r#"
//!     seeds = [1, 2, 3]
//!     [[experiments]]
//!     name = "agtrl"
//!     env = "spread"
//!     steps = 100
//!     [[experiments]]
//!     name = "mlp"
//!     env = "spread"
//!     ablations = ["no-graph"]
//!     steps = 100
//!     [evaluation]
//!     episodes = 10
//!     drop_edges = [1]
//! "#)?;
//! let plan = s.plan(Path::new("runs"))?;
//! assert_eq!(plan.runs.len(), 6);
//! assert_eq!(plan.runs[4].dir, Path::new("runs/demo/mlp/seed-2"));
//! assert_eq!(plan.runs[4].evals[1].file, "eval-ep10-s1-drop1.json");
//! let shard = plan.shard(1, 4)?;
//! assert_eq!(shard.iter().map(|r| r.index).collect::<Vec<_>>(), vec![1, 5]);
//! # Ok::<(), agtrl_study::study::StudyError>(())
//! ```

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// The paper's seeds, the default of every study.
pub const DEFAULT_SEEDS: [u64; 5] = [42, 123, 456, 789, 1010];

/// What is wrong with a study file or a request on it.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum StudyError {
    /// The file could not be read.
    #[error("cannot read {}: {source}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file is not valid TOML for a study (includes unknown keys).
    #[error("{study}: {message}")]
    Toml {
        /// The study.
        study: String,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("{study}: {message}")]
    Invalid {
        /// The study.
        study: String,
        /// What is wrong.
        message: String,
    },
    /// `--shard K/N` does not have 0 ≤ K < N.
    #[error("--shard {k}/{n}: need N >= 1 and 0 <= K < N")]
    Shard {
        /// K.
        k: usize,
        /// N.
        n: usize,
    },
}

/// The view options of an experiment (`agtrl train --radius/--fov/--dropout`).
#[derive(Clone, Debug, Default, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct ViewSpec {
    /// Communication radius.
    pub radius: Option<f32>,
    /// Field of view in degrees.
    pub fov: Option<f32>,
    /// Training-time communication dropout.
    pub dropout: Option<f32>,
}

impl ViewSpec {
    /// No option set.
    pub fn is_default(&self) -> bool {
        *self == ViewSpec::default()
    }
}

/// One experiment: a training configuration run once per seed.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Experiment {
    /// Name (the folder under the study's run folder).
    pub name: String,
    /// Environment (`agtrl train --env`).
    pub env: String,
    /// Learner (`agtrl train --algo`), passed on unchanged.
    #[serde(default = "default_algo")]
    pub algo: String,
    /// Ablations (`--ablation`, repeated).
    #[serde(default)]
    pub ablations: Vec<String>,
    /// Agents (`--agents`).
    pub agents: Option<usize>,
    /// Total environment steps (`--steps`).
    pub steps: u64,
    /// View options.
    #[serde(default)]
    pub view: ViewSpec,
    /// Further `agtrl train` flags, as on the command line.
    #[serde(default)]
    pub train_args: Vec<String>,
}

fn default_algo() -> String {
    "ppo".into()
}

/// The evaluation conditions.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSpec {
    /// Episodes per evaluation.
    pub episodes: usize,
    /// Evaluation seed (`agtrl eval --seed`), the same for every run: every method of a
    /// cell plays the same episodes.
    #[serde(default = "default_eval_seed")]
    pub seed: u64,
    /// `--drop-edges` values.
    #[serde(default)]
    pub drop_edges: Vec<usize>,
    /// `--comm-dropout` values.
    #[serde(default)]
    pub comm_dropout: Vec<f32>,
    /// `--agents` values.
    #[serde(default)]
    pub agents: Vec<usize>,
}

fn default_eval_seed() -> u64 {
    1
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StudyFile {
    #[serde(default)]
    description: String,
    seeds: Option<Vec<u64>>,
    reference: Option<String>,
    experiments: Vec<Experiment>,
    evaluation: EvaluationSpec,
}

/// A parsed, validated study.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Study {
    /// The study's name (its file stem).
    pub name: String,
    /// Free text.
    pub description: String,
    /// Seeds of every experiment.
    pub seeds: Vec<u64>,
    /// The experiment the report tests the others against (same environment).
    pub reference: Option<String>,
    /// The experiments, in file order.
    pub experiments: Vec<Experiment>,
    /// The evaluation conditions.
    pub evaluation: EvaluationSpec,
}

/// One evaluation condition (at most one perturbation).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Condition {
    /// `base`, `drop_edges=3`, `comm_dropout=0.1`, `agents=5`.
    pub name: String,
    /// `--drop-edges`.
    pub drop_edges: Option<usize>,
    /// `--comm-dropout`.
    pub comm_dropout: Option<f32>,
    /// `--agents`.
    pub agents: Option<usize>,
}

/// A run or evaluation's state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum State {
    /// Nothing there yet.
    Missing,
    /// Started, not finished.
    Partial,
    /// Finished.
    Done,
}

impl State {
    /// `missing`, `partial`, `done`.
    pub fn name(self) -> &'static str {
        match self {
            State::Missing => "missing",
            State::Partial => "partial",
            State::Done => "done",
        }
    }
}

/// One evaluation of a run.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PlannedEval {
    /// The condition.
    pub condition: Condition,
    /// File name in the run folder.
    pub file: String,
}

/// One training run (experiment × seed) and its evaluations.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PlannedRun {
    /// Position in the plan (the sharding key).
    pub index: usize,
    /// The experiment's name.
    pub experiment: String,
    /// The seed.
    pub seed: u64,
    /// The run folder.
    pub dir: PathBuf,
    /// `agtrl train` flags (without `--resume`).
    pub train_args: Vec<String>,
    /// Evaluation episodes.
    pub episodes: usize,
    /// Evaluation seed.
    pub eval_seed: u64,
    /// The evaluations, `base` first.
    pub evals: Vec<PlannedEval>,
}

/// A study expanded into runs.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Plan {
    /// The study's name.
    pub study: String,
    /// Every run, in index order.
    pub runs: Vec<PlannedRun>,
}

/// Flags a study sets itself (or that would break resuming); refused in `train_args`.
const RESERVED: [&str; 14] = [
    "--env",
    "--algo",
    "--ablation",
    "--agents",
    "--steps",
    "--seed",
    "--out",
    "--resume",
    "--max-updates",
    "--time-limit-min",
    "--radius",
    "--fov",
    "--dropout",
    "--quiet",
];

fn valid_name(s: &str) -> bool {
    !s.is_empty()
        && s != "."
        && s != ".."
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
}

impl Study {
    /// Reads and validates `path` (the study's name is the file stem).
    pub fn load(path: &Path) -> Result<Study, StudyError> {
        let text = std::fs::read_to_string(path).map_err(|source| StudyError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let name = path
            .file_stem()
            .and_then(|s| s.to_str())
            .unwrap_or("study")
            .to_string();
        Study::parse(&name, &text)
    }

    /// Parses and validates a study's TOML text.
    pub fn parse(name: &str, text: &str) -> Result<Study, StudyError> {
        let f: StudyFile = toml::from_str(text).map_err(|e| StudyError::Toml {
            study: name.to_string(),
            message: e.to_string(),
        })?;
        let study = Study {
            name: name.to_string(),
            description: f.description,
            seeds: f.seeds.unwrap_or_else(|| DEFAULT_SEEDS.to_vec()),
            reference: f.reference,
            experiments: f.experiments,
            evaluation: f.evaluation,
        };
        study.validate()?;
        Ok(study)
    }

    fn invalid(&self, message: String) -> StudyError {
        StudyError::Invalid {
            study: self.name.clone(),
            message,
        }
    }

    fn validate(&self) -> Result<(), StudyError> {
        if !valid_name(&self.name) {
            return Err(self.invalid(format!(
                "study name `{}`: use letters, digits, `-`, `_` or `.`",
                self.name
            )));
        }
        if self.experiments.is_empty() {
            return Err(self.invalid("no [[experiments]]".into()));
        }
        if self.seeds.is_empty() {
            return Err(self.invalid("seeds is empty".into()));
        }
        let mut seeds = self.seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() != self.seeds.len() {
            return Err(self.invalid(format!("seeds repeat: {:?}", self.seeds)));
        }
        for (i, e) in self.experiments.iter().enumerate() {
            if !valid_name(&e.name) {
                return Err(self.invalid(format!(
                    "experiment name `{}`: use letters, digits, `-`, `_` or `.`",
                    e.name
                )));
            }
            if self.experiments[..i].iter().any(|o| o.name == e.name) {
                return Err(self.invalid(format!("experiment `{}` appears twice", e.name)));
            }
            if e.steps == 0 {
                return Err(self.invalid(format!("experiment `{}`: steps must be > 0", e.name)));
            }
            if let Some(flag) = e.train_args.iter().find(|a| {
                let flag = a.split('=').next().unwrap_or(a);
                RESERVED.contains(&flag)
            }) {
                return Err(self.invalid(format!(
                    "experiment `{}`: train_args may not contain {flag} (the study sets it, or it would break resuming; view options go in `view`)",
                    e.name
                )));
            }
        }
        if let Some(r) = &self.reference
            && !self.experiments.iter().any(|e| &e.name == r)
        {
            return Err(self.invalid(format!("reference `{r}` is not an experiment")));
        }
        let ev = &self.evaluation;
        if ev.episodes == 0 {
            return Err(self.invalid("evaluation.episodes must be > 0".into()));
        }
        if let Some(p) = ev
            .comm_dropout
            .iter()
            .find(|p| !(p.is_finite() && (0.0..=1.0).contains(*p)))
        {
            return Err(self.invalid(format!("evaluation.comm_dropout {p} is not in [0, 1]")));
        }
        if ev.agents.contains(&0) {
            return Err(self.invalid("evaluation.agents must be > 0".into()));
        }
        let names: Vec<String> = self.conditions().into_iter().map(|c| c.name).collect();
        if let Some(d) = names
            .iter()
            .enumerate()
            .find(|(i, n)| names[..*i].contains(n))
        {
            return Err(self.invalid(format!("evaluation condition `{}` appears twice", d.1)));
        }
        Ok(())
    }

    /// The evaluation conditions: `base`, then each listed value (one factor at a time).
    pub fn conditions(&self) -> Vec<Condition> {
        let ev = &self.evaluation;
        let base = Condition {
            name: "base".into(),
            drop_edges: None,
            comm_dropout: None,
            agents: None,
        };
        let mut out = vec![base.clone()];
        out.extend(ev.drop_edges.iter().map(|&v| Condition {
            name: format!("drop_edges={v}"),
            drop_edges: Some(v),
            ..base.clone()
        }));
        out.extend(ev.comm_dropout.iter().map(|&v| Condition {
            name: format!("comm_dropout={v}"),
            comm_dropout: Some(v),
            ..base.clone()
        }));
        out.extend(ev.agents.iter().map(|&v| Condition {
            name: format!("agents={v}"),
            agents: Some(v),
            ..base.clone()
        }));
        out
    }

    /// The name `agtrl eval` gives this condition's JSON by default.
    pub fn eval_file(&self, c: &Condition) -> String {
        let mut s = format!(
            "eval-ep{}-s{}",
            self.evaluation.episodes, self.evaluation.seed
        );
        if let Some(v) = c.comm_dropout {
            s.push_str(&format!("-dropout{v}"));
        }
        if let Some(v) = c.drop_edges {
            s.push_str(&format!("-drop{v}"));
        }
        if let Some(v) = c.agents {
            s.push_str(&format!("-agents{v}"));
        }
        s.push_str(".json");
        s
    }

    /// The `agtrl train` flags of one run (without `--resume`).
    pub fn train_args(&self, e: &Experiment, seed: u64, dir: &Path) -> Vec<String> {
        let mut a: Vec<String> = vec![
            "--env".into(),
            e.env.clone(),
            "--algo".into(),
            e.algo.clone(),
        ];
        for ab in &e.ablations {
            a.extend(["--ablation".into(), ab.clone()]);
        }
        if let Some(n) = e.agents {
            a.extend(["--agents".into(), n.to_string()]);
        }
        a.extend(["--steps".into(), e.steps.to_string()]);
        a.extend(["--seed".into(), seed.to_string()]);
        if let Some(v) = e.view.radius {
            a.extend(["--radius".into(), v.to_string()]);
        }
        if let Some(v) = e.view.fov {
            a.extend(["--fov".into(), v.to_string()]);
        }
        if let Some(v) = e.view.dropout {
            a.extend(["--dropout".into(), v.to_string()]);
        }
        a.extend(e.train_args.iter().cloned());
        a.extend(["--out".into(), dir.display().to_string()]);
        a
    }

    /// Expands the study into runs under `runs_root` (see the module docs).
    pub fn plan(&self, runs_root: &Path) -> Result<Plan, StudyError> {
        let conditions = self.conditions();
        let mut runs = Vec::new();
        for e in &self.experiments {
            for &seed in &self.seeds {
                let dir = runs_root
                    .join(&self.name)
                    .join(&e.name)
                    .join(format!("seed-{seed}"));
                runs.push(PlannedRun {
                    index: runs.len(),
                    experiment: e.name.clone(),
                    seed,
                    train_args: self.train_args(e, seed, &dir),
                    dir,
                    episodes: self.evaluation.episodes,
                    eval_seed: self.evaluation.seed,
                    evals: conditions
                        .iter()
                        .map(|c| PlannedEval {
                            condition: c.clone(),
                            file: self.eval_file(c),
                        })
                        .collect(),
                });
            }
        }
        Ok(Plan {
            study: self.name.clone(),
            runs,
        })
    }

    /// The experiment called `name`.
    pub fn experiment(&self, name: &str) -> Option<&Experiment> {
        self.experiments.iter().find(|e| e.name == name)
    }
}

impl Plan {
    /// The runs of shard `k` of `n` (index mod n = k).
    pub fn shard(&self, k: usize, n: usize) -> Result<Vec<&PlannedRun>, StudyError> {
        if n == 0 || k >= n {
            return Err(StudyError::Shard { k, n });
        }
        Ok(self.runs.iter().filter(|r| r.index % n == k).collect())
    }
}

/// Parses `K/N`.
pub fn parse_shard(s: &str) -> Result<(usize, usize), String> {
    let (k, n) = s
        .split_once('/')
        .ok_or_else(|| format!("--shard `{s}`: expected K/N, e.g. 0/4"))?;
    let k: usize = k
        .trim()
        .parse()
        .map_err(|_| format!("--shard `{s}`: K is not a number"))?;
    let n: usize = n
        .trim()
        .parse()
        .map_err(|_| format!("--shard `{s}`: N is not a number"))?;
    if n == 0 || k >= n {
        return Err(format!("--shard `{s}`: need N >= 1 and 0 <= K < N"));
    }
    Ok((k, n))
}

#[derive(Deserialize)]
struct ConfigSteps {
    steps: u64,
}

/// The last `env_steps` logged in `metrics.csv` (0 without rows).
pub fn logged_steps(dir: &Path) -> u64 {
    let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap_or_default();
    text.lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(1)?.parse::<u64>().ok())
        .last()
        .unwrap_or(0)
}

/// The state of a run folder (module docs).
pub fn run_state(dir: &Path) -> State {
    let Ok(text) = std::fs::read_to_string(dir.join("config.json")) else {
        return State::Missing;
    };
    let Ok(cfg) = serde_json::from_str::<ConfigSteps>(&text) else {
        return State::Partial;
    };
    if dir.join("model.safetensors").exists() && logged_steps(dir) >= cfg.steps {
        State::Done
    } else {
        State::Partial
    }
}

#[derive(Deserialize)]
struct EvalNumbers {
    episodes: usize,
    mean_return: f64,
}

/// The state of an evaluation file: done when it holds a finished evaluation.
pub fn eval_state(path: &Path) -> State {
    let Ok(text) = std::fs::read_to_string(path) else {
        return State::Missing;
    };
    match serde_json::from_str::<EvalNumbers>(&text) {
        Ok(e) if e.episodes > 0 && e.mean_return.is_finite() => State::Done,
        _ => State::Missing,
    }
}

/// A run's state and its evaluations' states.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RunStatus {
    /// The run.
    pub run: PlannedRun,
    /// Its training state.
    pub state: State,
    /// Each evaluation's state, in `run.evals` order.
    pub evals: Vec<State>,
    /// The run's folder is not finished but the study's last report holds its complete
    /// summary ([`crate::report::kept`]): nothing is left to do for it.
    pub kept: bool,
}

impl RunStatus {
    /// Reads the states of `run` from its folder.
    pub fn read(run: &PlannedRun) -> RunStatus {
        RunStatus {
            state: run_state(&run.dir),
            evals: run
                .evals
                .iter()
                .map(|e| eval_state(&run.dir.join(&e.file)))
                .collect(),
            run: run.clone(),
            kept: false,
        }
    }

    /// [`Self::read`], with `kept` set when `kept` holds the run and its folder is not
    /// complete.
    pub fn read_with(run: &PlannedRun, kept: &[crate::report::RunSummary]) -> RunStatus {
        let mut s = Self::read(run);
        s.kept = !s.folder_complete()
            && kept
                .iter()
                .any(|k| k.experiment == run.experiment && k.seed == run.seed);
        s
    }

    fn folder_complete(&self) -> bool {
        self.state == State::Done && self.evals.iter().all(|s| *s == State::Done)
    }

    /// Nothing left to do: training and every evaluation done, or the run is kept.
    pub fn complete(&self) -> bool {
        self.kept || self.folder_complete()
    }
}

/// The `agtrl study plan` table: one line per run with its evaluations' states.
pub fn render_status(statuses: &[RunStatus]) -> String {
    let mut out = format!(
        "{:>5}  {:<24} {:>6}  {:<8} evaluations (done/all)  folder\n",
        "index", "experiment", "seed", "training"
    );
    let (mut runs_done, mut evals_done, mut evals_all) = (0, 0, 0);
    for s in statuses {
        let done = if s.kept {
            s.evals.len()
        } else {
            s.evals.iter().filter(|e| **e == State::Done).count()
        };
        runs_done += usize::from(s.kept || s.state == State::Done);
        evals_done += done;
        evals_all += s.evals.len();
        let missing: Vec<&str> = s
            .run
            .evals
            .iter()
            .zip(&s.evals)
            .filter(|(_, st)| !s.kept && **st != State::Done)
            .map(|(e, _)| e.condition.name.as_str())
            .collect();
        let detail = if missing.is_empty() {
            String::new()
        } else {
            format!(" missing: {}", missing.join(" "))
        };
        let state = if s.kept { "kept" } else { s.state.name() };
        out.push_str(&format!(
            "{:>5}  {:<24} {:>6}  {:<8} {:>3}/{:<3}{}  {}\n",
            s.run.index,
            s.run.experiment,
            s.run.seed,
            state,
            done,
            s.evals.len(),
            detail,
            s.run.dir.display()
        ));
    }
    out.push_str(&format!(
        "runs done {runs_done}/{}, evaluations done {evals_done}/{evals_all}\n",
        statuses.len()
    ));
    out
}
