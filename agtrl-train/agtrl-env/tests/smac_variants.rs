//! Stronger hand-written variants of the scripted policy on 5m_vs_6m, on the scripted
//! win-rate protocol (200 episodes, seeds 1000..1200, default focus-fire opponent): how far
//! from a win the marine map is on this simulator. Printed by
//! `cargo test --release -p agtrl-env --test smac_variants -- --ignored --nocapture`;
//! the numbers are in agtrl-train's README ("SMAC 5m_vs_6m").

use agtrl_env::smac::scripted::move_towards;
use agtrl_env::smac::{
    Battle, Command, OpponentAi, Planner, RetreatPolicy, Scenario, ScriptedPolicy, SmacConfig,
    SmacPolicy, WinStats, evaluate,
};

/// First attack action (SMAC: 0 no-op, 1 stop, 2–5 moves, 6 + j attack enemy j).
const ATTACK0: usize = 6;

/// The centroid of the living enemies.
fn enemy_centroid(b: &Battle) -> Option<(f32, f32)> {
    let (mut x, mut y, mut n) = (0.0, 0.0, 0.0);
    for e in b.units()[b.n_allies()..].iter().filter(|e| e.alive) {
        (x, y, n) = (x + e.x, y + e.y, n + 1.0);
    }
    (n > 0.0).then(|| (x / n, y / n))
}

/// The move that steps agent `i` away from (cx, cy), if one is available.
fn away(b: &Battle, i: usize, (cx, cy): (f32, f32)) -> Option<usize> {
    let u = &b.units()[i];
    move_towards(b, i, 2.0 * u.x - cx, 2.0 * u.y - cy)
}

/// Focus fire without overkill: agents whose weapon is ready first, each on the weakest
/// enemy within reach that the shots already planned this step do not kill; then the
/// scripted policy's moves. `retreat_hp > 0`: an agent below that health whose weapon is
/// cooling down steps away from the enemy.
struct NoOverkill {
    retreat_hp: f32,
}

impl SmacPolicy for NoOverkill {
    fn act(&mut self, b: &Battle, actions: &mut [usize]) {
        ScriptedPolicy.act(b, actions);
        let (u, na) = (b.units(), b.n_allies());
        let mut planned = vec![0.0f32; b.n_enemies()];
        let mut order: Vec<usize> = (0..na).filter(|&i| u[i].alive).collect();
        order.sort_by(|&a, &c| u[a].cooldown.total_cmp(&u[c].cooldown));
        for &i in &order {
            let best = (0..b.n_enemies())
                .filter(|&j| {
                    let e = &u[na + j];
                    e.alive
                        && b.action_available(i, ATTACK0 + j)
                        && u[i].in_attack_range(e)
                        && e.hp - planned[j] > 0.0
                })
                .min_by(|&j, &k| {
                    (u[na + j].hp - planned[j]).total_cmp(&(u[na + k].hp - planned[k]))
                });
            if let Some(j) = best {
                actions[i] = ATTACK0 + j;
                if u[i].cooldown < 0.5 {
                    planned[j] += u[i].stats.damage;
                }
            }
        }
        if self.retreat_hp > 0.0
            && let Some(c) = enemy_centroid(b)
        {
            for i in order {
                if u[i].hp < self.retreat_hp
                    && u[i].cooldown > 0.1
                    && let Some(a) = away(b, i, c)
                {
                    actions[i] = a;
                }
            }
        }
    }
}

/// Stutter-step: [`NoOverkill`], but an agent whose weapon needs more than `ready`
/// seconds steps away from the enemy.
struct Kite {
    ready: f32,
}

impl SmacPolicy for Kite {
    fn act(&mut self, b: &Battle, actions: &mut [usize]) {
        NoOverkill { retreat_hp: 0.0 }.act(b, actions);
        let Some(c) = enemy_centroid(b) else { return };
        for (i, slot) in actions.iter_mut().enumerate() {
            let u = &b.units()[i];
            if u.alive
                && u.cooldown > self.ready
                && let Some(a) = away(b, i, c)
            {
                *slot = a;
            }
        }
    }
}

/// Hold the ground: [`NoOverkill`], but an agent with no enemy within reach stops
/// instead of walking in (the enemy has to come to us).
struct Hold;

