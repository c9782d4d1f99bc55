//! Decentralised deployment of an agtrl-core model in the environments (`agtrl_env::deploy`):
//! determinism, per-agent execution, config checks, robustness views and the recorder.
//!
//! The models are **untrained** (seeded random weights from `deploy::random_model`): these
//! tests pin the wiring, not the policy's quality.

use agtrl_core::config::ModelConfig;
use agtrl_core::model::Model;
use agtrl_core::policy;
use agtrl_core::scratch::Scratch;
use agtrl_env::deploy::{
    self, ActionMode, AgentScratch, DeployError, EvalConfig, Recorder, Team, check_model,
};
use agtrl_env::{EnvOptions, MultiAgentEnv, make_env};

fn env(name: &str) -> Box<dyn MultiAgentEnv + Send> {
    make_env(name, &EnvOptions::default()).expect("env")
}

fn model_for(env: &dyn MultiAgentEnv, seed: u64) -> Vec<u8> {
    let spec = env.spec();
    let mut c = ModelConfig::new(spec.feat_dim, spec.n_actions);
    c.max_rows = spec.max_rows;
    deploy::random_model(&c, seed).expect("random model")
}

const GREEDY: EvalConfig = EvalConfig {
    episodes: 6,
    seed: 42,
    mode: ActionMode::Greedy,
};

#[test]
fn same_seed_same_metrics_greedy_and_sampled() {
    for (name, episodes) in [("spread", 4), ("tag", 4), ("smac:5m_vs_6m", 2)] {
        let mut e = env(name);
        let bytes = model_for(&*e, 3);
        let m = Model::from_bytes(&bytes).expect("load");
        for mode in [ActionMode::Greedy, ActionMode::Sampled { seed: 9 }] {
            let cfg = EvalConfig {
                episodes,
                mode,
                ..GREEDY
            };
            let a = deploy::evaluate(&mut *e, &m, &cfg, None).expect("eval");
            let b = deploy::evaluate(&mut *e, &m, &cfg, None).expect("eval");
            assert_eq!(a.metrics, b.metrics, "{name} {mode:?}");
            assert_eq!(a.metrics.episodes, episodes);
            assert_eq!(a.metrics.episode_returns.len(), episodes);
            assert!(a.latency.agent_steps > 0 && a.latency.mean_us > 0.0);
            // A different episode seed gives different episodes.
            let c =
                deploy::evaluate(&mut *e, &m, &EvalConfig { seed: 43, ..cfg }, None).expect("eval");
            // (An untrained SMAC team may deal no damage: compare lengths there too.)
            assert!(
                a.metrics.episode_returns != c.metrics.episode_returns
                    || a.metrics.mean_steps != c.metrics.mean_steps,
                "{name}"
            );
        }
    }
    // Sampling with another seed changes the actions, hence the (dense Spread) returns.
    {
        let mut e = env("spread");
        let bytes = model_for(&*e, 3);
        let m = Model::from_bytes(&bytes).expect("load");
        let s1 = deploy::evaluate(
            &mut *e,
            &m,
            &EvalConfig {
                mode: ActionMode::Sampled { seed: 1 },
                ..GREEDY
            },
            None,
        )
        .expect("eval");
        let s2 = deploy::evaluate(
            &mut *e,
            &m,
            &EvalConfig {
                mode: ActionMode::Sampled { seed: 2 },
                ..GREEDY
            },
            None,
        )
        .expect("eval");
        assert_ne!(s1.metrics.episode_returns, s2.metrics.episode_returns);
    }
}

#[test]
fn metrics_are_the_envs_episode_metrics() {
    let mut e = env("spread");
    let bytes = model_for(&*e, 5);
    let m = Model::from_bytes(&bytes).expect("load");
    let r = deploy::evaluate(&mut *e, &m, &GREEDY, None).expect("eval");
    assert_eq!(r.metrics.success_name, "POL");
    assert!(r.metrics.collisions_per_episode.is_some());
    assert!(r.metrics.captures_per_episode.is_none());
    assert_eq!(r.metrics.mean_steps, 25.0);
    // Mean and std recomputed from the per-episode returns.
    let rets = &r.metrics.episode_returns;
    let mean = rets.iter().sum::<f64>() / rets.len() as f64;
    assert!((mean - r.metrics.mean_return).abs() < 1e-12);
    let std = (rets.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / rets.len() as f64).sqrt();
    assert!((std - r.metrics.std_return).abs() < 1e-12);
    assert!((0.0..=1.0).contains(&r.metrics.success));
    // The last episode's return is the env's own metric after the run.
    let last = e.episode_metrics().mean_agent_return();
    assert_eq!(*rets.last().expect("episodes"), last);

    let mut t = env("tag");
    let bytes = model_for(&*t, 5);
    let m = Model::from_bytes(&bytes).expect("load");
    let r = deploy::evaluate(&mut *t, &m, &GREEDY, None).expect("eval");
    assert_eq!(r.metrics.success_name, "capture rate");
    assert!(r.metrics.captures_per_episode.is_some());
}

