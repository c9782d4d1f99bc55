//! agtrl's medivac (the `MMM2` extension) on SMAX's rules: hand-worked heals, the cap,
//! range, masks, no self-heal, flight (no push-apart, ground-only weapons miss it), the
//! heuristic's heal choice, and `MMM2` episodes.

use UnitType::{Marauder, Marine, Medivac};
use agtrl_env::smac::{HeuristicPolicy, RandomPolicy, SmacEnv, SmacPolicy, evaluate};
use agtrl_env::smax::heuristic::{Heuristic, HeuristicState};
use agtrl_env::smax::units::{MEDIVAC_HEAL, MEDIVAC_HEAL_COOLDOWN, MEDIVAC_HEAL_RATE};
use agtrl_env::smax::{SMAX_UNITS, STOP, Smax, SmaxConfig, UnitType};
use agtrl_env::{EnvError, MultiAgentEnv};

/// A world with these teams, units placed at `pos`, everyone at full health.
fn world(allies: &[UnitType], enemies: &[UnitType], pos: &[[f32; 2]]) -> Smax {
    let mut w = Smax::new(SmaxConfig::default(), allies, enemies).unwrap();
    let mut s = w.state().clone();
    s.pos = pos.to_vec();
    w.set_state(s).unwrap();
    w
}

fn set_health(w: &mut Smax, unit: usize, h: f32) {
    let mut s = w.state().clone();
    s.health[unit] = h;
    w.set_state(s).unwrap();
}

fn no_jitter(_: agtrl_env::smax::Shot) -> f32 {
    0.0
}

#[test]
fn the_heal_rate_is_sc2s_on_smax_ticks() {
    // 12.6 health/s; a heal every 8 ticks of 1/16 s is one per 0.5 s: 6.3 a heal.
    let cfg = SmaxConfig::default();
    assert_eq!(MEDIVAC_HEAL_RATE, 12.6);
    assert_eq!(MEDIVAC_HEAL_COOLDOWN, 0.4375);
    let period = (MEDIVAC_HEAL_COOLDOWN / cfg.time_per_step) as usize + 1;
    assert_eq!(period, 8);
    assert_eq!(
        MEDIVAC_HEAL,
        MEDIVAC_HEAL_RATE * period as f32 * cfg.time_per_step
    );
    let m = Medivac.index();
    let u = &SMAX_UNITS;
    assert_eq!(
        (
            u.health[m],
            u.velocity[m],
            u.attack_range[m],
            u.sight_range[m],
            u.radius[m]
        ),
        (150.0, 3.5, 4.0, 11.0, 0.75)
    );
    assert!(u.air[m] && !u.hits_air[m] && u.attack[m] == 0.0);
    // SC2's anti-air: marines, stalkers, hydralisks; not marauders, zealots, zerglings.
    assert_eq!(u.hits_air, [true, false, true, false, false, true, false]);
    assert!(!u.air[..6].iter().any(|&a| a), "no SMAX type flies");
}

#[test]
fn one_step_of_healing_by_hand() {
    // Ally 0 a medivac at (10, 16), ally 1 a marine 2 away, the enemy marine 16 away.
    let mut w = world(
        &[Medivac, Marine],
        &[Marine],
        &[[10.0, 16.0], [12.0, 16.0], [28.0, 16.0]],
    );
    // The allies' medivac widens their actions to 5 + max(1 enemy, 2 allies); the
    // enemy has SMAX's 5 + 2 allies.
    assert_eq!((w.n_ally_actions(), w.n_enemy_actions()), (7, 7));
    assert_eq!(
        (w.type_bits(), w.obs_size(), w.world_state_size()),
        (7, 39, 39)
    );
    set_health(&mut w, 1, 30.0);
    // Action 5 + k of an ally medivac heals ally k: 6 heals the marine.
    assert_eq!(w.target_of(0, 6), Some(1));
    let r = w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    // Tick 0 heals 6.3 and sets the cooldown to 7/16; ticks 1..7 lower it by 1/16 each
    // to exactly 0, so one heal per step.
    let s = w.state();
    assert_eq!(s.health[1], 30.0 + 6.3);
    assert_eq!(s.cooldown[0], 0.0);
    assert_eq!(s.health[0], 150.0);
    assert_eq!(r.reward, 0.0, "healing allies is not enemy damage");
    // Second step: 42.6; third: 48.9 capped at the marine's 45.
    w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 30.0 + 6.3 + 6.3);
    w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 45.0);
    // At full health the heal does not fire: the cooldown runs down by 8/16.
    w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 45.0);
    assert_eq!(w.state().cooldown[0], -0.5);
}

