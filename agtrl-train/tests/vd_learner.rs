//! The value-decomposition learner: its agent forward equals the policy's, the same seed
//! gives the same run bit for bit, checkpoints restore it, and `agtrl train --algo vd`
//! writes a run folder whose model loads.

mod common;
use common::metrics_without_time;

use agtrl_train::config::{Algo, TrainConfig};
use agtrl_train::inference::{EvalOverrides, build_envs};
use agtrl_train::model::{Attention, Policy, PolicyConfig, SplitMix, init_tensors, param_names};
use agtrl_train::training::{Learner, UpdateStats};
use agtrl_train::vd::{AgentKind, MixerKind, Vd, VdConfig, agent_forward};
use burn::tensor::{Bool, Tensor, TensorData};

fn tiny(mixer: MixerKind) -> VdConfig {
    VdConfig {
        mixer,
        buffer_episodes: 10,
        batch_episodes: 2,
        target_every_episodes: 4,
        n_envs: 2,
        episodes_per_update: 2,
        train_steps_per_update: 1,
        eps_anneal_steps: 500,
        ..VdConfig::default()
    }
}

fn learner(env: &str, vd: VdConfig, seed: u64) -> Vd {
    let cfg = TrainConfig::new(env, 1000, seed);
    let envs = build_envs(&cfg, &EvalOverrides::default(), vd.n_envs).expect("env");
    let d = envs.dims;
    let pcfg = cfg.policy(d.feat, d.rows, d.actions);
    Vd::new(vd, pcfg, envs, seed).expect("learner")
}

fn run(l: &mut Vd, updates: usize) -> Vec<UpdateStats> {
    (0..updates)
        .map(|_| {
            let mut s = l.update().expect("update");
            // Timings are wall clock; everything else must repeat exactly.
            s.t_env = 0.0;
            s.t_rollout_fwd = 0.0;
            s.t_train_fwd = 0.0;
            s.t_backward = 0.0;
            s
        })
        .collect()
}

fn bits(s: &[UpdateStats]) -> Vec<[u64; 4]> {
    s.iter()
        .map(|x| {
            [
                x.mean_return.to_bits(),
                x.policy_loss.to_bits(),
                x.value_loss.to_bits(),
                x.env_steps,
            ]
        })
        .collect()
}

#[test]
fn agent_forward_without_dropout_is_the_policy_forward() {
    let dev = agtrl_train::backend::device();
    let (b, r, d, a) = (5usize, 6usize, 7usize, 5usize);
    for (attention, graph) in [
        (Attention::Softmax, true),
        (Attention::Uniform, true),
        (Attention::Mean, true),
        (Attention::Softmax, false),
    ] {
        let mut cfg = PolicyConfig::paper(d, if graph { r } else { 1 }, a);
        cfg.attention = attention;
        cfg.graph = graph;
        let rr = cfg.max_rows;
        let mut rng = SplitMix::new(3);
        let t = init_tensors(&param_names(&cfg), &mut rng, 1.0);
        let p = Policy::from_tensors(&cfg, &t, &dev).unwrap();
        let obs: Vec<f32> = (0..b * rr * d)
            .map(|_| rng.next_f32() * 2.0 - 1.0)
            .collect();
        let allow: Vec<bool> = (0..b * rr * rr)
            .map(|i| (i % rr) == (i / rr) % rr || rng.next_f32() < 0.5)
            .collect();
        let o = Tensor::<3>::from_data(TensorData::new(obs, [b, rr, d]), &dev);
        let al = Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, rr, rr]), &dev);
        let want = agtrl_train::data::to_vec(p.forward(o.clone(), al.clone()));
        let (q, h) = agent_forward(&p, &cfg, o, al, &[]);
        assert_eq!(h.dims(), [b, cfg.hidden]);
        assert_eq!(
            agtrl_train::data::to_vec(q),
            want,
            "{attention:?} graph={graph}"
        );
    }
}

