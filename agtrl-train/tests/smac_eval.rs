//! SMAC runs (SMAX rules, heuristic enemy) end to end, and `agtrl eval --episode-seeds
//! START`: episode k reset with seed START + k, the protocol of agtrl-env's
//! `smac::evaluate`, so a trained policy plays exactly the reference policies' battles.

use std::path::PathBuf;
use std::process::Output;

use agtrl_env::smac::{HeuristicPolicy, SmacEnv, SmacPolicy};
use agtrl_env::{MultiAgentEnv, StepStatus};
use agtrl_train::inference::EpisodeSeeds;

mod common;
use common::agtrl;

fn tmp(name: &str) -> PathBuf {
    common::tmp("smac", name)
}

/// `agtrl train` of a tiny run of `env` into `out` (140 env steps: one update of 2 envs ×
/// 70 steps, no evaluation), plus `extra` flags.
fn train_tiny(env: &str, out: &str, seed: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "train",
        "--env",
        env,
        "--steps",
        "140",
        "--seed",
        seed,
        "--out",
        out,
        "--n-envs",
        "2",
        "--rollout-len",
        "70",
        "--eval-episodes",
        "0",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    agtrl(&args)
}

fn ok(o: &Output) {
    assert!(
        o.status.success(),
        "stdout:\n{}\nstderr:\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

#[test]
fn consecutive_seeds_are_start_plus_k_and_derived_ones_the_shared_protocol() {
    let s = EpisodeSeeds::Consecutive(1000);
    assert_eq!(s.seed(0), 1000);
    assert_eq!(s.seed(199), 1199);
    // `agtrl eval --seed` uses the evaluation protocol `agtrl-export eval` shares.
    let d = EpisodeSeeds::Derived(1);
    assert_eq!(d.seed(5), agtrl_env::eval::episode_seed(1, 5));
    assert_eq!(
        agtrl_env::eval::episode_seed(1, 5),
        agtrl_env::vec_env::derive_seed(1, 0, 5)
    );
    assert_ne!(d.seed(0), d.seed(1));
}

/// The environment `agtrl` builds, reset with START + k, is the battle the reference
/// evaluator (`agtrl_env::smac::evaluate`) plays as episode k.
#[test]
fn smac_env_reset_with_the_protocol_seed_is_the_reference_battle() {
    let cfg = agtrl_train::config::TrainConfig::new("smac:5m_vs_6m", 100, 1);
    let mut env = agtrl_train::bc::smac_env(&cfg).unwrap();
    let mut reference = SmacEnv::new("5m_vs_6m").unwrap();
    for k in [0u64, 1, 57, 199] {
        let seed = EpisodeSeeds::Consecutive(1000).seed(k);
        env.reset(seed);
        reference.reset(1000 + k);
        assert_eq!(
            env.world().state(),
            reference.world().state(),
            "episode {k}"
        );
        // Same actions ⇒ same trajectory (the stop action is always available).
        let stop = vec![4usize; 5];
        let (mut ra, mut rb) = (vec![0.0; 5], vec![0.0; 5]);
        for _ in 0..5 {
            let a: StepStatus = env.step_into(&stop, &mut ra).unwrap();
            let b = reference.step_into(&stop, &mut rb).unwrap();
            assert_eq!((ra.clone(), a), (rb.clone(), b));
        }
        assert_eq!(
            env.world().state(),
            reference.world().state(),
            "episode {k}"
        );
    }
}

#[test]
fn eval_with_episode_seeds_is_deterministic_and_named_after_them() {
    let out = tmp("eval-seeds");
    let o = out.to_str().unwrap();
    ok(&train_tiny("smac:5m_vs_6m", o, "3", &[]));
    let run = |start: &str, json: &str| -> serde_json::Value {
        let path = out.join(json);
        ok(&agtrl(&[
            "eval",
            "--run",
            o,
            "--episodes",
            "6",
            "--episode-seeds",
            start,
            "--json",
            path.to_str().unwrap(),
        ]));
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap()
    };
    let a = run("1000", "a.json");
    let b = run("1000", "b.json");
    assert_eq!(a["episodes"], 6);
    assert_eq!(a["success_name"], "win rate");
    assert_eq!(a, b, "same episode seeds, same evaluation");
    let r = a["mean_return"].as_f64().unwrap();
    assert!(
        (0.0..=2.0 + 1e-4).contains(&r),
        "SMAX returns are in [0, 2], got {r}"
    );
    // Without --json the file name records the protocol.
    ok(&agtrl(&[
        "eval",
        "--run",
        o,
        "--episodes",
        "3",
        "--episode-seeds",
        "1000",
    ]));
    assert!(out.join("eval-ep3-seeds1000.json").exists());
    // Another start plays other battles (spawn jitter differs).
    let c = run("5000", "c.json");
    assert_eq!(c["episodes"], 6);
    assert_ne!(c["mean_return"], a["mean_return"]);
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn smac_enemy_ids_train_into_the_config_and_eval_rebuilds_them() {
    let out = tmp("enemy-ids");
    let o = out.to_str().unwrap();
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--env",
            "smac:5m_vs_6m",
            "--steps",
            "140",
            "--seed",
            "4",
            "--out",
            o,
            "--n-envs",
            "2",
            "--rollout-len",
            "70",
            "--eval-episodes",
            "2",
            "--quiet",
        ];
        args.extend_from_slice(extra);
        agtrl(&args)
    };
    ok(&train(&["--smac-enemy-ids"]));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["smac_enemy_ids"], true);
    // The policy reads 16 features + 6 enemy ids + 2 role flags per row.
    let (pcfg, _) =
        agtrl_train::store::load_policy(&out.join("model.safetensors"), 11).expect("model");
    assert_eq!(pcfg.feat_dim, 24);
    ok(&agtrl(&[
        "eval",
        "--run",
        o,
        "--episodes",
        "2",
        "--episode-seeds",
        "1000",
    ]));
    // Without the ids the environment gives 18 columns: a clear error, not a panic.
    let mut cfg_off = cfg.clone();
    cfg_off["smac_enemy_ids"] = serde_json::Value::Bool(false);
    std::fs::write(out.join("config.json"), cfg_off.to_string()).unwrap();
    let e = agtrl(&["eval", "--run", o, "--episodes", "2"]);
    assert!(!e.status.success());
    let err = String::from_utf8_lossy(&e.stderr);
    assert!(err.contains("features per row"), "{err}");
    // A config written before the option existed still loads (ids off).
    let mut old = cfg.clone();
    old.as_object_mut().unwrap().remove("smac_enemy_ids");
    std::fs::write(out.join("config.json"), old.to_string()).unwrap();
    let c = agtrl_train::run::load_config(&out).unwrap();
    assert!(!c.smac_enemy_ids);
    // Only SMAC has enemy ids.
    let bad = tmp("enemy-ids-spread");
    let e = agtrl(&[
        "train",
        "--env",
        "spread",
        "--steps",
        "50",
        "--out",
        bad.to_str().unwrap(),
        "--smac-enemy-ids",
        "--quiet",
    ]);
    assert!(!e.status.success());
    assert!(
        String::from_utf8_lossy(&e.stderr).contains("enemy ids"),
        "{}",
        String::from_utf8_lossy(&e.stderr)
    );
    let _ = std::fs::remove_dir_all(&out);
    let _ = std::fs::remove_dir_all(&bad);
}

