//! Replay every mpe2 trace — the recorded mpe2 fixtures (`tests/fixtures/mpe/`) and the ones generated into
//! `tests/traces/` with the fixtures' `gen.py` — and require ≤ 1e-9 everywhere.

use std::path::{Path, PathBuf};

use agtrl_env::trace::json_files_in;
use agtrl_env::trace::mpe::{TOLERANCE, TraceReport, replay_file};

/// The recorded mpe2 traces (`tests/fixtures/mpe/`, made by the `gen.py` kept beside them).
/// Missing fixtures fail the test: they are the proof of fidelity.
fn recorded_fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/mpe")
}

fn generated() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/traces")
}

fn check_dir(dir: &Path, min_files: usize) {
    assert!(
        dir.is_dir(),
        "trace directory {} is missing: the MPE fidelity tests need it",
        dir.display()
    );
    let files = json_files_in(dir).expect("readable trace dir");
    assert!(
        files.len() >= min_files,
        "expected at least {min_files} traces in {}, found {}",
        dir.display(),
        files.len()
    );
    let reports: Vec<TraceReport> = files
        .iter()
        .map(|f| {
            let r = replay_file(f).unwrap_or_else(|e| panic!("{e}"));
            r.check().unwrap_or_else(|e| panic!("{e}"));
            r
        })
        .collect();
    for r in &reports {
        println!("{r}");
        assert!(r.max_error() <= TOLERANCE, "{r}");
        assert_eq!(r.flag_mismatches, 0, "{r}");
        // Our numpy PCG64 + SeedSequence reproduction gives mpe2's reset state exactly.
        assert_eq!(
            r.reset_err, 0.0,
            "reset(seed) differs from mpe2's init: {r}"
        );
        assert!(r.steps == 25 || r.steps == 100, "{r}");
    }
}

#[test]
fn recorded_fixtures_replay_exactly() {
    check_dir(&recorded_fixtures(), 7);
}

#[test]
fn generated_traces_replay_exactly() {
    check_dir(&generated(), 22);
}

#[test]
fn generated_traces_cover_more_sizes() {
    let names: Vec<String> = json_files_in(&generated())
        .unwrap()
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    for want in [
        "N2_",
        "N4_",
        "N6_",
        "N8_",
        "g2_a4_o2",
        "g3_a6_o0",
        "N6_seed21_T100",
        "g2_a4_o2_seed21_T100",
    ] {
        assert!(
            names.iter().any(|n| n.contains(want)),
            "no trace with {want}"
        );
    }
}

/// A deliberately wrong physics must be caught: perturb one recorded action and the
/// replay deviates far beyond the tolerance (the check has teeth).
#[test]
fn a_corrupted_trace_is_reported() {
    let src = recorded_fixtures().join("simple_spread_N3_seed2.json");
    let text = std::fs::read_to_string(&src).expect("fixture present");
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let a = &mut v["steps"][3]["actions"][0];
    let old = a.as_u64().unwrap();
    *a = serde_json::json!((old + 1) % 5);
    let dir = std::env::temp_dir().join(format!("agtrl-env-trace-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("corrupted.json");
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    let r = replay_file(&p).unwrap();
    assert!(r.pos_err > 1e-3, "{r}");
    let err = r.check().unwrap_err().to_string();
    assert!(err.contains("positions"), "{err}");
    assert!(agtrl_env::trace::replay_files(&[p]).is_err());
}

#[test]
fn malformed_traces_are_errors_not_panics() {
    let src = recorded_fixtures().join("simple_tag_g1_a3_o2_seed1.json");
    let text = std::fs::read_to_string(&src).expect("fixture present");
    let dir = std::env::temp_dir().join(format!("agtrl-env-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let mut cases: Vec<(&str, String)> = vec![
        ("truncated", text[..text.len() / 2].to_string()),
        ("not json", "hello".into()),
        ("empty", String::new()),
    ];
    let mut edit = |name: &'static str, f: &dyn Fn(&mut serde_json::Value)| {
        let mut w = v.clone();
        f(&mut w);
        cases.push((name, serde_json::to_string(&w).unwrap()));
    };
    edit("action out of range", &|w| {
        w["steps"][0]["actions"][1] = 9.into()
    });
    edit("too few actions", &|w| {
        w["steps"][0]["actions"].as_array_mut().unwrap().pop();
    });
    edit("unknown scenario", &|w| {
        w["scenario"] = "simple_crypto".into()
    });
    edit("missing params", &|w| {
        w["params"].as_object_mut().unwrap().remove("num_good");
    });
    edit("other physics", &|w| w["world"]["damping"] = 0.5.into());
    edit("wrong obs length", &|w| {
        w["init"]["obs_f64"][0].as_array_mut().unwrap().pop();
    });
    edit("missing steps", &|w| {
        w["steps"].as_array_mut().unwrap().truncate(3);
    });
    for (name, body) in cases {
        let p = dir.join(format!("{}.json", name.replace(' ', "_")));
        std::fs::write(&p, body).unwrap();
        let e = replay_file(&p).expect_err(name);
        let msg = e.to_string();
        println!("{name}: {msg}");
        assert!(msg.contains("malformed trace"), "{name}: {msg}");
    }
    let missing = replay_file(&dir.join("does-not-exist.json")).unwrap_err();
    assert!(missing.to_string().contains("cannot read trace"));
}
