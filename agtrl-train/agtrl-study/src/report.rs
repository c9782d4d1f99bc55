//! `agtrl study report`: tables and figures of a study, from the summaries of its runs.
//!
//! [`collect`] reads every finished run folder of a plan into [`Summaries`] (each run's
//! evaluations and its learning curve, at most [`CURVE_POINTS`] points), and takes the
//! runs whose folders are gone from the previous report's summaries ([`kept`]), so a study
//! can be completed over several machines or checkouts that share only `results/`;
//! [`write`] turns them into `results/<study>/`:
//!
//! | file | content |
//! |---|---|
//! | `summaries.json` | the collected summaries: `write` regenerates everything below from it alone |
//! | `table.md`, `table.csv`, `table.json` | per experiment × condition: seeds, mean ± sample std of the mean per-agent return, its 95 % t-interval, the success measure's mean ± std |
//! | `stats.json`, in `table.md` | with a `reference` experiment: `agtrl stats` of the mean return per condition, the reference against every experiment of its environment, on the seeds all of them have |
//! | `curves-<env>.png` | learning curves: mean ± std over seeds of the logged return per update |
//! | `box-<condition>.png` | per experiment, the per-seed mean returns of one condition (box = quartiles, line = median, whiskers = range, dots = seeds) |
//!
//! Output is byte-for-byte reproducible: maps are sorted, numbers in Markdown and CSV
//! have a fixed number of decimals, JSON numbers are written in shortest round-trip form,
//! figures use the bundled font ([`crate::figures`]).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::stats::{self, Input, Report};
use crate::study::{Experiment, Plan, State, Study, ViewSpec, run_state};

/// Most points of a learning curve kept in the summaries.
pub const CURVE_POINTS: usize = 200;

/// Why a report could not be written.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ReportError {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file is not what agtrl writes.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// No finished run to report on.
    #[error("study `{0}`: no finished run with an evaluation; run `agtrl study run` first")]
    Empty(String),
    /// A figure could not be drawn.
    #[error("{}: {message}", path.display())]
    Figure {
        /// The figure.
        path: PathBuf,
        /// The drawing error.
        message: String,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> ReportError + '_ {
    move |source| ReportError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// One evaluation's numbers (the fields of an `eval*.json` the report uses).
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct EvalNumbers {
    /// Episodes.
    pub episodes: usize,
    /// Mean per-agent return.
    pub mean_return: f64,
    /// Std of the per-episode return.
    pub std_return: f64,
    /// POL, capture rate or win rate.
    pub success: f64,
    /// Its name.
    pub success_name: String,
}

/// One logged update: `[env_steps, mean_return, success]` (NaN where nothing was logged
/// becomes `null`).
pub type CurvePoint = (u64, Option<f64>, Option<f64>);

/// What the report keeps of one finished run.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct RunSummary {
    /// The experiment.
    pub experiment: String,
    /// The seed.
    pub seed: u64,
    /// Learning curve, at most [`CURVE_POINTS`] updates (evenly strided, last kept).
    pub curve: Vec<CurvePoint>,
    /// Condition name → evaluation.
    pub evals: BTreeMap<String, EvalNumbers>,
}

/// One experiment's identity in the summaries.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct ExperimentInfo {
    /// Name.
    pub name: String,
    /// Environment.
    pub env: String,
    /// Learner.
    pub algo: String,
    /// Ablations.
    pub ablations: Vec<String>,
    /// Training steps.
    pub steps: u64,
    /// `--agents`, if set.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agents: Option<usize>,
    /// The view options, if any is set.
    #[serde(default, skip_serializing_if = "ViewSpec::is_default")]
    pub view: ViewSpec,
    /// Further `agtrl train` flags.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub train_args: Vec<String>,
}