#[test]
fn no_heal_out_of_range_of_the_dead_or_of_itself() {
    // The marine 4.5 away: outside the heal range of 4.
    let mut w = world(
        &[Medivac, Marine],
        &[Marine],
        &[[10.0, 16.0], [14.5, 16.0], [28.0, 16.0]],
    );
    set_health(&mut w, 1, 30.0);
    let mut avail = vec![false; 7];
    w.ally_avail_into(0, &mut avail);
    assert_eq!(avail, [true, true, true, true, true, false, false]);
    w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 30.0);
    assert_eq!(w.state().cooldown[0], -0.5);
    // In range (3.9 away) the mask offers it; the medivac itself (action 5) never.
    let mut w = world(
        &[Medivac, Marine],
        &[Marine],
        &[[10.0, 16.0], [13.9, 16.0], [28.0, 16.0]],
    );
    set_health(&mut w, 0, 100.0);
    set_health(&mut w, 1, 30.0);
    w.ally_avail_into(0, &mut avail);
    assert_eq!(avail, [true, true, true, true, true, false, true]);
    w.step_discrete(&[5, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[0], 100.0, "no self-heal");
    // The marine's own mask is SMAX's: the enemy 14.1 away is out of its range 5.
    let mut m = vec![false; 7];
    w.ally_avail_into(1, &mut m);
    assert_eq!(m, [true, true, true, true, true, false, false]);
    // Dead: no heal, not offered.
    set_health(&mut w, 1, 0.0);
    let mut s = w.state().clone();
    s.alive[1] = false;
    w.set_state(s).unwrap();
    w.ally_avail_into(0, &mut avail);
    assert!(!avail[6]);
    w.step_discrete(&[6, STOP], &[STOP], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 0.0);
}

#[test]
fn the_medivac_flies_and_only_anti_air_hits_it() {
    // An enemy medivac on top of an ally marauder, an ally marine 3 away: the push-apart
    // leaves the medivac and the marauder where they are.
    let mut w = world(
        &[Marauder, Marine],
        &[Marine, Medivac],
        &[[10.0, 16.0], [13.0, 16.0], [28.0, 16.0], [10.0, 16.0]],
    );
    w.push_apart();
    assert_eq!(w.state().pos[0], [10.0, 16.0]);
    assert_eq!(w.state().pos[3], [10.0, 16.0]);
    // Allies count enemies in order: 5 the marine, 6 the medivac. The marauder may not
    // attack it (SC2: ground only); the marine may.
    let mut avail = vec![false; 7];
    w.ally_avail_into(0, &mut avail);
    assert!(!avail[6]);
    w.ally_avail_into(1, &mut avail);
    assert!(avail[6]);
    w.step_discrete(&[6, 6], &[STOP, STOP], no_jitter).unwrap();
    // Only the marine's 9 lands (its 0.61 s cooldown allows one shot in 8 ticks).
    assert_eq!(w.state().health[3], 150.0 - 9.0);
    assert_eq!(w.state().cooldown[0], -0.5, "the marauder never fired");
}

#[test]
fn enemy_healing_never_pays_the_allies() {
    // An enemy marine at 20 healed by its medivac while nobody shoots: reward 0 (SMAX's
    // |Σ Δ| would pay 6.3/45/2).
    let mut w = world(
        &[Marine],
        &[Marine, Medivac],
        &[[4.0, 16.0], [26.0, 16.0], [28.0, 16.0]],
    );
    set_health(&mut w, 1, 20.0);
    // Enemy healers count their team in reverse: 5 is unit 2 (itself), 6 is unit 1.
    assert_eq!(w.target_of(2, 6), Some(1));
    let r = w.step_discrete(&[STOP], &[STOP, 6], no_jitter).unwrap();
    assert_eq!(w.state().health[1], 26.3);
    assert_eq!(r.reward, 0.0);
}

