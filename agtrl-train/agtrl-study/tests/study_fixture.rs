//! A hand-written study (`tests/fixtures/study/fake.toml`) over hand-written run folders
//! (`tests/fixtures/study/runs/fake/...`: a few metrics rows and eval JSONs per run):
//! plan states, sharding, and a report that is the same bytes every time.
//!
//! The folders: agtrl seed 1 done with both evaluations; agtrl seed 2 done, `drop_edges=1`
//! missing; agtrl seed 3 partial (checkpoint, 2 of 4 updates, no model); mlp seeds 1 and 2
//! done with both evaluations; mlp seed 3 missing.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use agtrl_study::report::{self, Summaries};
use agtrl_study::study::{RunStatus, State, Study, StudyError, parse_shard, render_status};

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/study")
}

fn study() -> Study {
    Study::load(&fixture().join("fake.toml")).expect("fake.toml")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let dst = to.join(e.file_name());
        if e.file_type().expect("type").is_dir() {
            copy_dir(&e.path(), &dst);
        } else {
            std::fs::copy(e.path(), dst).expect("copy");
        }
    }
}

fn statuses(root: &Path) -> Vec<RunStatus> {
    study()
        .plan(root)
        .expect("plan")
        .runs
        .iter()
        .map(RunStatus::read)
        .collect()
}

#[test]
fn plan_reads_each_runs_state_from_its_folder() {
    let s = statuses(&fixture().join("runs"));
    let got: Vec<(String, u64, State, Vec<State>)> = s
        .iter()
        .map(|r| {
            (
                r.run.experiment.clone(),
                r.run.seed,
                r.state,
                r.evals.clone(),
            )
        })
        .collect();
    use State::*;
    let want = vec![
        ("agtrl".to_string(), 1, Done, vec![Done, Done]),
        ("agtrl".to_string(), 2, Done, vec![Done, Missing]),
        ("agtrl".to_string(), 3, Partial, vec![Missing, Missing]),
        ("mlp".to_string(), 1, Done, vec![Done, Done]),
        ("mlp".to_string(), 2, Done, vec![Done, Done]),
        ("mlp".to_string(), 3, Missing, vec![Missing, Missing]),
    ];
    assert_eq!(got, want);
    assert_eq!(
        s.iter().map(|r| r.complete()).collect::<Vec<_>>(),
        vec![true, false, false, true, true, false]
    );
    let r = &s[3].run;
    assert_eq!(r.dir, fixture().join("runs/fake/mlp/seed-1"));
    let dir = r.dir.display().to_string();
    assert_eq!(
        r.train_args,
        [
            "--env",
            "spread",
            "--algo",
            "ppo",
            "--ablation",
            "no-graph",
            "--steps",
            "100",
            "--seed",
            "1",
            "--out",
            &dir
        ]
    );
    assert_eq!(
        s[0].run.train_args[..10],
        [
            "--env", "spread", "--algo", "ppo", "--steps", "100", "--seed", "1", "--n-envs", "2"
        ]
    );
    assert_eq!(
        r.evals.iter().map(|e| e.file.as_str()).collect::<Vec<_>>(),
        ["eval-ep10-s1.json", "eval-ep10-s1-drop1.json"]
    );
    let table = render_status(&s);
    assert!(
        table.contains("runs done 4/6, evaluations done 7/12"),
        "{table}"
    );
    assert!(table.contains("missing: drop_edges=1"), "{table}");
}

