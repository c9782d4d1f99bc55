//! Reference policies for our side and a win-rate evaluator.

use agtrl_core::rng::Rng;

use crate::EnvError;

use super::scenario::Scenario;
use super::sim::{
    ACTION_NOOP, ACTION_STOP, Battle, N_BASIC_ACTIONS, OUT_OF_REACH, SHOOT_RANGE, SmacConfig,
};

/// A policy for our side: fills one SMAC action per agent (every action must be
/// available; see [`Battle::action_available`]).
pub trait SmacPolicy {
    /// Choose the joint action for the current state of `battle`.
    fn act(&mut self, battle: &Battle, actions: &mut [usize]);
}

/// The scripted reference policy: each attacker focuses fire on the weakest enemy
/// (lowest health + shield; ties: nearest, then lowest index) among those it may attack
/// that are already within its weapon's reach, else attacks the nearest it may attack,
/// else walks (N/S/E/W, along the larger axis first) towards the nearest living enemy it
/// can hit. A medivac heals the ally with the lowest health fraction below 1 among those
/// in range, else follows the nearest ally (stops within 3 map units).
#[derive(Debug, Clone, Copy, Default)]
pub struct ScriptedPolicy;

/// [`ScriptedPolicy`] plus one trick: a unit that at least two enemies are likely to
/// shoot next (each enemy's weakest target within [`SHOOT_RANGE`]) steps back, away from
/// the centroid of the living enemies. Against [`OpponentAi::Nearest`], whose units chase
/// their target, this drags attackers out of the fight — the exploit SMAC agents learn —
/// and shows how much a policy can gain over the plain heuristic (see SMAC.md).
///
/// [`OpponentAi::Nearest`]: super::OpponentAi::Nearest
#[derive(Debug, Clone, Default)]
pub struct RetreatPolicy {
    /// Scratch: expected attackers per agent.
    focused: Vec<usize>,
}

impl SmacPolicy for RetreatPolicy {
    fn act(&mut self, battle: &Battle, actions: &mut [usize]) {
        ScriptedPolicy.act(battle, actions);
        let na = battle.n_allies();
        let units = battle.units();
        self.focused.clear();
        self.focused.resize(na, 0);
        let (mut cx, mut cy, mut n) = (0.0_f32, 0.0_f32, 0.0_f32);
        for e in units[na..].iter().filter(|e| e.alive) {
            (cx, cy, n) = (cx + e.x, cy + e.y, n + 1.0);
            let target = (0..na)
                .filter(|&j| {
                    units[j].alive && e.can_hit(&units[j]) && e.dist(&units[j]) <= SHOOT_RANGE
                })
                .min_by(|&a, &b| {
                    (units[a].hp + units[a].shield).total_cmp(&(units[b].hp + units[b].shield))
                });
            if let Some(t) = target {
                self.focused[t] += 1;
            }
        }
        if n == 0.0 {
            return;
        }
        let (cx, cy) = (cx / n, cy / n);
        for (i, slot) in actions.iter_mut().enumerate().take(na) {
            let u = &units[i];
            if u.alive
                && !u.stats.heals
                && self.focused[i] >= 2
                && let Some(a) = move_towards(battle, i, 2.0 * u.x - cx, 2.0 * u.y - cy)
            {
                *slot = a;
            }
        }
    }
}

/// Uniformly random among the available actions (seeded).
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: Rng,
}

impl RandomPolicy {
    /// A random policy with its own seed.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
        }
    }
}

/// Every living agent stops (the closest thing to "no-op" a living SMAC agent has); dead
/// agents send the no-op.
#[derive(Debug, Clone, Copy, Default)]
pub struct StopPolicy;

/// The move action (2–5) that walks `agent` towards (tx, ty): along the axis with the
/// larger difference first, else the other axis; `None` if neither is available.
pub fn move_towards(battle: &Battle, agent: usize, tx: f32, ty: f32) -> Option<usize> {
    let u = &battle.units()[agent];
    let (dx, dy) = (tx - u.x, ty - u.y);
    let horiz = if dx >= 0.0 { 4 } else { 5 };
    let vert = if dy >= 0.0 { 2 } else { 3 };
    let order = if dx.abs() >= dy.abs() {
        [horiz, vert]
    } else {
        [vert, horiz]
    };
    order
        .into_iter()
        .find(|&a| battle.action_available(agent, a))
}