impl SmacPolicy for Hold {
    fn act(&mut self, b: &Battle, actions: &mut [usize]) {
        NoOverkill { retreat_hp: 0.0 }.act(b, actions);
        let (u, na) = (b.units(), b.n_allies());
        for (i, slot) in actions.iter_mut().enumerate() {
            let in_reach = u[na..].iter().any(|e| e.alive && u[i].in_attack_range(e));
            if u[i].alive && !in_reach {
                *slot = 1;
            }
        }
    }
}

/// One row of the printed tables: name, win rate (wins/episodes), return, mean steps.
fn table_row(name: &str, s: &WinStats) -> String {
    format!(
        "| {name} | {:.3} ({}/{}) | {:.2} | {:.1} |",
        s.win_rate(),
        s.wins,
        s.episodes,
        s.mean_return,
        s.mean_steps
    )
}

fn run(policy: &mut dyn SmacPolicy) -> WinStats {
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    evaluate(sc, SmacConfig::default(), policy, 200, 1000).unwrap()
}

#[test]
fn no_overkill_focus_fire_deals_more_damage_than_the_scripted_policy() {
    // 40 of the protocol's episodes: enough to separate the two (measured on 200: 6.98 vs
    // 6.72), and every action the variants pick is available (evaluate errors otherwise).
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    let s = evaluate(sc, SmacConfig::default(), &mut ScriptedPolicy, 40, 1000).unwrap();
    let v = evaluate(
        sc,
        SmacConfig::default(),
        &mut NoOverkill { retreat_hp: 0.0 },
        40,
        1000,
    )
    .unwrap();
    assert!(
        v.mean_return > s.mean_return,
        "no-overkill {} vs scripted {}",
        v.mean_return,
        s.mean_return
    );
    for p in [
        &mut NoOverkill { retreat_hp: 20.0 } as &mut dyn SmacPolicy,
        &mut Kite { ready: 0.3 },
        &mut Hold,
    ] {
        let r = evaluate(sc, SmacConfig::default(), p, 10, 1000).unwrap();
        assert_eq!(r.episodes, 10);
    }
}

#[test]
#[ignore = "prints the variants' table (README, SMAC 5m_vs_6m)"]
fn variant_table() {
    println!("5m_vs_6m, opponent FocusFire, 200 episodes, seeds 1000..1200");
    println!("| policy | win rate | return | mean steps |");
    println!("|---|---|---|---|");
    let mut rows: Vec<(String, Box<dyn SmacPolicy>)> = vec![
        ("scripted focus fire".into(), Box::new(ScriptedPolicy)),
        ("retreat".into(), Box::new(RetreatPolicy::default())),
        (
            "no-overkill focus fire".into(),
            Box::new(NoOverkill { retreat_hp: 0.0 }),
        ),
    ];
    for hp in [10.0, 20.0, 30.0] {
        rows.push((
            format!("no-overkill, retreat below {hp} hp"),
            Box::new(NoOverkill { retreat_hp: hp }),
        ));
    }
    for ready in [0.1, 0.3, 0.5] {
        rows.push((
            format!("stutter-step (fire if ready within {ready} s)"),
            Box::new(Kite { ready }),
        ));
    }
    rows.push(("hold the ground".into(), Box::new(Hold)));
    for (name, mut p) in rows {
        let s = run(p.as_mut());
        println!("{}", table_row(&name, &s));
    }
}

/// Prints the planner's row per candidate count on the protocol's 200 battles.
fn planner_table(blind: bool, name: &str) {
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    for k in [64, 256, 1024] {
        let mut p = Planner::new(k, blind, 7);
        let s = evaluate(sc, SmacConfig::default(), &mut p, 200, 1000).unwrap();
        println!(
            "{}",
            table_row(&format!("{name}, {k} candidates per step"), &s)
        );
    }
}

#[test]
#[ignore = "slow (about 5 minutes in release): the oracle planner's win rate (README, SMAC 5m_vs_6m)"]
fn oracle_planner_table() {
    planner_table(false, "oracle planner");
}

/// Against the chasing [`OpponentAi::Nearest`]: the scripted policy, except that an agent
/// that a living enemy targets (read from the opponent's command: privileged information no
/// agent has) and that is closer than `flee` steps to the side that keeps it farthest from
/// those enemies (a move along a wall scores lower): SMAC's "drag them out" trick.
struct Drag {
    flee: f32,
}