#[test]
fn same_seed_same_run_bit_for_bit() {
    for mixer in [MixerKind::Transformer, MixerKind::Qmix] {
        let mut a = learner("spread", tiny(mixer), 5);
        let mut b = learner("spread", tiny(mixer), 5);
        let (sa, sb) = (run(&mut a, 4), run(&mut b, 4));
        assert_eq!(bits(&sa), bits(&sb), "{mixer:?}");
        assert!(sa.iter().skip(1).all(|s| s.policy_loss.is_finite()));
        assert_eq!(a.state(), b.state());
        assert_eq!(a.policy_tensors(), b.policy_tensors(), "{mixer:?}");
        // (Optimizer bytes are a serialised map whose entry order is not fixed, so the
        // tensors are compared here and the optimizer through the updates above.)
        let (ca, cb) = (a.checkpoint().unwrap(), b.checkpoint().unwrap());
        assert_eq!(ca.tensors, cb.tensors);
        assert_eq!(ca.state, cb.state);
        // A different seed is a different run.
        let mut c = learner("spread", tiny(mixer), 6);
        let sc = run(&mut c, 4);
        assert_ne!(bits(&sa), bits(&sc));
        assert_ne!(a.policy_tensors(), c.policy_tensors());
    }
}

#[test]
fn training_changes_the_weights_and_copies_the_target() {
    let mut l = learner("spread", tiny(MixerKind::Transformer), 9);
    let before = l.policy_tensors();
    let s = run(&mut l, 3);
    assert_eq!(l.state().episodes_done, 6);
    assert_eq!(l.state().train_steps, 3);
    assert_eq!(l.state().target_copies, 1, "one copy after 4 of 6 episodes");
    assert_eq!(s[2].env_steps, 3 * 2 * 25);
    assert_eq!(s[2].agent_steps, 3 * 2 * 25 * 3);
    assert!(
        (s[2].entropy - (1.0 - 0.95 * 150.0 / 500.0)).abs() < 1e-12,
        "ε"
    );
    assert_ne!(before, l.policy_tensors());
    assert_eq!(l.buffer_len(), 6);
}

#[test]
fn checkpoint_restores_weights_target_and_counters() {
    let vd = tiny(MixerKind::Qmix);
    let mut l = learner("spread", vd.clone(), 11);
    run(&mut l, 3);
    let ck = l.checkpoint().unwrap();
    assert!(ck.tensors.iter().any(|t| t.name.starts_with("mixer.")));
    assert!(
        ck.tensors
            .iter()
            .any(|t| t.name.starts_with("target.mixer."))
    );
    assert!(ck.tensors.iter().any(|t| t.name == "target.head.weight"));
    let cfg = TrainConfig::new("spread", 1000, 11);
    let envs = build_envs(&cfg, &EvalOverrides::default(), vd.n_envs).unwrap();
    let d = envs.dims;
    let mut r = Vd::resume(
        vd.clone(),
        cfg.policy(d.feat, d.rows, d.actions),
        envs,
        11,
        &ck,
    )
    .unwrap();
    assert_eq!(r.state(), l.state());
    assert_eq!(r.policy_tensors(), l.policy_tensors());
    let ck2 = r.checkpoint().unwrap();
    assert_eq!(ck2.tensors, ck.tensors);
    assert!(!ck2.optimizer.is_empty());
    // It keeps training exactly as the uninterrupted run does (the checkpoint holds the
    // replay buffer as seeds + actions), and two resumes of one checkpoint agree.
    let envs = build_envs(&cfg, &EvalOverrides::default(), vd.n_envs).unwrap();
    let mut r2 = Vd::resume(
        vd.clone(),
        cfg.policy(d.feat, d.rows, d.actions),
        envs,
        11,
        &ck,
    )
    .unwrap();
    let (s1, s2) = (run(&mut r, 2), run(&mut r2, 2));
    assert!(s1.iter().all(|s| s.policy_loss.is_finite()));
    assert_eq!(bits(&s1), bits(&s2));
    assert_eq!(r.policy_tensors(), r2.policy_tensors());
    let s0 = run(&mut l, 2);
    assert_eq!(
        bits(&s1),
        bits(&s0),
        "resumed run differs from the uninterrupted one"
    );
    assert_eq!(r.policy_tensors(), l.policy_tensors());
    // A checkpoint of another run shape is refused with a message.
    let envs3 = build_envs(&cfg, &EvalOverrides::default(), 3).unwrap();
    let d3 = envs3.dims;
    let err = Vd::resume(
        VdConfig { n_envs: 3, ..vd },
        cfg.policy(d3.feat, d3.rows, d3.actions),
        envs3,
        11,
        &ck,
    )
    .err()
    .expect("mismatch refused");
    assert!(err.to_string().contains("environment copies"), "{err}");
}