#[test]
fn the_heuristic_medivac_heals_the_weakest_teammate_in_range() {
    // Enemies: marines 1 and 2 and a medivac (unit 3) between them; marine 1 at 20/45,
    // marine 2 at 40/45, both within 4. The ally is far off.
    let mut w = world(
        &[Marine],
        &[Marine, Marine, Medivac],
        &[[4.0, 16.0], [24.0, 15.0], [24.0, 17.0], [24.0, 16.0]],
    );
    set_health(&mut w, 1, 20.0);
    set_health(&mut w, 2, 40.0);
    let h = Heuristic::new(&w, 1, true).unwrap();
    let mut obs = vec![0.0; w.obs_size()];
    w.obs_into(3, &mut obs);
    let mut st = HeuristicState::default();
    let d = h.act(2, &obs, &mut st, |_, _| {
        unreachable!("a healer never picks")
    });
    // Reverse order: 5 itself, 6 unit 2, 7 unit 1.
    assert_eq!(d.action, 7);
    assert_eq!(w.target_of(3, 7), Some(1));
    w.step_discrete(&[STOP], &[STOP, STOP, d.action], no_jitter)
        .unwrap();
    assert_eq!(w.state().health[1], 26.3);
    assert_eq!(w.state().health[2], 40.0);
    // With nobody hurt it keeps to its closest teammate (1 away): stop.
    let mut w = world(
        &[Marine],
        &[Marine, Marine, Medivac],
        &[[4.0, 16.0], [24.0, 15.0], [27.0, 17.0], [24.0, 16.0]],
    );
    w.obs_into(3, &mut obs);
    let d = h.act(2, &obs, &mut st, |_, _| unreachable!());
    assert_eq!(d.action, STOP);
    // An injured teammate out of range (7 east): fly towards it (east = 1).
    set_health(&mut w, 2, 10.0);
    let mut s = w.state().clone();
    s.pos[2] = [31.0, 16.0];
    w.set_state(s).unwrap();
    w.obs_into(3, &mut obs);
    assert_eq!(h.act(2, &obs, &mut st, |_, _| unreachable!()).action, 1);
    // A ground-only heuristic (an ally marauder next to the enemy medivac) does not
    // shoot at it.
    let w = world(
        &[Marauder],
        &[Marine, Medivac],
        &[[10.0, 16.0], [28.0, 16.0], [12.0, 16.0]],
    );
    let ha = Heuristic::new(&w, 0, true).unwrap();
    let mut obs = vec![0.0; w.obs_size()];
    w.obs_into(0, &mut obs);
    let d = ha.act(0, &obs, &mut HeuristicState::default(), |v, _| {
        v.trailing_zeros() as usize
    });
    assert!(
        d.action < 5,
        "moves instead of attacking the medivac: {}",
        d.action
    );
}

fn run(env: &mut SmacEnv, policy: &mut dyn SmacPolicy, seed: u64) -> (Vec<f32>, Vec<Vec<f32>>) {
    env.reset(seed);
    let n = env.spec().n_agents;
    let (mut a, mut r) = (vec![0; n], vec![0.0; n]);
    let (mut rewards, mut health) = (Vec::new(), vec![env.world().state().health.clone()]);
    while !env.is_done() {
        policy.act(env, &mut a);
        env.step_into(&a, &mut r).unwrap();
        rewards.push(r[0]);
        health.push(env.world().state().health.clone());
    }
    (rewards, health)
}

