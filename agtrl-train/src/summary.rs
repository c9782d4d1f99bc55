//! `agtrl summary`: the multi-seed table. Every run folder holds its evaluations as
//! `eval*.json` (`eval.json` from the end of training, `eval-ep100-s1-dropout0.4.json` from
//! `agtrl eval`); this groups them by experiment (environment, learner, ablations) and
//! evaluation condition (the file name) and reports the mean and spread over seeds.
//!
//! ```
//! use agtrl_train::summary::{RunEvals, render, summarise};
//!
//! let dir = tempfile::tempdir()?;
//! for (seed, ret) in [(42, -7.0), (123, -8.0)] {
//!     let run = dir.path().join(format!("spread-{seed}"));
//!     std::fs::create_dir(&run)?;
//!     std::fs::write(run.join("config.json"),
//!         format!(r#"{{"env": "spread", "algo": "ppo", "ablations": [], "seed": {seed}}}"#))?;
//!     std::fs::write(run.join("eval.json"), format!(
//!         r#"{{"episodes": 100, "mean_return": {ret}, "std_return": 1.0,
//!             "success": 0.9, "success_name": "POL"}}"#))?;
//! }
//! let runs = [dir.path().join("spread-42"), dir.path().join("spread-123")];
//! let loaded = runs.iter().map(|r| RunEvals::load(r)).collect::<Result<Vec<_>, _>>()?;
//! let rows = summarise(&loaded);
//! assert_eq!(rows[0].seeds, vec![42, 123]);
//! assert_eq!(rows[0].mean_return.mean, -7.5);
//! assert!(render(&rows).contains("-7.500 ± 0.707"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

/// Why a run folder could not be summarised.
#[derive(Debug, thiserror::Error)]
pub enum SummaryError {
    /// A file could not be read.
    #[error("cannot read {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A file is not the JSON agtrl writes.
    #[error("{}: {message}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// The run folder holds no evaluation.
    #[error("{}: no eval*.json in this run folder (run `agtrl eval --run {}` first)", .0.display(), .0.display())]
    NoEvals(PathBuf),
}

/// One evaluation file's numbers.
#[derive(Clone, Debug, PartialEq, Deserialize)]
pub struct EvalFile {
    /// Evaluation episodes.
    pub episodes: usize,
    /// Mean per-agent return over the episodes.
    pub mean_return: f64,
    /// POL (Spread), capture rate (tag) or win rate (SMAC).
    pub success: f64,
    /// The name of `success`.
    pub success_name: String,
}

/// A run folder's identity and every evaluation it holds.
#[derive(Clone, Debug, PartialEq)]
pub struct RunEvals {
    /// The folder.
    pub dir: PathBuf,
    /// Environment, learner and ablations: runs that share it are seeds of one experiment.
    pub experiment: String,
    /// The run's seed.
    pub seed: u64,
    /// Condition (file stem, e.g. `eval` or `eval-ep100-s1-dropout0.4`) → numbers.
    pub evals: BTreeMap<String, EvalFile>,
}

#[derive(Deserialize)]
struct ConfigFields {
    env: String,
    #[serde(default)]
    algo: Option<String>,
    #[serde(default)]
    ablations: Vec<String>,
    seed: u64,
}

fn read(path: &Path) -> Result<String, SummaryError> {
    std::fs::read_to_string(path).map_err(|source| SummaryError::Read {
        path: path.to_path_buf(),
        source,
    })
}