impl ExperimentInfo {
    /// What a summary records of `e`.
    pub fn of(e: &Experiment) -> ExperimentInfo {
        ExperimentInfo {
            name: e.name.clone(),
            env: e.env.clone(),
            algo: e.algo.clone(),
            ablations: e.ablations.clone(),
            steps: e.steps,
            agents: e.agents,
            view: e.view.clone(),
            train_args: e.train_args.clone(),
        }
    }
}

/// Everything the tables and figures are made from.
#[derive(Clone, Debug, Deserialize, Serialize, PartialEq)]
pub struct Summaries {
    /// The study.
    pub study: String,
    /// Its description.
    pub description: String,
    /// The reference experiment, if any.
    pub reference: Option<String>,
    /// Evaluation episodes and seed.
    pub eval_episodes: usize,
    /// Evaluation seed.
    pub eval_seed: u64,
    /// The seeds of the study.
    pub seeds: Vec<u64>,
    /// Experiments in study order.
    pub experiments: Vec<ExperimentInfo>,
    /// Condition names in study order.
    pub conditions: Vec<String>,
    /// Finished runs in plan order.
    pub runs: Vec<RunSummary>,
}

fn opt(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// Reads `metrics.csv` columns `env_steps` (1), `mean_return` (5), `success` (6).
fn read_curve(dir: &Path) -> Result<Vec<CurvePoint>, ReportError> {
    let path = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(io(&path))?;
    let mut rows = Vec::new();
    for (i, line) in text.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || ReportError::Parse {
            path: path.clone(),
            message: format!("line {}: not a metrics row", i + 1),
        };
        if f.len() < 7 {
            return Err(bad());
        }
        let steps: u64 = f[1].parse().map_err(|_| bad())?;
        let num = |s: &str| s.parse::<f64>().ok().and_then(opt);
        rows.push((steps, num(f[5]), num(f[6])));
    }
    if rows.len() <= CURVE_POINTS {
        return Ok(rows);
    }
    let stride = rows.len().div_ceil(CURVE_POINTS);
    let last = rows.len() - 1;
    Ok(rows
        .into_iter()
        .enumerate()
        .filter(|(i, _)| (i + 1) % stride == 0 || *i == last)
        .map(|(_, r)| r)
        .collect())
}

/// The runs of an earlier report (`results/<study>/summaries.json`, if there is one) that
/// still describe `study`: the same evaluation episodes and seed, an experiment of the same
/// name and settings, a seed of the study, and every condition of the study evaluated.
/// These are *kept*: the run folder may be gone (another machine, a cleaned disk), and
/// `agtrl study run` does not train them again. Errors only on an unreadable file.
pub fn kept(study: &Study, results_dir: &Path) -> Result<Vec<RunSummary>, ReportError> {
    let path = results_dir.join("summaries.json");
    if !path.exists() {
        return Ok(Vec::new());
    }
    let old = read_summaries(&path)?;
    if old.eval_episodes != study.evaluation.episodes || old.eval_seed != study.evaluation.seed {
        return Ok(Vec::new());
    }
    let conditions: Vec<String> = study.conditions().into_iter().map(|c| c.name).collect();
    let same = |name: &str| {
        let now = study.experiment(name).map(ExperimentInfo::of);
        now.is_some() && old.experiments.iter().find(|e| e.name == name) == now.as_ref()
    };
    Ok(old
        .runs
        .into_iter()
        .filter(|r| {
            same(&r.experiment)
                && study.seeds.contains(&r.seed)
                && conditions.iter().all(|c| r.evals.contains_key(c))
        })
        .collect())
}