/// The flags and settings of agtrl's former SMAC simulator are errors that say why:
/// `--smac-opponent` (train, eval, compare-scripted), the `scripted` / `planner` teachers
/// and `--bc-planner-candidates`, and a run config that names an opponent.
#[test]
fn removed_smac_options_are_errors() {
    let out = tmp("removed");
    let o = out.to_str().unwrap();
    let fails = |o: Output, why: &str| {
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(why), "{err}");
    };
    for extra in [
        &["--smac-opponent", "nearest"][..],
        &["--warm-start", "planner"][..],
        &["--warm-start", "scripted"][..],
        &["--warm-start", "heuristic", "--bc-planner-candidates", "2"][..],
    ] {
        fails(train_tiny("smac:5m_vs_6m", o, "4", extra), "was removed");
        assert!(!out.join("config.json").exists(), "{extra:?} wrote a run");
    }
    ok(&train_tiny("smac:5m_vs_6m", o, "4", &[]));
    for cmd in ["eval", "compare-scripted"] {
        fails(
            agtrl(&[
                cmd,
                "--run",
                o,
                "--episodes",
                "2",
                "--smac-opponent",
                "nearest",
            ]),
            "was removed",
        );
    }
    let mut old: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("config.json")).unwrap()).unwrap();
    old["smac_opponent"] = "focus-fire".into();
    std::fs::write(out.join("config.json"), old.to_string()).unwrap();
    fails(
        agtrl(&["eval", "--run", o, "--episodes", "2"]),
        "former SMAC simulator",
    );
    let _ = std::fs::remove_dir_all(&out);
}