#[test]
fn shards_are_disjoint_and_cover_the_plan() {
    let plan = study().plan(Path::new("runs")).expect("plan");
    for n in 1..=8 {
        let mut seen = BTreeSet::new();
        for k in 0..n {
            for r in plan.shard(k, n).expect("shard") {
                assert_eq!(r.index % n, k);
                assert!(seen.insert(r.index), "run {} in two shards of {n}", r.index);
            }
        }
        assert_eq!(
            seen,
            (0..plan.runs.len()).collect::<BTreeSet<_>>(),
            "N = {n}"
        );
    }
    assert!(matches!(
        plan.shard(2, 2),
        Err(StudyError::Shard { k: 2, n: 2 })
    ));
    assert!(matches!(plan.shard(0, 0), Err(StudyError::Shard { .. })));
    assert_eq!(parse_shard("3/4"), Ok((3, 4)));
    for bad in ["4/4", "1", "a/2", "1/0", "-1/2"] {
        assert!(parse_shard(bad).is_err(), "{bad}");
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut v: Vec<(String, Vec<u8>)> = std::fs::read_dir(dir)
        .expect("results")
        .map(|e| {
            let e = e.expect("entry");
            (
                e.file_name().into_string().expect("utf-8"),
                std::fs::read(e.path()).expect("read"),
            )
        })
        .collect();
    v.sort();
    v
}

#[test]
fn report_is_the_same_bytes_every_time_and_from_its_summaries_alone() {
    let t = tempfile::tempdir().expect("tmp");
    let runs = t.path().join("runs");
    copy_dir(&fixture().join("runs"), &runs);
    let st = study();
    let plan = st.plan(&runs).expect("plan");
    let s = report::collect(&st, &plan, &[]).expect("collect");
    let (a, b, c) = (t.path().join("a"), t.path().join("b"), t.path().join("c"));
    report::write(&s, &a).expect("first");
    report::write(&report::collect(&st, &plan, &[]).expect("again"), &b).expect("second");
    // From the kept summaries alone, the run folders gone.
    std::fs::remove_dir_all(&runs).expect("rm");
    let kept: Summaries = report::read_summaries(&a.join("summaries.json")).expect("read");
    report::write(&kept, &c).expect("third");
    let fa = files(&a);
    assert_eq!(fa, files(&b));
    assert_eq!(fa, files(&c));
    let names: Vec<&str> = fa.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(
        names,
        [
            "box-base.png",
            "box-drop_edges-1.png",
            "curves-spread.png",
            "stats.json",
            "summaries.json",
            "table.csv",
            "table.json",
            "table.md"
        ]
    );
    for (n, bytes) in &fa {
        if n.ends_with(".png") {
            assert_eq!(&bytes[1..4], b"PNG", "{n}");
            assert!(bytes.len() > 5000, "{n}: {} bytes", bytes.len());
        }
    }
    let csv = String::from_utf8(fa[5].1.clone()).expect("utf-8");
    // agtrl base: -7, -8 → mean -7.5, sample std 0.7071; 95 % CI ±12.706·0.5 = ±6.3531.
    // mlp drop_edges=1: -14, -13 → -13.5.
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 5, "{csv}");
    assert_eq!(
        lines[1],
        "agtrl,spread,base,2,1 2,-7.5000,0.7071,-13.8531,-1.1469,POL,0.8500,0.0707"
    );
    assert_eq!(
        lines[2],
        "agtrl,spread,drop_edges=1,1,1,-9.0000,,,,POL,0.7000,"
    );
    assert_eq!(
        lines[4],
        "mlp,spread,drop_edges=1,2,1 2,-13.5000,0.7071,-19.8531,-7.1469,POL,0.3500,0.0707"
    );
    let md = String::from_utf8(fa[7].1.clone()).expect("utf-8");
    assert!(
        md.contains("with 5 seeds the smallest exact two-sided Wilcoxon p is 0.0625"),
        "{md}"
    );
    // Paired on seeds 1, 2: differences 3, 3 → sd 0, t undefined; W: R+ = 3, p = 2·¼ = 0.5.
    assert!(
        md.contains("| mlp | -7.5000 | -10.5000 | - | 0.5000 | 0.5000 | - | 1.0000 |"),
        "{md}"
    );
    // The NaN logged return of mlp seed 2 is kept as null in the summaries, not dropped.
    let sj = String::from_utf8(fa[4].1.clone()).expect("utf-8");
    assert!(sj.contains("null"), "{sj}");
}

