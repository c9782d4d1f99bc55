//! The curriculum handicap (`MultiAgentEnv::set_handicap`, `Battle::set_enemy_health`):
//! enemies start weaker from the next reset, the reward keeps the real map's scale, bad
//! levels are refused with nothing changed, and environments without a handicap accept only
//! the real task (1.0).

use agtrl_env::smac::{Battle, Scenario, ScriptedPolicy, SmacConfig, SmacEnv, evaluate};
use agtrl_env::{EnvError, EnvOptions, MultiAgentEnv, make_env};

#[test]
fn enemies_start_with_the_fraction_from_the_next_reset() {
    let mut b = Battle::by_name("5m_vs_6m", SmacConfig::default(), 3).unwrap();
    let full = b.units().to_vec();
    b.set_enemy_health(0.5).unwrap();
    assert_eq!(
        b.units(),
        &full[..],
        "only the next reset changes the units"
    );
    b.reset(3);
    let na = b.n_allies();
    for (u, f) in b.units().iter().zip(&full) {
        let want = if u.enemy { f.stats.hp * 0.5 } else { f.hp };
        assert_eq!(u.hp, want);
        assert_eq!((u.x, u.y), (f.x, f.y), "same battle otherwise");
    }
    assert_eq!(b.units()[na..].len(), 6);
    // Back to the real map: bit for bit the original battle.
    b.set_enemy_health(1.0).unwrap();
    b.reset(3);
    assert_eq!(b.units(), &full[..]);
}

#[test]
fn bad_levels_are_refused_and_change_nothing() {
    let mut b = Battle::by_name("5m_vs_6m", SmacConfig::default(), 0).unwrap();
    b.set_enemy_health(0.7).unwrap();
    for bad in [0.0, -0.1, 1.01, f32::NAN, f32::INFINITY] {
        match b.set_enemy_health(bad) {
            Err(EnvError::InvalidParam { name, .. }) => assert_eq!(name, "handicap"),
            other => panic!("{bad}: expected InvalidParam, got {other:?}"),
        }
        assert_eq!(b.enemy_health(), 0.7);
    }
}

/// The reward keeps the full map's `max_reward`: every episode still sums to at most 20,
/// and the handicap makes the map winnable for the scripted policy.
#[test]
fn the_handicap_makes_wins_and_keeps_the_reward_scale() {
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    let real = evaluate(sc, SmacConfig::default(), &mut ScriptedPolicy, 40, 1000).unwrap();
    let mut b = Battle::new(sc, SmacConfig::default(), 0).unwrap();
    let max_full = b.max_reward();
    b.set_enemy_health(0.6).unwrap();
    let mut actions = vec![0; b.n_allies()];
    let (mut wins, mut best) = (0, 0.0f32);
    for k in 0..40 {
        b.reset(1000 + k);
        assert_eq!(b.max_reward(), max_full);
        let mut ret = 0.0f32;
        loop {
            use agtrl_env::smac::SmacPolicy;
            ScriptedPolicy.act(&b, &mut actions);
            let s = b.step(&actions).unwrap();
            ret += s.reward;
            if s.terminated || s.truncated {
                wins += usize::from(s.won);
                break;
            }
        }
        // A handicapped win: 10 per kill + 200 + the (smaller) enemy health dealt.
        assert!(ret < 20.0, "episode {k}: {ret}");
        best = best.max(ret);
    }
    assert_eq!(real.wins, 0, "the real map: {real:?}");
    assert!(wins >= 30, "scripted wins {wins}/40 against 60 % enemies");
    assert!(best > 15.0, "a win carries the win bonus: {best}");
}

#[test]
fn env_handicap_reaches_the_battle_and_others_refuse_it() {
    let mut env = SmacEnv::new("5m_vs_6m", SmacConfig::default()).unwrap();
    env.set_handicap(0.8).unwrap();
    env.reset(5);
    let na = env.battle().n_allies();
    assert!(env.battle().units()[na..].iter().all(|u| u.hp == 36.0));
    // Through the boxed interface (what the trainer holds).
    let mut boxed = make_env("smac:5m_vs_6m", &EnvOptions::default()).unwrap();
    boxed.set_handicap(0.9).unwrap();
    assert!(boxed.set_handicap(2.0).is_err());
    for name in ["spread", "tag"] {
        let mut e = make_env(name, &EnvOptions::default()).unwrap();
        e.set_handicap(1.0).expect("the real task is always fine");
        match e.set_handicap(0.8) {
            Err(EnvError::InvalidParam { name: n, reason }) => {
                assert_eq!(n, "handicap");
                assert!(reason.contains("no handicap"), "{reason}");
            }
            other => panic!("{name}: expected InvalidParam, got {other:?}"),
        }
    }
}
