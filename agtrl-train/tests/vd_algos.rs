//! Every value-decomposition `--algo` end to end on a tiny Spread run: it trains, a run
//! stopped half way and resumed ends with the same model and metrics as the uninterrupted
//! one, and `agtrl eval` evaluates its model; `--dry-run` prints every learner's cost.

mod common;
use common::metrics_without_time;

use std::path::Path;
use std::process::{Command, Output};

fn agtrl(args: &[&str], out: Option<&Path>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_agtrl"));
    c.args(args);
    if let Some(o) = out {
        c.arg("--out").arg(o);
    }
    c.output().expect("agtrl runs")
}

fn ok(o: &Output) -> String {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn tiny_run(algo: &str) {
    tiny_run_with(algo, &[]);
}

/// [`tiny_run`] with further `agtrl train` flags; returns the final model's bytes.
fn tiny_run_with(algo: &str, flags: &[&'static str]) -> Vec<u8> {
    let tag = flags.concat().replace('-', "");
    let base = std::env::temp_dir().join(format!("agtrl-vd-{algo}{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let args = |extra: &[&'static str]| -> Vec<&'static str> {
        let mut v = vec![
            "train",
            "--env",
            "spread",
            "--steps",
            "300",
            "--seed",
            "3",
            "--eval-episodes",
            "3",
            "--quiet",
            "--n-envs",
            "2",
            "--episodes-per-update",
            "2",
            "--batch-episodes",
            "2",
            "--buffer-episodes",
            "6",
            "--target-every-episodes",
            "4",
            "--checkpoint-every",
            "2",
        ];
        v.extend_from_slice(extra);
        v.extend_from_slice(flags);
        v
    };
    let (a, c) = (base.join("a"), base.join("c"));
    let algo_s: &'static str = Box::leak(algo.to_string().into_boxed_str());
    ok(&agtrl(&args(&["--algo", algo_s]), Some(&a)));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["algo"], algo, "config.json names the algo");
    assert_eq!(
        metrics_without_time(&a).len(),
        6,
        "{algo}: 6 updates of 50 steps"
    );
    // Interrupted after 3 updates, resumed: bit for bit the uninterrupted run.
    ok(&agtrl(
        &args(&["--algo", algo_s, "--max-updates", "3"]),
        Some(&c),
    ));
    ok(&agtrl(&args(&["--algo", algo_s, "--resume"]), Some(&c)));
    assert_eq!(
        std::fs::read(c.join("model.safetensors")).unwrap(),
        std::fs::read(a.join("model.safetensors")).unwrap(),
        "{algo}: the resumed run differs from the uninterrupted one"
    );
    assert_eq!(metrics_without_time(&c), metrics_without_time(&a), "{algo}");
    // The same `agtrl eval` evaluates it.
    let report = a.join("e.json");
    let o = agtrl(
        &[
            "eval",
            "--run",
            a.to_str().unwrap(),
            "--episodes",
            "4",
            "--json",
            report.to_str().unwrap(),
        ],
        None,
    );
    ok(&o);
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["episodes"], 4, "{algo}");
    assert!(r["mean_return"].as_f64().unwrap().is_finite(), "{algo}");
    let model = std::fs::read(a.join("model.safetensors")).unwrap();
    let _ = std::fs::remove_dir_all(&base);
    model
}

#[test]
fn qmix_trains_resumes_and_evaluates() {
    tiny_run("qmix");
}

#[test]
fn vdn_trains_resumes_and_evaluates() {
    tiny_run("vdn");
}

#[test]
fn agtrl_vd_trains_resumes_and_evaluates() {
    tiny_run("agtrl-vd");
}

#[test]
fn agtrl_qmix_trains_resumes_and_evaluates() {
    tiny_run("agtrl-qmix");
}

#[test]
fn qplex_trains_resumes_and_evaluates() {
    tiny_run("qplex");
}

#[test]
fn transfqmix_trains_resumes_and_evaluates() {
    tiny_run("transfqmix");
}

#[test]
fn updet_trains_resumes_and_evaluates() {
    tiny_run("updet");
}

#[test]
fn entity_model_evaluates_at_other_team_sizes() {
    // The entity agents read any number of rows: a Spread N = 3 model runs at N = 4.
    let dir = std::env::temp_dir().join(format!("agtrl-vd-entity-n-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    ok(&agtrl(
        &[
            "train",
            "--env",
            "spread",
            "--algo",
            "transfqmix",
            "--steps",
            "100",
            "--seed",
            "1",
            "--eval-episodes",
            "0",
            "--quiet",
            "--n-envs",
            "2",
            "--episodes-per-update",
            "2",
            "--batch-episodes",
            "2",
        ],
        Some(&dir),
    ));
    let (_, meta) =
        agtrl_train::store::load_tensors(&dir.join("model.safetensors")).expect("model file");
    assert!(meta.contains_key(agtrl_train::vd::ENTITY_CONFIG_KEY));
    let report = dir.join("n4.json");
    ok(&agtrl(
        &[
            "eval",
            "--run",
            dir.to_str().unwrap(),
            "--episodes",
            "2",
            "--agents",
            "4",
            "--json",
            report.to_str().unwrap(),
        ],
        None,
    ));
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["episodes"], 2);
    assert!(r["mean_return"].as_f64().unwrap().is_finite());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn recurrent_model_is_not_an_agtrl_policy() {
    let dir = std::env::temp_dir().join(format!("agtrl-vd-rnnfile-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    ok(&agtrl(
        &[
            "train",
            "--env",
            "spread",
            "--algo",
            "qmix",
            "--steps",
            "100",
            "--seed",
            "1",
            "--eval-episodes",
            "0",
            "--quiet",
            "--n-envs",
            "2",
            "--episodes-per-update",
            "2",
            "--batch-episodes",
            "2",
        ],
        Some(&dir),
    ));
    let (tensors, meta) =
        agtrl_train::store::load_tensors(&dir.join("model.safetensors")).expect("model file");
    assert!(meta.contains_key(agtrl_train::vd::RNN_CONFIG_KEY));
    assert!(!meta.contains_key(agtrl_train::store::CONFIG_KEY));
    assert!(tensors.iter().any(|t| t.name == "rnn.weight_hh"));
    // Loading it as an AGTRL policy is a clear error.
    assert!(agtrl_train::store::load_policy(&dir.join("model.safetensors"), 0).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn dry_run_prints_every_learner() {
    let out = ok(&agtrl(&["train", "--env", "spread", "--dry-run"], None));
    for algo in [
        "ppo",
        "qmix",
        "vdn",
        "agtrl-vd",
        "agtrl-qmix",
        "qplex",
        "transfqmix",
        "updet",
    ] {
        assert!(
            out.lines()
                .any(|l| l.split_whitespace().next() == Some(algo)),
            "{algo} missing from\n{out}"
        );
    }
    // qmix's GRU agent on Spread N = 3 (mpe2's flat obs: vel 2 + pos 2 + 3 landmarks · 2 +
    // 2 others · 2 + 2 comm · 2 = 18, + 3 ids; hidden 64; 5 actions):
    // fc1 21·64+64 = 1 408, GRU 2·(3·64·64+3·64) = 24 960, fc2 64·5+5 = 325 → 26 693.
    let qmix = out
        .lines()
        .find(|l| l.starts_with("qmix "))
        .expect("qmix row");
    let cols: Vec<&str> = qmix.split_whitespace().collect();
    assert_eq!(cols[1], "26693", "{qmix}");
    // FLOPs per agent step: 2 · (21·64 + 2·3·64·64 + 64·5) = 2 · 26 240.
    assert_eq!(cols[2], "52480", "{qmix}");
    // transfqmix's entity agent on Spread (rows R = 6 of D = 7 features, width 32, FFN 128,
    // 2 blocks, 5 actions): embed 7·32+32 = 256; per block in_proj 3·32·32+96 = 3 168,
    // out_proj 1 056, linear1 128·32+128 = 4 224, linear2 32·128+32 = 4 128, norms 128 →
    // 12 704, two blocks 25 408; head 32·5+5 = 165 → 25 829 parameters. Multiply-adds per
    // step over t = 7 tokens: embed 6·7·32 = 1 344; a full block t·(2·32·32 + 32·32 + 32·32
    // + 2·32·128) + 2·t²·32 = 89 152; the last block (token 0 only) 7·2·32·32 + 32·32 +
    // 2·7·32 + 32·32 + 2·32·128 = 25 024; head 160 → 115 680, i.e. 231 360 FLOPs.
    let tq = out
        .lines()
        .find(|l| l.starts_with("transfqmix "))
        .expect("transfqmix row");
    let cols: Vec<&str> = tq.split_whitespace().collect();
    assert_eq!((cols[1], cols[2]), ("25829", "231360"), "{tq}");
    // No run folder is needed or written.
    let bad = agtrl(
        &["train", "--env", "spread", "--algo", "dqn", "--dry-run"],
        None,
    );
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("agtrl-vd"));
}

#[test]
fn standardised_rewards_resume_exactly_and_change_the_learning() {
    // The running reward statistics are part of the checkpoint: stopped and resumed, the
    // run is the uninterrupted one (checked inside); and the targets really change.
    let on = tiny_run_with("qmix", &["--standardise-rewards", "true"]);
    let off = tiny_run_with("qmix", &["--standardise-rewards", "false"]);
    assert_ne!(on, off, "--standardise-rewards had no effect");
}