impl SmacPolicy for Drag {
    fn act(&mut self, b: &Battle, actions: &mut [usize]) {
        ScriptedPolicy.act(b, actions);
        let (u, na) = (b.units(), b.n_allies());
        for (i, slot) in actions.iter_mut().enumerate() {
            let hunters: Vec<usize> = (na..u.len())
                .filter(|&t| {
                    u[t].alive && u[t].cmd == Command::Attack(i) && u[t].dist(&u[i]) < self.flee
                })
                .collect();
            if !u[i].alive || hunters.is_empty() {
                continue;
            }
            let step = u[i].stats.speed * 0.5;
            let score = |a: usize| {
                let (dx, dy) = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)][a - 2];
                let (x, y) = (u[i].x + dx * step, u[i].y + dy * step);
                let near = hunters
                    .iter()
                    .map(|&t| ((x - u[t].x).powi(2) + (y - u[t].y).powi(2)).sqrt())
                    .fold(f32::INFINITY, f32::min);
                near + 0.3 * x.min(32.0 - x).min(y).min(32.0 - y).min(4.0)
            };
            if let Some(a) = (2..6)
                .filter(|&a| b.action_available(i, a))
                .max_by(|&a, &c| score(a).total_cmp(&score(c)))
            {
                *slot = a;
            }
        }
    }
}

fn nearest() -> SmacConfig {
    SmacConfig {
        opponent: OpponentAi::Nearest,
        ..SmacConfig::default()
    }
}

#[test]
fn dragging_wins_a_few_battles_against_the_chasing_opponent() {
    // Measured on these 400 battles: drag 10 wins, scripted 0 (deterministic).
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    let s = evaluate(sc, nearest(), &mut ScriptedPolicy, 400, 1000).unwrap();
    let d = evaluate(sc, nearest(), &mut Drag { flee: 7.0 }, 400, 1000).unwrap();
    assert_eq!(s.wins, 0, "{s:?}");
    assert!(d.wins >= 5, "{d:?}");
}

#[test]
#[ignore = "prints the chasing opponent's variants table (README, SMAC 5m_vs_6m)"]
fn nearest_variant_table() {
    let sc = Scenario::by_name("5m_vs_6m").unwrap();
    println!("5m_vs_6m, opponent Nearest, 200 episodes, seeds 1000..1200");
    println!("| policy | win rate | return | mean steps |");
    println!("|---|---|---|---|");
    let mut rows: Vec<(String, Box<dyn SmacPolicy>)> = vec![
        ("scripted focus fire".into(), Box::new(ScriptedPolicy)),
        ("retreat".into(), Box::new(RetreatPolicy::default())),
    ];
    for flee in [6.0, 7.0, 8.0] {
        rows.push((
            format!("drag (flee when targeted within {flee})"),
            Box::new(Drag { flee }),
        ));
    }
    for (name, mut p) in rows {
        let s = evaluate(sc, nearest(), p.as_mut(), 200, 1000).unwrap();
        println!("{}", table_row(&name, &s));
    }
}

#[test]
#[ignore = "slow (about 1.5 minutes in release): the oracle planner without knowledge of the future jitter (README, SMAC 5m_vs_6m)"]
fn blind_oracle_planner_table() {
    planner_table(true, "blind planner (play-outs reseeded)");
}

#[test]
fn reseed_keeps_the_units_and_changes_only_the_future_draws() {
    let mut a = Battle::by_name("5m_vs_6m", SmacConfig::default(), 1000).unwrap();
    let (mut actions, mut other) = (vec![0; a.n_allies()], vec![0; a.n_allies()]);
    let mut b = a.clone();
    b.reseed(99);
    assert_eq!(a.units(), b.units(), "reseeding moves nothing");
    let mut c = a.clone();
    let mut diverged = false;
    while !a.is_done() {
        ScriptedPolicy.act(&a, &mut actions);
        a.step(&actions).unwrap();
        c.step(&actions).unwrap();
        assert_eq!(
            a.units(),
            c.units(),
            "a plain clone replays the same battle"
        );
        if !b.is_done() {
            ScriptedPolicy.act(&b, &mut other);
            b.step(&other).unwrap();
            diverged |= a.units() != b.units();
        }
    }
    assert!(diverged, "other jitter draws give another battle");
}
