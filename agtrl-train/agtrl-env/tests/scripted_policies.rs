//! The scripted reference policies score where they should (200 episodes each; the
//! 1000-episode numbers in the README come from `examples/scripted_scores.rs`).

use agtrl_env::eval::EvalMetrics;
use agtrl_env::mpe::{MpeEnv, SpreadConfig, TagConfig};
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy, evaluate};

fn score(env: &mut MpeEnv, kind: ScriptedKind) -> EvalMetrics {
    evaluate(env, &mut ScriptedPolicy::new(kind, 1), 200, 0).unwrap()
}

#[test]
fn spread_n3_random_and_greedy_match_the_mpe2_scale() {
    let mut env = MpeEnv::spread(SpreadConfig::default()).unwrap();
    let random = score(&mut env, ScriptedKind::Random);
    let greedy = score(&mut env, ScriptedKind::GreedyAssign);
    let noop = score(&mut env, ScriptedKind::Noop);
    println!("random {random:?}\ngreedy {greedy:?}\nnoop {noop:?}");
    // mpe2: random about -26.6, greedy optimal assignment about -7.9.
    assert!((-29.0..-24.0).contains(&random.mean_return), "{random:?}");
    assert!((-9.0..-6.5).contains(&greedy.mean_return), "{greedy:?}");
    assert!(greedy.success > 0.85, "{greedy:?}");
    assert!(random.success < 0.1, "{random:?}");
    assert!(noop.collisions_per_episode.unwrap() < random.collisions_per_episode.unwrap());
}

#[test]
fn chase_nearest_captures_the_fleeing_prey_more_than_random() {
    let mut env = MpeEnv::tag(TagConfig::default()).unwrap();
    let random = score(&mut env, ScriptedKind::Random);
    let chase = score(&mut env, ScriptedKind::ChaseNearest);
    println!("random {random:?}\nchase {chase:?}");
    assert!(chase.success > 0.5, "{chase:?}");
    assert!(chase.success > 4.0 * random.success);
    assert!(chase.mean_return > random.mean_return);
}

#[test]
fn policies_refuse_the_wrong_scenario() {
    let mut tag = MpeEnv::tag(TagConfig::default()).unwrap();
    let mut out = [0usize; 3];
    let e = ScriptedPolicy::new(ScriptedKind::GreedyAssign, 0)
        .act(&tag, &mut out)
        .unwrap_err();
    assert!(e.to_string().contains("greedy"), "{e}");
    let spread = MpeEnv::spread(SpreadConfig::default()).unwrap();
    assert!(
        ScriptedPolicy::new(ScriptedKind::ChaseNearest, 0)
            .act(&spread, &mut out)
            .is_err()
    );
    assert!(
        ScriptedPolicy::new(ScriptedKind::Noop, 0)
            .act(&spread, &mut out[..2])
            .is_err()
    );
    let _ = &mut tag;
}