fn parse<T: for<'de> Deserialize<'de>>(path: &Path, text: &str) -> Result<T, SummaryError> {
    serde_json::from_str(text).map_err(|e| SummaryError::Parse {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

impl RunEvals {
    /// Reads `dir/config.json` and every `dir/eval*.json`.
    pub fn load(dir: &Path) -> Result<Self, SummaryError> {
        let config_path = dir.join(crate::run::files::CONFIG);
        let c: ConfigFields = parse(&config_path, &read(&config_path)?)?;
        let mut experiment = format!("{} {}", c.env, c.algo.as_deref().unwrap_or("ppo"));
        if !c.ablations.is_empty() {
            experiment.push_str(&format!(" [{}]", c.ablations.join(",")));
        }
        let entries = std::fs::read_dir(dir).map_err(|source| SummaryError::Read {
            path: dir.to_path_buf(),
            source,
        })?;
        let mut evals = BTreeMap::new();
        for entry in entries {
            let path = entry
                .map_err(|source| SummaryError::Read {
                    path: dir.to_path_buf(),
                    source,
                })?
                .path();
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            let Some(stem) = name.strip_suffix(".json") else {
                continue;
            };
            if stem != "eval" && !stem.starts_with("eval-") {
                continue;
            }
            let e: EvalFile = parse(&path, &read(&path)?)?;
            if !e.mean_return.is_finite() || !e.success.is_finite() {
                return Err(SummaryError::Parse {
                    path,
                    message: "a non-finite return or success".into(),
                });
            }
            evals.insert(stem.to_string(), e);
        }
        if evals.is_empty() {
            return Err(SummaryError::NoEvals(dir.to_path_buf()));
        }
        Ok(RunEvals {
            dir: dir.to_path_buf(),
            experiment,
            seed: c.seed,
            evals,
        })
    }
}

/// Mean and sample standard deviation (n − 1; `None` for a single value).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct MeanStd {
    /// Mean over the runs.
    pub mean: f64,
    /// Sample standard deviation over the runs.
    pub std: Option<f64>,
}

impl MeanStd {
    fn of(xs: &[f64]) -> Self {
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let std = (xs.len() > 1)
            .then(|| (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt());
        MeanStd { mean, std }
    }
}

/// One line of the table: an experiment under one evaluation condition, over its seeds.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Row {
    /// Environment, learner, ablations.
    pub experiment: String,
    /// The evaluation file's stem.
    pub condition: String,
    /// Seeds, in the order the runs were given.
    pub seeds: Vec<u64>,
    /// Episodes per evaluation (the smallest, if they differ).
    pub episodes: usize,
    /// The mean per-agent return, over seeds.
    pub mean_return: MeanStd,
    /// The success measure, over seeds.
    pub success: MeanStd,
    /// Its name (POL, capture rate, win rate).
    pub success_name: String,
    /// Each seed's mean return, in `seeds` order.
    pub per_seed_return: Vec<f64>,
}

/// Groups runs by experiment and condition, in the order they first appear.
pub fn summarise(runs: &[RunEvals]) -> Vec<Row> {
    type Group<'a> = (&'a str, &'a str, Vec<(u64, &'a EvalFile)>);
    let mut groups: Vec<Group<'_>> = Vec::new();
    for run in runs {
        for (condition, e) in &run.evals {
            let key = (run.experiment.as_str(), condition.as_str());
            match groups.iter_mut().find(|g| (g.0, g.1) == key) {
                Some(g) => g.2.push((run.seed, e)),
                None => groups.push((key.0, key.1, vec![(run.seed, e)])),
            }
        }
    }
    groups
        .into_iter()
        .map(|(experiment, condition, members)| {
            let returns: Vec<f64> = members.iter().map(|(_, e)| e.mean_return).collect();
            let success: Vec<f64> = members.iter().map(|(_, e)| e.success).collect();
            Row {
                experiment: experiment.to_string(),
                condition: condition.to_string(),
                seeds: members.iter().map(|(s, _)| *s).collect(),
                episodes: members.iter().map(|(_, e)| e.episodes).min().unwrap_or(0),
                mean_return: MeanStd::of(&returns),
                success: MeanStd::of(&success),
                success_name: members[0].1.success_name.clone(),
                per_seed_return: returns,
            }
        })
        .collect()
}

fn fmt(s: &MeanStd, digits: usize) -> String {
    match s.std {
        Some(sd) => format!("{:.*} ± {:.*}", digits, s.mean, digits, sd),
        None => format!("{:.*}", digits, s.mean),
    }
}

/// The table `agtrl summary` prints (mean ± sample std over seeds).
pub fn render(rows: &[Row]) -> String {
    let mut out = format!(
        "{:<24} {:<30} {:>5} {:>8} {:>20} {:>22}  per-seed return (seeds)\n",
        "experiment", "condition", "runs", "episodes", "return/agent", "success"
    );
    for r in rows {
        let per: Vec<String> = r
            .per_seed_return
            .iter()
            .zip(&r.seeds)
            .map(|(x, s)| format!("{x:.2} ({s})"))
            .collect();
        out.push_str(&format!(
            "{:<24} {:<30} {:>5} {:>8} {:>20} {:>22}  {}\n",
            r.experiment,
            r.condition,
            r.seeds.len(),
            r.episodes,
            fmt(&r.mean_return, 3),
            format!("{} {}", r.success_name, fmt(&r.success, 3)),
            per.join(", ")
        ));
    }
    out
}