/// Reads every finished run of `plan` (training done; evaluations that are done); a run
/// whose folder is not finished but which `kept` holds (see [`kept`]) comes from there.
pub fn collect(study: &Study, plan: &Plan, kept: &[RunSummary]) -> Result<Summaries, ReportError> {
    let mut runs = Vec::new();
    for r in &plan.runs {
        if run_state(&r.dir) != State::Done {
            if let Some(k) = kept
                .iter()
                .find(|k| k.experiment == r.experiment && k.seed == r.seed)
            {
                runs.push(k.clone());
            }
            continue;
        }
        let mut evals = BTreeMap::new();
        for e in &r.evals {
            let path = r.dir.join(&e.file);
            if !path.exists() {
                continue;
            }
            let text = std::fs::read_to_string(&path).map_err(io(&path))?;
            let n: EvalNumbers = serde_json::from_str(&text).map_err(|e| ReportError::Parse {
                path: path.clone(),
                message: e.to_string(),
            })?;
            if !(n.mean_return.is_finite() && n.success.is_finite()) {
                return Err(ReportError::Parse {
                    path,
                    message: "a non-finite return or success".into(),
                });
            }
            evals.insert(e.condition.name.clone(), n);
        }
        runs.push(RunSummary {
            experiment: r.experiment.clone(),
            seed: r.seed,
            curve: read_curve(&r.dir)?,
            evals,
        });
    }
    if runs.iter().all(|r| r.evals.is_empty()) {
        return Err(ReportError::Empty(study.name.clone()));
    }
    Ok(Summaries {
        study: study.name.clone(),
        description: study.description.clone(),
        reference: study.reference.clone(),
        eval_episodes: study.evaluation.episodes,
        eval_seed: study.evaluation.seed,
        seeds: study.seeds.clone(),
        experiments: study.experiments.iter().map(ExperimentInfo::of).collect(),
        conditions: study.conditions().into_iter().map(|c| c.name).collect(),
        runs,
    })
}

/// Mean and sample std (`None` for one value).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Sample standard deviation.
    pub std: Option<f64>,
}

fn spread(x: &[f64]) -> Spread {
    Spread {
        mean: stats::mean(x),
        std: (x.len() > 1).then(|| stats::sample_std(x)),
    }
}

/// One table row: an experiment under one condition.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct TableRow {
    /// The experiment.
    pub experiment: String,
    /// Its environment.
    pub env: String,
    /// The condition.
    pub condition: String,
    /// Seeds with this evaluation, in study order.
    pub seeds: Vec<u64>,
    /// Mean per-agent return over seeds.
    pub mean_return: Spread,
    /// Its 95 % t-interval (`None` with one seed).
    pub ci95: Option<(f64, f64)>,
    /// Success measure over seeds.
    pub success: Spread,
    /// Its name.
    pub success_name: String,
    /// Each seed's mean return, in `seeds` order.
    pub per_seed_return: Vec<f64>,
}

/// The per-seed values of `experiment` under `condition`, in study seed order.
fn values<'a>(s: &'a Summaries, experiment: &str, condition: &str) -> Vec<(u64, &'a EvalNumbers)> {
    s.runs
        .iter()
        .filter(|r| r.experiment == experiment)
        .filter_map(|r| r.evals.get(condition).map(|e| (r.seed, e)))
        .collect()
}

/// The table rows: experiments in study order, conditions in study order; cells without
/// any finished evaluation are left out.
pub fn table(s: &Summaries) -> Vec<TableRow> {
    let mut rows = Vec::new();
    for e in &s.experiments {
        for c in &s.conditions {
            let v = values(s, &e.name, c);
            if v.is_empty() {
                continue;
            }
            let ret: Vec<f64> = v.iter().map(|(_, e)| e.mean_return).collect();
            let succ: Vec<f64> = v.iter().map(|(_, e)| e.success).collect();
            rows.push(TableRow {
                experiment: e.name.clone(),
                env: e.env.clone(),
                condition: c.clone(),
                seeds: v.iter().map(|(s, _)| *s).collect(),
                mean_return: spread(&ret),
                ci95: (ret.len() > 1).then(|| {
                    let ci = stats::t_interval(&ret);
                    (ci.lo, ci.hi)
                }),
                success: spread(&succ),
                success_name: v[0].1.success_name.clone(),
                per_seed_return: ret,
            });
        }
    }
    rows
}

