//! `agtrl stats` and `agtrl study plan | run | report`: the command-line edge of
//! [`agtrl_study`] (studies, their runner, reports and statistics).

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, bail};

use agtrl_study::runner::{self, Command, RunOptions};
use agtrl_study::study::{RunStatus, Study, render_status};

/// `agtrl stats FILE.json`: prints the analysis as pretty JSON.
pub fn stats(file: &Path) -> anyhow::Result<()> {
    let text =
        std::fs::read_to_string(file).with_context(|| format!("cannot read {}", file.display()))?;
    let report =
        agtrl_study::stats::analyse_json(&text).with_context(|| format!("{}", file.display()))?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}

/// `agtrl study plan`: every run with its state and its evaluations' states.
pub fn plan(study: &Path, runs: &Path, results: &Path) -> anyhow::Result<()> {
    let s = Study::load(study)?;
    let plan = s.plan(runs)?;
    let kept = agtrl_study::report::kept(&s, &results.join(&s.name))?;
    let statuses: Vec<RunStatus> = plan
        .runs
        .iter()
        .map(|r| RunStatus::read_with(r, &kept))
        .collect();
    print!("{}", render_status(&statuses));
    Ok(())
}

/// `agtrl study run`: trains or resumes and evaluates what the (sharded) plan misses;
/// `exec` runs one `agtrl train` / `agtrl eval` command line.
pub fn run(
    study: &Path,
    runs: &Path,
    results: &Path,
    shard: Option<(usize, usize)>,
    time_limit_min: Option<f64>,
    jobs: usize,
    exec: &(dyn Fn(&Command) -> Result<(), String> + Sync),
) -> anyhow::Result<()> {
    if let Some(m) = time_limit_min
        && !(m.is_finite() && m >= 0.0)
    {
        bail!("--time-limit-min must be a finite number >= 0, got {m}");
    }
    if jobs == 0 {
        bail!("--jobs must be >= 1");
    }
    let s = Study::load(study)?;
    let plan = s.plan(runs)?;
    let (k, n) = shard.unwrap_or((0, 1));
    let kept = agtrl_study::report::kept(&s, &results.join(&s.name))?;
    let all = plan.shard(k, n)?;
    let mine: Vec<_> = all
        .iter()
        .copied()
        .filter(|r| !RunStatus::read_with(r, &kept).kept)
        .collect();
    println!(
        "study {}: shard {k}/{n} holds {} of {} runs ({} kept from the last report)",
        s.name,
        all.len(),
        plan.runs.len(),
        all.len() - mine.len()
    );
    let o = runner::run(
        &mine,
        RunOptions {
            time_limit: time_limit_min.map(|m| Duration::from_secs_f64(m * 60.0)),
            jobs,
        },
        exec,
    );
    println!(
        "trained {} run(s), wrote {} evaluation(s); {} run(s) left for the next invocation (time limit)",
        o.trained, o.evaluated, o.stopped
    );
    if !o.failures.is_empty() {
        for (dir, e) in &o.failures {
            eprintln!("error: {dir}: {e}");
        }
        bail!("{} run(s) failed", o.failures.len());
    }
    Ok(())
}

/// `agtrl study report`: tables and figures into `results/<study>/`.
pub fn report(
    study: &Path,
    runs: &Path,
    results: &Path,
    from_summaries: bool,
) -> anyhow::Result<()> {
    let s = Study::load(study)?;
    let dir = results.join(&s.name);
    let summaries = if from_summaries {
        agtrl_study::report::read_summaries(&dir.join("summaries.json"))?
    } else {
        let kept = agtrl_study::report::kept(&s, &dir)?;
        agtrl_study::report::collect(&s, &s.plan(runs)?, &kept)?
    };
    for f in agtrl_study::report::write(&summaries, &dir)? {
        println!("wrote {}", f.display());
    }
    Ok(())
}
