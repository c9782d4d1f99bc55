//! The `agtrl` binary end to end: determinism, resume, and every kind of bad input
//! (unknown flags/values, a foreign `--out`, truncated/corrupted checkpoints, NaN losses)
//! giving a clear message, a non-zero exit and an untouched run folder.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::Output;

mod common;
use common::agtrl;

fn tmp(name: &str) -> PathBuf {
    common::tmp("cli", name)
}

/// A tiny Spread run: 2 copies × 25 steps per update.
fn tiny(out: &Path, steps: &str, extra: &[&str]) -> Output {
    let o = out.to_str().unwrap();
    let mut args = vec![
        "train",
        "--env",
        "spread",
        "--steps",
        steps,
        "--seed",
        "5",
        "--out",
        o,
        "--n-envs",
        "2",
        "--rollout-len",
        "25",
        "--checkpoint-every",
        "1",
        "--eval-episodes",
        "4",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    agtrl(&args)
}

fn snapshot(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// metrics.csv without the wall-time and timing columns.
fn metrics_without_time(dir: &Path) -> Vec<String> {
    std::fs::read_to_string(dir.join("metrics.csv"))
        .unwrap()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let mut k = f[..3].to_vec();
            k.extend_from_slice(&f[4..13]);
            k.join(",")
        })
        .collect()
}

