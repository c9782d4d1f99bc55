//! SMAX's heuristic unit AI (JaxMARL `create_heuristic_policy(env, team, shoot=True,
//! attack_mode="closest")`), the built-in enemy of `HeuristicEnemySMAX`.
//!
//! It reads only the unit's own observation ([`Smax::obs_into`]) and a small state:
//! * attack the closest enemy in range, and stick to it while it stays in range;
//! * otherwise walk towards a visible enemy picked at random, or, seeing none, towards
//!   the unit's first position mirrored through the map centre.
//!
//! The random pick is the caller's ([`Heuristic::act`] takes it as a closure): JaxMARL
//! draws it with `jax.random.choice` even when the unit then shoots; in play agtrl draws
//! it uniformly from its own RNG, in a replay it comes from the trace.

use super::{N_MOVE_ACTIONS, OWN_FEATURES, Smax, SmaxConfig, UNIT_FEATURES};

/// Most units the other team may have (the visibility mask is a `u64`).
pub const MAX_OTHER_TEAM: usize = 64;

/// One unit's heuristic state (`HeuristicPolicyState`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HeuristicState {
    /// Where the unit walks when it sees no enemy (set on its first decision).
    pub default_target: [f32; 2],
    /// The other-team slot it attacked last and still has in range, or −1.
    pub last_attacked: i32,
}

impl Default for HeuristicState {
    /// `((0, 0), −1)`, SMAX's `get_heuristic_policy_initial_state`.
    fn default() -> Self {
        Self {
            default_target: [0.0, 0.0],
            last_attacked: -1,
        }
    }
}

/// The heuristic for one team of a [`Smax`] world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Heuristic {
    config: SmaxConfig,
    team_size: usize,
    other_size: usize,
    shoot: bool,
}

/// One decision of [`Heuristic::act`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Decision {
    /// The discrete action (0..4 move, 5 + k attack slot k).
    pub action: usize,
    /// The visible slot the random pick chose (`None`: nothing visible).
    pub move_choice: Option<usize>,
    /// Bit k set: other-team slot k is visible.
    pub visible: u64,
}

impl Heuristic {
    /// The heuristic of `team` (0 allies, 1 enemies) in `world`; `shoot = false` makes it
    /// only walk. Teams larger than [`MAX_OTHER_TEAM`] are refused.
    pub fn new(world: &Smax, team: usize, shoot: bool) -> Result<Self, crate::EnvError> {
        let (team_size, other_size) = if team == 0 {
            (world.n_allies(), world.n_enemies())
        } else {
            (world.n_enemies(), world.n_allies())
        };
        if other_size > MAX_OTHER_TEAM {
            return Err(crate::EnvError::InvalidParam {
                name: "heuristic",
                reason: format!("{other_size} opponents, at most {MAX_OTHER_TEAM}"),
            });
        }
        Ok(Self {
            config: *world.config(),
            team_size,
            other_size,
            shoot,
        })
    }

    /// Decide from the unit's observation `obs` and update `state`. `pick(visible,
    /// count)` chooses one of the `count ≥ 1` visible slots (bits of `visible`); it is
    /// called whenever a slot is visible.
    pub fn act(
        &self,
        obs: &[f32],
        state: &mut HeuristicState,
        pick: impl FnOnce(u64, u32) -> usize,
    ) -> Decision {
        let cfg = &self.config;
        let n_types = super::N_UNIT_TYPES;
        let bits = &obs[obs.len() - n_types..];
        let unit_type = bits.iter().position(|&b| b != 0.0).unwrap_or(0);
        let is_initial = *state == HeuristicState::default();
        let first = (self.team_size - 1) * UNIT_FEATURES;
        let own_at = obs.len() - OWN_FEATURES;
        let own = [
            obs[own_at + 1] * cfg.map_width,
            obs[own_at + 2] * cfg.map_height,
        ];
        let sight = cfg.units.sight_range[unit_type];
        let range = cfg.units.attack_range[unit_type];
        let far = (cfg.map_width * cfg.map_width + cfg.map_height * cfg.map_height).sqrt();
        let rel = |k: usize| {
            let b = &obs[first + k * UNIT_FEATURES..];
            [b[1] * sight, b[2] * sight]
        };
        let (mut visible, mut shootable) = (0u64, 0u64);
        let (mut best, mut best_d) = (0usize, f32::INFINITY);
        for k in 0..self.other_size {
            let r = rel(k);
            let d = (r[0] * r[0] + r[1] * r[1]).sqrt();
            let vis = obs[first + k * UNIT_FEATURES] > 0.0;
            let can = vis && d < range;
            visible |= u64::from(vis) << k;
            shootable |= u64::from(can) << k;
            let key = if can { d } else { far };
            if key < best_d {
                best = k;
                best_d = key;
            }
        }
        let is_shootable = |k: i32| k >= 0 && shootable >> k & 1 == 1;
        let target_slot = if state.last_attacked != -1 && is_shootable(state.last_attacked) {
            state.last_attacked as usize
        } else {
            best
        };
        state.last_attacked = if is_shootable(target_slot as i32) {
            target_slot as i32
        } else {
            -1
        };
        let move_choice = (visible != 0).then(|| pick(visible, visible.count_ones()));
        if is_initial {
            let c = [cfg.map_width / 2.0, cfg.map_height / 2.0];
            state.default_target = [-(own[0] - c[0]) + c[0], -(own[1] - c[1]) + c[1]];
        }
        let target = match move_choice {
            Some(k) => {
                let r = rel(k);
                [r[0] + own[0], r[1] + own[1]]
            }
            None => state.default_target,
        };
        let v = [target[0] - own[0], target[1] - own[1]];
        let sims = [v[1], v[0], -v[1], -v[0]];
        let mut mv = 0;
        for (a, &s) in sims.iter().enumerate().skip(1) {
            if s > sims[mv] {
                mv = a;
            }
        }
        let action = if shootable != 0 && self.shoot {
            N_MOVE_ACTIONS + target_slot
        } else {
            mv
        };
        Decision {
            action,
            move_choice,
            visible,
        }
    }
}

/// The `r`-th set bit of `mask` (r < popcount), for picking a visible slot uniformly.
pub fn nth_set_bit(mask: u64, r: u32) -> usize {
    let mut m = mask;
    for _ in 0..r {
        m &= m - 1;
    }
    m.trailing_zeros() as usize
}
