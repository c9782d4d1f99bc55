//! `agtrl stats` and `agtrl study plan | run | report` end to end on `studies/tiny.toml`
//! (Spread, 2 experiments × 2 seeds × 300 steps, 3 evaluation conditions).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;
use common::agtrl;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// The files (not folders) directly in `dir`, by name.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .expect("results")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .map(|p| {
            (
                p.file_name().expect("name").to_string_lossy().into_owned(),
                std::fs::read(&p).expect("read"),
            )
        })
        .collect()
}

#[test]
fn stats_prints_the_scipy_checked_json() {
    let fx = Path::new(env!("CARGO_MANIFEST_DIR")).join("agtrl-study/tests/fixtures/stats");
    let input = fx.join("inputs/five_seeds_three_methods.json");
    let out = ok(&agtrl(&["stats", input.to_str().expect("utf-8")]));
    let ours: serde_json::Value = serde_json::from_str(&out).expect("stdout is JSON");
    let scipy: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(fx.join("expected/five_seeds_three_methods.json")).expect("read"),
    )
    .expect("expected");
    let (a, b) = (&ours["pairwise"][1], &scipy["pairwise"][1]);
    assert_eq!(a["b"], "mlp");
    let d = a["p_t"].as_f64().expect("p_t") - b["p_t"].as_f64().expect("p_t");
    assert!(d.abs() < 1e-6, "{a} vs {b}");
    assert_eq!(ours["pairwise"][0]["p_wilcoxon"], 0.0625);
    let bad = agtrl(&["stats", "/nonexistent.json"]);
    assert!(!bad.status.success());
}

#[test]
fn tiny_study_plans_runs_in_shards_and_reports_the_same_bytes_twice() {
    let tmp = common::tmp("study", "tiny");
    let runs = tmp.join("runs");
    let results = tmp.join("results");
    let study = repo().join("studies/tiny.toml");
    let (s, r, res) = (
        study.to_str().expect("utf-8"),
        runs.to_str().expect("utf-8"),
        results.to_str().expect("utf-8"),
    );
    // `agtrl study SUB STUDY --runs RUNS ...`
    let study = |args: &[&str]| {
        let mut a = vec!["study", args[0], s, "--runs", r];
        a.extend_from_slice(&args[1..]);
        ok(&agtrl(&a))
    };
    let plan = study(&["plan"]);
    assert!(
        plan.contains("runs done 0/4, evaluations done 0/12"),
        "{plan}"
    );

    // A zero time limit starts nothing.
    let o = study(&["run", "--time-limit-min", "0"]);
    assert!(
        o.contains("trained 0 run(s), wrote 0 evaluation(s); 4 run(s) left"),
        "{o}"
    );

    // Two shards, the second with two workers.
    let o = study(&["run", "--shard", "0/2"]);
    assert!(
        o.contains("shard 0/2 holds 2 of 4 runs") && o.contains("trained 2 run(s), wrote 6"),
        "{o}"
    );
    let plan = study(&["plan"]);
    assert!(
        plan.contains("runs done 2/4, evaluations done 6/12"),
        "{plan}"
    );
    let o = study(&["run", "--shard", "1/2", "--jobs", "2"]);
    assert!(o.contains("trained 2 run(s), wrote 6"), "{o}");
    let plan = study(&["plan"]);
    assert!(
        plan.contains("runs done 4/4, evaluations done 12/12"),
        "{plan}"
    );
    let o = study(&["run"]);
    assert!(o.contains("trained 0 run(s), wrote 0"), "{o}");

    // Every run folder is an ordinary one: `agtrl eval` reads it and writes the same file
    // the study wrote for the same condition.
    let run = runs.join("tiny/baseline/seed-123");
    let study_eval = std::fs::read(run.join("eval-ep8-s1-dropout0.4.json")).expect("eval");
    let again = tmp.join("again.json");
    ok(&agtrl(&[
        "eval",
        "--run",
        run.to_str().expect("utf-8"),
        "--episodes",
        "8",
        "--seed",
        "1",
        "--comm-dropout",
        "0.4",
        "--json",
        again.to_str().expect("utf-8"),
    ]));
    assert_eq!(std::fs::read(&again).expect("again"), study_eval);
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).expect("cfg"))
            .expect("json");
    assert_eq!(
        (cfg["seed"].as_u64(), cfg["steps"].as_u64()),
        (Some(123), Some(300))
    );
    assert_eq!(cfg["ablations"], serde_json::json!(["no-transformer"]));

    study(&["report", "--results", res]);
    let first = files(&results.join("tiny"));
    study(&["report", "--results", res]);
    assert_eq!(first, files(&results.join("tiny")));
    // From the kept summaries alone.
    std::fs::remove_dir_all(&runs).expect("rm runs");
    for f in first.keys().filter(|k| *k != "summaries.json") {
        std::fs::remove_file(results.join("tiny").join(f)).expect("rm");
    }
    study(&["report", "--results", res, "--from-summaries"]);
    assert_eq!(first, files(&results.join("tiny")));
    for f in [
        "table.md",
        "table.csv",
        "table.json",
        "stats.json",
        "curves-spread.png",
        "box-base.png",
        "box-drop_edges-1.png",
        "box-comm_dropout-0.4.png",
    ] {
        assert!(first.contains_key(f), "{f}: {:?}", first.keys());
    }
    let md = String::from_utf8(first["table.md"].clone()).expect("utf-8");
    assert!(md.contains("| baseline | comm_dropout=0.4 | 2 |"), "{md}");

    // The run folders are gone, the report's summaries are not: a fresh checkout (or a machine
    // sharing `results/`) finds every run kept, trains nothing, and reports the same bytes.
    let plan = study(&["plan", "--results", res]);
    assert!(
        plan.contains("runs done 4/4, evaluations done 12/12") && plan.contains(" kept "),
        "{plan}"
    );
    let o = study(&["run", "--results", res]);
    assert!(
        o.contains("(4 kept from the last report)") && o.contains("trained 0 run(s), wrote 0"),
        "{o}"
    );
    assert!(!runs.exists(), "a kept run was trained again");
    study(&["report", "--results", res]);
    assert_eq!(first, files(&results.join("tiny")));
    let _ = std::fs::remove_dir_all(&tmp);
}