#[test]
fn same_seed_same_run_and_resume_is_exact() {
    let (a, b, c) = (tmp("det-a"), tmp("det-b"), tmp("det-c"));
    for d in [&a, &b] {
        let o = tiny(d, "200", &[]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let (ma, mb) = (
        std::fs::read(a.join("model.safetensors")).unwrap(),
        std::fs::read(b.join("model.safetensors")).unwrap(),
    );
    assert_eq!(ma, mb, "same seed, different model");
    assert_eq!(metrics_without_time(&a), metrics_without_time(&b));
    assert_eq!(
        metrics_without_time(&a).len(),
        1 + 4,
        "4 updates of 50 steps"
    );
    // A second train into the same folder must refuse.
    let o = tiny(&a, "200", &[]);
    assert!(!o.status.success());
    // Stop after 2 updates (as a killed run would have), then resume to 4.
    let o = tiny(&c, "200", &["--max-updates", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!c.join("model.safetensors").exists());
    // A killed run may have logged past its checkpoint: resume drops those rows.
    let mut m = std::fs::read_to_string(c.join("metrics.csv")).unwrap();
    m.push_str("3,150,450,9.9,2,0,0,0,0,0,0,0,0,0,0,0,0\n");
    std::fs::write(c.join("metrics.csv"), m).unwrap();
    let o = tiny(&c, "200", &["--resume"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(c.join("model.safetensors")).unwrap(),
        ma,
        "resumed run differs from the uninterrupted one"
    );
    assert_eq!(metrics_without_time(&c), metrics_without_time(&a));
    // A different seed gives a different model.
    let d = tmp("det-d");
    let o = agtrl(&[
        "train",
        "--env",
        "spread",
        "--steps",
        "200",
        "--seed",
        "6",
        "--out",
        d.to_str().unwrap(),
        "--n-envs",
        "2",
        "--rollout-len",
        "25",
        "--eval-episodes",
        "0",
        "--quiet",
    ]);
    assert!(o.status.success());
    assert_ne!(std::fs::read(d.join("model.safetensors")).unwrap(), ma);
    // eval on the result: table + JSON.
    let o = agtrl(&[
        "eval",
        "--run",
        a.to_str().unwrap(),
        "--episodes",
        "5",
        "--comm-dropout",
        "0.4",
        "--fov",
        "360",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(
        text.contains("POL") && text.contains("mean per-agent return"),
        "{text}"
    );
    let j: serde_json::Value = serde_json::from_slice(
        &std::fs::read(a.join("eval-ep5-s1-dropout0.4-fov360.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(j["episodes"], 5);
    assert!(a.join("curves.png").exists() && a.join("calib.json").exists());
    let calib: serde_json::Value =
        serde_json::from_slice(&std::fs::read(a.join("calib.json")).unwrap()).unwrap();
    assert!(!calib["samples"].as_array().unwrap().is_empty());
    for p in [a, b, c, d] {
        std::fs::remove_dir_all(p).ok();
    }
}

#[test]
fn bad_flags_and_values_are_refused() {
    let out = tmp("bad-flags");
    let o = out.to_str().unwrap();
    for (args, needle) in [
        (
            vec![
                "train", "--env", "spread", "--steps", "10", "--out", o, "--bogus",
            ],
            "--bogus",
        ),
        (
            vec!["train", "--env", "sprad", "--steps", "10", "--out", o],
            "sprad",
        ),
        (
            vec!["train", "--env", "smac:nope", "--steps", "10", "--out", o],
            "nope",
        ),
        (
            vec![
                "train",
                "--env",
                "spread",
                "--steps",
                "10",
                "--out",
                o,
                "--ablation",
                "no-wings",
            ],
            "no-wings",
        ),
        (
            vec![
                "train", "--env", "spread", "--steps", "10", "--out", o, "--algo", "dqn",
            ],
            "dqn",
        ),
        (
            vec!["train", "--env", "spread", "--steps", "0", "--out", o],
            "--steps",
        ),
        (
            vec![
                "train", "--env", "spread", "--steps", "10", "--out", o, "--lr=-1",
            ],
            "--lr",
        ),
        (vec!["eval", "--run", o], "config.json"),
        (
            vec!["eval", "--run", o, "--comm-dropout", "2"],
            "comm-dropout",
        ),
    ] {
        let r = agtrl(&args);
        assert!(!r.status.success(), "{args:?} succeeded");
        assert!(stderr(&r).contains(needle), "{args:?}: {}", stderr(&r));
    }
    assert!(!out.exists(), "a refused command created the run folder");
}

#[test]
fn foreign_out_and_broken_checkpoints_leave_the_folder_intact() {
    let dir = tmp("broken");
    let o = tiny(&dir, "100", &[]);
    assert!(o.status.success(), "{}", stderr(&o));
    let before = snapshot(&dir);
    // Without --resume.
    let r = tiny(&dir, "100", &[]);
    assert!(
        !r.status.success() && stderr(&r).contains("already holds a run"),
        "{}",
        stderr(&r)
    );
    // A different run asked to resume in the folder.
    let r = agtrl(&[
        "train",
        "--env",
        "tag",
        "--steps",
        "100",
        "--out",
        dir.to_str().unwrap(),
        "--resume",
        "--quiet",
    ]);
    assert!(
        !r.status.success() && stderr(&r).contains("different run"),
        "{}",
        stderr(&r)
    );
    assert_eq!(snapshot(&dir), before);
    // A folder that is not a run.
    let junk = tmp("junk");
    std::fs::create_dir_all(&junk).unwrap();
    std::fs::write(junk.join("notes.txt"), "mine").unwrap();
    let r = tiny(&junk, "50", &[]);
    assert!(
        !r.status.success() && stderr(&r).contains("not an agtrl run"),
        "{}",
        stderr(&r)
    );
    assert_eq!(std::fs::read(junk.join("notes.txt")).unwrap(), b"mine");
    // Truncated checkpoint, at several lengths, and single flipped bytes.
    let ck = dir.join("checkpoint.safetensors");
    let good = std::fs::read(&ck).unwrap();
    let mut cases: Vec<Vec<u8>> = [0, 7, 100, good.len() / 2, good.len() - 1]
        .iter()
        .map(|&n| good[..n].to_vec())
        .collect();
    for pos in [9, good.len() / 3, good.len() - 5] {
        let mut f = good.clone();
        f[pos] ^= 0x40;
        cases.push(f);
    }
    for bad in cases {
        std::fs::write(&ck, &bad).unwrap();
        let snap = snapshot(&dir);
        let r = tiny(&dir, "150", &["--resume"]);
        assert!(!r.status.success(), "a broken checkpoint was accepted");
        assert!(stderr(&r).contains("checkpoint"), "{}", stderr(&r));
        assert_eq!(snapshot(&dir), snap, "the folder changed");
    }
    std::fs::remove_dir_all(&dir).ok();
    std::fs::remove_dir_all(&junk).ok();
}

#[test]
fn nan_loss_stops_with_a_message() {
    let dir = tmp("nan");
    let r = agtrl(&[
        "train",
        "--env",
        "spread",
        "--steps",
        "2000",
        "--seed",
        "5",
        "--out",
        dir.to_str().unwrap(),
        "--n-envs",
        "2",
        "--rollout-len",
        "25",
        "--lr",
        "1e30",
        "--quiet",
    ]);
    assert!(!r.status.success(), "lr 1e30 trained without complaint");
    assert!(stderr(&r).contains("non-finite"), "{}", stderr(&r));
    assert!(dir.join("config.json").exists() && dir.join("metrics.csv").exists());
    assert!(
        !dir.join("model.safetensors").exists(),
        "a NaN model was written"
    );
    std::fs::remove_dir_all(&dir).ok();
}

#[test]
fn replay_trace_on_the_mpe_fixtures() {
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("agtrl-env/tests/fixtures/mpe");
    assert!(fixtures.exists(), "{} is missing", fixtures.display());
    let r = agtrl(&["replay-trace", fixtures.to_str().unwrap()]);
    assert!(r.status.success(), "{}", stderr(&r));
    assert!(String::from_utf8_lossy(&r.stdout).contains("7 trace(s), 0 failed"));
    let bad = tmp("bad-trace.json");
    std::fs::write(&bad, "{\"scenario\": 3}").unwrap();
    let r = agtrl(&["replay-trace", bad.to_str().unwrap()]);
    assert!(!r.status.success());
    std::fs::remove_file(bad).ok();
}

/// The w/o Graph MLP reads the flat observation: communication perturbations cannot reach
/// it, so asking for them is an error (training dropout and evaluation drops alike), never a
/// silently unperturbed number.
#[test]
fn graph_perturbations_are_refused_for_the_no_graph_mlp() {
    let dir = tmp("no-graph-perturb");
    std::fs::remove_dir_all(&dir).ok();
    let r = tiny(&dir, "50", &["--ablation", "no-graph", "--dropout", "0.2"]);
    assert!(!r.status.success());
    assert!(
        stderr(&r).contains("--dropout cannot apply"),
        "{}",
        stderr(&r)
    );
    assert!(
        !dir.join("config.json").exists(),
        "a refused run wrote a folder"
    );
    let r = tiny(&dir, "50", &["--ablation", "no-graph"]);
    assert!(r.status.success(), "{}", stderr(&r));
    let run = dir.to_str().unwrap();
    for flag in [["--drop-edges", "1"], ["--comm-dropout", "0.3"]] {
        let r = agtrl(&["eval", "--run", run, "--episodes", "2", flag[0], flag[1]]);
        assert!(!r.status.success(), "{flag:?} accepted");
        assert!(
            stderr(&r).contains("cannot apply to a w/o Graph run"),
            "{}",
            stderr(&r)
        );
    }
    let r = agtrl(&["eval", "--run", run, "--episodes", "2"]);
    assert!(r.status.success(), "{}", stderr(&r));
    std::fs::remove_dir_all(&dir).ok();
}

/// PPO's flags on a value-decomposition run are an error, not silently ignored, and the
/// refused run leaves no folder.
#[test]
fn ppo_flags_are_refused_for_value_decomposition() {
    let dir = tmp("vd-ppo-flags");
    for flag in [
        ["--rollout-len", "25"],
        ["--clip", "0.1"],
        ["--epochs", "2"],
    ] {
        let r = agtrl(&[
            "train",
            "--env",
            "spread",
            "--algo",
            "qmix",
            "--steps",
            "50",
            "--out",
            dir.to_str().unwrap(),
            flag[0],
            flag[1],
        ]);
        assert!(!r.status.success(), "{flag:?} accepted");
        assert!(
            stderr(&r).contains("cannot apply to --algo qmix"),
            "{}",
            stderr(&r)
        );
        assert!(!dir.exists(), "a refused run wrote a folder");
    }
}
