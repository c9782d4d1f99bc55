//! agtrl's terrain (the `corridor` extension): the wall geometry by hand, sliding, the
//! push-apart against a wall, random episodes that never leave a unit in a wall or let
//! it through anywhere but the corridor, and heuristic battles that route through it.

use UnitType::{Zealot, Zergling};
use agtrl_env::smac::{HeuristicPolicy, RandomPolicy, SmacEnv, SmacPolicy};
use agtrl_env::smax::maps::{CORRIDOR_WALLS, CORRIDOR_WAYPOINTS, SmaxMap};
use agtrl_env::smax::terrain::{MAX_WAYPOINTS, Terrain, Wall};
use agtrl_env::smax::{SMAX_UNITS, STOP, Smax, SmaxConfig, UnitType};
use agtrl_env::{EnvError, MultiAgentEnv};

const CORRIDOR: Terrain = Terrain {
    walls: &CORRIDOR_WALLS,
    waypoints: &CORRIDOR_WAYPOINTS,
};

#[test]
fn wall_geometry_by_hand() {
    let w = Wall {
        x0: 12.0,
        y0: 9.0,
        x1: 20.0,
        y1: 32.0,
    };
    // (point, radius, inside the wall grown by the radius)
    let inside = [
        ([16.0, 16.0], 0.0, true),
        ([11.9, 16.0], 0.0, false),
        ([11.9, 16.0], 0.5, true),
        ([11.5, 16.0], 0.5, false), // on the grown edge: free
        ([16.0, 8.6], 0.5, true),
        ([16.0, 8.5], 0.5, false),
        ([11.6, 8.6], 0.5, true), // grown corners are square
    ];
    for (p, r, want) in inside {
        assert_eq!(w.contains(p, r), want, "{p:?} r {r}");
    }
    // (from, to, radius, the segment passes through the grown wall)
    let cuts = [
        ([8.0, 16.0], [24.0, 16.0], 0.5, true),
        ([8.0, 7.5], [24.0, 7.5], 0.5, false),
        ([8.0, 8.4], [24.0, 8.4], 0.5, false),
        ([8.0, 8.6], [24.0, 8.6], 0.5, true),
        ([11.0, 7.5], [8.0, 16.0], 0.5, false), // west mouth to the allies' spawn
        ([21.0, 7.5], [24.0, 16.0], 0.5, false), // east mouth to the enemies' spawn
        ([16.0, 0.0], [16.0, 40.0], 0.0, true),
        ([11.0, 10.0], [11.0, 30.0], 0.5, false), // along the wall, outside
        ([11.5, 10.0], [11.5, 30.0], 0.5, false), // along the grown edge
    ];
    for (a, b, r, want) in cuts {
        assert_eq!(w.cuts(a, b, r), want, "{a:?} -> {b:?} r {r}");
    }
}

#[test]
fn route_goes_through_the_corridor() {
    let r = 0.375;
    // Clear line: straight to the target.
    assert_eq!(CORRIDOR.route([24.0, 16.0], [28.0, 20.0], r), [28.0, 20.0]);
    // From the enemies' spawn to the allies': via the east mouth first...
    assert_eq!(CORRIDOR.route([24.0, 16.0], [8.0, 16.0], r), [21.0, 7.5]);
    // ...then, from inside the corridor's line of sight, the west mouth...
    assert_eq!(CORRIDOR.route([22.0, 7.7], [8.0, 16.0], r), [11.0, 7.5]);
    assert_eq!(CORRIDOR.route([15.0, 7.5], [8.0, 16.0], r), [11.0, 7.5]);
    // ...and out of it straight to the target.
    assert_eq!(CORRIDOR.route([10.5, 7.5], [8.0, 16.0], r), [8.0, 16.0]);
    // And the other way for the allies.
    assert_eq!(CORRIDOR.route([8.0, 16.0], [24.0, 16.0], 0.5), [11.0, 7.5]);
    // No path (a target inside a wall): head for the target itself.
    assert_eq!(CORRIDOR.route([8.0, 16.0], [16.0, 16.0], r), [16.0, 16.0]);
    // Terrains are checked.
    let bad = Terrain {
        walls: &[Wall {
            x0: 3.0,
            y0: 0.0,
            x1: 2.0,
            y1: 1.0,
        }],
        waypoints: &[],
    };
    assert!(matches!(bad.validate(), Err(EnvError::InvalidParam { .. })));
    let many = Terrain {
        walls: &[],
        waypoints: &[[0.0; 2]; MAX_WAYPOINTS + 1],
    };
    assert!(many.validate().is_err());
    assert!(CORRIDOR.validate().is_ok());
}

