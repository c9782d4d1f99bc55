//! SMAX, JaxMARL's StarCraft-like 2D combat simulator, re-implemented in f32 to the bit.
//!
//! This module is a port of jaxmarl 0.2.0's `SMAX` (`jaxmarl/environments/smax/smax_env.py`)
//! with discrete actions and the `unit_list` observation, and of its heuristic AI
//! ([`heuristic`], the enemy of `HeuristicEnemySMAX`). It follows the float32 roundings
//! of XLA's CPU backend where they differ from the formulas (the movement table, the
//! reciprocal multiplications, the fused multiply-adds in the push-apart; see
//! [`move_vector`] and [`Smax::push_apart`]), so replays of recorded JaxMARL traces agree
//! bit for bit ([`crate::trace`]).
//!
//! One environment step ([`Smax::step`]) runs `ticks_per_step` (8) world ticks; each tick
//! moves and clamps, resolves shots (with a weapon-cooldown jitter drawn by the caller),
//! kills units on the walls, updates the alive flags and pushes overlapping units apart.
//!
//! ```
//! use agtrl_env::smax::{maps::SmaxMap, Smax, SmaxConfig, STOP};
//! let map = SmaxMap::by_name("3m")?;
//! let mut world = Smax::new(SmaxConfig::default(), &map.allies(), &map.enemies())?;
//! let mut rng = agtrl_core::rng::Rng::new(7);
//! world.reset(&map, &mut rng);
//! let (na, ne) = (world.n_allies(), world.n_enemies());
//! let r = world.step_discrete(&vec![STOP; na], &vec![STOP; ne], |_| 0.0)?;
//! assert_eq!(r.reward, 0.0); // nobody fired
//! assert_eq!(world.state().step, 1);
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```

pub mod heuristic;
pub mod maps;
pub mod terrain;
pub mod units;

use agtrl_core::rng::Rng;

pub use terrain::{Terrain, Wall};
pub use units::{MAX_UNIT_TYPES, N_UNIT_TYPES, SMAX_UNITS, UnitTable, UnitType};

use crate::EnvError;

/// Movement actions: 0 north (+y), 1 east (+x), 2 south, 3 west, 4 stop.
pub const N_MOVE_ACTIONS: usize = 5;
/// The stop action (also what a dead unit may do).
pub const STOP: usize = 4;
/// Values per other-unit block of an observation (`unit_features`) on a map without a
/// medivac: 7 + 6 type bits ([`Smax::unit_features`] gives a world's width).
pub const UNIT_FEATURES: usize = 13;
/// Values of the own block of an observation (`own_features`) on a map without a
/// medivac: 4 + 6 type bits ([`Smax::own_features`]).
pub const OWN_FEATURES: usize = 10;
/// Values per unit in the world state, before the team and type lists, on a map
/// without a medivac: 4 + 6 type bits ([`Smax::state_features`]).
pub const STATE_FEATURES: usize = 10;

/// Up to this many units, XLA's CPU code computes the push-apart distance as
/// `sqrt(fma(dx, dx, dy·dy))` (pinned by traces with 6 to 21 units, bit for bit); with
/// more as `sqrt(dx·dx + dy·dy)`. With 50 and 57 units (25m, 27m_vs_30m) XLA also sums
/// the push in an order this port does not reproduce: positions there agree to about
/// 1e-5 per step, not to the bit.
pub const FMA_DISTANCE_MAX_UNITS: usize = 24;
/// Teams of at least this many units get the exact-zero movement table (XLA does not
/// fuse the rotation into an FMA there); see [`move_vector`].
pub const PLAIN_MOVE_MIN_TEAM: usize = 8;

/// SMAX's constructor settings that the rules read.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmaxConfig {
    /// Map width (x from 0 to this).
    pub map_width: f32,
    /// Map height.
    pub map_height: f32,
    /// Seconds per world tick (1/16).
    pub time_per_step: f32,
    /// World ticks per environment step (8).
    pub ticks_per_step: usize,
    /// Step limit: the episode ends on the step after `step ≥ max_steps` is read, i.e.
    /// on step `max_steps + 1` (SMAX reads the counter before incrementing it).
    pub max_steps: u32,
    /// Units touching the map edge die.
    pub walls_cause_death: bool,
    /// Reward bonus for killing every enemy while one ally lives.
    pub won_battle_bonus: f32,
    /// Observations show other-team units' last actions.
    pub see_enemy_actions: bool,
    /// Unit stats.
    pub units: UnitTable,
}

impl Default for SmaxConfig {
    /// jaxmarl 0.2.0's defaults.
    fn default() -> Self {
        Self {
            map_width: 32.0,
            map_height: 32.0,
            time_per_step: 1.0 / 16.0,
            ticks_per_step: 8,
            max_steps: 100,
            walls_cause_death: true,
            won_battle_bonus: 1.0,
            see_enemy_actions: true,
            units: SMAX_UNITS,
        }
    }
}

/// The game state (SMAX's `State`). Units `0..n_allies` are allies, the rest enemies.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// Positions.
    pub pos: Vec<[f32; 2]>,
    /// Health (0 when dead).
    pub health: Vec<f32>,
    /// Alive flags (`health > 0` after the last tick).
    pub alive: Vec<bool>,
    /// Unit types.
    pub types: Vec<UnitType>,
    /// Weapon cooldowns in seconds; go negative while the unit does not fire.
    pub cooldown: Vec<f32>,
    /// The decoded movement vector of the last tick.
    pub prev_move: Vec<[f32; 2]>,
    /// The decoded attack action of the last tick (0, or the discrete action ≥ 5).
    pub prev_attack: Vec<usize>,
    /// Environment steps taken.
    pub step: u32,
}

/// One successful shot, as handed to the cooldown-jitter source.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shot {
    /// World tick within the step (0..ticks_per_step).
    pub tick: usize,
    /// The shooter.
    pub unit: usize,
    /// The unit hit.
    pub target: usize,
}

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    /// Every enemy dead, an ally alive.
    Win,
    /// Every ally dead, an enemy alive.
    Loss,
    /// Both teams died on the same step (no bonus).
    Draw,
    /// The step limit ended the episode.
    TimeLimit,
}

impl Outcome {
    /// The trace format's spelling (`win`, `loss`, `draw`, `time_limit`).
    pub const fn name(self) -> &'static str {
        match self {
            Outcome::Win => "win",
            Outcome::Loss => "loss",
            Outcome::Draw => "draw",
            Outcome::TimeLimit => "time_limit",
        }
    }
}

/// What [`Smax::step`] returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepResult {
    /// The allies' (shared) reward.
    pub reward: f32,
    /// The episode is over.
    pub done: bool,
    /// How it ended, when `done`.
    pub outcome: Option<Outcome>,
}

/// The decoded movement vector of a discrete action for a team of `team_size` units.
///
/// SMAX computes `rotation @ [(−1)^(a//2)·c, (−1)^(a//2+a%2)·c]` with c = f32(1/√2).
/// On XLA's CPU backend teams smaller than [`PLAIN_MOVE_MIN_TEAM`] get the product fused
/// into an FMA, which leaves the rounding error of c·c (±1.26880515e-08) in the
/// component that should be 0; larger teams get an exact 0. The length is
/// 0.99999994 (2·f32(c·c)) either way. Stop and attack actions give (0, 0).
pub fn move_vector(action: usize, team_size: usize) -> [f32; 2] {
    const ONE: f32 = f32::from_bits(0x3f7f_ffff); // 0.99999994
    const E: f32 = f32::from_bits(0x3259_faa4); // 1.26880515e-08
    let fused = team_size < PLAIN_MOVE_MIN_TEAM;
    let e = if fused { E } else { 0.0 };
    match action {
        0 => [-e, ONE],
        1 => [ONE, -e],
        2 => [e, -ONE],
        3 => [-ONE, e],
        _ => [0.0, 0.0],
    }
}

/// `|(dx, dy)|` in plain f32 (rounded products, one rounded sum), as XLA computes the
/// range and sight checks.
#[inline]
fn norm(dx: f32, dy: f32) -> f32 {
    (dx * dx + dy * dy).sqrt()
}

/// The simulator: configuration, state and the scratch buffers a step reuses.
#[derive(Debug, Clone)]
pub struct Smax {
    config: SmaxConfig,
    n_allies: usize,
    n_enemies: usize,
    /// Walls and waypoints (none on SMAX's maps).
    terrain: Terrain,
    /// One-hot type bits per unit in observations and state: 6, or 7 with a medivac.
    type_bits: usize,
    /// Target actions per unit of each team (allies, enemies): the other team's size, or
    /// the larger of both teams when the team has a healer.
    n_targets: [usize; 2],
    /// Some unit heals.
    healers: bool,
    state: State,
    /// Per-unit positions after the move / the push-apart (scratch).
    next_pos: Vec<[f32; 2]>,
    /// Per-unit damage received in a tick (scratch).
    damage: Vec<f32>,
    /// Health at the start of the step, for the reward.
    health_before: Vec<f32>,
    /// Decoded actions of the step (scratch for [`Smax::step_discrete`]).
    movement: Vec<[f32; 2]>,
    attack: Vec<usize>,
    /// The push-apart's per-unit x (NaN when dead or flying), y and radius, the units
    /// in order of x and their x (+inf when dead or flying), and the bitset of the
    /// units pushing the one being pushed (scratch).
    px: Vec<f32>,
    py: Vec<f32>,
    rad: Vec<f32>,
    order: Vec<usize>,
    order_x: Vec<f32>,
    near: Vec<u64>,
}

impl Smax {
    /// A world with these teams (`allies` then `enemies`, in unit order) and no terrain,
    /// every unit at the origin with full health; call [`Smax::reset`] or
    /// [`Smax::set_state`] next. Empty teams are [`EnvError::InvalidParam`].
    pub fn new(
        config: SmaxConfig,
        allies: &[UnitType],
        enemies: &[UnitType],
    ) -> Result<Self, EnvError> {
        Self::with_terrain(config, allies, enemies, Terrain::NONE)
    }

    /// [`Smax::new`] with walls ([`terrain`]); an invalid terrain is
    /// [`EnvError::InvalidParam`].
    pub fn with_terrain(
        config: SmaxConfig,
        allies: &[UnitType],
        enemies: &[UnitType],
        terrain: Terrain,
    ) -> Result<Self, EnvError> {
        terrain.validate()?;
        if allies.is_empty() || enemies.is_empty() {
            return Err(EnvError::InvalidParam {
                name: "teams",
                reason: format!(
                    "both teams need a unit ({} allies, {} enemies)",
                    allies.len(),
                    enemies.len()
                ),
            });
        }
        if !(config.time_per_step > 0.0 && config.map_width > 0.0 && config.map_height > 0.0)
            || config.ticks_per_step == 0
        {
            return Err(EnvError::InvalidParam {
                name: "config",
                reason: format!("time, map size and ticks must be positive: {config:?}"),
            });
        }
        let n = allies.len() + enemies.len();
        let types: Vec<UnitType> = allies.iter().chain(enemies).copied().collect();
        let type_bits = if types.iter().any(|t| t.index() >= N_UNIT_TYPES) {
            MAX_UNIT_TYPES
        } else {
            N_UNIT_TYPES
        };
        let heals = |team: &[UnitType]| team.iter().any(|&t| config.units.is_healer(t));
        let n_targets = [
            if heals(allies) {
                enemies.len().max(allies.len())
            } else {
                enemies.len()
            },
            if heals(enemies) {
                allies.len().max(enemies.len())
            } else {
                allies.len()
            },
        ];
        let health = types
            .iter()
            .map(|t| config.units.health[t.index()])
            .collect();
        let state = State {
            pos: vec![[0.0; 2]; n],
            health,
            alive: vec![true; n],
            types,
            cooldown: vec![0.0; n],
            prev_move: vec![[0.0; 2]; n],
            prev_attack: vec![0; n],
            step: 0,
        };
        Ok(Self {
            config,
            n_allies: allies.len(),
            n_enemies: enemies.len(),
            terrain,
            type_bits,
            n_targets,
            healers: heals(allies) || heals(enemies),
            state,
            next_pos: vec![[0.0; 2]; n],
            damage: vec![0.0; n],
            health_before: vec![0.0; n],
            movement: vec![[0.0; 2]; n],
            attack: vec![0; n],
            px: vec![0.0; n],
            py: vec![0.0; n],
            rad: vec![0.0; n],
            order: (0..n).collect(),
            order_x: vec![0.0; n],
            near: vec![0; n.div_ceil(64)],
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SmaxConfig {
        &self.config
    }
    /// Number of allies (the controlled team, units `0..n_allies`).
    pub fn n_allies(&self) -> usize {
        self.n_allies
    }
    /// Number of enemies (units `n_allies..`).
    pub fn n_enemies(&self) -> usize {
        self.n_enemies
    }
    /// Number of units.
    pub fn n_units(&self) -> usize {
        self.n_allies + self.n_enemies
    }
    /// The current state.
    pub fn state(&self) -> &State {
        &self.state
    }
    /// The walls ([`Terrain::NONE`] on SMAX's maps).
    pub fn terrain(&self) -> &Terrain {
        &self.terrain
    }
    /// One-hot type bits in observations and the world state: [`N_UNIT_TYPES`] (6), or
    /// [`MAX_UNIT_TYPES`] (7) when a unit is a medivac.
    pub fn type_bits(&self) -> usize {
        self.type_bits
    }
    /// Values per other-unit block of an observation: 7 + [`Smax::type_bits`].
    pub fn unit_features(&self) -> usize {
        UNIT_FEATURES - N_UNIT_TYPES + self.type_bits
    }
    /// Values of the own block of an observation: 4 + [`Smax::type_bits`].
    pub fn own_features(&self) -> usize {
        OWN_FEATURES - N_UNIT_TYPES + self.type_bits
    }
    /// Values per unit in the world state: 4 + [`Smax::type_bits`].
    pub fn state_features(&self) -> usize {
        STATE_FEATURES - N_UNIT_TYPES + self.type_bits
    }

    /// Discrete actions of an ally: 5 + number of enemies (5 + the larger team when the
    /// allies have a healer, whose target actions name allies).
    pub fn n_ally_actions(&self) -> usize {
        N_MOVE_ACTIONS + self.n_targets[0]
    }
    /// Discrete actions of an enemy: 5 + number of allies (5 + the larger team when the
    /// enemies have a healer).
    pub fn n_enemy_actions(&self) -> usize {
        N_MOVE_ACTIONS + self.n_targets[1]
    }
    /// Discrete actions of unit `i`.
    pub fn n_actions_of(&self, i: usize) -> usize {
        if i < self.n_allies {
            self.n_ally_actions()
        } else {
            self.n_enemy_actions()
        }
    }
    /// Length of one unit's observation: 13·(n − 1) + 10 (14·(n − 1) + 11 with a
    /// medivac).
    pub fn obs_size(&self) -> usize {
        self.unit_features() * (self.n_units() - 1) + self.own_features()
    }
    /// Length of the world state: 10·n + 2n (teams, types); 11·n + 2n with a medivac.
    pub fn world_state_size(&self) -> usize {
        (self.state_features() + 2) * self.n_units()
    }

    /// Replace the state (for replays). The unit count and types must match.
    pub fn set_state(&mut self, state: State) -> Result<(), EnvError> {
        let n = self.n_units();
        let lens = [
            state.pos.len(),
            state.health.len(),
            state.alive.len(),
            state.types.len(),
            state.cooldown.len(),
            state.prev_move.len(),
            state.prev_attack.len(),
        ];
        if lens.iter().any(|&l| l != n) || state.types != self.state.types {
            return Err(EnvError::InvalidParam {
                name: "state",
                reason: format!(
                    "state for {lens:?} units of types {:?}, the world has {n} of {:?}",
                    state.types, self.state.types
                ),
            });
        }
        self.state = state;
        Ok(())
    }

    /// Start an episode: the map's placement (see [`maps::SmaxMap::place`]) drawn from
    /// `rng`, full health, zero cooldowns and last actions, step 0, then one push-apart.
    pub fn reset(&mut self, map: &maps::SmaxMap, rng: &mut Rng) {
        let cfg = self.config;
        let na = self.n_allies;
        map.place(
            &cfg,
            na,
            self.n_enemies,
            rng,
            &mut self.state.pos,
            &mut self.state.types,
        );
        let s = &mut self.state;
        for i in 0..s.pos.len() {
            s.health[i] = cfg.units.health[s.types[i].index()];
            s.alive[i] = true;
            s.cooldown[i] = 0.0;
            s.prev_move[i] = [0.0; 2];
            s.prev_attack[i] = 0;
        }
        s.step = 0;
        self.push_apart();
    }

    /// Multiply every enemy's health by `level` (agtrl's training handicap; SMAX has no
    /// such setting). Call right after [`Smax::reset`].
    pub fn scale_enemy_health(&mut self, level: f32) {
        for h in &mut self.state.health[self.n_allies..] {
            *h *= level;
        }
    }

    /// Decode one team's discrete actions into movement vectors and attack actions
    /// (SMAX's `_decode_discrete_actions`): an action ≥ 5 is an attack (movement 0),
    /// 4 is stop, 0..4 move. `team` 0 = allies, 1 = enemies. Out-of-range actions are
    /// [`EnvError::ActionOutOfRange`].
    pub fn decode_into(
        &self,
        team: usize,
        actions: &[usize],
        movement: &mut [[f32; 2]],
        attack: &mut [usize],
    ) -> Result<(), EnvError> {
        let (size, n_actions) = if team == 0 {
            (self.n_allies, self.n_ally_actions())
        } else {
            (self.n_enemies, self.n_enemy_actions())
        };
        crate::env::check_actions(actions, size, n_actions, None)?;
        crate::env::check_len("movement", movement.len(), size)?;
        crate::env::check_len("attack", attack.len(), size)?;
        for ((&a, m), at) in actions.iter().zip(movement).zip(attack) {
            *m = move_vector(a, size);
            *at = if a >= N_MOVE_ACTIONS { a } else { 0 };
        }
        Ok(())
    }

    /// Decode both teams' discrete actions and [`step`](Self::step).
    pub fn step_discrete(
        &mut self,
        ally_actions: &[usize],
        enemy_actions: &[usize],
        jitter: impl FnMut(Shot) -> f32,
    ) -> Result<StepResult, EnvError> {
        let na = self.n_allies;
        let mut movement = std::mem::take(&mut self.movement);
        let mut attack = std::mem::take(&mut self.attack);
        let r = self
            .decode_into(0, ally_actions, &mut movement[..na], &mut attack[..na])
            .and_then(|()| {
                self.decode_into(1, enemy_actions, &mut movement[na..], &mut attack[na..])
            });
        let out = r.map(|()| self.step(&movement, &attack, jitter));
        self.movement = movement;
        self.attack = attack;
        out
    }

    /// One environment step with decoded actions (`movement`, `attack`: one per unit):
    /// `ticks_per_step` world ticks, then the done rule and the step counter.
    ///
    /// `jitter` is asked once per successful shot for its cooldown deviation, a draw
    /// from uniform(−time_per_step, 2·time_per_step); the shot's new cooldown is
    /// `cd + ((base + dev) − cd)`, as JAX computes it. A heal (agtrl's medivac) asks for
    /// none: its cooldown becomes the base exactly.
    ///
    /// # Panics
    /// If `movement` or `attack` does not have one entry per unit, or an attack action is
    /// not one [`Smax::decode_into`] produces (internal callers only pass decoded ones).
    pub fn step(
        &mut self,
        movement: &[[f32; 2]],
        attack: &[usize],
        mut jitter: impl FnMut(Shot) -> f32,
    ) -> StepResult {
        self.begin_step();
        for tick in 0..self.config.ticks_per_step {
            self.tick(tick, movement, attack, &mut jitter);
        }
        self.end_step()
    }

    /// The first part of [`Smax::step`], for callers that look at every tick (replays):
    /// remembers the health for the reward. Follow with `ticks_per_step` calls of
    /// [`Smax::tick`] and one of [`Smax::end_step`].
    pub fn begin_step(&mut self) {
        self.health_before.copy_from_slice(&self.state.health);
    }

    /// The last part of [`Smax::step`]: the done rule (read before the step counter is
    /// incremented), the outcome, the reward, then `step += 1`.
    pub fn end_step(&mut self) -> StepResult {
        let s = &self.state;
        let na = self.n_allies;
        let allies_dead = !s.alive[..na].iter().any(|&a| a);
        let enemies_dead = !s.alive[na..].iter().any(|&a| a);
        let time_up = s.step >= self.config.max_steps;
        let done = allies_dead || enemies_dead || time_up;
        let outcome = done.then_some(match (allies_dead, enemies_dead) {
            (true, true) => Outcome::Draw,
            (false, true) => Outcome::Win,
            (true, false) => Outcome::Loss,
            (false, false) => Outcome::TimeLimit,
        });
        let reward = self.reward(enemies_dead && !allies_dead);
        self.state.step += 1;
        StepResult {
            reward,
            done,
            outcome,
        }
    }

    /// SMAX's `compute_reward` for the allies: `|Σ_enemies Δhealth/maxhp| · f32(1/ne)`
    /// plus the bonus on a won battle. A healed enemy's Δ is taken as 0 when it is
    /// positive (agtrl's rule for healers: the enemies' healing never pays the allies,
    /// which `|Σ Δ|` alone would do); without healers every Δ is ≤ 0 and this is SMAX's
    /// sum to the bit.
    fn reward(&self, won: bool) -> f32 {
        let s = &self.state;
        let mut sum = 0.0f32;
        for j in self.n_allies..self.n_units() {
            let d = (s.health[j] - self.health_before[j])
                / self.config.units.health[s.types[j].index()];
            sum += if self.healers { d.min(0.0) } else { d };
        }
        let inv = 1.0f32 / self.n_enemies as f32;
        let bonus = if won {
            self.config.won_battle_bonus
        } else {
            0.0
        };
        sum.abs() * inv + bonus
    }

    /// The unit that target action `action` of unit `i` names, `None` for a move or
    /// stop, or past the end of the team it counts: allies count enemies in order,
    /// enemies count allies in reverse (SMAX); a healer counts its own team, an ally
    /// healer in order (`5 + k` is ally k, as in SMAC), an enemy healer in reverse.
    pub fn target_of(&self, i: usize, action: usize) -> Option<usize> {
        let k = action.checked_sub(N_MOVE_ACTIONS)?;
        let (na, ne, n) = (self.n_allies, self.n_enemies, self.n_units());
        let healer = self.config.units.is_healer(self.state.types[i]);
        match (i < na, healer) {
            (true, false) => (k < ne).then(|| na + k),
            (false, false) => (k < na).then(|| na - 1 - k),
            (true, true) => (k < na).then_some(k),
            (false, true) => (k < ne).then(|| n - 1 - k),
        }
    }

    /// Whether healer `i` may heal unit `j`: another living ground unit of its team,
    /// damaged (below its type's maximum health), closer than i's range (the heal
    /// range). The cooldown is not part of it (as for shots in SMAX's mask).
    pub fn can_heal(&self, i: usize, j: usize) -> bool {
        let s = &self.state;
        let u = &self.config.units;
        let tj = s.types[j];
        u.is_healer(s.types[i])
            && i != j
            && (i < self.n_allies) == (j < self.n_allies)
            && !u.air[tj.index()]
            && s.health[j] < u.health[tj.index()]
            && self.in_attack_range(i, j)
    }

    /// Whether `i`'s target action on `j` is available now: a heal ([`Smax::can_heal`])
    /// for a healer, else `j` is in the other team, in range and hittable (flying
    /// targets need an anti-air weapon).
    pub fn can_target(&self, i: usize, j: usize) -> bool {
        let u = &self.config.units;
        let s = &self.state;
        if u.is_healer(s.types[i]) {
            self.can_heal(i, j)
        } else {
            (i < self.n_allies) != (j < self.n_allies)
                && u.can_hit(s.types[i], s.types[j])
                && self.in_attack_range(i, j)
        }
    }

    /// One world tick (SMAX's `_world_step`, walls, alive, push-apart, last actions);
    /// see [`Smax::step`] for the arguments.
    ///
    /// # Panics
    /// If `movement` or `attack` does not have one entry per unit, or an attack action
    /// is out of range.
    // The unit arrays are parallel (struct of arrays); one index reads clearer than zips.
    #[allow(clippy::needless_range_loop)]
    pub fn tick(
        &mut self,
        tick: usize,
        movement: &[[f32; 2]],
        attack: &[usize],
        jitter: &mut impl FnMut(Shot) -> f32,
    ) {
        let cfg = self.config;
        let n = self.n_units();
        assert!(movement.len() == n && attack.len() == n);
        let tps = cfg.time_per_step;
        let u = &cfg.units;
        let walls = !self.terrain.is_empty();
        // 1. Move and clamp onto the map (from the tick-start positions); ground units
        //    slide along walls ([`terrain`]).
        for i in 0..n {
            let s = &self.state;
            let p = s.pos[i];
            let ti = s.types[i].index();
            self.next_pos[i] = if s.alive[i] {
                let v = u.velocity[ti];
                let m = movement[i];
                let to = [
                    (p[0] + (m[0] * v) * tps).min(cfg.map_width).max(0.0),
                    (p[1] + (m[1] * v) * tps).min(cfg.map_height).max(0.0),
                ];
                if walls && !u.air[ti] {
                    self.terrain.slide(p, to, u.radius[ti])
                } else {
                    to
                }
            } else {
                p
            };
        }
        // 2. Shots and heals, from the tick-start positions, health and cooldowns.
        self.damage.iter_mut().for_each(|d| *d = 0.0);
        for i in 0..n {
            let a = attack[i];
            let ti = self.state.types[i].index();
            let target = self.target_of(i, a).unwrap_or(i);
            let s = &self.state;
            let (pi, pt) = (s.pos[i], s.pos[target]);
            let healer = u.heal[ti] > 0.0;
            let valid = target != i
                && norm(pi[0] - pt[0], pi[1] - pt[1]) < u.attack_range[ti]
                && s.alive[i]
                && s.alive[target]
                && s.cooldown[i] <= 0.0
                && if healer {
                    self.can_heal(i, target)
                } else {
                    u.can_hit(s.types[i], s.types[target])
                };
            let s = &mut self.state;
            if valid && healer {
                // A heal: no jitter, the cooldown is exactly the base (units.rs).
                self.damage[target] += u.heal[ti];
                s.cooldown[i] = u.weapon_cooldown[ti];
            } else if valid {
                self.damage[target] -= u.attack[ti];
                let dev = jitter(Shot {
                    tick,
                    unit: i,
                    target,
                });
                let cd = s.cooldown[i];
                s.cooldown[i] = cd + ((u.weapon_cooldown[ti] + dev) - cd);
            } else {
                s.cooldown[i] -= tps;
            }
        }
        let s = &mut self.state;
        for i in 0..n {
            s.health[i] = (s.health[i] + self.damage[i]).max(0.0);
            if self.healers {
                s.health[i] = s.health[i].min(u.health[s.types[i].index()]);
            }
            s.pos[i] = self.next_pos[i];
            // 3. Walls.
            let p = s.pos[i];
            if cfg.walls_cause_death
                && (p[0] <= 0.0 || p[1] <= 0.0 || p[0] >= cfg.map_width || p[1] >= cfg.map_height)
            {
                s.health[i] = 0.0;
            }
            // 4. Alive.
            s.alive[i] = s.health[i] > 0.0;
        }
        // 5. Push apart; 6. last actions.
        self.push_apart();
        let s = &mut self.state;
        s.prev_move.copy_from_slice(movement);
        s.prev_attack.copy_from_slice(attack);
    }

    /// SMAX's `_push_units_away` (firmness 1) among living units:
    /// `p_i += Σ_j delta_ij · max((r_i + r_j)/d_ij − 1, 0) / 2`, with
    /// `d_ij = |delta_ij| + [i = j] + 1e-6`, the sum accumulated with FMAs in unit
    /// order and the distance as XLA computes it (see [`FMA_DISTANCE_MAX_UNITS`]).
    ///
    /// Only pairs closer than their radii (with a 1e-4 relative margin, far wider than
    /// the rounding of either distance) can push: for any other pair the overlap is
    /// exactly 0 and `fma(dx, 0, a) = a` adds exactly nothing, as does the self term
    /// (dx = dy = 0). So the sum skips them, bit for bit. To find those pairs without
    /// testing all n² of them, the living ground units are kept sorted by x (an
    /// insertion sort, nearly free from tick to tick) and each unit tests only the units
    /// whose x is within 1.01 · 2 · the largest radius of its own; the pairs that pass
    /// are marked in a bitset and summed in unit order.
    pub fn push_apart(&mut self) {
        let n = self.n_units();
        let fma_dist = n <= FMA_DISTANCE_MAX_UNITS;
        let s = &self.state;
        let radius = &self.config.units.radius;
        let air = &self.config.units.air;
        // Struct-of-arrays copies; a dead (or flying) unit's x is NaN, so every
        // comparison with it is false and it never becomes a neighbour.
        let mut r_max = 0.0f32;
        for i in 0..n {
            let p = s.pos[i];
            let ground = s.alive[i] && !air[s.types[i].index()];
            self.px[i] = if ground { p[0] } else { f32::NAN };
            self.py[i] = p[1];
            self.rad[i] = radius[s.types[i].index()];
            if ground {
                r_max = r_max.max(self.rad[i]);
            }
        }
        let (px, py, rad) = (&self.px[..n], &self.py[..n], &self.rad[..n]);
        // Sort the units by x (the others last, as +inf), from the last tick's order.
        let (order, key) = (&mut self.order[..n], &mut self.order_x[..n]);
        for (k, &i) in key.iter_mut().zip(order.iter()) {
            *k = if px[i].is_nan() { f32::INFINITY } else { px[i] };
        }
        for q in 1..n {
            let (k, o) = (key[q], order[q]);
            let mut p = q;
            while p > 0 && key[p - 1] > k {
                key[p] = key[p - 1];
                order[p] = order[p - 1];
                p -= 1;
            }
            key[p] = k;
            order[p] = o;
        }
        // |x_i − x_j| of a pushing pair is at most (r_i + r_j) · 1.0001 (up to
        // rounding), well inside this.
        let reach_x = 2.02 * r_max;
        for ((next, &p), &x) in self.next_pos.iter_mut().zip(&s.pos).zip(px) {
            if x.is_nan() {
                *next = p;
            }
        }
        for p in 0..n {
            let (i, xi) = (order[p], key[p]);
            if xi == f32::INFINITY {
                break;
            }
            let pi = s.pos[i];
            let ri = rad[i];
            self.near.iter_mut().for_each(|w| *w = 0);
            let mut mark = |j: usize| {
                let (dx, dy) = (pi[0] - px[j], pi[1] - py[j]);
                let reach = ri + rad[j];
                let pushes = dx * dx + dy * dy <= reach * reach * 1.0001;
                // Branch-free: about half the candidates pass.
                self.near[j / 64] |= u64::from(pushes) << (j % 64);
            };
            for q in (0..p).rev() {
                if key[q] < xi - reach_x {
                    break;
                }
                mark(order[q]);
            }
            for q in p + 1..n {
                // Keys are never NaN (a unit without an x has +inf).
                if key[q] > xi + reach_x {
                    break;
                }
                mark(order[q]);
            }
            let (mut ax, mut ay) = (0.0f32, 0.0f32);
            for (w, &word) in self.near.iter().enumerate() {
                let mut m = word;
                while m != 0 {
                    let j = w * 64 + m.trailing_zeros() as usize;
                    m &= m - 1;
                    let (dx, dy) = (pi[0] - px[j], pi[1] - py[j]);
                    let len = if fma_dist {
                        dx.mul_add(dx, dy * dy).sqrt()
                    } else {
                        (dx * dx + dy * dy).sqrt()
                    };
                    // SMAX adds the identity to the distance matrix; off the diagonal
                    // that is +0.
                    let d = len + 1e-6;
                    let overlap = ((ri + rad[j]) / d - 1.0).max(0.0);
                    ax = dx.mul_add(overlap, ax);
                    ay = dy.mul_add(overlap, ay);
                }
            }
            let to = [pi[0] + ax / 2.0, pi[1] + ay / 2.0];
            self.next_pos[i] = if self.terrain.is_empty() {
                to
            } else {
                self.terrain.slide(pi, to, ri)
            };
        }
        self.state.pos.copy_from_slice(&self.next_pos);
    }

    /// The unit in slot `k` (0..n−1) of unit `i`'s observation: allies list the others
    /// in index order, enemies in reverse index order.
    pub fn observed_unit(&self, i: usize, k: usize) -> usize {
        if i < self.n_allies {
            if k < i { k } else { k + 1 }
        } else {
            let j = self.n_units() - 1 - k;
            if j > i { j } else { j - 1 }
        }
    }

    /// Unit `i`'s observation (SMAX `unit_list`, [`Smax::obs_size`] floats) into `out`:
    /// a 13-value block per other unit j in [`Smax::observed_unit`] order, zero unless
    /// both are alive and j is within i's sight, `[health/maxhp, Δx·f32(1/sight),
    /// Δy·f32(1/sight), last move (2), last attack/(actions_j − 1) (times the f32
    /// reciprocal on maps with equal teams, as XLA computes it),
    /// clip(cooldown/base, 0, 1), type one-hot (6)]`; then i's own 10 values, zero if i
    /// is dead, `[health/maxhp, x/W, y/H, clip(cooldown/base, 0, 1), type one-hot (6)]`.
    /// With a medivac on the map the one-hots have 7 bits ([`Smax::type_bits`]), so
    /// blocks are 14 and 11 long.
    ///
    /// # Panics
    /// If `out` is not [`Smax::obs_size`] long or `i` is not a unit.
    pub fn obs_into(&self, i: usize, out: &mut [f32]) {
        self.obs_slots_into(i, 0, out);
    }

    /// [`Smax::obs_into`] with the blocks of the unit's own team left at zero: all that
    /// the heuristic of a unit that does not heal reads ([`heuristic`]), at about half the
    /// cost on maps with large teams.
    ///
    /// # Panics
    /// As [`Smax::obs_into`].
    pub fn obs_other_team_into(&self, i: usize, out: &mut [f32]) {
        let own_team = if i < self.n_allies {
            self.n_allies
        } else {
            self.n_enemies
        };
        self.obs_slots_into(i, own_team - 1, out);
    }

    /// [`Smax::obs_into`] with the blocks of slots below `first` left at zero.
    fn obs_slots_into(&self, i: usize, first: usize, out: &mut [f32]) {
        assert_eq!(out.len(), self.obs_size());
        out.iter_mut().for_each(|v| *v = 0.0);
        let s = &self.state;
        let u = &self.config.units;
        if !s.alive[i] {
            return;
        }
        let ti = s.types[i].index();
        let sight = u.sight_range[ti];
        let inv_sight = 1.0f32 / sight;
        let pi = s.pos[i];
        let ally_i = i < self.n_allies;
        let recip_attack = self.n_allies == self.n_enemies;
        let uf = self.unit_features();
        for k in first..self.n_units() - 1 {
            let j = self.observed_unit(i, k);
            let pj = s.pos[j];
            let (dx, dy) = (pj[0] - pi[0], pj[1] - pi[1]);
            if !(s.alive[j] && norm(dx, dy) < sight) {
                continue;
            }
            let tj = s.types[j].index();
            let b = &mut out[k * uf..(k + 1) * uf];
            b[0] = s.health[j] / u.health[tj];
            b[1] = dx * inv_sight;
            b[2] = dy * inv_sight;
            if (j < self.n_allies) == ally_i || self.config.see_enemy_actions {
                b[3] = s.prev_move[j][0];
                b[4] = s.prev_move[j][1];
                let max_action = (self.n_actions_of(j) - 1) as f32;
                b[5] = if recip_attack {
                    s.prev_attack[j] as f32 * (1.0 / max_action)
                } else {
                    s.prev_attack[j] as f32 / max_action
                };
            }
            b[6] = (s.cooldown[j] / u.weapon_cooldown[tj]).clamp(0.0, 1.0);
            b[7 + tj] = 1.0;
        }
        let o = &mut out[(self.n_units() - 1) * uf..];
        o[0] = s.health[i] / u.health[ti];
        o[1] = pi[0] / self.config.map_width;
        o[2] = pi[1] / self.config.map_height;
        o[3] = (s.cooldown[i] / u.weapon_cooldown[ti]).clamp(0.0, 1.0);
        o[4 + ti] = 1.0;
    }

    /// The world state ([`Smax::world_state_size`] floats): per unit `[health/maxhp, x,
    /// y, cooldown, type one-hot (6, or 7 with a medivac)]` (zero if dead), then the
    /// teams (0/1) and the type indices of all units.
    ///
    /// # Panics
    /// If `out` has the wrong length.
    pub fn world_state_into(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.world_state_size());
        out.iter_mut().for_each(|v| *v = 0.0);
        let s = &self.state;
        let n = self.n_units();
        let sf = self.state_features();
        for i in 0..n {
            if !s.alive[i] {
                continue;
            }
            let ti = s.types[i].index();
            let o = &mut out[i * sf..(i + 1) * sf];
            o[0] = s.health[i] / self.config.units.health[ti];
            o[1] = s.pos[i][0];
            o[2] = s.pos[i][1];
            o[3] = s.cooldown[i];
            o[4 + ti] = 1.0;
        }
        for i in 0..n {
            out[sf * n + i] = if i < self.n_allies { 0.0 } else { 1.0 };
            out[(sf + 1) * n + i] = s.types[i].index() as f32;
        }
    }

    /// Whether unit `i` can shoot unit `j` now: both alive and `|p_j − p_i|` below i's
    /// attack range.
    pub fn in_attack_range(&self, i: usize, j: usize) -> bool {
        let s = &self.state;
        let (pi, pj) = (s.pos[i], s.pos[j]);
        s.alive[i]
            && s.alive[j]
            && norm(pj[0] - pi[0], pj[1] - pi[1])
                < self.config.units.attack_range[s.types[i].index()]
    }

    /// Available actions of ally `i` ([`Smax::n_ally_actions`] flags): moves if alive,
    /// stop always, target action k if [`Smax::can_target`] holds for the unit it names
    /// ([`Smax::target_of`]): SMAX's "enemy k in range" for every unit of a JaxMARL map;
    /// a medivac's heal of a damaged ally in range; never a ground-only unit's attack on
    /// a flying one.
    ///
    /// # Panics
    /// If `out` has the wrong length or `i` is not an ally.
    pub fn ally_avail_into(&self, i: usize, out: &mut [bool]) {
        assert!(i < self.n_allies && out.len() == self.n_ally_actions());
        let s = &self.state;
        let u = &self.config.units;
        let alive = s.alive[i];
        out[..4].iter_mut().for_each(|v| *v = alive);
        out[STOP] = true;
        let ti = s.types[i];
        if u.is_healer(ti) {
            for (k, v) in out[N_MOVE_ACTIONS..].iter_mut().enumerate() {
                *v = self
                    .target_of(i, N_MOVE_ACTIONS + k)
                    .is_some_and(|j| self.can_target(i, j));
            }
            return;
        }
        // An ally that does not heal: target k is enemy k, which `can_target` accepts
        // when `i` can hit its type and [`Smax::in_attack_range`] holds (same formula).
        let na = self.n_allies;
        let (pi, range) = (s.pos[i], u.attack_range[ti.index()]);
        let enemies = na..self.n_units();
        for (v, j) in out[N_MOVE_ACTIONS..].iter_mut().zip(enemies.clone()) {
            let pj = s.pos[j];
            *v = alive
                && s.alive[j]
                && u.can_hit(ti, s.types[j])
                && norm(pj[0] - pi[0], pj[1] - pi[1]) < range;
        }
        // Past the enemies (only with a healer among the allies): no target.
        out[N_MOVE_ACTIONS..]
            .iter_mut()
            .skip(enemies.len())
            .for_each(|v| *v = false);
    }
}
