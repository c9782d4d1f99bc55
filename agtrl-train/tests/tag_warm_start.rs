//! The Predator-Prey warm start (`agtrl_train::bc`) and the same-episodes comparison with
//! the scripted policies (`agtrl_train::compare`).

use agtrl_env::MultiAgentEnv;
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy, evaluate};
use agtrl_train::bc::{BcConfig, chase_demos, clone_policy, score, tag_env, warm_start};
use agtrl_train::compare::{compare, evaluate_policy, mpe_env};
use agtrl_train::config::TrainConfig;
use agtrl_train::inference::{EvalOverrides, build_envs};
use agtrl_train::model::{Policy, SplitMix, init_tensors, param_names};
use agtrl_train::training::{Learner, Ppo, train_device};

fn tag_cfg() -> TrainConfig {
    let mut cfg = TrainConfig::new("tag", 1000, 7);
    cfg.ppo.n_envs = 2;
    cfg
}

fn ppo(cfg: &TrainConfig) -> Ppo {
    let envs = build_envs(cfg, &EvalOverrides::default(), cfg.ppo.n_envs).unwrap();
    let d = envs.dims;
    let pcfg = cfg.policy(d.feat, d.rows, d.actions);
    Ppo::new(cfg.ppo.clone(), pcfg, envs, cfg.seed, cfg.steps).unwrap()
}

#[test]
fn demonstrations_are_the_teachers_actions_on_the_policys_own_view() {
    let cfg = tag_cfg();
    let demos = chase_demos(&cfg, 3, 0.0, 11).unwrap();
    let env = tag_env(&cfg).unwrap();
    let spec = env.spec();
    assert_eq!(demos.len(), 3 * 25 * spec.n_agents);
    assert_eq!((demos.r, demos.d), (spec.max_rows, spec.feat_dim));
    assert_eq!(demos.rows.len(), demos.len() * demos.r * demos.d);
    // Without noise the executed actions are the labels: replaying the labels of the first
    // episode from the same reset reproduces chase-nearest's own episode.
    let mut a = tag_env(&cfg).unwrap();
    let seed = agtrl_train::training::reset_seed(11 ^ 0xBC, 0, 0);
    a.reset(seed);
    let mut chase = ScriptedPolicy::new(ScriptedKind::ChaseNearest, 1);
    let (mut act, mut rew) = ([0usize; 3], [0.0f32; 3]);
    for t in 0..25 {
        chase.act(&a, &mut act).unwrap();
        assert_eq!(act[..], demos.labels[t * 3..t * 3 + 3], "step {t}");
        a.step_into(&act, &mut rew).unwrap();
    }
    // Same seed, same demonstrations; noise changes the visited states, not the labels' kind.
    let again = chase_demos(&cfg, 3, 0.0, 11).unwrap();
    assert_eq!((&demos.rows, &demos.labels), (&again.rows, &again.labels));
    let noisy = chase_demos(&cfg, 3, 0.5, 11).unwrap();
    assert_ne!(noisy.rows, demos.rows);
    assert!(noisy.labels.iter().all(|&l| l < 5));
    assert!(chase_demos(&TrainConfig::new("spread", 10, 1), 1, 0.0, 1).is_err());
}

/// Cloning lowers the cross-entropy every epoch and makes the greedy policy agree with
/// chase-nearest on held-out episodes far above chance (measured 0.875 with these
/// settings; an untrained policy's greedy action is one fixed action).
#[test]
fn cloning_learns_chase_nearest() {
    let cfg = tag_cfg();
    let train = chase_demos(&cfg, 60, 0.2, 1).unwrap();
    let held = chase_demos(&cfg, 10, 0.0, 2).unwrap();
    let env = tag_env(&cfg).unwrap();
    let s = env.spec();
    let pcfg = cfg.policy(s.feat_dim, s.max_rows, s.n_actions);
    let dev = train_device();
    let mut rng = SplitMix::new(3);
    let policy = Policy::from_tensors(
        &pcfg,
        &init_tensors(&param_names(&pcfg), &mut rng, 0.01),
        &dev,
    )
    .unwrap();
    let bc = BcConfig {
        epochs: 4,
        ..BcConfig::default()
    };
    let (cloned, losses) = clone_policy(policy, &pcfg, &train, &bc, 5, &dev).unwrap();
    println!("losses {losses:?}");
    assert_eq!(losses.len(), 5);
    assert!((losses[0] - 5f64.ln()).abs() < 0.05, "{losses:?}");
    for w in losses.windows(2) {
        assert!(w[1] < w[0], "{losses:?}");
    }
    let host = agtrl_train::backend::device();
    let (ce, agree) = score(&burn::module::Module::valid(&cloned), &held, 5, &host);
    println!("held-out cross-entropy {ce:.3}, agreement {agree:.3}");
    assert!(agree > 0.75, "{agree}");
    assert!(ce < 1.0, "{ce}");
}