#[test]
fn bad_study_requests_are_refused() {
    let study = repo().join("studies/tiny.toml");
    let s = study.to_str().expect("utf-8");
    for args in [
        vec!["study", "run", s, "--shard", "2/2"],
        vec!["study", "run", s, "--jobs", "0"],
        vec!["study", "run", s, "--time-limit-min", "-1"],
        vec!["study", "plan", "/nonexistent/x.toml"],
    ] {
        let o = agtrl(&args);
        assert!(!o.status.success(), "{args:?} succeeded");
    }
}

/// Every study result committed under `results/` is what `agtrl study report
/// --from-summaries` writes from its `summaries.json`, byte for byte: the tables, the
/// statistics and the figures in the repository are the report of the runs they summarise.
#[test]
fn committed_results_regenerate_byte_for_byte_from_their_summaries() {
    let results = repo().join("results");
    let tmp = common::tmp("study", "committed");
    let mut checked = Vec::new();
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(&results)
        .expect("results/")
        .map(|e| e.expect("entry").path())
        .filter(|p| p.join("summaries.json").exists())
        .collect();
    dirs.sort();
    for dir in dirs {
        let name = dir
            .file_name()
            .expect("name")
            .to_string_lossy()
            .into_owned();
        let study = repo().join("studies").join(format!("{name}.toml"));
        assert!(study.exists(), "results/{name} has no studies/{name}.toml");
        let out = tmp.join(&name);
        std::fs::create_dir_all(&out).expect("mkdir");
        std::fs::copy(dir.join("summaries.json"), out.join("summaries.json")).expect("copy");
        ok(&agtrl(&[
            "study",
            "report",
            study.to_str().expect("utf-8"),
            "--results",
            tmp.to_str().expect("utf-8"),
            "--from-summaries",
        ]));
        let committed = files(&dir);
        for (f, bytes) in files(&out) {
            let want = committed.get(&f).unwrap_or_else(|| {
                panic!("results/{name}/{f} is written by the report but not committed")
            });
            assert!(
                *want == bytes,
                "results/{name}/{f} differs from its regenerated report"
            );
        }
        checked.push(name);
    }
    assert!(
        checked.iter().any(|n| n.starts_with("table4")),
        "no committed study result found: {checked:?}"
    );
    let _ = std::fs::remove_dir_all(&tmp);
}
