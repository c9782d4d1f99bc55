//! `agtrl trajectories` (Fig. 9) and `agtrl cost` (Table 6) end to end, and the AGTRL
//! network's size flags: the trajectory is the episode `agtrl eval` scores (same start,
//! same return), the bodies follow Spread's physics (landmarks stay put, agents move), and
//! the cost rows are consistent with the run they measured.

use std::path::Path;

use agtrl_env::MultiAgentEnv;

mod common;
use common::agtrl;

fn ok(o: &std::process::Output) {
    assert!(
        o.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
}

fn train(out: &Path, algo: &str) {
    let mut args = vec![
        "train",
        "--env",
        "spread",
        "--algo",
        algo,
        "--steps",
        "200",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
        "--n-envs",
        "2",
        "--eval-episodes",
        "0",
        "--quiet",
    ];
    if algo == "ppo" {
        args.extend(["--rollout-len", "25"]);
    } else {
        args.extend([
            "--episodes-per-update",
            "2",
            "--batch-episodes",
            "2",
            "--buffer-episodes",
            "6",
        ]);
    }
    ok(&agtrl(&args));
}

#[test]
fn trajectories_replay_the_evaluated_episode_for_any_learner() {
    let base = common::tmp("traj", "runs");
    let (a, q) = (base.join("agtrl"), base.join("qmix"));
    train(&a, "ppo");
    train(&q, "qmix");
    let fig = base.join("fig").join("fig9.png");
    ok(&agtrl(&[
        "trajectories",
        "--run",
        a.to_str().unwrap(),
        "--run",
        q.to_str().unwrap(),
        "--label",
        "AGTRL",
        "--label",
        "QMIX",
        "--seed",
        "7",
        "--out",
        fig.to_str().unwrap(),
    ]));
    let png = std::fs::read(&fig).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fig.with_extension("json")).unwrap())
            .unwrap();
    let t = t.as_array().unwrap();
    assert_eq!(t.len(), 2);
    assert_eq!(t[0]["label"], "AGTRL");
    assert_eq!(t[1]["algo"], "qmix");

    // The episode `agtrl eval --seed 7` plays first: the same reset as agtrl-env's.
    let mut env = agtrl_env::make_env("spread", &agtrl_env::EnvOptions::default()).unwrap();
    env.reset(agtrl_env::eval::episode_seed(7, 0));
    let start = env.layout().unwrap();
    for (panel, run) in t.iter().zip([&a, &q]) {
        let agents = panel["agents"].as_array().unwrap();
        assert_eq!(agents.len(), 3);
        for (i, path) in agents.iter().enumerate() {
            let path = path.as_array().unwrap();
            // Spread's episode limit is 25 steps: 26 positions with the start.
            assert_eq!(path.len(), 26);
            let p0: Vec<f32> = serde_json::from_value(path[0].clone()).unwrap();
            assert_eq!(p0, start.agents[i].to_vec(), "agent {i} start");
            assert_ne!(path[0], path[25], "agent {i} never moved");
        }
        let others = panel["others"].as_array().unwrap();
        assert_eq!(others.len(), 3);
        for (k, o) in others.iter().enumerate() {
            assert_eq!(o[1], "landmark");
            let path = o[0].as_array().unwrap();
            let p0: Vec<f32> = serde_json::from_value(path[0].clone()).unwrap();
            assert_eq!(p0, start.others[k].0.to_vec());
            assert!(path.iter().all(|p| *p == path[0]), "a landmark moved");
        }
        // The same return `agtrl eval` reports for that one episode.
        let json = base.join("eval.json");
        ok(&agtrl(&[
            "eval",
            "--run",
            run.to_str().unwrap(),
            "--episodes",
            "1",
            "--seed",
            "7",
            "--json",
            json.to_str().unwrap(),
        ]));
        let e: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        let (got, want) = (
            panel["mean_return"].as_f64().unwrap(),
            e["mean_return"].as_f64().unwrap(),
        );
        assert!((got - want).abs() < 1e-9, "{got} vs agtrl eval's {want}");
    }

    // One label per run or none.
    let r = agtrl(&[
        "trajectories",
        "--run",
        a.to_str().unwrap(),
        "--run",
        q.to_str().unwrap(),
        "--label",
        "only-one",
        "--out",
        base.join("bad.png").to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("one per run"));
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn cost_rows_are_consistent_with_the_measured_run() {
    let base = common::tmp("cost", "runs");
    let json = base.join("cost.json");
    std::fs::create_dir_all(&base).unwrap();
    ok(&agtrl(&[
        "cost",
        "--env",
        "spread",
        "--algo",
        "ppo",
        "--algo",
        "vdn",
        "--steps",
        "250",
        "--iters",
        "20",
        "--out",
        base.join("m").to_str().unwrap(),
        "--json",
        json.to_str().unwrap(),
    ]));
    let rows: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = rows.as_array().unwrap();
    assert_eq!(rows.len(), 2);
    let dry = agtrl(&["train", "--env", "spread", "--dry-run"]);
    ok(&dry);
    let dry = String::from_utf8_lossy(&dry.stdout).into_owned();
    for (row, algo) in rows.iter().zip(["ppo", "vdn"]) {
        let f = |k: &str| row[k].as_f64().unwrap();
        assert_eq!(row["algo"], algo);
        // The measured run trained exactly `steps` environment steps.
        let metrics = std::fs::read_to_string(base.join("m").join(algo).join("metrics.csv"))
            .unwrap_or_default();
        assert!(!metrics.is_empty(), "{algo}: no metrics.csv");
        assert!(f("train_wall_s") > 0.0 && f("train_cpu_s") > 0.0);
        assert!((f("wall_s_per_million") - f("train_wall_s") * 1e6 / 250.0).abs() < 1e-6);
        assert!((f("env_steps_per_cpu_s") - 250.0 / f("train_cpu_s")).abs() < 1e-6);
        // A burn process is tens of MiB at least, and far below the machine.
        assert!(f("peak_rss_mib") > 10.0 && f("peak_rss_mib") < 8192.0);
        assert!(f("infer_us_per_step") > 0.0);
        assert!((f("infer_us_per_agent") * 3.0 - f("infer_us_per_step")).abs() < 1e-9);
        // The sizes are `--dry-run`'s.
        let line = dry
            .lines()
            .find(|l| l.split_whitespace().next() == Some(algo))
            .unwrap_or_else(|| panic!("{algo} missing from --dry-run:\n{dry}"));
        let cols: Vec<u64> = line
            .split_whitespace()
            .skip(1)
            .map(|c| c.parse().unwrap())
            .collect();
        assert_eq!(cols[0], row["agent_params"].as_u64().unwrap(), "{algo}");
        assert_eq!(cols[1], row["agent_flops"].as_u64().unwrap(), "{algo}");
    }
    // A folder that already holds the run is refused.
    let r = agtrl(&[
        "cost",
        "--env",
        "spread",
        "--algo",
        "ppo",
        "--steps",
        "250",
        "--out",
        base.join("m").to_str().unwrap(),
    ]);
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("already holds a run"));
    let _ = std::fs::remove_dir_all(&base);
}

