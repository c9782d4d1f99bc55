//! Replay every JaxMARL SMAX trace in `tests/fixtures/smax/` (recorded from jaxmarl 0.2.0
//! by the `gen.py` kept beside them) per step and free-running, and show that a changed
//! action, a truncated file and an unknown format are refused.

use std::path::{Path, PathBuf};

use agtrl_env::EnvError;
use agtrl_env::trace::{Report, json_files_in, replay_file};

fn fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/smax")
}

fn more_fixtures() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/smax-more")
}

fn smax(report: Report) -> agtrl_env::trace::SmaxReport {
    match report {
        Report::Smax(r) => *r,
        other => panic!("not a SMAX report: {other}"),
    }
}

#[test]
fn every_recorded_trace_replays_bit_for_bit() {
    let files = json_files_in(&fixtures()).unwrap();
    assert_eq!(files.len(), 5, "the five recorded SMAX traces: {files:?}");
    check_exact(&files);
}

#[test]
fn more_maps_and_wall_deaths_replay_bit_for_bit() {
    let files = json_files_in(&more_fixtures()).unwrap();
    assert_eq!(files.len(), 5, "{files:?}");
    let outcomes = check_exact(&files);
    assert!(outcomes.iter().any(|o| o.1 == "truncated"));
    assert!(outcomes.iter().any(|o| o.1 == "win"));
}

fn check_exact(files: &[PathBuf]) -> Vec<(String, String, usize, usize)> {
    let mut outcomes = Vec::new();
    for f in files {
        let r = smax(replay_file(f).unwrap());
        println!("{r}");
        r.check().unwrap();
        for (mode, e) in [("per step", &r.per_step), ("free-running", &r.free)] {
            // The README's rules reproduce JAX's float32 results exactly, so every error
            // is zero, not only within the tolerances.
            for (what, err) in [
                ("pos", e.pos),
                ("cooldown", e.cooldown),
                ("health", e.health),
                ("movement", e.movement),
                ("obs", e.obs),
                ("world_state", e.world_state),
                ("reward", e.reward),
            ] {
                assert_eq!(err, 0.0, "{}: {mode} {what}", f.display());
            }
            assert_eq!(e.total_mismatches(), 0, "{}: {mode}: {e}", f.display());
        }
        outcomes.push((r.scenario.clone(), r.outcome.clone(), r.steps, r.shots));
    }
    outcomes.sort();
    outcomes
}

#[test]
fn the_main_traces_are_the_readme_table() {
    let files = json_files_in(&fixtures()).unwrap();
    let mut outcomes: Vec<_> = files
        .iter()
        .map(|f| {
            let r = smax(replay_file(f).unwrap());
            (r.scenario, r.outcome, r.steps, r.shots)
        })
        .collect();
    outcomes.sort();
    // The fixtures' README table.
    assert_eq!(
        outcomes,
        [
            ("3m".into(), "win".into(), 15, 27),
            ("3s5z_vs_3s6z".into(), "loss".into(), 47, 226),
            ("5m_vs_6m".into(), "loss".into(), 11, 41),
            ("5m_vs_6m".into(), "loss".into(), 21, 30),
            ("6h_vs_8z".into(), "loss".into(), 33, 100),
        ]
    );
}

fn edited(name: &str, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    let text = std::fs::read_to_string(fixtures().join(name)).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    edit(&mut v);
    let dir = std::env::temp_dir().join(format!("agtrl-smax-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join(format!("edited-{name}"));
    std::fs::write(&out, serde_json::to_string(&v).unwrap()).unwrap();
    out
}

#[test]
fn a_changed_ally_action_is_caught() {
    // Step 1, ally 0 of the random 5m_vs_6m trace: south (2) becomes north (0).
    let f = edited("5m_vs_6m_random_seed1.json", |v| {
        let a = &mut v["steps"][0]["ally_actions"][0];
        assert_eq!(*a, 2);
        *a = 0.into();
    });
    let r = smax(replay_file(&f).unwrap());
    assert!(r.per_step.movement > 1.0, "{r}");
    assert!(r.per_step.pos > 1e-2, "{r}");
    match r.check() {
        Err(EnvError::TraceMismatch { what, error, .. }) => {
            assert_eq!(what, "positions");
            assert!(error > 1e-2);
        }
        other => panic!("accepted a corrupted trace: {other:?}"),
    }
}

#[test]
fn a_changed_enemy_action_is_caught_by_the_heuristic() {
    let f = edited("3m_heuristic_seed5.json", |v| {
        let a = &mut v["steps"][0]["enemy_actions"][1];
        assert_eq!(*a, 3);
        *a = 1.into();
    });
    let r = smax(replay_file(&f).unwrap());
    let first = r.per_step.first_mismatch.clone().unwrap();
    assert!(first.contains("heuristic enemy 1 chose 3"), "{first}");
    assert!(r.check().is_err());
}

#[test]
fn a_changed_cooldown_draw_is_caught() {
    let f = edited("5m_vs_6m_heuristic_seed2.json", |v| {
        let dev = &mut v["steps"][3]["cooldown_tape"][0][3];
        *dev = (dev.as_f64().unwrap() + 0.01).into();
    });
    let r = smax(replay_file(&f).unwrap());
    assert!(r.per_step.cooldown > 1e-3, "{r}");
    assert!(r.check().is_err());
}

#[test]
fn truncated_and_unknown_traces_are_malformed() {
    let text = std::fs::read_to_string(fixtures().join("3m_heuristic_seed5.json")).unwrap();
    let dir = std::env::temp_dir().join(format!("agtrl-smax-trunc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cut = dir.join("truncated.json");
    std::fs::write(&cut, &text[..text.len() / 2]).unwrap();
    match replay_file(&cut) {
        Err(EnvError::MalformedTrace { reason, .. }) => {
            assert!(reason.contains("JSON"), "{reason}")
        }
        other => panic!("accepted a truncated trace: {other:?}"),
    }
    // One step fewer than the summary says.
    let f = edited("3m_heuristic_seed5.json", |v| {
        v["steps"].as_array_mut().unwrap().pop();
    });
    match replay_file(&f) {
        Err(EnvError::MalformedTrace { reason, .. }) => {
            assert!(reason.contains("summary.num_steps"), "{reason}")
        }
        other => panic!("accepted a shortened trace: {other:?}"),
    }
    let f = edited("3m_heuristic_seed5.json", |v| {
        v["format"] = "smax-trace-v9".into();
    });
    match replay_file(&f) {
        Err(EnvError::MalformedTrace { reason, .. }) => {
            assert!(reason.contains("unknown trace format"), "{reason}")
        }
        other => panic!("accepted an unknown format: {other:?}"),
    }
    // A wrong-length array is an error, not a panic.
    let f = edited("6h_vs_8z_random_seed4.json", |v| {
        v["steps"][2]["ticks"][4]["pos"]
            .as_array_mut()
            .unwrap()
            .pop();
    });
    match replay_file(&f) {
        Err(EnvError::MalformedTrace { reason, .. }) => {
            assert!(reason.contains("steps[2].ticks[4].pos"), "{reason}")
        }
        other => panic!("accepted a short array: {other:?}"),
    }
}