#[test]
fn bad_study_files_are_typed_errors() {
    let base =
        "[[experiments]]\nname = \"a\"\nenv = \"spread\"\nsteps = 10\n[evaluation]\nepisodes = 5\n";
    assert!(Study::parse("ok", base).is_ok());
    let e = Study::parse("x", &format!("{base}colour = 1\n")).expect_err("unknown");
    assert!(
        matches!(e, StudyError::Toml { .. }) && e.to_string().contains("colour"),
        "{e}"
    );
    let e =
        Study::parse("x", &base.replace("steps = 10", "steps = 10\nstep = 3")).expect_err("typo");
    assert!(e.to_string().contains("step"), "{e}");
    let bad = [
        base.replace("steps = 10", "steps = 0"),
        base.replace("name = \"a\"", "name = \"../a\""),
        base.replace("episodes = 5", "episodes = 0"),
        base.replace("episodes = 5", "episodes = 5\ncomm_dropout = [1.5]"),
        base.replace("episodes = 5", "episodes = 5\ndrop_edges = [1, 1]"),
        format!("seeds = []\n{base}"),
        format!("seeds = [1, 1]\n{base}"),
        format!("reference = \"b\"\n{base}"),
        base.replace("steps = 10", "steps = 10\ntrain_args = [\"--seed\", \"3\"]"),
        base.replace("steps = 10", "steps = 10\ntrain_args = [\"--out=x\"]"),
        format!("{base}[[experiments]]\nname = \"a\"\nenv = \"tag\"\nsteps = 10\n"),
    ];
    for b in bad {
        let e = Study::parse("x", &b).expect_err(&b);
        assert!(matches!(e, StudyError::Invalid { .. }), "{b}: {e}");
    }
    assert!(matches!(
        Study::load(Path::new("/nonexistent/study.toml")),
        Err(StudyError::Read { .. })
    ));
}