/// The experiments of `members` tested under condition `c`: those with a result for every
/// seed the reference has there (a run that failed, e.g. a diverged learner, has none), and
/// the others with their seed counts, left out so that one method's failures do not shrink
/// every comparison to the seeds all methods share.
fn tested<'a>(
    s: &Summaries,
    members: &[&'a str],
    reference: &str,
    c: &str,
) -> (Vec<&'a str>, Vec<(&'a str, usize)>) {
    let seeds = |m: &str| -> Vec<u64> { values(s, m, c).into_iter().map(|(k, _)| k).collect() };
    let want = seeds(reference);
    let (mut yes, mut no) = (Vec::new(), Vec::new());
    for &m in members {
        let have = seeds(m);
        if want.iter().all(|k| have.contains(k)) {
            yes.push(m);
        } else {
            no.push((m, have.len()));
        }
    }
    (yes, no)
}

/// The experiments of the reference's environment (none if there is no such reference).
fn env_members<'a>(s: &'a Summaries, reference: &str) -> Vec<&'a str> {
    let env = s
        .experiments
        .iter()
        .find(|e| e.name == reference)
        .map(|e| e.env.as_str());
    s.experiments
        .iter()
        .filter(|e| Some(e.env.as_str()) == env)
        .map(|e| e.name.as_str())
        .collect()
}

/// `agtrl stats` per condition: the reference against every other experiment of its
/// environment that has every seed the reference has there (the others are left out and
/// named in `table.md`), on those seeds (at least 2; else the condition is left out).
/// Higher return is better.
pub fn condition_stats(s: &Summaries) -> BTreeMap<String, Report> {
    let mut out = BTreeMap::new();
    let Some(reference) = &s.reference else {
        return out;
    };
    let members = env_members(s, reference);
    for c in &s.conditions {
        let (members, _) = tested(s, &members, reference, c);
        let per: Vec<BTreeMap<u64, f64>> = members
            .iter()
            .map(|m| {
                values(s, m, c)
                    .into_iter()
                    .map(|(seed, e)| (seed, e.mean_return))
                    .collect()
            })
            .collect();
        let common: Vec<u64> = s
            .seeds
            .iter()
            .copied()
            .filter(|seed| per.iter().all(|p| p.contains_key(seed)))
            .collect();
        if common.len() < 2 || members.len() < 2 {
            continue;
        }
        let input = Input {
            higher_is_better: true,
            reference: reference.clone(),
            scores: members
                .iter()
                .zip(&per)
                .map(|(m, p)| (m.to_string(), common.iter().map(|s| p[s]).collect()))
                .collect(),
        };
        if let Ok(r) = stats::analyse(&input) {
            out.insert(c.clone(), r);
        }
    }
    out
}

fn f4(x: f64) -> String {
    format!("{x:.4}")
}

fn opt4(x: Option<f64>) -> String {
    x.map(f4).unwrap_or_else(|| "-".into())
}

fn pm(s: &Spread) -> String {
    match s.std {
        Some(sd) => format!("{} ± {}", f4(s.mean), f4(sd)),
        None => f4(s.mean),
    }
}

fn seeds_list(seeds: &[u64]) -> String {
    seeds
        .iter()
        .map(u64::to_string)
        .collect::<Vec<_>>()
        .join(" ")
}

fn render_csv(rows: &[TableRow]) -> String {
    let mut out = String::from(
        "experiment,env,condition,n_seeds,seeds,mean_return,std_return,ci95_lo,ci95_hi,success_name,success_mean,success_std\n",
    );
    for r in rows {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{}\n",
            r.experiment,
            r.env,
            r.condition,
            r.seeds.len(),
            seeds_list(&r.seeds),
            f4(r.mean_return.mean),
            r.mean_return.std.map(f4).unwrap_or_default(),
            r.ci95.map(|c| f4(c.0)).unwrap_or_default(),
            r.ci95.map(|c| f4(c.1)).unwrap_or_default(),
            r.success_name,
            f4(r.success.mean),
            r.success.std.map(f4).unwrap_or_default(),
        ));
    }
    out
}