#[test]
fn variable_length_smac_episodes_train() {
    let vd = VdConfig {
        episodes_per_update: 1,
        n_envs: 1,
        batch_episodes: 1,
        ..tiny(MixerKind::Transformer)
    };
    let mut l = learner("smac:5m_vs_6m", vd, 3);
    let s = run(&mut l, 2);
    assert!(s.iter().all(|x| x.policy_loss.is_finite()), "{s:?}");
    assert_eq!(l.state().episodes_done, 2);
}

#[test]
fn config_validation_names_the_field() {
    assert!(VdConfig::default().validate().is_ok());
    let e = VdConfig {
        batch_episodes: 0,
        ..VdConfig::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.contains("batch_episodes"), "{e}");
    let e = VdConfig {
        dropout: 1.0,
        ..VdConfig::default()
    }
    .validate()
    .unwrap_err();
    assert!(e.contains("dropout"), "{e}");
    let parse = |s: &str| VdConfig::for_algo(Algo::parse(s).unwrap()).unwrap();
    assert_eq!(parse("vd:qmix").mixer, MixerKind::Qmix);
    assert_eq!(parse("vd:qmix").agent, AgentKind::Agtrl);
    assert_eq!(parse("vd").mixer, MixerKind::Transformer);
    assert_eq!(parse("agtrl-vd").mixer, MixerKind::Transformer);
    assert_eq!(parse("qmix").agent, AgentKind::Rnn);
    assert_eq!(parse("qmix").hypernet_embed, 64, "pymarl2's qmix.yaml");
    assert_eq!(parse("vdn").mixer, MixerKind::Vdn);
    assert!(VdConfig::for_algo(Algo::Ppo).is_err());
    // An unknown name lists the valid ones.
    let e = Algo::parse("vd:vdn").unwrap_err().to_string();
    assert!(
        e.contains("qmix") && e.contains("agtrl-vd") && e.contains("ppo"),
        "{e}"
    );
    // A buffer that cannot fit is refused up front, not by the allocator.
    let cfg = TrainConfig::new("spread", 1000, 1);
    let envs = build_envs(&cfg, &EvalOverrides::default(), 1).unwrap();
    let d = envs.dims;
    let err = Vd::new(
        VdConfig {
            max_buffer_bytes: 1 << 20,
            ..VdConfig::default()
        },
        cfg.policy(d.feat, d.rows, d.actions),
        envs,
        1,
    )
    .err()
    .expect("too big");
    assert!(err.to_string().contains("GiB"), "{err}");
}

