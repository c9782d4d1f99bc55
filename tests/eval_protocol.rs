//! One evaluation protocol: a short training run evaluated by the trainer (`agtrl eval`'s
//! library path, the burn policy) and by the deployment path (`agtrl-export eval`'s library
//! path, the exported f32 model through agtrl-core) with the same `--seed` plays the same
//! episodes, so the per-episode returns agree one by one (up to f32 summation noise between
//! burn's and agtrl-core's forward passes, far below a changed action).

use std::path::PathBuf;

use agtrl_export::eval::{EnvSetup, evaluate_model};
use agtrl_export::{Format, export};
use agtrl_train::config::TrainConfig;
use agtrl_train::inference::EvalOverrides;

fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("agtrl-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    dir
}

#[test]
fn trainer_and_exported_f32_model_play_the_same_episodes() {
    let run = scratch_dir("eval-protocol");
    let mut cfg = TrainConfig::new("spread", 400, 42);
    cfg.ppo.n_envs = 4;
    cfg.final_eval_episodes = 0;
    agtrl_train::run::train(&cfg, &run, false, false, None, None).expect("train");

    let (episodes, seed) = (12usize, 77u64);
    let json = run.join("eval-protocol.json");
    agtrl_train::run::eval(
        &run,
        episodes,
        &EvalOverrides::default(),
        seed,
        None,
        Some(&json),
    )
    .expect("agtrl eval");
    let trainer: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("eval json")).expect("json");
    let trainer_returns: Vec<f64> = trainer["episode_returns"]
        .as_array()
        .expect("episode_returns")
        .iter()
        .map(|v| v.as_f64().expect("number"))
        .collect();
    assert_eq!(trainer_returns.len(), episodes);

    let opened = agtrl_export::run::open(&run).expect("run folder");
    let exported = export(&opened.state_dict, Format::F32, &[]).expect("f32 export");
    let model = agtrl_core::model::Model::from_bytes(&exported.bytes).expect("load");
    let config = std::fs::read_to_string(run.join("config.json")).expect("config");
    let setup = EnvSetup::from_run_config(&config).expect("setup");
    let deployed = evaluate_model(&model, &setup, episodes, seed, None).expect("export eval");
    let deployed_returns = &deployed.metrics.episode_returns;

    assert_eq!(deployed_returns.len(), episodes);
    for (k, (a, b)) in trainer_returns.iter().zip(deployed_returns).enumerate() {
        assert!(
            (a - b).abs() < 1e-4,
            "episode {k}: agtrl eval {a} vs agtrl-export eval {b}"
        );
    }
    // Different episodes do differ: the agreement is not an artefact of identical resets.
    assert!(
        trainer_returns
            .windows(2)
            .any(|w| (w[0] - w[1]).abs() > 1e-3),
        "{trainer_returns:?}"
    );
    std::fs::remove_dir_all(&run).ok();
}