#[test]
fn slide_keeps_the_free_axis() {
    let r = 0.5;
    // Diagonal into the upper wall's west face: keep the new y, the old x.
    assert_eq!(CORRIDOR.slide([11.0, 10.0], [11.8, 10.5], r), [11.0, 10.5]);
    // Diagonal into its bottom face from inside the corridor: keep the new x.
    assert_eq!(CORRIDOR.slide([15.0, 8.0], [15.3, 8.7], r), [15.3, 8.0]);
    // Straight in: stay.
    assert_eq!(CORRIDOR.slide([11.4, 16.0], [11.6, 16.0], r), [11.4, 16.0]);
    // Free: go.
    assert_eq!(CORRIDOR.slide([11.0, 16.0], [11.2, 16.0], r), [11.2, 16.0]);
}

/// A zealot (ally) and a zergling (enemy) on the corridor map at `pos`.
fn duel(pos: [[f32; 2]; 2]) -> Smax {
    let mut w =
        Smax::with_terrain(SmaxConfig::default(), &[Zealot], &[Zergling], CORRIDOR).unwrap();
    let mut s = w.state().clone();
    s.pos = pos.to_vec();
    w.set_state(s).unwrap();
    w
}

#[test]
fn a_unit_walking_into_a_wall_stops_at_it_and_the_corridor_lets_it_through() {
    // East at y = 16 into the wall's west face (x = 12, grown by 0.5 to 11.5).
    let mut w = duel([[9.0, 16.0], [28.0, 28.0]]);
    for _ in 0..20 {
        w.step_discrete(&[1], &[STOP], |_| 0.0).unwrap();
        assert!(w.state().pos[0][0] < 11.5, "{:?}", w.state().pos[0]);
    }
    // It got as close as one tick's step (3.15/16) allows, and is alive.
    let x = w.state().pos[0][0];
    assert!(x > 11.5 - 3.15 / 16.0, "{x}");
    assert!(w.state().alive[0]);
    // Along the corridor's axis it passes: from x = 9 to beyond the east face in 10 steps
    // (1.575 per step).
    let mut w = duel([[9.0, 7.5], [28.0, 28.0]]);
    for _ in 0..10 {
        w.step_discrete(&[1], &[STOP], |_| 0.0).unwrap();
    }
    assert!(w.state().pos[0][0] > 20.5, "{:?}", w.state().pos[0]);
    // North inside the corridor: stopped by its ceiling (9 − 0.5).
    for _ in 0..5 {
        w.step_discrete(&[3], &[STOP], |_| 0.0).unwrap();
    }
    for _ in 0..5 {
        w.step_discrete(&[0], &[STOP], |_| 0.0).unwrap();
        let p = w.state().pos[0];
        assert!(p[1] < 8.5, "{p:?}");
    }
}

#[test]
fn the_push_apart_never_pushes_into_a_wall() {
    // Two zealots overlapping against the west face: the one nearer the wall would be
    // pushed to x = 11.65, inside the grown wall; it stays, the other moves away.
    let mut w = Smax::with_terrain(
        SmaxConfig::default(),
        &[Zealot, Zealot],
        &[Zergling],
        CORRIDOR,
    )
    .unwrap();
    let mut s = w.state().clone();
    s.pos = vec![[11.3, 16.0], [11.0, 16.0], [28.0, 28.0]];
    w.set_state(s).unwrap();
    w.push_apart();
    let p = &w.state().pos;
    assert_eq!(p[0], [11.3, 16.0]);
    assert!(p[1][0] < 11.0);
    assert!(!CORRIDOR.blocked(p[0], 0.5) && !CORRIDOR.blocked(p[1], 0.5));
}