fn render_md(s: &Summaries, rows: &[TableRow], st: &BTreeMap<String, Report>) -> String {
    let mut out = format!("# Study `{}`\n\n", s.study);
    if !s.description.is_empty() {
        out.push_str(&format!("{}\n\n", s.description));
    }
    out.push_str(&format!(
        "Evaluation: {} greedy episodes per run and condition, evaluation seed {} (the same episodes for every method). Seeds: {}.\n\n",
        s.eval_episodes,
        s.eval_seed,
        seeds_list(&s.seeds)
    ));
    out.push_str("| experiment | env | algo | ablations | steps |\n|---|---|---|---|---|\n");
    for e in &s.experiments {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} |\n",
            e.name,
            e.env,
            e.algo,
            if e.ablations.is_empty() {
                "-".to_string()
            } else {
                e.ablations.join(", ")
            },
            e.steps
        ));
    }
    out.push_str("\n## Mean per-agent return over seeds\n\nmean ± sample std over seeds; 95 % CI: t-interval of the mean over seeds.\n\n");
    out.push_str(
        "| experiment | condition | n | return | 95 % CI | success |\n|---|---|---|---|---|---|\n",
    );
    for r in rows {
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} {} |\n",
            r.experiment,
            r.condition,
            r.seeds.len(),
            pm(&r.mean_return),
            r.ci95
                .map(|(lo, hi)| format!("[{}, {}]", f4(lo), f4(hi)))
                .unwrap_or_else(|| "-".into()),
            r.success_name,
            pm(&r.success)
        ));
    }
    if !st.is_empty() {
        let reference = s.reference.as_deref().unwrap_or("");
        out.push_str(&format!(
            "\n## Paired tests: `{reference}` against each experiment of its environment\n\n\
             Mean per-agent return, paired by seed. p(t): paired two-sided t-test; p(W): exact two-sided \
             Wilcoxon signed-rank (zero differences dropped); d: Cohen's d_z; P(better): probability of \
             improvement of `{reference}`. With n seeds the smallest possible p(W) is 2/2^n: \
             **with 5 seeds the smallest exact two-sided Wilcoxon p is 0.0625**, so p(W) < 0.05 cannot \
             occur with 5 seeds.\n\n"
        ));
        let members = env_members(s, reference);
        for (c, r) in st {
            let (_, left_out) = tested(s, &members, reference, c);
            out.push_str(&format!(
                "### {c} ({} seeds; Friedman p {}; Nemenyi CD {})\n\n",
                r.n_seeds,
                r.friedman
                    .as_ref()
                    .map(|f| f4(f.p))
                    .unwrap_or_else(|| "-".into()),
                f4(r.nemenyi.cd)
            ));
            out.push_str("| vs | mean (ref) | mean (other) | p(t) | p(W) | min p(W) | d | P(better) |\n|---|---|---|---|---|---|---|---|\n");
            for p in &r.pairwise {
                out.push_str(&format!(
                    "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
                    p.b,
                    f4(p.mean_a),
                    f4(p.mean_b),
                    opt4(p.p_t),
                    opt4(p.p_wilcoxon),
                    opt4(p.p_wilcoxon_min),
                    opt4(p.cohens_d),
                    f4(r.prob_improvement[&p.b])
                ));
            }
            if !left_out.is_empty() {
                let list: Vec<String> = left_out
                    .iter()
                    .map(|(m, n)| format!("`{m}` ({n} of {} seeds)", r.n_seeds))
                    .collect();
                out.push_str(&format!(
                    "\nNot tested (runs missing, e.g. failed): {}.\n",
                    list.join(", ")
                ));
            }
            out.push('\n');
        }
    }
    out.push_str("\n## Figures\n\n");
    for env in envs(s) {
        out.push_str(&format!(
            "- `{}`: learning curves (mean ± std over seeds of the logged return)\n",
            curves_file(&env)
        ));
    }
    for c in &s.conditions {
        out.push_str(&format!(
            "- `{}`: per-seed mean returns under `{c}`\n",
            box_file(c)
        ));
    }
    out
}