#[test]
fn network_size_flags_reach_the_run_and_are_checked() {
    let base = common::tmp("sizes", "runs");
    let dir = base.join("l3");
    let o = dir.to_str().unwrap();
    ok(&agtrl(&[
        "train",
        "--env",
        "spread",
        "--steps",
        "50",
        "--n-envs",
        "2",
        "--rollout-len",
        "25",
        "--eval-episodes",
        "0",
        "--quiet",
        "--layers",
        "3",
        "--hidden",
        "16",
        "--heads",
        "2",
        "--out",
        o,
    ]));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["layers"], 3);
    assert_eq!(cfg["hidden"], 16);
    assert_eq!(cfg["heads"], 2);
    // The weights have three layers.
    let (names, _) = agtrl_train::store::load_tensors(&dir.join("model.safetensors")).unwrap();
    let layer_names = |l: usize| {
        names
            .iter()
            .any(|t| t.name.starts_with(&format!("layers.{l}.")))
    };
    assert!(layer_names(2) && !layer_names(3));
    for (flags, msg) in [
        (&["--heads", "3"][..], "divisible by heads"),
        (&["--algo", "qmix", "--layers", "4"][..], "not --algo qmix"),
        (&["--hidden", "0"][..], "hidden must be > 0"),
    ] {
        let bad = base.join("bad");
        let mut args = vec![
            "train",
            "--env",
            "spread",
            "--steps",
            "50",
            "--out",
            bad.to_str().unwrap(),
        ];
        args.extend_from_slice(flags);
        let r = agtrl(&args);
        assert!(!r.status.success(), "{flags:?} accepted");
        let err = String::from_utf8_lossy(&r.stderr);
        assert!(err.contains(msg), "{flags:?}: {err}");
        assert!(!bad.exists(), "a refused run wrote a folder");
    }
    let _ = std::fs::remove_dir_all(&base);
}