/// `agtrl summary`: loads every run, prints the table, optionally writes the rows as JSON.
pub fn print(runs: &[PathBuf], json: Option<&Path>) -> anyhow::Result<()> {
    let loaded = runs
        .iter()
        .map(|r| RunEvals::load(r))
        .collect::<Result<Vec<_>, _>>()?;
    let rows = summarise(&loaded);
    print!("{}", render(&rows));
    if let Some(path) = json {
        crate::store::write_atomic(path, serde_json::to_string_pretty(&rows)?.as_bytes())?;
        println!("wrote {}", path.display());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn write_run(root: &Path, name: &str, config: &str, evals: &[(&str, f64, f64)]) -> PathBuf {
        let dir = root.join(name);
        std::fs::create_dir(&dir).expect("mkdir");
        std::fs::write(dir.join("config.json"), config).expect("config");
        for (stem, ret, succ) in evals {
            std::fs::write(
                dir.join(format!("{stem}.json")),
                format!(
                    r#"{{"run": "x", "episodes": 100, "mean_return": {ret}, "std_return": 1.0,
                        "success": {succ}, "success_name": "POL", "collisions_per_episode": 0.3}}"#
                ),
            )
            .expect("eval");
        }
        dir
    }

    #[test]
    fn groups_by_experiment_and_condition_with_hand_computed_spreads() {
        let t = tempfile::tempdir().expect("tmp");
        let cfg = |seed: u64, abl: &str| {
            format!(r#"{{"env": "spread", "algo": "ppo", "ablations": [{abl}], "seed": {seed}}}"#)
        };
        let runs = [
            write_run(
                t.path(),
                "a",
                &cfg(42, ""),
                &[("eval", -7.0, 0.9), ("eval-ep100-s1-fov120", -10.0, 0.8)],
            ),
            write_run(t.path(), "b", &cfg(123, ""), &[("eval", -8.0, 1.0)]),
            write_run(t.path(), "c", &cfg(456, ""), &[("eval", -9.0, 0.95)]),
            write_run(
                t.path(),
                "d",
                &cfg(42, r#""no-ag-in""#),
                &[("eval", -12.0, 0.5)],
            ),
        ];
        let loaded: Vec<RunEvals> = runs
            .iter()
            .map(|r| RunEvals::load(r).expect("load"))
            .collect();
        let rows = summarise(&loaded);
        assert_eq!(rows.len(), 3);
        let main = &rows[0];
        assert_eq!(
            (main.experiment.as_str(), main.condition.as_str()),
            ("spread ppo", "eval")
        );
        assert_eq!(main.seeds, vec![42, 123, 456]);
        // mean(-7, -8, -9) = -8, sample std = 1; success mean 0.95, std 0.05.
        assert_eq!(main.mean_return.mean, -8.0);
        assert!((main.mean_return.std.expect("3 seeds") - 1.0).abs() < 1e-12);
        assert!((main.success.mean - 0.95).abs() < 1e-12);
        assert!((main.success.std.expect("3 seeds") - 0.05).abs() < 1e-12);
        assert_eq!(rows[1].condition, "eval-ep100-s1-fov120");
        assert_eq!(
            (rows[1].seeds.clone(), rows[1].mean_return.std),
            (vec![42], None)
        );
        assert_eq!(rows[2].experiment, "spread ppo [no-ag-in]");
        let table = render(&rows);
        assert!(table.contains("-8.000 ± 1.000") && table.contains("POL 0.950 ± 0.050"));
        assert!(
            table.contains("-7.00 (42), -8.00 (123), -9.00 (456)"),
            "{table}"
        );
    }

    #[test]
    fn bad_folders_are_errors_that_name_the_file() {
        let t = tempfile::tempdir().expect("tmp");
        let no_config = t.path().join("empty");
        std::fs::create_dir(&no_config).expect("mkdir");
        let e = RunEvals::load(&no_config)
            .expect_err("no config")
            .to_string();
        assert!(e.contains("config.json"), "{e}");

        let cfg = r#"{"env": "tag", "seed": 1}"#;
        let no_evals = write_run(t.path(), "noevals", cfg, &[]);
        let e = RunEvals::load(&no_evals).expect_err("no evals").to_string();
        assert!(e.contains("no eval*.json"), "{e}");

        let bad = write_run(t.path(), "bad", cfg, &[]);
        std::fs::write(bad.join("eval.json"), "{\"episodes\": 3").expect("write");
        let e = RunEvals::load(&bad).expect_err("truncated").to_string();
        assert!(e.contains("eval.json"), "{e}");

        std::fs::write(bad.join("config.json"), r#"{"seed": 1}"#).expect("write");
        let e = RunEvals::load(&bad).expect_err("no env").to_string();
        assert!(e.contains("config.json") && e.contains("env"), "{e}");
    }
}