fn envs(s: &Summaries) -> Vec<String> {
    let mut v: Vec<String> = s.experiments.iter().map(|e| e.env.clone()).collect();
    v.sort();
    v.dedup();
    v
}

/// The learning-curve file of an environment (`smac:5m_vs_6m` → `curves-smac-5m_vs_6m.png`:
/// no `:` in file names, which some file systems refuse).
pub fn curves_file(env: &str) -> String {
    format!("curves-{}.png", env.replace(':', "-"))
}

/// The box plot file of a condition (`=` becomes `-`).
pub fn box_file(condition: &str) -> String {
    format!("box-{}.png", condition.replace('=', "-"))
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ReportError> {
    std::fs::write(path, bytes).map_err(io(path))
}

/// Writes every output (module docs) of `s` into `dir`; returns the files written.
pub fn write(s: &Summaries, dir: &Path) -> Result<Vec<PathBuf>, ReportError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let rows = table(s);
    let st = condition_stats(s);
    let mut files = Vec::new();
    let mut put = |name: &str, bytes: Vec<u8>| -> Result<(), ReportError> {
        let p = dir.join(name);
        write_file(&p, &bytes)?;
        files.push(p);
        Ok(())
    };
    put("summaries.json", json(s))?;
    put("table.json", json(&rows))?;
    put("table.csv", render_csv(&rows).into_bytes())?;
    put("table.md", render_md(s, &rows, &st).into_bytes())?;
    if !st.is_empty() {
        put("stats.json", json(&st))?;
    }
    for env in envs(s) {
        let p = dir.join(curves_file(&env));
        crate::figures::learning_curves(s, &env, &p).map_err(|message| ReportError::Figure {
            path: p.clone(),
            message,
        })?;
        files.push(p);
    }
    for c in &s.conditions {
        if s.runs.iter().all(|r| !r.evals.contains_key(c)) {
            continue;
        }
        let p = dir.join(box_file(c));
        crate::figures::box_plot(s, c, &p).map_err(|message| ReportError::Figure {
            path: p.clone(),
            message,
        })?;
        files.push(p);
    }
    Ok(files)
}

/// Reads `summaries.json` written by [`write`].
pub fn read_summaries(path: &Path) -> Result<Summaries, ReportError> {
    let text = std::fs::read_to_string(path).map_err(io(path))?;
    serde_json::from_str(&text).map_err(|e| ReportError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Pretty JSON and a newline: the report's one JSON style.
fn json<T: Serialize>(v: &T) -> Vec<u8> {
    let mut t = serde_json::to_string_pretty(v).expect("report values serialise");
    t.push('\n');
    t.into_bytes()
}

/// One point of a mean learning curve: `(env_steps, mean, std)` over seeds.
pub type CurveMean = (u64, f64, f64);

/// The per-experiment learning curve: for every logged `env_steps`, the mean and std of
/// the return over the seeds that logged a finite return there.
pub fn mean_curve(s: &Summaries, experiment: &str) -> Vec<CurveMean> {
    let mut at: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for r in s.runs.iter().filter(|r| r.experiment == experiment) {
        for (steps, ret, _) in &r.curve {
            if let Some(v) = ret {
                at.entry(*steps).or_default().push(*v);
            }
        }
    }
    at.into_iter()
        .map(|(x, v)| {
            let sd = if v.len() > 1 {
                stats::sample_std(&v)
            } else {
                0.0
            };
            (x, stats::mean(&v), sd)
        })
        .collect()
}

/// The per-seed mean returns of `experiment` under `condition`.
pub fn per_seed(s: &Summaries, experiment: &str, condition: &str) -> Vec<f64> {
    values(s, experiment, condition)
        .into_iter()
        .map(|(_, e)| e.mean_return)
        .collect()
}