/// Each agent's action is its own step on its own rows with its own scratch: recompute it
/// with a fresh scratch per agent from the env's view and compare.
#[test]
fn each_agent_decides_alone() {
    let mut e = env("smac:5m_vs_6m");
    let bytes = model_for(&*e, 11);
    let m = Model::from_bytes(&bytes).expect("load");
    let spec = e.spec().clone();
    let mut team = Team::new(m, &spec, ActionMode::Greedy).expect("team");
    team.reset(&mut *e, 77, 0);
    let (n, r, d, a) = (spec.n_agents, spec.max_rows, spec.feat_dim, spec.n_actions);
    for _ in 0..20 {
        if e.is_done() {
            break;
        }
        let mut rows = vec![0.0; n * r * d];
        let mut allow = vec![0; n * r];
        let mut avail = vec![false; n * a];
        e.entity_obs(&mut rows, &mut allow).expect("obs");
        e.avail_actions(&mut avail).expect("avail");
        let joint = team.act(&mut *e, None).expect("act").to_vec();
        for i in 0..n {
            let mut s = Box::new(AgentScratch::new());
            let out = policy::step(
                &m,
                &rows[i * r * d..(i + 1) * r * d],
                &allow[i * r..(i + 1) * r],
                Some(&avail[i * a..(i + 1) * a]),
                &mut *s,
            )
            .expect("step");
            assert_eq!(joint[i], out.greedy, "agent {i}");
            assert!(
                avail[i * a + joint[i]],
                "agent {i} picked an unavailable action"
            );
            // A firmware-sized scratch (just enough rows / hidden / FFN / actions) gives the
            // same Q values bit for bit.
            let q_host: Vec<u32> = out.q.iter().map(|v| v.to_bits()).collect();
            let mut small = Scratch::<16, 32, 64, 16>::new();
            let out = policy::step(
                &m,
                &rows[i * r * d..(i + 1) * r * d],
                &allow[i * r..(i + 1) * r],
                Some(&avail[i * a..(i + 1) * a]),
                &mut small,
            )
            .expect("firmware-sized step");
            let q_small: Vec<u32> = out.q.iter().map(|v| v.to_bits()).collect();
            assert_eq!(q_small, q_host, "agent {i}");
        }
        e.step(&joint).expect("env accepts the joint action");
    }
}

#[test]
fn config_mismatch_is_a_typed_error() {
    let e = env("spread");
    let spec = e.spec().clone();
    let good = {
        let mut c = ModelConfig::new(spec.feat_dim, spec.n_actions);
        c.max_rows = spec.max_rows;
        c
    };
    assert!(check_model(&good, &spec).is_ok());

    let c = ModelConfig {
        feat_dim: spec.feat_dim + 1,
        ..good
    };
    match check_model(&c, &spec) {
        Err(DeployError::FeatDim { model, env, names }) => {
            assert_eq!((model, env), (spec.feat_dim + 1, spec.feat_dim));
            assert!(names.contains("is_landmark"), "{names}");
        }
        other => panic!("expected FeatDim, got {other:?}"),
    }
    let c = ModelConfig {
        n_actions: 4,
        ..good
    };
    assert!(matches!(
        check_model(&c, &spec),
        Err(DeployError::NActions { model: 4, env: 5 })
    ));
    let c = ModelConfig {
        max_rows: spec.max_rows - 1,
        ..good
    };
    let err = check_model(&c, &spec).expect_err("too few rows");
    assert!(matches!(err, DeployError::MaxRows { .. }));
    assert!(err.to_string().contains("max_rows"), "{err}");
    // More model rows than the env uses is fine (the step takes fewer rows).
    let c = ModelConfig {
        max_rows: spec.max_rows + 4,
        ..good
    };
    assert!(check_model(&c, &spec).is_ok());
    let c = ModelConfig {
        hidden: 512,
        heads: 4,
        ..good
    };
    assert!(matches!(
        check_model(&c, &spec),
        Err(DeployError::ScratchTooSmall { dim: "hidden", .. })
    ));

    // The same checks through `evaluate`, and zero episodes.
    let mut tag = env("tag");
    let bytes = model_for(&*env("spread"), 1);
    let m = Model::from_bytes(&bytes).expect("load");
    assert!(matches!(
        deploy::evaluate(&mut *tag, &m, &GREEDY, None),
        Err(DeployError::FeatDim { .. })
    ));
    let mut sp = env("spread");
    let zero = EvalConfig {
        episodes: 0,
        ..GREEDY
    };
    assert!(matches!(
        deploy::evaluate(&mut *sp, &m, &zero, None),
        Err(DeployError::NoEpisodes)
    ));
    // Fewer rows in the view: still runs (padding is the env's business).
    let mut v = sp.view();
    v.max_rows = 4;
    sp.set_view(v).expect("view");
    assert!(deploy::evaluate(&mut *sp, &m, &GREEDY, None).is_ok());
}

