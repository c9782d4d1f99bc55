//! The optional Predator-Prey distance shaping (`MpeEnv::set_tag_shaping`): mpe2's
//! `adversary_reward` with `shape = True` on hand-computed states, unshaped episode
//! returns, and the unshaped default left untouched.

use agtrl_env::mpe::{MpeEnv, PreyPolicy, TagConfig};
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy};
use agtrl_env::{EnvOptions, MultiAgentEnv, make_env};

fn still_tag() -> MpeEnv {
    MpeEnv::tag(TagConfig {
        prey: PreyPolicy::Still,
        ..Default::default()
    })
    .unwrap()
}

#[test]
fn shaping_is_minus_c_times_the_summed_predator_prey_distances() {
    let mut env = still_tag();
    env.set_tag_shaping(0.1).unwrap();
    // Prey at the origin; predators at distances 0.5, 1.0 and 0.5 (3-4-5 triangles), all
    // standing and apart, so no-op steps leave every position where it is.
    env.reset_to(
        &[[0.3, 0.4], [-0.6, 0.8], [0.0, -0.5], [0.0, 0.0]],
        &[[0.8, -0.8], [-0.8, -0.8]],
    )
    .unwrap();
    let mut r = [0.0f32; 3];
    let s = env.step_into(&[0, 0, 0], &mut r).unwrap();
    assert_eq!(s.info.captures, 0);
    // −0.1 · (0.5 + 1.0 + 0.5) = −0.2 for every predator.
    for &x in &env.world_rewards()[..3] {
        assert!((x - (-0.2)).abs() < 1e-12, "{x}");
    }
    assert!(r.iter().all(|&x| (x + 0.2).abs() < 1e-6), "{r:?}");
    // The prey's reward has no shaping.
    assert_eq!(env.world_rewards()[3], 0.0);
    // Episode returns count the unshaped reward.
    assert_eq!(env.episode_metrics().agent_returns, vec![0.0; 3]);

    // The coefficient scales the term; 0 switches it off.
    env.set_tag_shaping(0.5).unwrap();
    env.step_into(&[0, 0, 0], &mut r).unwrap();
    assert!((env.world_rewards()[0] + 1.0).abs() < 1e-12);
    env.set_tag_shaping(0.0).unwrap();
    env.step_into(&[0, 0, 0], &mut r).unwrap();
    assert_eq!(env.world_rewards()[..3], [0.0; 3]);
}

#[test]
fn a_contact_adds_ten_on_top_of_the_shaping_and_returns_stay_unshaped() {
    let mut env = still_tag();
    env.set_tag_shaping(0.1).unwrap();
    // Predator 0 overlaps the prey (0.1 < 0.075 + 0.05); the others are far.
    env.reset_to(
        &[[0.1, 0.0], [-0.6, 0.8], [0.0, -0.5], [0.0, 0.0]],
        &[[0.8, -0.8], [-0.8, -0.8]],
    )
    .unwrap();
    let mut r = [0.0f32; 3];
    let s = env.step_into(&[0, 0, 0], &mut r).unwrap();
    assert_eq!(s.info.captures, 1);
    // mpe2 moves by the old velocity (zero) before applying the contact force, so this
    // step's distances are the initial 0.1 + 1.0 + 0.5: 10 − 0.1 · 1.6 = 9.84.
    for &x in &env.world_rewards()[..3] {
        assert!((x - 9.84).abs() < 1e-12, "{x}");
    }
    assert_eq!(env.episode_metrics().agent_returns, vec![10.0; 3]);
    assert_eq!(env.episode_metrics().captures, Some(1));
}

/// Same actions on a shaped and an unshaped env: the same trajectory, captures and
/// episode returns (shaping only changes the per-step training reward).
#[test]
fn shaping_changes_only_the_step_reward() {
    let mut plain = MpeEnv::tag(TagConfig::default()).unwrap();
    let mut shaped = MpeEnv::tag(TagConfig::default()).unwrap();
    shaped.set_tag_shaping(0.1).unwrap();
    let mut pol = ScriptedPolicy::new(ScriptedKind::ChaseNearest, 1);
    let (mut a, mut ra, mut rb) = ([0usize; 3], [0.0f32; 3], [0.0f32; 3]);
    let mut shaped_sum = 0.0f64;
    for seed in 0..20 {
        plain.reset(seed);
        shaped.reset(seed);
        while !plain.is_done() {
            pol.act(&plain, &mut a).unwrap();
            plain.step_into(&a, &mut ra).unwrap();
            shaped.step_into(&a, &mut rb).unwrap();
            assert_eq!(
                plain.world().entities[3].pos,
                shaped.world().entities[3].pos
            );
            shaped_sum += f64::from(rb[0] - ra[0]);
            assert!(rb[0] < ra[0], "the shaping term is negative");
        }
        assert_eq!(plain.episode_metrics(), shaped.episode_metrics());
    }
    assert!(shaped_sum < 0.0);
}

#[test]
fn the_option_goes_through_make_env_and_bad_values_are_errors() {
    let opts = |c| EnvOptions {
        tag_shaping: Some(c),
        ..EnvOptions::default()
    };
    assert!(make_env("tag", &opts(0.1)).is_ok());
    for bad in [-0.1, f64::NAN, f64::INFINITY] {
        let e = make_env("tag", &opts(bad)).err().unwrap();
        assert!(e.to_string().contains("tag_shaping"), "{e}");
    }
    assert!(make_env("spread", &opts(0.1)).is_err());
    assert!(make_env("smac:3m", &opts(0.1)).is_err());
    let mut spread = MpeEnv::spread(Default::default()).unwrap();
    assert!(spread.set_tag_shaping(0.1).is_err());
    assert_eq!(still_tag().tag_shaping(), 0.0);
}
