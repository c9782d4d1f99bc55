//! `agtrl-export eval` / `compare` and the deployment library (`agtrl_export::eval`):
//! the recorder's calib.json loads through the calibration reader, int8-vs-f32 comparison on
//! recorded rollouts, and the CLI's exit codes on bad input.
//!
//! Models here are **untrained**: the PyTorch fixture `ref_d7` (random weights, feat_dim 7 and
//! 5 actions = Spread's entity rows) and seeded random models from `deploy::random_model`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use agtrl_core::config::ModelConfig;
use agtrl_core::model::Model;
use agtrl_env::deploy::{self, Recorder};
use agtrl_export::calib::parse_samples;
use agtrl_export::eval::{EnvSetup, compare_models, evaluate_model, state_dict_of, to_samples};
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Format, export};

const BIN: &str = env!("CARGO_BIN_EXE_agtrl-export");

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../agtrl-core/fixtures/ref_d7.safetensors")
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("run agtrl-export")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// The PyTorch fixture as an f32 file at `out`.
fn import_f32(out: &Path) {
    let fx = fixture();
    let o = run(&[
        "import-safetensors",
        fx.to_str().expect("utf8"),
        "--format",
        "f32",
        "-o",
        out.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// f32 and int8 files of the PyTorch fixture, int8 calibrated on the f32 policy's recorded
/// Spread rollouts (seeds disjoint from the ones compared on).
fn models(dir: &Path) -> (PathBuf, PathBuf, PathBuf) {
    let (f, q, calib) = (
        dir.join("d7.f32.agtrl"),
        dir.join("d7.int8.agtrl"),
        dir.join("calib.json"),
    );
    import_f32(&f);
    let fx = fixture();
    let o = run(&[
        "eval",
        f.to_str().expect("utf8"),
        "--env",
        "spread",
        "--episodes",
        "10",
        "--seed",
        "5000",
        "--record",
        calib.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run(&[
        "import-safetensors",
        fx.to_str().expect("utf8"),
        "--format",
        "int8",
        "--calib",
        calib.to_str().expect("utf8"),
        "-o",
        q.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    (f, q, calib)
}

#[test]
fn recorder_json_loads_through_the_calibration_reader() {
    let sd = StateDict::from_file(&fixture()).expect("fixture");
    let f32_file = export(&sd, Format::F32, &[]).expect("export");
    let m = Model::from_bytes(&f32_file.bytes).expect("load");
    let mut rec = Recorder::new(0);
    let report = evaluate_model(&m, &EnvSetup::new("spread"), 3, 7, Some(&mut rec)).expect("eval");
    assert_eq!(report.metrics.episodes, 3);
    assert_eq!(rec.samples.len(), 3 * 25 * 3);
    let json = rec.to_json();
    let parsed = parse_samples(&json, m.config()).expect("calib reader accepts it");
    assert_eq!(parsed, to_samples(rec.clone()));
    // Bit-exact floats through JSON.
    assert_eq!(parsed[0].obs, rec.samples[0].obs);
    // And it calibrates an int8 export that loads.
    let q = export(&sd, Format::Int8, &parsed).expect("int8 export");
    assert!(Model::from_bytes(&q.bytes).is_ok());
}

#[test]
fn compare_on_recorded_rollouts() {
    let sd = StateDict::from_file(&fixture()).expect("fixture");
    let f = export(&sd, Format::F32, &[]).expect("export").bytes;
    let fm = Model::from_bytes(&f).expect("load");
    let mut rec = Recorder::new(0);
    let setup = EnvSetup::new("spread");
    evaluate_model(&fm, &setup, 5, 900, Some(&mut rec)).expect("eval");
    let q = export(&sd, Format::Int8, &to_samples(rec))
        .expect("int8")
        .bytes;
    let qm = Model::from_bytes(&q).expect("load");

    // f32 against itself: perfect agreement, zero error, identical episodes.
    let same = compare_models(&fm, &fm, &setup, 4, 1, 0).expect("compare");
    assert_eq!(same.accuracy.greedy_agreement, 1.0);
    assert_eq!(same.accuracy.max_logit_error, 0.0);
    assert_eq!(same.identical_episodes, 4);
    assert_eq!(same.return_gap_rel, 0.0);
    assert_eq!(same.disagreement_margins.count, 0);
    assert_eq!(same.accuracy.samples, 4 * 25 * 3);

    // int8 against f32: the errors are measured, not zero, and bounded by the Q spread.
    let c = compare_models(&fm, &qm, &setup, 4, 1, 0).expect("compare");
    assert_eq!(c.reference.metrics, same.reference.metrics);
    assert!(c.accuracy.max_logit_error > 0.0);
    assert!(c.accuracy.mean_logit_error < c.accuracy.mean_q_spread);
    assert!((0.0..=1.0).contains(&c.accuracy.greedy_agreement));
    // Disagreements are counted consistently, and a disagreement needs Q errors that
    // overturn the reference's margin: margin <= |dQ_a| + |dQ_b| <= 2 max |dQ|.
    let m = &c.disagreement_margins;
    let disagreeing = (1.0 - c.accuracy.greedy_agreement) * c.accuracy.samples as f64;
    assert_eq!(m.count, disagreeing.round() as usize);
    assert!(m.max <= 2.0 * c.accuracy.max_logit_error + 1e-6, "{m:?}");
    assert!(m.mean <= m.max);
    let gap = (c.candidate.metrics.mean_return - c.reference.metrics.mean_return)
        / c.reference.metrics.mean_return.abs();
    assert_eq!(gap, c.return_gap_rel);
    // A sample limit caps the observations compared.
    let capped = compare_models(&fm, &qm, &setup, 4, 1, 50).expect("compare");
    assert_eq!(capped.accuracy.samples, 50);

    // Different configs are refused.
    let mut other = *fm.config();
    other.max_rows = 8;
    let r = deploy::random_model(&other, 3).expect("model");
    let rm = Model::from_bytes(&r).expect("load");
    assert!(compare_models(&fm, &rm, &setup, 1, 1, 0).is_err());
}

#[test]
fn state_dict_of_round_trips_a_random_model() {
    let mut c = ModelConfig::new(8, 5);
    c.max_rows = 6;
    let bytes = deploy::random_model(&c, 11).expect("model");
    let m = Model::from_bytes(&bytes).expect("load");
    let sd = state_dict_of(&m).expect("f32");
    // Re-exported as f32 it is the same file.
    assert_eq!(export(&sd, Format::F32, &[]).expect("export").bytes, bytes);
    // Tag's rows have 8 features: the random model deploys there, in int8 too.
    let q = export(
        &sd,
        Format::Int8,
        &agtrl_export::calib::synthetic(&c, 64, 1),
    )
    .expect("int8");
    let qm = Model::from_bytes(&q.bytes).expect("load");
    assert!(state_dict_of(&qm).is_none());
    let r = evaluate_model(&qm, &EnvSetup::new("tag"), 2, 0, None).expect("int8 in tag");
    assert_eq!(r.precision, "Int8");
    assert_eq!(r.metrics.success_name, "capture rate");
}

#[test]
fn cli_eval_and_compare() {
    let dir = tempfile::tempdir().expect("tmp");
    let (f, q, calib) = models(dir.path());
    let calib_text = std::fs::read_to_string(&calib).expect("calib");
    let m_bytes = std::fs::read(&f).expect("f32");
    let m = Model::from_bytes(&m_bytes).expect("load");
    assert_eq!(
        parse_samples(&calib_text, m.config())
            .expect("reader")
            .len(),
        10 * 25 * 3
    );

    let json = dir.path().join("eval.json");
    let o = run(&[
        "eval",
        f.to_str().expect("utf8"),
        "--env",
        "spread",
        "--episodes",
        "5",
        "--comm-dropout",
        "0.4",
        "--drop-edges",
        "1",
        "--fov",
        "360",
        "--json",
        json.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("POL") && table.contains("dropout 0.4"),
        "{table}"
    );
    assert!(
        table.contains("drop-edges 1") && table.contains("FOV 360"),
        "{table}"
    );
    let report: deploy::EvalReport =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    assert_eq!(report.metrics.episodes, 5);

    let json = dir.path().join("cmp.json");
    let o = run(&[
        "compare",
        f.to_str().expect("utf8"),
        q.to_str().expect("utf8"),
        "--env",
        "spread",
        "--episodes",
        "5",
        "--json",
        json.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = String::from_utf8_lossy(&o.stdout);
    assert!(text.contains("greedy-action agreement"), "{text}");
    let cmp: agtrl_export::eval::CompareReport =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("json")).expect("parse");
    assert_eq!(cmp.accuracy.samples, 5 * 25 * 3);
    assert_eq!(cmp.reference.precision, "F32");
    assert_eq!(cmp.candidate.precision, "Int8");
}

#[test]
fn cli_bad_input_exits_non_zero_with_a_message() {
    let dir = tempfile::tempdir().expect("tmp");
    let (f, _, _) = models(dir.path());
    let f = f.to_str().expect("utf8");
    let garbage = dir.path().join("garbage.agtrl");
    std::fs::write(&garbage, b"not a model").expect("write");
    let garbage = garbage.to_str().expect("utf8");
    let cases: &[(&[&str], i32, &str)] = &[
        // The model does not fit the env (tag rows have 8 features).
        (
            &["eval", f, "--env", "tag", "--episodes", "1"],
            1,
            "feat_dim",
        ),
        (
            &["eval", f, "--env", "sprad", "--episodes", "1"],
            1,
            "unknown environment",
        ),
        (
            &["eval", f, "--env", "smac:nope", "--episodes", "1"],
            1,
            "5m_vs_6m",
        ),
        (
            &["eval", f, "--env", "spread", "--episodes", "0"],
            1,
            "episode",
        ),
        (
            &["eval", f, "--env", "spread", "--comm-dropout", "1.5"],
            1,
            "dropout",
        ),
        (&["eval", f, "--env", "spread", "--fov", "0"], 1, "fov"),
        (&["eval", f, "--env", "spread", "--agents", "20"], 1, "rows"),
        (
            &["eval", "/nonexistent.agtrl", "--env", "spread"],
            1,
            "cannot read",
        ),
        (&["eval", garbage, "--env", "spread"], 1, "garbage.agtrl"),
        (
            &["compare", f, garbage, "--env", "spread"],
            1,
            "garbage.agtrl",
        ),
        // Argument errors are clap's (exit 2).
        (
            &["eval", f, "--env", "spread", "--drop-edges", "many"],
            2,
            "all",
        ),
        (&["eval", f], 2, "--env"),
        (
            &["eval", f, "--env", "spread", "--episodes=-3"],
            2,
            "episodes",
        ),
    ];
    for (args, code, needle) in cases {
        let o = run(args);
        assert_eq!(o.status.code(), Some(*code), "{args:?}: {}", stderr(&o));
        let err = stderr(&o);
        assert!(err.contains(needle), "{args:?}: `{needle}` not in {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
}

/// `--run` takes the environment and the training view from a run folder's config.json (the
/// `.agtrl` file does not record it); explicit flags win; a bad config is an error, exit 1.
#[test]
fn cli_eval_takes_the_training_view_from_the_run_folder() {
    let dir = tempfile::tempdir().expect("tmp");
    let f = dir.path().join("d7.f32.agtrl");
    import_f32(&f);
    let run_dir = dir.path().join("run");
    std::fs::create_dir(&run_dir).expect("mkdir");
    // The fields agtrl-train writes (the rest of its config is ignored here).
    std::fs::write(
        run_dir.join("config.json"),
        r#"{"env": "spread", "agents": 4, "algo": "ppo", "ablations": ["no-is-ag"],
            "view": {"radius": 1.5, "fov_deg": 360.0, "dropout": 0.2}, "steps": 10}"#,
    )
    .expect("write");
    let (m, r) = (f.to_str().expect("utf8"), run_dir.to_str().expect("utf8"));
    let o = run(&["eval", m, "--run", r, "--episodes", "2"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("spread (4 agents")
            && table.contains("radius 1.5, FOV 360°, dropout 0,")
            && table.contains("IS_AG off"),
        "{table}"
    );
    let o = run(&[
        "eval",
        m,
        "--run",
        r,
        "--episodes",
        "2",
        "--fov",
        "120",
        "--agents",
        "3",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("spread (3 agents") && table.contains("FOV 120°"),
        "{table}"
    );

    // Neither --env nor --run: a usage error. A run folder without config, or a config
    // without `env`: a message naming the file.
    let o = run(&["eval", m, "--episodes", "2"]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    let o = run(&["eval", m, "--run", dir.path().to_str().expect("utf8")]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("config.json"), "{}", stderr(&o));
    std::fs::write(run_dir.join("config.json"), r#"{"agents": 3}"#).expect("write");
    let o = run(&["eval", m, "--run", r, "--episodes", "2"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("no `env`"), "{}", stderr(&o));
}

#[test]
fn run_config_fields_are_checked() {
    let ok = EnvSetup::from_run_config(
        r#"{"env": "tag", "agents": null, "ablations": ["no-dynamic", "no-ag-in"],
            "view": {"radius": null, "fov_deg": 120.0}}"#,
    )
    .expect("valid");
    assert_eq!(ok.env, "tag");
    assert_eq!((ok.agents, ok.radius, ok.fov), (None, None, Some(120.0)));
    assert!(ok.static_graph && ok.no_ag_in && !ok.no_is_ag);
    // SMAC runs trained with enemy-id columns are evaluated with them.
    let ids = EnvSetup::from_run_config(r#"{"env": "smac:5m_vs_6m", "smac_enemy_ids": true}"#)
        .expect("valid");
    assert!(ids.smac_enemy_ids);
    let plain = EnvSetup {
        smac_enemy_ids: false,
        ..ids.clone()
    };
    let (wide, narrow) = (ids.build().expect("env"), plain.build().expect("env"));
    assert!(wide.spec().feat_dim > narrow.spec().feat_dim);
    assert!(ids.describe(&*wide).contains("enemy ids"));
    // Runs of agtrl's former SMAC simulator (with an opponent setting) are refused.
    for (bad, why) in [
        (
            r#"{"env": "smac:5m_vs_6m", "smac_opponent": "nearest"}"#,
            "former SMAC simulator",
        ),
        ("not json", "expected"),
        (r#"{"env": 3}"#, "`env` is not a string"),
        (r#"{"env": "spread", "agents": 2.5}"#, "not a count"),
        (
            r#"{"env": "spread", "view": {"fov_deg": "wide"}}"#,
            "`view.fov_deg`",
        ),
        (
            r#"{"env": "spread", "ablations": "no-ag-in"}"#,
            "not a list",
        ),
    ] {
        let e = EnvSetup::from_run_config(bad).expect_err(bad).to_string();
        assert!(e.contains(why), "{bad}: {e}");
    }
}