/// A stand-in trainer: `train` writes a finished run folder (or, without `--resume` on a
/// folder that holds a run, fails as `agtrl train` does); `eval` writes the JSON.
fn fake_exec(
    log: &std::sync::Mutex<Vec<String>>,
) -> impl Fn(&agtrl_study::runner::Command) -> Result<(), String> + Sync + '_ {
    move |(cmd, args): &agtrl_study::runner::Command| {
        let get = |flag: &str| {
            args.iter()
                .position(|a| a == flag)
                .map(|i| args[i + 1].clone())
        };
        log.lock()
            .expect("log")
            .push(format!("{cmd} {}", args.join(" ")));
        match *cmd {
            "train" => {
                let out = PathBuf::from(get("--out").expect("--out"));
                let resume = args.iter().any(|a| a == "--resume");
                if out.join("config.json").exists() != resume {
                    return Err(format!("{}: resume mismatch", out.display()));
                }
                std::fs::create_dir_all(&out).map_err(|e| e.to_string())?;
                let steps = get("--steps").expect("--steps");
                std::fs::write(out.join("config.json"), format!(r#"{{"steps": {steps}}}"#))
                    .map_err(|e| e.to_string())?;
                std::fs::write(
                    out.join("metrics.csv"),
                    format!("h\n1,{steps},0,0,1,-5.0,0.5\n"),
                )
                .map_err(|e| e.to_string())?;
                std::fs::write(out.join("model.safetensors"), "m").map_err(|e| e.to_string())
            }
            "eval" => {
                let p = get("--json").expect("--json");
                std::fs::write(
                    p,
                    r#"{"episodes": 10, "mean_return": -6.0, "std_return": 1.0, "success": 0.5, "success_name": "POL"}"#,
                )
                .map_err(|e| e.to_string())
            }
            other => Err(format!("unexpected command {other}")),
        }
    }
}

#[test]
fn runner_completes_missing_work_resumes_partial_runs_and_then_does_nothing() {
    use agtrl_study::runner::{RunOptions, run};
    let t = tempfile::tempdir().expect("tmp");
    let runs = t.path().join("runs");
    copy_dir(&fixture().join("runs"), &runs);
    let st = study();
    let plan = st.plan(&runs).expect("plan");
    let log = std::sync::Mutex::new(Vec::new());
    let exec = fake_exec(&log);
    // Two shards of two workers each: together they cover the plan.
    for k in 0..2 {
        let shard = plan.shard(k, 2).expect("shard");
        let o = run(
            &shard,
            RunOptions {
                time_limit: None,
                jobs: 2,
            },
            &exec,
        );
        assert!(o.failures.is_empty(), "{:?}", o.failures);
    }
    let mut calls = log.lock().expect("log").clone();
    calls.sort();
    // Trained: agtrl seed 3 (partial → --resume) and mlp seed 3 (missing → fresh).
    let trains: Vec<&String> = calls.iter().filter(|c| c.starts_with("train")).collect();
    assert_eq!(trains.len(), 2, "{calls:?}");
    assert!(trains.iter().any(|c| c.contains("seed-3")
        && c.contains("--ablation no-graph")
        && !c.contains("--resume")));
    assert!(
        trains
            .iter()
            .any(|c| c.contains("agtrl/seed-3") && c.contains("--resume"))
    );
    // Evaluations: agtrl seed 2's drop_edges=1, and both conditions of the two trained runs.
    let evals: Vec<&String> = calls.iter().filter(|c| c.starts_with("eval")).collect();
    assert_eq!(evals.len(), 5, "{calls:?}");
    assert!(evals.iter().any(|c| c.contains("agtrl/seed-2")
        && c.contains("--drop-edges 1")
        && c.contains("--seed 1")));
    assert!(
        plan.runs.iter().map(RunStatus::read).all(|s| s.complete()),
        "{}",
        render_status(&plan.runs.iter().map(RunStatus::read).collect::<Vec<_>>())
    );
    log.lock().expect("log").clear();
    let all: Vec<_> = plan.runs.iter().collect();
    let o = run(
        &all,
        RunOptions {
            time_limit: None,
            jobs: 1,
        },
        &exec,
    );
    assert_eq!((o.trained, o.evaluated, o.stopped), (0, 0, 0));
    assert!(log.lock().expect("log").is_empty());
}

#[test]
fn runner_stops_at_the_time_limit_and_reports_failures() {
    use agtrl_study::runner::{RunOptions, run};
    use std::time::Duration;
    let t = tempfile::tempdir().expect("tmp");
    let plan = study().plan(&t.path().join("runs")).expect("plan");
    let all: Vec<_> = plan.runs.iter().collect();
    let calls = std::sync::Mutex::new(0usize);
    let o = run(
        &all,
        RunOptions {
            time_limit: Some(Duration::ZERO),
            jobs: 1,
        },
        &|_| {
            *calls.lock().expect("n") += 1;
            Ok(())
        },
    );
    assert_eq!((o.stopped, *calls.lock().expect("n")), (6, 0));
    let o = run(
        &all[..2],
        RunOptions {
            time_limit: None,
            jobs: 1,
        },
        &|_| Err("boom".to_string()),
    );
    assert_eq!(o.failures.len(), 2);
    assert!(o.failures[0].1.contains("boom"));
    // A trainer that returns without finishing is a failure, not an endless loop.
    let o = run(
        &all[..1],
        RunOptions {
            time_limit: None,
            jobs: 1,
        },
        &|_| Ok(()),
    );
    assert!(
        o.failures[0].1.contains("without finishing"),
        "{:?}",
        o.failures
    );
}

#[test]
fn a_report_keeps_finished_runs_whose_folders_are_gone() {
    let t = tempfile::tempdir().expect("tmp");
    let runs = t.path().join("runs");
    copy_dir(&fixture().join("runs"), &runs);
    let st = study();
    let plan = st.plan(&runs).expect("plan");
    let first = report::collect(&st, &plan, &[]).expect("collect");
    let results = t.path().join("results").join(&st.name);
    report::write(&first, &results).expect("write");

    // The folders are gone (a fresh checkout, another machine): the complete runs are kept.
    std::fs::remove_dir_all(&runs).expect("rm");
    let kept = report::kept(&st, &results).expect("kept");
    let ids: Vec<(String, u64)> = kept
        .iter()
        .map(|r| (r.experiment.clone(), r.seed))
        .collect();
    // agtrl seed 2 lacks `drop_edges=1`: not kept (it must be evaluated again).
    assert_eq!(
        ids,
        [
            ("agtrl".to_string(), 1),
            ("mlp".to_string(), 1),
            ("mlp".to_string(), 2)
        ]
    );
    let statuses: Vec<RunStatus> = plan
        .runs
        .iter()
        .map(|r| RunStatus::read_with(r, &kept))
        .collect();
    let complete: Vec<(String, u64)> = statuses
        .iter()
        .filter(|s| s.complete())
        .map(|s| (s.run.experiment.clone(), s.run.seed))
        .collect();
    assert_eq!(complete, ids);
    assert!(statuses.iter().all(|s| s.kept == s.complete()));
    let table = render_status(&statuses);
    assert_eq!(table.matches(" kept ").count(), 3, "{table}");
    assert!(table.contains("runs done 3/6"), "{table}");

    // The next report, from no folder at all, is the same bytes for the kept runs.
    let again = report::collect(&st, &plan, &kept).expect("collect kept");
    let mut want = first.clone();
    want.runs
        .retain(|r| ids.contains(&(r.experiment.clone(), r.seed)));
    assert_eq!(again, want);
    let (a, b) = (t.path().join("a"), t.path().join("b"));
    report::write(&want, &a).expect("a");
    report::write(&again, &b).expect("b");
    assert_eq!(files(&a), files(&b));

    // A changed experiment or evaluation invalidates what was kept of it.
    let text = std::fs::read_to_string(fixture().join("fake.toml")).expect("toml");
    let changed = Study::parse("fake", &text.replacen("steps = 100", "steps = 200", 1))
        .expect("changed steps");
    let k = report::kept(&changed, &results).expect("kept");
    assert!(k.iter().all(|r| r.experiment == "mlp"), "{k:?}");
    let changed = Study::parse("fake", &text.replace("episodes = 10", "episodes = 20"))
        .expect("changed episodes");
    assert!(report::kept(&changed, &results).expect("kept").is_empty());
    let changed = Study::parse(
        "fake",
        &text.replace(
            "train_args = [\"--n-envs\", \"2\"]",
            "train_args = [\"--n-envs\", \"4\"]",
        ),
    )
    .expect("changed args");
    assert!(
        report::kept(&changed, &results)
            .expect("kept")
            .iter()
            .all(|r| r.experiment == "mlp")
    );
    // No earlier report: nothing kept.
    assert!(
        report::kept(&st, &t.path().join("nowhere"))
            .expect("kept")
            .is_empty()
    );
}

#[test]
fn an_experiment_missing_seeds_is_left_out_of_the_tests_not_the_others() {
    let t = tempfile::tempdir().expect("tmp");
    let runs = t.path().join("runs");
    copy_dir(&fixture().join("runs"), &runs);
    let st = study();
    let mut s = report::collect(&st, &st.plan(&runs).expect("plan"), &[]).expect("collect");
    // A third experiment with both of agtrl's done seeds (a copy of mlp's runs), then mlp
    // loses seed 2 (as a failed run would).
    let mut info = s.experiments[1].clone();
    info.name = "mlp2".into();
    s.experiments.push(info);
    let copies: Vec<_> = s
        .runs
        .iter()
        .filter(|r| r.experiment == "mlp")
        .cloned()
        .map(|mut r| {
            r.experiment = "mlp2".into();
            r
        })
        .collect();
    s.runs.extend(copies);
    s.runs.retain(|r| !(r.experiment == "mlp" && r.seed == 2));
    let st = report::condition_stats(&s);
    let base = &st["base"];
    assert_eq!(base.n_seeds, 2);
    let others: Vec<&str> = base.pairwise.iter().map(|p| p.b.as_str()).collect();
    assert_eq!(others, ["mlp2"], "mlp has one of agtrl's two seeds");
    let dir = t.path().join("out");
    report::write(&s, &dir).expect("write");
    let md = std::fs::read_to_string(dir.join("table.md")).expect("md");
    assert!(
        md.contains("Not tested (runs missing, e.g. failed): `mlp` (1 of 2 seeds)."),
        "{md}"
    );
}
