//! `agtrl study run`: trains and evaluates what a plan's runs are missing.
//!
//! The runner knows no trainer: it hands command lines to an `exec` callback, which the
//! `agtrl` binary implements by parsing them exactly as `agtrl train …` / `agtrl eval …` and
//! calling the same entry points. Per run, in order:
//!
//! 1. training unless it is done: `agtrl train <flags> --quiet`, with `--resume` when the
//!    folder already holds a run (a killed run loses at most its last checkpoint interval);
//! 2. each evaluation whose file is missing: `agtrl eval --run DIR --episodes E --seed S
//!    [--drop-edges v | --comm-dropout v | --agents v] --json DIR/<file>`.
//!
//! With a time limit, training goes in chunks of [`CHUNK_UPDATES`] updates
//! (`--max-updates`, then `--resume`), and no chunk, run or evaluation starts once the limit
//! has passed: the runner stops within one chunk of the limit and the next invocation
//! continues. With `jobs > 1`, that many worker threads take runs from the shard in index
//! order. A failing run is reported and the others go on; the result lists every failure.

use std::collections::VecDeque;
use std::sync::Mutex;
use std::time::{Duration, Instant};

use crate::study::{PlannedRun, State, eval_state, logged_steps, run_state};

/// Updates per training chunk when a time limit is set.
pub const CHUNK_UPDATES: u64 = 10;

/// How a shard is run.
#[derive(Clone, Copy, Debug, Default)]
pub struct RunOptions {
    /// Start nothing new after this long.
    pub time_limit: Option<Duration>,
    /// Worker threads (at least 1).
    pub jobs: usize,
}

/// What one invocation did.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RunOutcome {
    /// Runs whose training finished in this invocation.
    pub trained: usize,
    /// Evaluations written.
    pub evaluated: usize,
    /// Runs left unfinished because the time limit passed.
    pub stopped: usize,
    /// `(run folder, error)` of every failed run.
    pub failures: Vec<(String, String)>,
}

/// The `agtrl eval` flags of one planned evaluation.
pub fn eval_args(run: &PlannedRun, eval: usize) -> Vec<String> {
    let e = &run.evals[eval];
    let mut a = vec![
        "--run".to_string(),
        run.dir.display().to_string(),
        "--episodes".into(),
        run.episodes.to_string(),
        "--seed".into(),
        run.eval_seed.to_string(),
    ];
    if let Some(v) = e.condition.drop_edges {
        a.extend(["--drop-edges".into(), v.to_string()]);
    }
    if let Some(v) = e.condition.comm_dropout {
        a.extend(["--comm-dropout".into(), v.to_string()]);
    }
    if let Some(v) = e.condition.agents {
        a.extend(["--agents".into(), v.to_string()]);
    }
    a.extend(["--json".into(), run.dir.join(&e.file).display().to_string()]);
    a
}

/// A command for `exec`: `train` or `eval` and its flags.
pub type Command = (&'static str, Vec<String>);

enum Step {
    Done,
    OutOfTime,
}

fn one_run(
    run: &PlannedRun,
    deadline: Option<Instant>,
    exec: &(dyn Fn(&Command) -> Result<(), String> + Sync),
    out: &Mutex<RunOutcome>,
) -> Result<Step, String> {
    let late = || deadline.is_some_and(|d| Instant::now() >= d);
    while run_state(&run.dir) != State::Done {
        if late() {
            return Ok(Step::OutOfTime);
        }
        let mut args = run.train_args.clone();
        args.push("--quiet".into());
        if run_state(&run.dir) != State::Missing {
            args.push("--resume".into());
        }
        let before = logged_steps(&run.dir);
        if deadline.is_some() {
            args.extend(["--max-updates".into(), CHUNK_UPDATES.to_string()]);
        }
        exec(&("train", args))?;
        if run_state(&run.dir) == State::Done {
            out.lock().expect("outcome").trained += 1;
            break;
        }
        if deadline.is_none() || logged_steps(&run.dir) <= before {
            return Err(format!(
                "training returned without finishing (logged steps {} before, {} after)",
                before,
                logged_steps(&run.dir)
            ));
        }
    }
    for (i, e) in run.evals.iter().enumerate() {
        if eval_state(&run.dir.join(&e.file)) == State::Done {
            continue;
        }
        if late() {
            return Ok(Step::OutOfTime);
        }
        exec(&("eval", eval_args(run, i)))?;
        if eval_state(&run.dir.join(&e.file)) != State::Done {
            return Err(format!("evaluation {} was not written", e.file));
        }
        out.lock().expect("outcome").evaluated += 1;
    }
    Ok(Step::Done)
}

/// Runs or resumes every run of `runs` (module docs).
pub fn run(
    runs: &[&PlannedRun],
    opts: RunOptions,
    exec: &(dyn Fn(&Command) -> Result<(), String> + Sync),
) -> RunOutcome {
    let deadline = opts.time_limit.map(|t| Instant::now() + t);
    let queue = Mutex::new(runs.iter().copied().collect::<VecDeque<_>>());
    let out = Mutex::new(RunOutcome::default());
    let worker = || {
        loop {
            // The lock is released before the run starts.
            let Some(r) = queue.lock().expect("queue").pop_front() else {
                break;
            };
            match one_run(r, deadline, exec, &out) {
                Ok(Step::Done) => {}
                Ok(Step::OutOfTime) => out.lock().expect("outcome").stopped += 1,
                Err(e) => out
                    .lock()
                    .expect("outcome")
                    .failures
                    .push((r.dir.display().to_string(), e)),
            }
        }
    };
    std::thread::scope(|s| {
        for _ in 0..opts.jobs.max(1) {
            s.spawn(worker);
        }
    });
    let mut o = out.into_inner().expect("outcome");
    o.failures.sort();
    o
}