fn check_positions(env: &SmacEnv, seed: u64, side: &mut [i8]) {
    let s = env.world().state();
    let t = env.world().terrain();
    for (i, (p, ty)) in s.pos.iter().zip(&s.types).enumerate() {
        let r = SMAX_UNITS.radius[ty.index()];
        assert!(
            !t.blocked(*p, r),
            "seed {seed} step {}: unit {i} at {p:?}",
            env.t()
        );
        assert!(!t.blocked(*p, 0.0));
        // Between x = 12 and 20 only the corridor's band is free (its grown edges
        // included: they are outside the walls).
        if p[0] > 12.0 - r && p[0] < 20.0 + r {
            assert!(p[1] >= 6.0 + r && p[1] <= 9.0 - r, "seed {seed}: {p:?}");
        }
        // Crossing sides (x < 12 to x > 20 or back) needs the band in between: record
        // the side and check that every change of side went through the corridor's x.
        let now = if p[0] < 12.0 {
            -1
        } else if p[0] > 20.0 {
            1
        } else {
            0
        };
        assert!(
            side[i] * now != -1,
            "seed {seed}: unit {i} jumped sides to {p:?}"
        );
        side[i] = now;
    }
}

#[test]
fn random_episodes_never_leave_a_unit_in_a_wall() {
    let mut env = SmacEnv::new("corridor").unwrap();
    let map = SmaxMap::by_name("corridor").unwrap();
    assert_eq!(map.terrain, CORRIDOR);
    let n = env.spec().n_agents;
    let (mut a, mut r) = (vec![0; n], vec![0.0; n]);
    let mut steps = 0;
    for seed in 0..200 {
        env.reset(seed);
        let mut side = vec![0i8; env.world().n_units()];
        check_positions(&env, seed, &mut side);
        let mut policy = RandomPolicy::new(seed);
        while !env.is_done() {
            policy.act(&env, &mut a);
            env.step_into(&a, &mut r).unwrap();
            check_positions(&env, seed, &mut side);
            steps += 1;
        }
    }
    assert!(steps > 5000, "{steps}");
}

fn play(env: &mut SmacEnv, seed: u64) -> (Vec<[f32; 2]>, usize, f32, bool) {
    env.reset(seed);
    let mut p = HeuristicPolicy::new(seed);
    let n = env.spec().n_agents;
    let na = env.world().n_allies();
    let (mut a, mut r, mut ret) = (vec![0; n], vec![0.0; n], 0.0);
    let mut through = false;
    while !env.is_done() {
        p.act(env, &mut a);
        env.step_into(&a, &mut r).unwrap();
        ret += r[0];
        let s = env.world().state();
        through |= s.pos[na..].iter().any(|q| q[0] < 12.0);
    }
    (env.world().state().pos.clone(), env.t(), ret, through)
}

#[test]
fn heuristic_zerglings_come_through_the_corridor_and_battles_end() {
    let mut env = SmacEnv::new("corridor").unwrap();
    let (mut through, mut ended, mut wins) = (0, 0, 0);
    let seeds = 20;
    for seed in 0..seeds {
        let (_, t, ret, thr) = play(&mut env, seed);
        through += usize::from(thr);
        ended += usize::from(t <= 100);
        wins += usize::from(ret > 1.0);
    }
    println!(
        "corridor heuristic vs heuristic: {through}/{seeds} with zerglings through, {ended} ended before the limit, {wins} won"
    );
    assert!(through >= seeds as usize / 2, "{through}");
    assert!(ended >= seeds as usize / 2, "{ended}");
    // Same seed, same episode.
    let mut other = SmacEnv::new("corridor").unwrap();
    assert_eq!(play(&mut env, 7), play(&mut other, 7));
}