#[test]
fn cli_trains_a_vd_run_whose_model_loads() {
    let dir = std::env::temp_dir().join(format!("agtrl-vd-cli-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_agtrl"))
        .args([
            "train", "--env", "spread", "--algo", "vd:qmix", "--steps", "400",
        ])
        .args(["--seed", "1", "--eval-episodes", "2", "--quiet"])
        .args(["--n-envs", "8", "--episodes-per-update", "8", "--out"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for f in [
        "config.json",
        "metrics.csv",
        "checkpoint.safetensors",
        "model.safetensors",
        "calib.json",
        "eval.json",
    ] {
        assert!(dir.join(f).exists(), "{f} missing");
    }
    let (pcfg, tensors) =
        agtrl_train::store::load_policy(&dir.join("model.safetensors"), 0).unwrap();
    let dev = agtrl_train::backend::device();
    Policy::from_tensors(&pcfg, &tensors, &dev).expect("the model is a plain policy");
    let metrics = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
    assert_eq!(
        metrics.lines().count(),
        1 + 2,
        "two updates of 200 env steps"
    );
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_agtrl"))
        .args([
            "train", "--env", "spread", "--algo", "vd:vdn", "--steps", "10", "--out",
        ])
        .arg(dir.join("x"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn narrow_reshape_gather_pick_the_slots_the_learner_means() {
    // The learner selects time slots with narrow + reshape and chosen actions with
    // gather; check those burn ops against host indexing on a non-contiguous view.
    let dev = agtrl_train::backend::device();
    let (b, tt, n, a) = (3usize, 5usize, 2usize, 4usize);
    let l = tt - 1;
    let mut rng = SplitMix::new(77);
    let q: Vec<f32> = (0..b * tt * n * a).map(|_| rng.next_f32()).collect();
    let acts: Vec<i64> = (0..b * l * n).map(|i| (i * 7 % a) as i64).collect();
    let qt = Tensor::<2>::from_data(TensorData::new(q.clone(), [b * tt * n, a]), &dev);
    for (start, name) in [(0usize, "now"), (1, "next")] {
        let got = agtrl_train::data::to_vec(
            qt.clone()
                .reshape([b, tt, n, a])
                .narrow(1, start, l)
                .reshape([b * l * n, a])
                .gather(
                    1,
                    Tensor::<2, burn::tensor::Int>::from_data(
                        TensorData::new(acts.clone(), [b * l * n, 1]),
                        &dev,
                    ),
                )
                .reshape([b * l, n]),
        );
        for bi in 0..b {
            for t in 0..l {
                for ag in 0..n {
                    let k = (bi * l + t) * n + ag;
                    let want = q[((bi * tt + t + start) * n + ag) * a + acts[k] as usize];
                    assert_eq!(got[k], want, "{name}: b {bi} t {t} agent {ag}");
                }
            }
        }
    }
}

/// `metrics.csv` without its wall-clock columns.

#[test]
fn cli_vd_flags_land_in_config_and_resume_is_exact() {
    let base = std::env::temp_dir().join(format!("agtrl-vd-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let train = |dir: &std::path::Path, extra: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_agtrl"))
            .args([
                "train", "--env", "spread", "--algo", "vd:qmix", "--steps", "300",
            ])
            .args([
                "--seed",
                "2",
                "--eval-episodes",
                "0",
                "--quiet",
                "--n-envs",
                "2",
            ])
            .args(["--episodes-per-update", "2", "--batch-episodes", "2"])
            .args(["--buffer-episodes", "5", "--target-every-episodes", "4"])
            .args([
                "--td-lambda",
                "0.5",
                "--lr",
                "0.0005",
                "--checkpoint-every",
                "2",
            ])
            .args(extra)
            .arg("--out")
            .arg(dir)
            .output()
            .unwrap()
    };
    let (a, c) = (base.join("a"), base.join("c"));
    let o = train(&a, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(a.join("config.json")).unwrap()).unwrap();
    assert_eq!(cfg["vd"]["td_lambda"], 0.5);
    assert_eq!(cfg["vd"]["lr"], 0.0005);
    assert_eq!(cfg["vd"]["buffer_episodes"], 5);
    assert_eq!(cfg["vd"]["mixer"], "qmix");
    assert_eq!(
        metrics_without_time(&a).len(),
        6,
        "6 updates of 50 env steps"
    );
    // Stopped after 3 updates (as a killed run would be, with its checkpoint), resumed:
    // the same model and metrics as the uninterrupted run, bit for bit.
    let o = train(&c, &["--max-updates", "3"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(!c.join("model.safetensors").exists());
    let o = train(&c, &["--resume"]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(
        std::fs::read(c.join("model.safetensors")).unwrap(),
        std::fs::read(a.join("model.safetensors")).unwrap(),
        "resumed run differs from the uninterrupted one"
    );
    assert_eq!(metrics_without_time(&c), metrics_without_time(&a));
    // Resuming with different VD settings is refused, naming the difference.
    let o = train(&c, &["--resume", "--eps-end", "0.1"]);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("vd differs"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // VD-only flags with PPO are an error, not silently ignored.
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_agtrl"))
        .args([
            "train",
            "--env",
            "spread",
            "--steps",
            "10",
            "--td-lambda",
            "0.5",
        ])
        .arg("--out")
        .arg(base.join("p"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("value-decomposition --algo"));
    let _ = std::fs::remove_dir_all(&base);
}
