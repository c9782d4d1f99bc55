//! Replay of recorded reference traces: mpe2 episodes ([`mpe`]) and JaxMARL SMAX
//! episodes ([`smax`]).
//!
//! [`replay_file`] reads a file's header and hands it to the right replay: a header
//! `"format": "smax-trace-v1"` is a SMAX trace, a file without `format` an mpe2 trace,
//! any other format is refused. Each replay reports the worst error per field.
//!
//! ```no_run
//! use agtrl_env::trace::replay_file;
//! let report = replay_file("tests/fixtures/smax/3m_heuristic_seed5.json".as_ref())?;
//! println!("{report}");
//! report.check()?;
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```

pub mod mpe;
pub mod smax;

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::EnvError;

pub use mpe::{TOLERANCE, TOLERANCE_F32, TraceReport};
pub use smax::SmaxReport;

/// The report of one replayed file, of either kind.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Report {
    /// An mpe2 trace.
    Mpe(TraceReport),
    /// A JaxMARL SMAX trace.
    Smax(Box<SmaxReport>),
}

impl Report {
    /// `Ok` when the replay is within every tolerance of its kind, else the first
    /// deviating quantity as [`EnvError::TraceMismatch`].
    pub fn check(&self) -> Result<(), EnvError> {
        match self {
            Report::Mpe(r) => r.check(),
            Report::Smax(r) => r.check(),
        }
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Report::Mpe(r) => r.fmt(f),
            Report::Smax(r) => r.fmt(f),
        }
    }
}

#[derive(Deserialize)]
struct Header {
    format: Option<String>,
}

/// Replay one trace file, of the kind its header names (module docs). `Err` for an
/// unreadable or malformed file or an unknown format; deviations are in the report
/// ([`Report::check`]).
pub fn replay_file(path: &Path) -> Result<Report, EnvError> {
    let text = std::fs::read_to_string(path).map_err(|source| EnvError::TraceIo {
        path: path.to_path_buf(),
        source,
    })?;
    let header: Header =
        serde_json::from_str(&text).map_err(|e| mpe::malformed(path, format!("JSON: {e}")))?;
    match header.format.as_deref() {
        None => mpe::replay_text(path, &text).map(Report::Mpe),
        Some(smax::FORMAT) => smax::replay_text(path, &text).map(|r| Report::Smax(Box::new(r))),
        Some(other) => Err(mpe::malformed(
            path,
            format!(
                "unknown trace format `{other}` (known: `{}`, and mpe2 traces without a format field)",
                smax::FORMAT
            ),
        )),
    }
}

/// Replay every file; `Err` on the first unreadable or malformed file or the first
/// file that deviates beyond its tolerances.
pub fn replay_files(paths: &[PathBuf]) -> Result<Vec<Report>, EnvError> {
    let mut out = Vec::with_capacity(paths.len());
    for p in paths {
        let r = replay_file(p)?;
        r.check()?;
        out.push(r);
    }
    Ok(out)
}

/// The `*.json` files of a directory, sorted by name. Errors if it cannot be read.
pub fn json_files_in(dir: &Path) -> Result<Vec<PathBuf>, EnvError> {
    let rd = std::fs::read_dir(dir).map_err(|source| EnvError::TraceIo {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut v: Vec<PathBuf> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .collect();
    v.sort();
    Ok(v)
}

/// What `agtrl replay-trace` and `agtrl-replay-trace` do with their arguments: folders
/// expand to their `*.json` files, every file is replayed and its report printed (failures
/// to stderr), then a count line. `Ok(n)`: `n` files, all within their tolerances; `Err`
/// names the failed files, or a folder with no trace in it (nothing is replayed then).
pub fn replay_cli(paths: &[PathBuf]) -> Result<usize, String> {
    let mut files = Vec::new();
    for p in paths {
        if p.is_dir() {
            let v = json_files_in(p).map_err(|e| e.to_string())?;
            if v.is_empty() {
                return Err(format!("no .json traces in {}", p.display()));
            }
            files.extend(v);
        } else {
            files.push(p.clone());
        }
    }
    let mut failed = Vec::new();
    for f in &files {
        let r = replay_file(f).and_then(|r| {
            println!("{r}");
            r.check()
        });
        if let Err(e) = r {
            eprintln!("error: {e}");
            failed.push(f.display().to_string());
        }
    }
    println!("{} trace(s), {} failed", files.len(), failed.len());
    if failed.is_empty() {
        Ok(files.len())
    } else {
        Err(format!(
            "{} trace(s) failed: {}",
            failed.len(),
            failed.join(", ")
        ))
    }
}
