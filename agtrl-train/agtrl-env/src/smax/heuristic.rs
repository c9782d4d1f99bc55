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
//!
//! agtrl's extensions, none of which acts on a JaxMARL map:
//! * a ground-only unit does not count a flying enemy (the medivac) as shootable;
//! * a **healer** (the medivac) heals the visible teammate in heal range with the
//!   lowest health fraction below 1 (ties: the first slot; a margin of 1e-3 under the
//!   range keeps the choice inside the exact mask despite the observation's rounding);
//!   otherwise it flies towards the closest injured visible teammate, else the closest
//!   visible teammate (stopping within 2 of it), else its default target; it never
//!   calls the random pick;
//! * on a map with walls a ground unit heads for [`Terrain::route`]'s next point instead
//!   of its target, and when its preferred direction would put it into a wall on the
//!   next tick it takes the best of the other directions that does not.

use super::terrain::Terrain;
use super::{N_MOVE_ACTIONS, Smax, SmaxConfig, UnitType, move_vector};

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
    team: usize,
    team_size: usize,
    other_size: usize,
    shoot: bool,
    /// The world's observation layout ([`Smax::type_bits`] and the block widths).
    type_bits: usize,
    unit_features: usize,
    own_features: usize,
    terrain: Terrain,
}

/// The type whose one-hot `bits` holds (the first set bit; marine when none is).
fn type_of(bits: &[f32]) -> UnitType {
    bits.iter()
        .position(|&b| b != 0.0)
        .and_then(UnitType::from_index)
        .unwrap_or(UnitType::Marine)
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
        let team = usize::from(team != 0);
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
            team,
            team_size,
            other_size,
            shoot,
            type_bits: world.type_bits(),
            unit_features: world.unit_features(),
            own_features: world.own_features(),
            terrain: *world.terrain(),
        })
    }

    /// Decide for unit `unit` of the team (its index within the team: ally `i` is `i`,
    /// enemy `n_allies + e` is `e`) from its observation `obs` and update `state`.
    /// `pick(visible, count)` chooses one of the `count ≥ 1` visible slots (bits of
    /// `visible`); it is called whenever a slot is visible (never for a healer). The
    /// index only matters to a healer, whose heal actions name teammates.
    pub fn act(
        &self,
        unit: usize,
        obs: &[f32],
        state: &mut HeuristicState,
        pick: impl FnOnce(u64, u32) -> usize,
    ) -> Decision {
        let cfg = &self.config;
        let uf = self.unit_features;
        let own_at = obs.len() - self.own_features;
        let me = type_of(&obs[own_at + 4..]);
        let unit_type = me.index();
        let is_initial = *state == HeuristicState::default();
        let first = (self.team_size - 1) * uf;
        let own = [
            obs[own_at + 1] * cfg.map_width,
            obs[own_at + 2] * cfg.map_height,
        ];
        if is_initial {
            let c = [cfg.map_width / 2.0, cfg.map_height / 2.0];
            state.default_target = [-(own[0] - c[0]) + c[0], -(own[1] - c[1]) + c[1]];
        }
        if cfg.units.is_healer(me) {
            return self.heal(unit, obs, own, me, state);
        }
        let sight = cfg.units.sight_range[unit_type];
        let range = cfg.units.attack_range[unit_type];
        let far = (cfg.map_width * cfg.map_width + cfg.map_height * cfg.map_height).sqrt();
        let rel = |k: usize| {
            let b = &obs[first + k * uf..];
            [b[1] * sight, b[2] * sight]
        };
        let tb = self.type_bits;
        let hits = |k: usize| {
            let b = &obs[first + k * uf..];
            cfg.units.can_hit(me, type_of(&b[7..7 + tb]))
        };
        let (mut visible, mut shootable) = (0u64, 0u64);
        let (mut best, mut best_d) = (0usize, f32::INFINITY);
        for k in 0..self.other_size {
            let r = rel(k);
            let d = (r[0] * r[0] + r[1] * r[1]).sqrt();
            let vis = obs[first + k * uf] > 0.0;
            let can = vis && d < range && hits(k);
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
        let target = match move_choice {
            Some(k) => {
                let r = rel(k);
                [r[0] + own[0], r[1] + own[1]]
            }
            None => state.default_target,
        };
        let mv = self.towards(own, target, me);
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

impl Heuristic {
    /// The move (0..4) from `own` towards `target` for a unit of type `me`: SMAX's
    /// largest-similarity direction, with the terrain rules of the module docs.
    fn towards(&self, own: [f32; 2], target: [f32; 2], me: UnitType) -> usize {
        let u = &self.config.units;
        let ground = !self.terrain.is_empty() && !u.air[me.index()];
        let r = u.radius[me.index()];
        let goal = if ground {
            self.terrain.route(own, target, r)
        } else {
            target
        };
        let v = [goal[0] - own[0], goal[1] - own[1]];
        let sims = [v[1], v[0], -v[1], -v[0]];
        let mut mv = 0;
        for (a, &s) in sims.iter().enumerate().skip(1) {
            if s > sims[mv] {
                mv = a;
            }
        }
        if !ground {
            return mv;
        }
        let step = u.velocity[me.index()] * self.config.time_per_step;
        let free = |a: usize| {
            let m = move_vector(a, self.team_size);
            !self
                .terrain
                .blocked([own[0] + m[0] * step, own[1] + m[1] * step], r)
        };
        if free(mv) {
            return mv;
        }
        let mut alt: Option<usize> = None;
        for a in 0..4 {
            if a != mv && free(a) && alt.is_none_or(|b| sims[a] > sims[b]) {
                alt = Some(a);
            }
        }
        alt.unwrap_or(mv)
    }

    /// A healer's decision (module docs). `unit` is its index within its team.
    fn heal(
        &self,
        unit: usize,
        obs: &[f32],
        own: [f32; 2],
        me: UnitType,
        state: &mut HeuristicState,
    ) -> Decision {
        let u = &self.config.units;
        let (uf, tb) = (self.unit_features, self.type_bits);
        let sight = u.sight_range[me.index()];
        let range = u.attack_range[me.index()] - 1e-3;
        // The healer's place in the order its heal actions count its team (allies in
        // order, enemies in reverse); its observation lists the team in that order
        // without it.
        let place = if self.team == 0 {
            unit
        } else {
            self.team_size - 1 - unit
        };
        let mut heal: Option<(usize, f32)> = None;
        let mut injured: Option<(usize, f32)> = None;
        let mut closest: Option<(usize, f32)> = None;
        let closer = |best: Option<(usize, f32)>, k: usize, key: f32| match best {
            Some((_, b)) if b <= key => best,
            _ => Some((k, key)),
        };
        for k in 0..self.team_size - 1 {
            let b = &obs[k * uf..(k + 1) * uf];
            let health = b[0];
            if health <= 0.0 || u.air[type_of(&b[7..7 + tb]).index()] {
                continue;
            }
            let r = [b[1] * sight, b[2] * sight];
            let d = (r[0] * r[0] + r[1] * r[1]).sqrt();
            if health < 1.0 {
                if d < range {
                    heal = closer(heal, k, health);
                }
                injured = closer(injured, k, d);
            }
            closest = closer(closest, k, d);
        }
        state.last_attacked = -1;
        let rel = |k: usize| {
            let b = &obs[k * uf..];
            [own[0] + b[1] * sight, own[1] + b[2] * sight]
        };
        let action = match (heal, injured, closest) {
            (Some((k, _)), _, _) => N_MOVE_ACTIONS + if k < place { k } else { k + 1 },
            (None, Some((k, _)), _) => self.towards(own, rel(k), me),
            (None, None, Some((_, d))) if d < 2.0 => super::STOP,
            (None, None, Some((k, _))) => self.towards(own, rel(k), me),
            (None, None, None) => self.towards(own, state.default_target, me),
        };
        Decision {
            action,
            move_choice: None,
            visible: 0,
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