#[test]
fn mmm2_plays_heals_and_repeats() {
    let mut env = SmacEnv::new("MMM2").unwrap();
    let s = env.spec().clone();
    assert_eq!(s.agent_names[9], "medivac_0");
    assert_eq!(s.agent_names[0], "marauder_0");
    assert!(s.feature_names.contains(&"medivac".to_string()));
    assert_eq!(s.base_feat_dim, agtrl_env::smac::MAX_ENTITY_FEAT_DIM);
    // Heuristic against heuristic: both medivacs heal (some unit's health rises), and
    // every battle ends before the step limit.
    let (mut ally_heals, mut enemy_heals) = (0, 0);
    for seed in 0..10 {
        let (rw, hs) = run(&mut env, &mut HeuristicPolicy::new(seed), seed);
        for w in hs.windows(2) {
            ally_heals += (0..10).filter(|&i| w[1][i] > w[0][i]).count();
            enemy_heals += (10..22).filter(|&i| w[1][i] > w[0][i]).count();
        }
        assert!(rw.len() < 101, "seed {seed} hit the step limit");
        assert!(rw.iter().all(|r| (0.0..=2.0).contains(r)));
        assert!(env.outcome().is_some());
    }
    assert!(
        ally_heals > 0 && enemy_heals > 0,
        "{ally_heals} {enemy_heals}"
    );
    // Random allies: episodes end, and the same seed gives the same episode.
    let a = run(&mut env, &mut RandomPolicy::new(4), 4);
    let b = run(
        &mut SmacEnv::new("MMM2").unwrap(),
        &mut RandomPolicy::new(4),
        4,
    );
    assert_eq!(a, b);
    assert!(a.0.len() <= 101);
    let h = evaluate(&mut env, &mut HeuristicPolicy::new(1), 20, 1000).unwrap();
    println!(
        "MMM2 heuristic vs heuristic: {}/20 wins, mean return {:.3}, mean steps {:.1}",
        h.wins, h.mean_return, h.mean_steps
    );
    // Unavailable heals are errors like unavailable attacks.
    env.reset(0);
    let mut acts = vec![STOP; 10];
    acts[9] = 5; // heal marauder 0: at full health, not offered
    let mut r = vec![0.0; 10];
    assert!(matches!(
        env.step_into(&acts, &mut r),
        Err(EnvError::ActionUnavailable { .. })
    ));
}

#[test]
fn the_entity_view_follows_the_worlds_type_bits() {
    use agtrl_env::smac::{ENTITY_FEAT_DIM, MAX_ENTITY_FEAT_DIM};
    // Without a medivac: SMAX's six type columns, as before.
    let e = SmacEnv::new("5m_vs_6m").unwrap();
    assert_eq!(e.spec().base_feat_dim, ENTITY_FEAT_DIM);
    assert!(!e.spec().feature_names.contains(&"medivac".to_string()));
    // With one: a `medivac` column after `hydralisk`, the rest shifted by one.
    let mut e = SmacEnv::new("MMM2").unwrap();
    let s = e.spec().clone();
    assert_eq!(s.base_feat_dim, MAX_ENTITY_FEAT_DIM);
    assert_eq!(s.feature_names[12..15], ["hydralisk", "medivac", "move_x"]);
    let mut rows = vec![0.0; s.n_agents * s.max_rows * s.feat_dim];
    let mut allow = vec![0u64; s.n_agents * s.max_rows];
    // Hurt marauder 0 and put the medivac (agent 9) 1 behind it (west, so the marauder
    // is in the FOV of its start heading +x).
    let w = e.world_mut();
    let mut st = w.state().clone();
    st.health[0] = 60.0;
    st.pos[9] = [st.pos[0][0] - 1.0, st.pos[0][1]];
    w.set_state(st).unwrap();
    e.entity_obs(&mut rows, &mut allow).unwrap();
    let f = s.feat_dim;
    let agent9 = &rows[9 * s.max_rows * f..10 * s.max_rows * f];
    assert_eq!(
        agent9[13], 1.0,
        "the medivac's self row has the medivac bit"
    );
    // Its row of marauder 0 (a teammate row with the marauder bit and 0.48 health) is
    // `attackable`: the heal is available.
    let marauder = agent9
        .chunks_exact(f)
        .find(|r| r[8] == 1.0 && r[3] == 0.48)
        .expect("the medivac sees marauder 0");
    assert_eq!(marauder[6], 1.0);
    let mut avail = vec![false; s.n_agents * s.n_actions];
    e.avail_actions(&mut avail).unwrap();
    assert!(avail[9 * s.n_actions + 5], "heal marauder 0 is offered");
}