/// The curriculum schedule: linear from `start` to 1 at `until` × steps, then 1.
#[test]
fn handicap_level_rises_linearly_to_the_real_task() {
    use agtrl_train::config::Handicap;
    let h = Handicap {
        start: 0.8,
        until: 0.5,
    };
    assert_eq!(h.level(0, 1000), 0.8);
    assert!((h.level(250, 1000) - 0.9).abs() < 1e-6);
    assert_eq!(h.level(500, 1000), 1.0);
    assert_eq!(h.level(999, 1000), 1.0);
    let mut last = 0.0;
    for s in (0..=1000).step_by(10) {
        let l = h.level(s, 1000);
        assert!(l >= last && l <= 1.0, "monotone in [start, 1]: {l} at {s}");
        last = l;
    }
    assert!(h.validate().is_ok());
    for (start, until, flag) in [
        (0.0, 0.5, "--handicap "),
        (1.5, 0.5, "--handicap "),
        (f32::NAN, 0.5, "--handicap "),
        (0.8, 0.0, "--handicap-until"),
        (0.8, 1.5, "--handicap-until"),
    ] {
        let e = Handicap { start, until }.validate().unwrap_err();
        assert!(e.contains(flag), "{start}/{until}: {e}");
    }
}

/// `agtrl train --handicap`: recorded in config.json and applied (the run trains); refused
/// before anything is written for an environment without one, for a bad level, and
/// `--handicap-until` alone.
#[test]
fn handicap_trains_into_the_config_and_bad_use_is_refused_early() {
    let out = tmp("handicap");
    let o = out.to_str().unwrap();
    let train = |dir: &str, env: &str, extra: &[&str]| train_tiny(env, dir, "4", extra);
    ok(&train(
        o,
        "smac:5m_vs_6m",
        &["--handicap", "0.7", "--handicap-until", "0.5"],
    ));
    let cfg = agtrl_train::run::load_config(&out).unwrap();
    let h = cfg.handicap.expect("recorded");
    assert_eq!((h.start, h.until), (0.7, 0.5));
    for (env, extra, why) in [
        ("spread", &["--handicap", "0.7"][..], "no handicap"),
        (
            "smac:5m_vs_6m",
            &["--handicap", "0"][..],
            "--handicap must be in (0, 1]",
        ),
        (
            "smac:5m_vs_6m",
            &["--handicap-until", "0.5"][..],
            "--handicap",
        ),
    ] {
        let bad = tmp(&format!("handicap-bad-{}", why.len()));
        let _ = std::fs::remove_dir_all(&bad);
        let e = train(bad.to_str().unwrap(), env, extra);
        assert!(!e.status.success(), "{env} {extra:?} was accepted");
        let err = String::from_utf8_lossy(&e.stderr);
        assert!(err.contains(why), "{env} {extra:?}: {err}");
        assert!(
            !bad.join("config.json").exists(),
            "{env} {extra:?} wrote a run"
        );
        let _ = std::fs::remove_dir_all(&bad);
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// `agtrl compare-scripted` on a SMAC run: the trained row is `agtrl eval --episode-seeds`
/// on the same battles, the reference rows are agtrl-env's `smac::evaluate` (SMAX's
/// heuristic as our side, seed 1; random, seed 7), at the real map or `--handicap`.
#[test]
fn compare_scripted_on_smac_plays_the_win_rate_protocol() {
    use agtrl_env::smac::{RandomPolicy, evaluate};
    let out = tmp("compare");
    let o = out.to_str().unwrap();
    ok(&train_tiny("smac:5m_vs_6m", o, "5", &[]));
    let read = |p: &std::path::Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    for (case, level, extra) in [(0, 1.0, &[][..]), (1, 0.6, &["--handicap", "0.6"][..])] {
        // Both commands on battles 1000..1005, with `extra`, JSON to `name`.
        let run = |cmd: &str, seeds: &str, name: String| {
            let json = out.join(name);
            let mut args = vec![cmd, "--run", o, "--episodes", "6", seeds, "1000", "--json"];
            args.push(json.to_str().unwrap());
            args.extend_from_slice(extra);
            ok(&agtrl(&args));
            read(&json)
        };
        let c = run("compare-scripted", "--seed", format!("cmp-{case}.json"));
        let rows = c["rows"].as_array().unwrap();
        let names: Vec<&str> = rows.iter().map(|r| r["policy"].as_str().unwrap()).collect();
        assert_eq!(names, ["trained", "heuristic", "random"]);
        let mut env = SmacEnv::new("5m_vs_6m").unwrap();
        env.set_handicap(level).unwrap();
        let h = evaluate(&mut env, &mut HeuristicPolicy::new(1), 6, 1000).unwrap();
        let r = evaluate(&mut env, &mut RandomPolicy::new(7), 6, 1000).unwrap();
        if level < 1.0 {
            assert_eq!(c["handicap"], 0.6);
        }
        for (row, s) in [(&rows[1], h), (&rows[2], r)] {
            assert_eq!(row["wins"], s.wins);
            assert!((row["mean_return"].as_f64().unwrap() - s.mean_return).abs() < 1e-9);
        }
        // The trained row is `agtrl eval` on the same battles.
        let e = run("eval", "--episode-seeds", format!("ev-{case}.json"));
        assert_eq!(rows[0]["mean_return"], e["mean_return"]);
        assert_eq!(rows[0]["win_rate"], e["success"]);
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// SMAC demonstrations (`bc::smac_demos`): one sample per living agent and step, labelled
/// with the teacher's action on the battle, rows as the environment gives them.
#[test]
fn smac_demos_record_living_agents_with_the_teachers_actions() {
    let cfg = agtrl_train::config::TrainConfig::new("smac:5m_vs_6m", 100, 1);
    let d = agtrl_train::bc::smac_demos(&cfg, 3, 0.0, 9, &mut HeuristicPolicy::new(2)).unwrap();
    let env = agtrl_train::bc::smac_env(&cfg).unwrap();
    let (r, f) = (env.spec().max_rows, env.spec().feat_dim);
    assert_eq!((d.r, d.d), (r, f));
    assert!(
        d.len() > 3 * 5,
        "at least one step of 5 agents per episode: {}",
        d.len()
    );
    assert_eq!(d.rows.len(), d.len() * r * f);
    assert_eq!(d.allow.len(), d.len() * r * r);
    // Replaying the teacher's own episodes gives the same labels (noise 0: it acted them).
    let mut env = agtrl_train::bc::smac_env(&cfg).unwrap();
    let mut want = Vec::new();
    let mut acts = vec![0; 5];
    let mut rew = vec![0.0; 5];
    let mut teacher = HeuristicPolicy::new(2);
    for ep in 0..3 {
        env.reset(agtrl_train::training::reset_seed(9 ^ 0xBC, 0, ep));
        while !env.is_done() {
            teacher.act(&env, &mut acts);
            for (i, &a) in acts.iter().enumerate() {
                if env.world().state().alive[i] {
                    want.push(a);
                }
            }
            env.step_into(&acts, &mut rew).unwrap();
        }
    }
    assert_eq!(d.labels, want);
    assert!(d.labels.iter().any(|&a| a >= 5), "the teacher attacks");
}

/// `--warm-start heuristic` on SMAC: the student agrees with its teacher more after
/// cloning than before, the report is written, and a teacher for another environment is
/// refused before anything is written.
#[test]
fn smac_warm_start_clones_the_teacher_and_wrong_pairs_are_refused() {
    let out = tmp("warm");
    let o = out.to_str().unwrap();
    ok(&train_tiny(
        "smac:5m_vs_6m",
        o,
        "6",
        &[
            "--warm-start",
            "heuristic",
            "--bc-episodes",
            "30",
            "--bc-epochs",
            "10",
            "--smac-enemy-ids",
        ],
    ));
    let rep: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("warm_start.json")).unwrap())
            .unwrap();
    let (before, after) = (
        rep["heldout_agreement_before"].as_f64().unwrap(),
        rep["heldout_agreement_after"].as_f64().unwrap(),
    );
    eprintln!("held-out agreement {before} -> {after}");
    assert!(after > before + 0.2, "cloning helped: {before} -> {after}");
    let _ = std::fs::remove_dir_all(&out);
    for (env, teacher, why) in [
        ("tag", "heuristic", "needs --env smac:<scenario>"),
        ("smac:5m_vs_6m", "chase", "needs --env tag"),
    ] {
        let bad = tmp(&format!("warm-bad-{teacher}"));
        let e = train_tiny(env, bad.to_str().unwrap(), "1", &["--warm-start", teacher]);
        assert!(!e.status.success(), "{env} {teacher}");
        let err = String::from_utf8_lossy(&e.stderr);
        assert!(err.contains(why), "{env} {teacher}: {err}");
        assert!(!bad.join("config.json").exists());
        let _ = std::fs::remove_dir_all(&bad);
    }
}

/// agtrl's extension maps train and evaluate like SMAX's: MMM2 (a medivac, so 7 type
/// bits, one more entity column and 5 + 12 actions) and corridor (walls).
#[test]
fn extension_maps_mmm2_and_corridor_train_and_evaluate() {
    for map in ["MMM2", "corridor"] {
        let out = tmp(&format!("ext-{map}"));
        let o = out.to_str().unwrap();
        ok(&train_tiny(&format!("smac:{map}"), o, "3", &[]));
        let path = out.join("eval.json");
        ok(&agtrl(&[
            "eval",
            "--run",
            o,
            "--episodes",
            "2",
            "--episode-seeds",
            "1000",
            "--json",
            path.to_str().unwrap(),
        ]));
        let v: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(v["episodes"], 2, "{map}");
        let r = v["mean_return"].as_f64().unwrap();
        assert!((0.0..=2.0 + 1e-4).contains(&r), "{map}: {r}");
        let _ = std::fs::remove_dir_all(&out);
    }
}