impl SmacPolicy for ScriptedPolicy {
    fn act(&mut self, battle: &Battle, actions: &mut [usize]) {
        let units = battle.units();
        let na = battle.n_allies();
        for (i, slot) in actions.iter_mut().enumerate().take(na) {
            let u = &units[i];
            if !u.alive {
                *slot = ACTION_NOOP;
                continue;
            }
            if u.stats.heals {
                let mut best: Option<(usize, f32)> = None;
                for (j, a) in units.iter().enumerate().take(na) {
                    let f = a.hp / a.stats.hp;
                    if f < 1.0
                        && battle.action_available(i, N_BASIC_ACTIONS + j)
                        && best.is_none_or(|(_, bf)| f < bf)
                    {
                        best = Some((j, f));
                    }
                }
                *slot = match best {
                    Some((j, _)) => N_BASIC_ACTIONS + j,
                    None => {
                        let nearest = (0..na)
                            .filter(|&j| j != i && units[j].alive && !units[j].stats.heals)
                            .map(|j| (j, u.dist(&units[j])))
                            .min_by(|a, b| a.1.total_cmp(&b.1));
                        match nearest {
                            Some((j, d)) if d > 3.0 => {
                                move_towards(battle, i, units[j].x, units[j].y)
                                    .unwrap_or(ACTION_STOP)
                            }
                            _ => ACTION_STOP,
                        }
                    }
                };
                continue;
            }
            let mut best: Option<(usize, f32, f32)> = None;
            let mut nearest: Option<(usize, f32)> = None;
            for j in 0..battle.n_enemies() {
                let e = &units[na + j];
                if !e.alive || !u.can_hit(e) {
                    continue;
                }
                let d = u.dist(e);
                if nearest.is_none_or(|(_, nd)| d < nd) {
                    nearest = Some((j, d));
                }
                if battle.action_available(i, N_BASIC_ACTIONS + j) {
                    let h = if u.in_attack_range(e) {
                        e.hp + e.shield
                    } else {
                        OUT_OF_REACH + d
                    };
                    if best.is_none_or(|(_, bh, bd)| h < bh || (h == bh && d < bd)) {
                        best = Some((j, h, d));
                    }
                }
            }
            *slot = match (best, nearest) {
                (Some((j, _, _)), _) => N_BASIC_ACTIONS + j,
                (None, Some((j, _))) => {
                    let e = &units[na + j];
                    move_towards(battle, i, e.x, e.y).unwrap_or(ACTION_STOP)
                }
                (None, None) => ACTION_STOP,
            };
        }
    }
}

impl SmacPolicy for RandomPolicy {
    fn act(&mut self, battle: &Battle, actions: &mut [usize]) {
        for (i, slot) in actions.iter_mut().enumerate() {
            let n_avail = (0..battle.n_actions())
                .filter(|&a| battle.action_available(i, a))
                .count();
            // Every agent has at least one available action (stop, or no-op when dead).
            let k = self.rng.below(n_avail as u32) as usize;
            *slot = (0..battle.n_actions())
                .filter(|&a| battle.action_available(i, a))
                .nth(k)
                .unwrap_or(ACTION_STOP);
        }
    }
}

impl SmacPolicy for StopPolicy {
    fn act(&mut self, battle: &Battle, actions: &mut [usize]) {
        for (i, slot) in actions.iter_mut().enumerate() {
            *slot = if battle.units()[i].alive {
                ACTION_STOP
            } else {
                ACTION_NOOP
            };
        }
    }
}

/// Results of [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WinStats {
    /// Episodes played.
    pub episodes: usize,
    /// Episodes won.
    pub wins: usize,
    /// Episodes that hit the episode limit.
    pub timeouts: usize,
    /// Mean (scaled) episode return.
    pub mean_return: f64,
    /// Mean episode length in steps.
    pub mean_steps: f64,
}

impl WinStats {
    /// `wins / episodes`.
    pub fn win_rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.wins as f64 / self.episodes as f64
        }
    }
}

/// Play `episodes` episodes of `scenario` with `policy`; episode k is reset with seed
/// `seed + k`. Deterministic for a given policy state and seed. Errors only for an
/// invalid custom scenario (see [`Battle::new`]) or when the policy picks an
/// unavailable action.
pub fn evaluate(
    scenario: &'static Scenario,
    config: SmacConfig,
    policy: &mut dyn SmacPolicy,
    episodes: usize,
    seed: u64,
) -> Result<WinStats, EnvError> {
    let mut battle = Battle::new(scenario, config, seed)?;
    evaluate_battle(&mut battle, policy, episodes, seed)
}

/// [`evaluate`] on a battle set up by the caller (e.g. with a curriculum handicap,
/// [`Battle::set_enemy_health`]); episode k is `battle.reset(seed + k)`.
pub fn evaluate_battle(
    battle: &mut Battle,
    policy: &mut dyn SmacPolicy,
    episodes: usize,
    seed: u64,
) -> Result<WinStats, EnvError> {
    let mut actions = vec![0; battle.n_allies()];
    let (mut wins, mut timeouts, mut ret, mut steps) = (0, 0, 0.0_f64, 0_usize);
    for k in 0..episodes {
        battle.reset(seed.wrapping_add(k as u64));
        loop {
            policy.act(battle, &mut actions);
            let s = battle.step(&actions)?;
            ret += f64::from(s.reward);
            if s.terminated || s.truncated {
                wins += usize::from(s.won);
                timeouts += usize::from(s.truncated);
                break;
            }
        }
        steps += battle.t();
    }
    let n = episodes.max(1) as f64;
    Ok(WinStats {
        episodes,
        wins,
        timeouts,
        mean_return: ret / n,
        mean_steps: steps as f64 / n,
    })
}