#[test]
fn warm_start_is_deterministic_and_reported() {
    let mut cfg = tag_cfg();
    let bc = BcConfig {
        episodes: 10,
        epochs: 2,
        ..BcConfig::default()
    };
    cfg.warm_start = Some(bc.clone());
    let run = |cfg: &TrainConfig| {
        let mut p = ppo(cfg);
        let before = p.policy_tensors();
        let r = warm_start(&mut p, cfg, &bc).unwrap();
        let after = p.policy_tensors();
        assert_ne!(before, after, "the actor changed");
        (r, after)
    };
    let (r1, t1) = run(&cfg);
    let (r2, t2) = run(&cfg);
    assert_eq!(t1, t2, "same seed, same warm start");
    assert_eq!(r1.train_loss, r2.train_loss);
    assert_eq!(r1.train_samples, 9 * 25 * 3);
    assert_eq!(r1.heldout_samples, 25 * 3);
    assert!(r1.heldout_agreement_after > r1.heldout_agreement_before);
    // The learner trains on from the cloned actor.
    let mut p = ppo(&cfg);
    warm_start(&mut p, &cfg, &bc).unwrap();
    assert_eq!(p.policy_tensors(), t1);
    let s = p.update().unwrap();
    assert!(s.policy_loss.is_finite());
    // Bad settings are errors.
    let bad = BcConfig {
        noise: 1.5,
        ..bc.clone()
    };
    assert!(warm_start(&mut ppo(&cfg), &cfg, &bad).is_err());
}

/// The comparison's scripted rows are `agtrl_env::policy::evaluate` on seeds 0.. (the
/// `scripted_scores` protocol), and the trained row plays the same episodes.
#[test]
fn comparison_uses_the_scripted_protocol() {
    let cfg = tag_cfg();
    let p = ppo(&cfg).policy();
    let dev = agtrl_train::backend::device();
    let c = compare(&p, &cfg, 60, 0, &dev).unwrap();
    let names: Vec<&str> = c.rows.iter().map(|r| r.policy.as_str()).collect();
    assert_eq!(names, ["trained", "random", "noop", "chase"]);
    let mut env = mpe_env(&cfg).unwrap();
    let chase = evaluate(
        &mut env,
        &mut ScriptedPolicy::new(ScriptedKind::ChaseNearest, 1),
        60,
        0,
    )
    .unwrap();
    assert_eq!(c.rows[3].metrics, chase);
    let t = evaluate_policy(&p, &cfg, 60, 0, &dev).unwrap();
    assert_eq!(t, c.rows[0].metrics);
    assert_eq!(t.success_name, "capture rate");
    assert_eq!(t.episodes, 60);
    let cr = t.success;
    assert!((0.0..=1.0).contains(&cr));
    // Episode k of the trained row is reset with seed k (and batches of 50 split
    // cleanly): episodes 0..50 plus 50..60 add up to 0..60.
    let head = evaluate_policy(&p, &cfg, 50, 0, &dev).unwrap();
    let tail = evaluate_policy(&p, &cfg, 10, 50, &dev).unwrap();
    let sum = head.captures_per_episode.unwrap() * 50.0 + tail.captures_per_episode.unwrap() * 10.0;
    assert!(
        (sum - t.captures_per_episode.unwrap() * 60.0).abs() < 1e-9,
        "{sum} vs {t:?}"
    );
    let sum_ret = head.mean_return * 50.0 + tail.mean_return * 10.0;
    assert!((sum_ret - t.mean_return * 60.0).abs() < 1e-9);
    assert_eq!(
        [head.episode_returns, tail.episode_returns].concat(),
        t.episode_returns
    );
    assert!(compare(&p, &TrainConfig::new("smac:3m", 10, 1), 1, 0, &dev).is_err());
}