#[test]
fn dropout_and_drop_edges_views_run_and_cut_teammates() {
    let mut e = env("spread");
    let bytes = model_for(&*e, 2);
    let m = Model::from_bytes(&bytes).expect("load");
    let spec = e.spec().clone();
    let d = spec.feat_dim;
    // Share of non-self rows flagged IS_AG (teammates) in the recorded observations.
    let teammate_rows = |e: &mut dyn MultiAgentEnv| -> (usize, deploy::EvalReport) {
        let mut rec = Recorder::new(0);
        let r = deploy::evaluate(e, &m, &GREEDY, Some(&mut rec)).expect("eval");
        let n = rec
            .samples
            .iter()
            .flat_map(|s| s.obs.iter().skip(1))
            .filter(|row| row[d - 1] == 1.0)
            .count();
        (n, r)
    };
    let mut v = e.view();
    v.fov_deg = 360.0;
    v.radius = 10.0;
    e.set_view(v).expect("view");
    let (full, _) = teammate_rows(&mut *e);
    assert!(full > 0, "with r = 10 and 360° teammates must be seen");
    e.set_view(agtrl_env::ObsView { dropout: 0.4, ..v })
        .expect("view");
    let (dropped, r) = teammate_rows(&mut *e);
    assert!(dropped > 0 && dropped < full, "{dropped} vs {full}");
    assert_eq!(r.metrics.episodes, GREEDY.episodes);
    e.set_view(agtrl_env::ObsView {
        drop_edges: Some(usize::MAX),
        ..v
    })
    .expect("view");
    let (none, r) = teammate_rows(&mut *e);
    assert_eq!(none, 0, "dropping all edges leaves no teammate rows");
    assert_eq!(r.metrics.episodes, GREEDY.episodes);
    e.set_view(agtrl_env::ObsView {
        drop_edges: Some(1),
        static_graph: true,
        fov_deg: 120.0,
        ..v
    })
    .expect("view");
    let (_, r) = teammate_rows(&mut *e);
    assert_eq!(r.metrics.episodes, GREEDY.episodes);
}

#[test]
fn recorder_keeps_what_the_agents_saw() {
    let mut e = env("spread");
    let bytes = model_for(&*e, 4);
    let m = Model::from_bytes(&bytes).expect("load");
    let spec = e.spec().clone();
    let mut rec = Recorder::new(0);
    let cfg = EvalConfig {
        episodes: 2,
        ..GREEDY
    };
    deploy::evaluate(&mut *e, &m, &cfg, Some(&mut rec)).expect("eval");
    assert_eq!(rec.samples.len(), 2 * 25 * spec.n_agents);
    // The first samples are the agents' view right after the first reset.
    e.reset(agtrl_env::eval::episode_seed(cfg.seed, 0));
    let (r, d) = (spec.max_rows, spec.feat_dim);
    let mut rows = vec![0.0; spec.n_agents * r * d];
    let mut allow = vec![0; spec.n_agents * r];
    e.entity_obs(&mut rows, &mut allow).expect("obs");
    for i in 0..spec.n_agents {
        let s = &rec.samples[i];
        assert_eq!(s.obs.len(), r);
        let flat: Vec<f32> = s.obs.iter().flatten().copied().collect();
        assert_eq!(flat, rows[i * r * d..(i + 1) * r * d]);
        for (j, row) in s.allow.iter().enumerate() {
            assert_eq!(row.len(), r);
            assert!(row[j], "row {j} allows itself");
            let bits = row
                .iter()
                .enumerate()
                .fold(0u64, |acc, (k, &b)| acc | (u64::from(b) << k));
            assert_eq!(bits, allow[i * r + j]);
        }
        assert_eq!(s.available, vec![true; spec.n_actions]);
    }
    // JSON in the calib.json layout, and a limit.
    let json: serde_json::Value = serde_json::from_str(&rec.to_json()).expect("json");
    let samples = json["samples"].as_array().expect("samples array");
    assert_eq!(samples.len(), rec.samples.len());
    assert!(samples[0]["obs"][0].is_array() && samples[0]["allow"][0][0].is_boolean());
    let mut small = Recorder::new(10);
    deploy::evaluate(&mut *e, &m, &cfg, Some(&mut small)).expect("eval");
    assert_eq!(small.samples.len(), 10);
    assert_eq!(small.samples[..], rec.samples[..10]);
}

#[test]
fn random_model_is_seeded_and_loads() {
    let c = ModelConfig::new(7, 5);
    let a = deploy::random_model(&c, 1).expect("model");
    assert_eq!(a, deploy::random_model(&c, 1).expect("model"));
    assert_ne!(a, deploy::random_model(&c, 2).expect("model"));
    let m = Model::from_bytes(&a).expect("loads");
    assert_eq!(*m.config(), c);
    // It steps through a small const-generic scratch too (what firmware would use).
    let mut s = Scratch::<16, 32, 64, 5>::new();
    let obs = [0.5f32; 7];
    let out = policy::step(&m, &obs, &[1], None, &mut s).expect("step");
    assert!(out.greedy < 5 && out.q.iter().all(|q| q.is_finite()));
}
