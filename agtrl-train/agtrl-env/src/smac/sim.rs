//! The combat simulator: units, commands, the fixed-step world update, the built-in
//! opponent, SMAC's actions, masks and reward.
//!
//! Numbers are `f32`. Time advances in fixed ticks of [`TICK_SECONDS`] (1/16 s, as in
//! SMAClite and SMAX); one environment step is [`TICKS_PER_STEP`] = 8 ticks (SMAC's
//! `step_mul = 8`; 0.5 s of game time, SMAClite's and SMAX's reading of it). Within a
//! tick every unit decides from the state at the start of the tick, then all attacks and
//! heals land at once (units killed in the tick still fire in it), then units move,
//! overlapping ground units are pushed apart (SMAX's rule), and timers run down. All
//! randomness (start-position jitter, SMAX-style weapon-cooldown jitter) comes from one
//! seeded [`Rng`], so a seed gives the same episode bit for bit. Buffers are allocated at
//! construction; a step allocates nothing (except to describe an error).

use agtrl_core::rng::Rng;

use super::scenario::{Scenario, Terrain};
use super::units::{
    ENERGY_PER_SECOND, HEAL_PER_ENERGY, HEAL_PER_SECOND, SHIELD_REGEN_DELAY,
    SHIELD_REGEN_PER_SECOND, UnitStats, UnitType, apply_hit, hit_damage,
};
use crate::EnvError;

/// Game time of one simulation tick, seconds.
pub const TICK_SECONDS: f32 = 1.0 / 16.0;
/// Ticks per environment step (SMAC's `step_mul`).
pub const TICKS_PER_STEP: usize = 8;
/// SMAC's agent sight range: units farther away are invisible in the observations.
pub const SIGHT_RANGE: f32 = 9.0;
/// SMAC's shoot range: attack (heal) actions are available only for targets at most this
/// far away (centre to centre).
pub const SHOOT_RANGE: f32 = 6.0;
/// Distance of the point a move action walks towards (SMAC's `_move_amount`).
pub const MOVE_AMOUNT: f32 = 2.0;
/// Reward per enemy killed (SMAC `reward_death_value`).
pub const REWARD_KILL: f32 = 10.0;
/// Reward for winning (SMAC `reward_win`).
pub const REWARD_WIN: f32 = 200.0;
/// The maximum episode reward after scaling (SMAC `reward_scale_rate`).
pub const REWARD_SCALE: f32 = 20.0;
/// Weight of our own losses when `reward_only_positive` is off (SMAC
/// `reward_negative_scale`).
pub const REWARD_NEGATIVE_SCALE: f32 = 0.5;
/// Most units (both sides) a battle may hold.
pub const MAX_UNITS: usize = 256;
/// Number of non-attack actions: no-op, stop, north, south, east, west.
pub const N_BASIC_ACTIONS: usize = 6;
/// Action index of the no-op (the only action of a dead agent).
pub const ACTION_NOOP: usize = 0;
/// Action index of stop.
pub const ACTION_STOP: usize = 1;

/// Unit vectors of the move actions 2..=5: north (+y), south, east (+x), west.
pub const MOVE_DIRS: [(f32, f32); 4] = [(0.0, 1.0), (0.0, -1.0), (1.0, 0.0), (-1.0, 0.0)];

/// Rank offset of targets within [`SHOOT_RANGE`] that are not yet within weapon reach.
pub(crate) const OUT_OF_REACH: f32 = 1.0e6;

/// Options of a battle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SmacConfig {
    /// SMAC's `reward_only_positive` (default `true`): our own losses are not subtracted.
    pub reward_only_positive: bool,
    /// SMAX-style weapon-cooldown jitter: after each attack the cooldown is the unit's
    /// cooldown plus a uniform draw in `[-1, 2)` ticks (SMAX models pysc2's randomness
    /// this way). Default `true`; off gives exact cooldowns (used by the timing tests).
    pub cooldown_jitter: bool,
    /// Jitter each start group's centre uniformly by up to ±1 map unit per axis (default
    /// `true`; SMAX jitters by ±2 per unit). Off gives the exact SMAClite layout.
    pub spawn_jitter: bool,
    /// How the built-in opponent picks targets (default [`OpponentAi::FocusFire`]).
    pub opponent: OpponentAi,
}

/// Target choice of the built-in opponent (movement is the same: walk straight towards
/// our nearest unit until one is within [`SHOOT_RANGE`]).
///
/// Names (serde, [`FromStr`](core::str::FromStr), [`OpponentAi::name`]): `focus-fire`,
/// `nearest`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum OpponentAi {
    /// Every step, attack the weakest (lowest health + shield) of our units within
    /// [`SHOOT_RANGE`] — the same rule as [`ScriptedPolicy`](super::ScriptedPolicy), so a
    /// mirror match is even.
    #[default]
    FocusFire,
    /// SC2's attack-move behaviour: keep the current target while it lives and stays
    /// within the unit's own sight range — chasing it when it walks away — else take the
    /// nearest one within [`SHOOT_RANGE`]. No coordination between units; closer to what
    /// SMAC's built-in AI does, and open to SMAC's classic exploit (a damaged unit that
    /// retreats drags its attackers after it, out of the fight).
    Nearest,
}

impl OpponentAi {
    /// Every opponent, in declaration order.
    pub const ALL: [OpponentAi; 2] = [OpponentAi::FocusFire, OpponentAi::Nearest];

    /// The opponent's name (`focus-fire`, `nearest`), as parsed by `from_str`.
    pub fn name(self) -> &'static str {
        match self {
            OpponentAi::FocusFire => "focus-fire",
            OpponentAi::Nearest => "nearest",
        }
    }
}

impl core::str::FromStr for OpponentAi {
    type Err = EnvError;

    /// `focus-fire` or `nearest`; anything else is [`EnvError::InvalidParam`] naming both.
    fn from_str(s: &str) -> Result<Self, EnvError> {
        Self::ALL
            .into_iter()
            .find(|o| o.name() == s)
            .ok_or_else(|| EnvError::InvalidParam {
                name: "smac_opponent",
                reason: format!("unknown opponent {s:?}; valid: focus-fire, nearest"),
            })
    }
}

impl Default for SmacConfig {
    fn default() -> Self {
        Self {
            reward_only_positive: true,
            cooldown_jitter: true,
            spawn_jitter: true,
            opponent: OpponentAi::FocusFire,
        }
    }
}

/// What a unit is doing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Command {
    /// Dead units only.
    Noop,
    /// Stand still (no automatic target acquisition, as in SMAClite).
    Stop,
    /// Walk to a point and stop there.
    Move {
        /// Target x.
        x: f32,
        /// Target y.
        y: f32,
    },
    /// Walk into range of unit `0` (index into [`Battle::units`]) and attack it whenever
    /// the weapon is ready; becomes [`Command::Stop`] when the target dies.
    Attack(usize),
    /// Fly into range of unit `0` and heal it (healers only); stops when it dies.
    Heal(usize),
}

/// The state of one unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Unit {
    /// Unit type.
    pub ty: UnitType,
    /// Its statistics (a copy of `ty.stats()`).
    pub stats: UnitStats,
    /// `false` for our agents, `true` for the opponent's units.
    pub enemy: bool,
    /// Position x.
    pub x: f32,
    /// Position y.
    pub y: f32,
    /// Velocity x during the last tick (map units per second).
    pub vx: f32,
    /// Velocity y during the last tick.
    pub vy: f32,
    /// Unit vector of the last direction of motion (the heading of the communication
    /// graph). At the start: towards the enemy side (+x for us, −x for them).
    pub heading: (f32, f32),
    /// Health.
    pub hp: f32,
    /// Shield.
    pub shield: f32,
    /// Energy (medivac).
    pub energy: f32,
    /// Seconds until the weapon is ready (0 = ready).
    pub cooldown: f32,
    /// Seconds until shields start regenerating.
    pub shield_delay: f32,
    /// Alive (health > 0).
    pub alive: bool,
    /// The current command.
    pub cmd: Command,
    /// Whether the unit attacked or healed during the last environment step.
    pub fired: bool,
}

impl Unit {
    fn new(ty: UnitType, enemy: bool, x: f32, y: f32) -> Self {
        let stats = ty.stats();
        Self {
            ty,
            stats,
            enemy,
            x,
            y,
            vx: 0.0,
            vy: 0.0,
            heading: if enemy { (-1.0, 0.0) } else { (1.0, 0.0) },
            hp: stats.hp,
            shield: stats.shield,
            energy: stats.start_energy,
            cooldown: 0.0,
            shield_delay: 0.0,
            alive: true,
            cmd: Command::Stop,
            fired: false,
        }
    }

    /// Centre-to-centre distance to `other`.
    pub fn dist(&self, other: &Unit) -> f32 {
        ((other.x - self.x).powi(2) + (other.y - self.y).powi(2)).sqrt()
    }

    /// Whether `target` is within this unit's attack (heal) range, edge to edge.
    pub fn in_attack_range(&self, target: &Unit) -> bool {
        self.dist(target) <= self.stats.attack_range + self.stats.radius + target.stats.radius
    }

    /// Whether this unit's weapon can hit `target` (ground/air).
    pub fn can_hit(&self, target: &Unit) -> bool {
        !self.stats.heals && self.stats.damage > 0.0 && (self.stats.hits_air || !target.stats.air)
    }
}

/// The result of one environment step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmacStep {
    /// The team reward (the same for every agent), already scaled (see [`Battle`]).
    pub reward: f32,
    /// One side is defeated (or both: a draw).
    pub terminated: bool,
    /// The episode limit was reached without a decision.
    pub truncated: bool,
    /// Our team won: every enemy (except medivacs) is dead and we are not defeated.
    pub won: bool,
    /// Enemies killed in this step.
    pub kills: u32,
    /// Our units lost in this step.
    pub deaths: u32,
}

/// One SMAC-style battle.
///
/// Units `0..n_allies` are our agents (agent i = unit i), units `n_allies..` the enemies
/// (enemy j = unit `n_allies + j`), in the scenario's army order.
///
/// Reward (SMAC's, `reward_only_positive` by default): per step, the health plus shield
/// our units took from enemies, plus 10 per enemy killed, plus 200 on a win, divided by
/// `max_reward / 20` with `max_reward = 10·n_enemies + 200 + Σ(enemy max health + max
/// shield)`. Damage credit per enemy is capped at its max health + shield, so a won
/// episode sums to exactly 20 and no episode exceeds it (SMAC itself can slightly exceed
/// 20 when enemy shields regenerate or medivacs heal; we do not).
#[derive(Debug, Clone)]
pub struct Battle {
    scenario: &'static Scenario,
    config: SmacConfig,
    units: Vec<Unit>,
    n_allies: usize,
    n_enemies: usize,
    n_actions: usize,
    rng: Rng,
    t: usize,
    done: bool,
    won: bool,
    /// Damage credit left per enemy (for the reward cap).
    credit_left: Vec<f32>,
    max_reward: f32,
    /// Last action of every agent (0 before the first step).
    last_actions: Vec<usize>,
    /// Fraction of their health and shield the enemies start with (1 = the real map).
    enemy_health: f32,
    /// Scratch: the unit each unit fires at (heals) this tick, `usize::MAX` = none.
    fire: Vec<usize>,
    /// Scratch: collision displacement per unit.
    push: Vec<(f32, f32)>,
    // Per-step accumulators.
    step_damage: f32,
    step_ally_damage: f32,
    step_kills: u32,
    step_deaths: u32,
}

impl Battle {
    /// A battle on `scenario`, reset with `seed`.
    ///
    /// Errors with [`EnvError::InvalidParam`] for a scenario without allies or enemies or
    /// with more than [`MAX_UNITS`] units (the built-in scenarios are all valid).
    pub fn new(
        scenario: &'static Scenario,
        config: SmacConfig,
        seed: u64,
    ) -> Result<Self, EnvError> {
        let n_allies = scenario.n_allies();
        let n_enemies = scenario.n_enemies();
        let n = n_allies + n_enemies;
        if n_allies == 0 || n_enemies == 0 || n > MAX_UNITS {
            return Err(EnvError::InvalidParam {
                name: "scenario",
                reason: format!(
                    "{}: {n_allies} allies and {n_enemies} enemies; need at least one of \
                     each and at most {MAX_UNITS} units",
                    scenario.name
                ),
            });
        }
        let mut b = Self {
            scenario,
            config,
            units: Vec::with_capacity(n),
            n_allies,
            n_enemies,
            n_actions: scenario.n_actions(),
            rng: Rng::new(seed),
            t: 0,
            done: false,
            won: false,
            credit_left: vec![0.0; n_enemies],
            max_reward: 0.0,
            last_actions: vec![0; n_allies],
            enemy_health: 1.0,
            fire: vec![usize::MAX; n],
            push: vec![(0.0, 0.0); n],
            step_damage: 0.0,
            step_ally_damage: 0.0,
            step_kills: 0,
            step_deaths: 0,
        };
        b.reset(seed);
        Ok(b)
    }

    /// A battle on the scenario called `name` (see [`Scenario::by_name`]).
    pub fn by_name(name: &str, config: SmacConfig, seed: u64) -> Result<Self, EnvError> {
        Self::new(Scenario::by_name(name)?, config, seed)
    }

    /// Start a new episode: units at their start positions, full health, step 0.
    pub fn reset(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
        self.units.clear();
        let sc = self.scenario;
        let (ax, ay) = self.jitter(sc.ally_start);
        let (ex, ey) = self.jitter(sc.enemy_start);
        place_group(
            &mut self.units,
            sc.allies,
            false,
            (ax, ay),
            sc.ally_start,
            sc.terrain,
        );
        place_group(
            &mut self.units,
            sc.enemies,
            true,
            (ex, ey),
            sc.enemy_start,
            sc.terrain,
        );
        self.t = 0;
        self.done = false;
        self.won = false;
        let mut max_reward = REWARD_KILL * self.n_enemies as f32 + REWARD_WIN;
        let f = self.enemy_health;
        for (j, u) in self.units[self.n_allies..].iter_mut().enumerate() {
            if f < 1.0 {
                u.hp = u.stats.hp * f;
                u.shield = u.stats.shield * f;
            }
            self.credit_left[j] = u.hp + u.shield;
            max_reward += u.stats.hp + u.stats.shield;
        }
        self.max_reward = max_reward;
        self.last_actions.iter_mut().for_each(|a| *a = 0);
    }

    /// A curriculum handicap from the next [`reset`](Self::reset) on: the enemies start with
    /// `fraction` of their health and shield (1 = the real map, the default). The reward
    /// keeps the full map's scale (`max_reward` of full-health enemies), so a won handicapped
    /// episode sums to less than 20. Errors with [`EnvError::InvalidParam`] (nothing changes)
    /// unless `fraction` is finite and in `(0, 1]`.
    pub fn set_enemy_health(&mut self, fraction: f32) -> Result<(), EnvError> {
        crate::env::check_handicap(fraction)?;
        self.enemy_health = fraction;
        Ok(())
    }

    /// Replace the battle's random stream (cooldown jitter from now on) with a fresh one
    /// seeded by `seed`, keeping every unit as it is. For search: a copy that plays a step
    /// out without knowing the real battle's future draws.
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::new(seed);
    }

    /// The enemies' start-health fraction (see [`set_enemy_health`](Self::set_enemy_health)).
    pub fn enemy_health(&self) -> f32 {
        self.enemy_health
    }

    fn jitter(&mut self, (x, y): (f32, f32)) -> (f32, f32) {
        if self.config.spawn_jitter {
            let dx = self.rng.next_f32() * 2.0 - 1.0;
            let dy = self.rng.next_f32() * 2.0 - 1.0;
            (x + dx, y + dy)
        } else {
            (x, y)
        }
    }

    /// The scenario.
    pub fn scenario(&self) -> &'static Scenario {
        self.scenario
    }

    /// The options.
    pub fn config(&self) -> SmacConfig {
        self.config
    }

    /// Every unit: our agents first, then the enemies.
    pub fn units(&self) -> &[Unit] {
        &self.units
    }

    /// Mutable access to the units, for tests and custom set-ups (positions, health).
    /// Changing `stats` or `ty` is allowed but breaks the reward's `max_reward`.
    pub fn units_mut(&mut self) -> &mut [Unit] {
        &mut self.units
    }

    /// Number of agents (our units).
    pub fn n_allies(&self) -> usize {
        self.n_allies
    }

    /// Number of enemy units.
    pub fn n_enemies(&self) -> usize {
        self.n_enemies
    }

    /// Actions per agent.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// Steps taken in this episode.
    pub fn t(&self) -> usize {
        self.t
    }

    /// Whether the episode has ended.
    pub fn is_done(&self) -> bool {
        self.done
    }

    /// Whether the finished episode was won.
    pub fn won(&self) -> bool {
        self.won
    }

    /// The unscaled maximum episode reward (see [`Battle`]).
    pub fn max_reward(&self) -> f32 {
        self.max_reward
    }

    /// Last action of every agent.
    pub fn last_actions(&self) -> &[usize] {
        &self.last_actions
    }

    /// Whether `action` is available to `agent` now (false when out of range).
    ///
    /// * Dead agent: only 0 (no-op).
    /// * Living agent: 1 (stop) always; 2–5 (move N/S/E/W) when the point one map unit
    ///   away in that direction (half SMAC's move amount, as SMAC checks) is on the map
    ///   and pathable; `6 + j` for attackers when enemy j is alive, at most
    ///   [`SHOOT_RANGE`] away and hittable (ground/air); for healers when ally j ≠ self is
    ///   alive, biological, not a healer and at most [`SHOOT_RANGE`] away.
    pub fn action_available(&self, agent: usize, action: usize) -> bool {
        let Some(u) = self.units.get(agent).filter(|_| agent < self.n_allies) else {
            return false;
        };
        if action >= self.n_actions {
            return false;
        }
        if !u.alive {
            return action == ACTION_NOOP;
        }
        match action {
            ACTION_NOOP => false,
            ACTION_STOP => true,
            2..=5 => {
                let (dx, dy) = MOVE_DIRS[action - 2];
                let half = MOVE_AMOUNT / 2.0;
                self.pathable_for(u, u.x + dx * half, u.y + dy * half)
            }
            _ => {
                let j = action - N_BASIC_ACTIONS;
                if u.stats.heals {
                    j < self.n_allies && j != agent && {
                        let a = &self.units[j];
                        a.alive && a.stats.biological && !a.stats.heals && u.dist(a) <= SHOOT_RANGE
                    }
                } else {
                    j < self.n_enemies && {
                        let e = &self.units[self.n_allies + j];
                        e.alive && u.can_hit(e) && u.dist(e) <= SHOOT_RANGE
                    }
                }
            }
        }
    }

    /// Write `agent`'s availability mask (`n_actions` entries) into `out`.
    pub fn avail_actions_into(&self, agent: usize, out: &mut [bool]) {
        for (a, o) in out.iter_mut().enumerate() {
            *o = self.action_available(agent, a);
        }
    }

    fn pathable_for(&self, u: &Unit, x: f32, y: f32) -> bool {
        if u.stats.air {
            Terrain::Open.pathable(x, y)
        } else {
            self.scenario.terrain.pathable(x, y)
        }
    }

    /// Check a joint action: count, range and availability, in that order.
    pub fn check_actions(&self, actions: &[usize]) -> Result<(), EnvError> {
        if actions.len() != self.n_allies {
            return Err(EnvError::WrongActionCount {
                expected: self.n_allies,
                got: actions.len(),
            });
        }
        for (agent, &action) in actions.iter().enumerate() {
            if action >= self.n_actions {
                return Err(EnvError::ActionOutOfRange {
                    agent,
                    action,
                    n_actions: self.n_actions,
                });
            }
            if !self.action_available(agent, action) {
                return Err(EnvError::ActionUnavailable {
                    agent,
                    action,
                    available: (0..self.n_actions)
                        .filter(|&a| self.action_available(agent, a))
                        .collect(),
                });
            }
        }
        Ok(())
    }

    /// Advance one environment step with one SMAC action per agent.
    ///
    /// Errors (nothing changes): [`EnvError::EpisodeOver`], [`EnvError::WrongActionCount`],
    /// [`EnvError::ActionOutOfRange`], [`EnvError::ActionUnavailable`].
    pub fn step(&mut self, actions: &[usize]) -> Result<SmacStep, EnvError> {
        if self.done {
            return Err(EnvError::EpisodeOver {
                t: self.t,
                limit: self.scenario.episode_limit,
            });
        }
        self.check_actions(actions)?;
        for (i, &a) in actions.iter().enumerate() {
            self.units[i].cmd = self.command_for(i, a);
            self.last_actions[i] = a;
        }
        for u in &mut self.units {
            u.fired = false;
        }
        self.step_damage = 0.0;
        self.step_ally_damage = 0.0;
        self.step_kills = 0;
        self.step_deaths = 0;
        for k in 0..TICKS_PER_STEP {
            self.tick(k == 0);
            if self.defeated(false) || self.defeated(true) {
                break;
            }
        }
        self.t += 1;
        let allies_out = self.defeated(false);
        let enemies_out = self.defeated(true);
        let terminated = allies_out || enemies_out;
        let won = enemies_out && !allies_out;
        let truncated = !terminated && self.t >= self.scenario.episode_limit;
        self.done = terminated || truncated;
        self.won = won;
        let mut raw = self.step_damage + REWARD_KILL * self.step_kills as f32;
        if won {
            raw += REWARD_WIN;
        }
        if !self.config.reward_only_positive {
            raw -= REWARD_NEGATIVE_SCALE
                * (self.step_ally_damage + REWARD_KILL * self.step_deaths as f32);
        }
        Ok(SmacStep {
            reward: raw / (self.max_reward / REWARD_SCALE),
            terminated,
            truncated,
            won,
            kills: self.step_kills,
            deaths: self.step_deaths,
        })
    }

    /// A side is defeated when none of its non-healer units is alive (SMAC: "only
    /// medivacs left" loses).
    pub fn defeated(&self, enemy: bool) -> bool {
        !self
            .units
            .iter()
            .any(|u| u.enemy == enemy && u.alive && !u.stats.heals)
    }

    fn command_for(&self, agent: usize, action: usize) -> Command {
        let u = &self.units[agent];
        match action {
            ACTION_NOOP => Command::Noop,
            ACTION_STOP => Command::Stop,
            2..=5 => {
                let (dx, dy) = MOVE_DIRS[action - 2];
                Command::Move {
                    x: u.x + dx * MOVE_AMOUNT,
                    y: u.y + dy * MOVE_AMOUNT,
                }
            }
            _ if u.stats.heals => Command::Heal(action - N_BASIC_ACTIONS),
            _ => Command::Attack(self.n_allies + action - N_BASIC_ACTIONS),
        }
    }

    /// The built-in opponent's command for enemy unit `i`, decided at the start of every
    /// step under the same rules as our agents' actions: attack-move to the nearest —
    /// when none of our units it can hit is within [`SHOOT_RANGE`], walk
    /// [`MOVE_AMOUNT`] straight towards the nearest one; otherwise focus fire on the
    /// weakest (lowest health + shield; ties: nearest, then lowest index) already within
    /// its weapon's reach, or, if none is, attack the nearest within [`SHOOT_RANGE`]
    /// (with [`OpponentAi::Nearest`]: keep the current target while it is in the unit's
    /// sight, chasing it, else the nearest within [`SHOOT_RANGE`]). Enemy medivacs heal their lowest-health-fraction damaged
    /// biological unit within [`SHOOT_RANGE`], else follow their nearest unit.
    fn ai_command(&self, i: usize) -> Command {
        let u = &self.units[i];
        if self.config.opponent == OpponentAi::Nearest
            && let Command::Attack(t) = u.cmd
            && let Some(a) = self.units.get(t)
            && a.alive
            && a.enemy != u.enemy
            && u.can_hit(a)
            && u.dist(a) <= u.stats.sight_range
        {
            // Sticky attack-move: keep the target, chasing it, while it is in sight.
            return Command::Attack(t);
        }
        let mut best: Option<(usize, f32, f32)> = None;
        let mut nearest: Option<(usize, f32)> = None;
        for (j, a) in self.units.iter().enumerate() {
            if j == i || !a.alive {
                continue;
            }
            let eligible = if u.stats.heals {
                a.enemy == u.enemy && !a.stats.heals
            } else {
                a.enemy != u.enemy && u.can_hit(a)
            };
            if !eligible {
                continue;
            }
            let d = u.dist(a);
            if nearest.is_none_or(|(_, nd)| d < nd) {
                nearest = Some((j, d));
            }
            if d > SHOOT_RANGE {
                continue;
            }
            let key = if u.stats.heals {
                if !a.stats.biological || a.hp >= a.stats.hp {
                    continue;
                }
                a.hp / a.stats.hp
            } else if self.config.opponent == OpponentAi::Nearest {
                d
            } else if u.in_attack_range(a) {
                a.hp + a.shield
            } else {
                // Within SHOOT_RANGE but not yet within reach: the nearest of those, ranked
                // after every target already within reach.
                OUT_OF_REACH + d
            };
            if best.is_none_or(|(_, bk, bd)| key < bk || (key == bk && d < bd)) {
                best = Some((j, key, d));
            }
        }
        match (best, nearest) {
            (Some((j, _, _)), _) if u.stats.heals => Command::Heal(j),
            (Some((j, _, _)), _) => Command::Attack(j),
            (None, Some((j, d))) if d > 0.0 && !(u.stats.heals && d <= 2.0) => {
                let a = &self.units[j];
                let k = MOVE_AMOUNT / d;
                Command::Move {
                    x: u.x + (a.x - u.x) * k,
                    y: u.y + (a.y - u.y) * k,
                }
            }
            _ => Command::Stop,
        }
    }

    /// One simulation tick.
    fn tick(&mut self, first: bool) {
        let n = self.units.len();
        // 1. The opponent decides at the first tick of a step only, like the agents. (A
        //    mid-step re-acquisition when its target dies made mirror matches lopsided:
        //    our units must wait for their next action then.)
        if first {
            for i in self.n_allies..n {
                if self.units[i].alive {
                    self.units[i].cmd = self.ai_command(i);
                }
            }
        }
        // 2. Every unit decides its velocity and whether it fires, from the same state.
        for i in 0..n {
            self.fire[i] = usize::MAX;
            let u = &self.units[i];
            if !u.alive {
                continue;
            }
            let speed = u.stats.speed;
            let (mut vx, mut vy) = (0.0, 0.0);
            let mut cmd = u.cmd;
            match cmd {
                Command::Noop | Command::Stop => {}
                Command::Move { x, y } => {
                    let (dx, dy) = (x - u.x, y - u.y);
                    let d = (dx * dx + dy * dy).sqrt();
                    if d > 0.0 {
                        // Arrive exactly instead of overshooting.
                        let v = speed.min(d / TICK_SECONDS);
                        vx = dx / d * v;
                        vy = dy / d * v;
                    }
                }
                Command::Attack(t) | Command::Heal(t) => {
                    let heal = matches!(cmd, Command::Heal(_));
                    // A target index set by hand through `units_mut` may be out of range.
                    let target = self.units.get(t).filter(|x| x.alive && t != i);
                    if let Some(target) = target.filter(|_| heal == u.stats.heals) {
                        if u.in_attack_range(target) {
                            if heal {
                                if target.hp < target.stats.hp && u.energy > 0.0 {
                                    self.fire[i] = t;
                                }
                            } else if u.cooldown <= 0.0 {
                                self.fire[i] = t;
                            }
                        } else {
                            let (dx, dy) = (target.x - u.x, target.y - u.y);
                            let d = (dx * dx + dy * dy).sqrt();
                            if d > 0.0 {
                                vx = dx / d * speed;
                                vy = dy / d * speed;
                            }
                        }
                    } else {
                        cmd = Command::Stop;
                    }
                }
            }
            let u = &mut self.units[i];
            u.cmd = cmd;
            u.vx = vx;
            u.vy = vy;
        }
        // 3. Attacks and heals land together (a heal cannot save a unit killed in the
        //    same tick).
        for i in 0..n {
            let t = self.fire[i];
            if t == usize::MAX {
                continue;
            }
            if self.units[i].stats.heals {
                self.heal(i, t);
            } else {
                self.attack(i, t);
            }
        }
        // 4. Movement (sliding along walls).
        for i in 0..n {
            let u = &self.units[i];
            if !u.alive || (u.vx == 0.0 && u.vy == 0.0) {
                continue;
            }
            let (nx, ny) = (u.x + u.vx * TICK_SECONDS, u.y + u.vy * TICK_SECONDS);
            let (x, y) = if self.pathable_for(u, nx, ny) {
                (nx, ny)
            } else if self.pathable_for(u, nx, u.y) {
                (nx, u.y)
            } else if self.pathable_for(u, u.x, ny) {
                (u.x, ny)
            } else {
                (u.x, u.y)
            };
            let u = &mut self.units[i];
            let s = (u.vx * u.vx + u.vy * u.vy).sqrt();
            u.heading = (u.vx / s, u.vy / s);
            u.x = x;
            u.y = y;
        }
        // 5. Push overlapping living ground units apart (SMAX `_push_units_away`).
        self.push.iter_mut().for_each(|p| *p = (0.0, 0.0));
        for i in 0..n {
            let a = &self.units[i];
            if !a.alive || a.stats.air {
                continue;
            }
            for j in i + 1..n {
                let b = &self.units[j];
                if !b.alive || b.stats.air {
                    continue;
                }
                let (dx, dy) = (b.x - a.x, b.y - a.y);
                let d = (dx * dx + dy * dy).sqrt();
                let overlap = a.stats.radius + b.stats.radius - d;
                if overlap <= 0.0 {
                    continue;
                }
                // Coincident centres: separate along x, lower index to the left.
                let (ux, uy) = if d > 1e-6 {
                    (dx / d, dy / d)
                } else {
                    (1.0, 0.0)
                };
                let h = overlap / 2.0;
                self.push[i].0 -= ux * h;
                self.push[i].1 -= uy * h;
                self.push[j].0 += ux * h;
                self.push[j].1 += uy * h;
            }
        }
        for i in 0..n {
            let (px, py) = self.push[i];
            if px == 0.0 && py == 0.0 {
                continue;
            }
            let u = &self.units[i];
            let (nx, ny) = (u.x + px, u.y + py);
            if self.pathable_for(u, nx, ny) {
                let u = &mut self.units[i];
                u.x = nx;
                u.y = ny;
            }
        }
        // 6. Timers and regeneration.
        for u in &mut self.units {
            if !u.alive {
                continue;
            }
            u.cooldown = (u.cooldown - TICK_SECONDS).max(0.0);
            u.shield_delay = (u.shield_delay - TICK_SECONDS).max(0.0);
            if u.shield_delay <= 0.0 && u.shield < u.stats.shield {
                u.shield = (u.shield + SHIELD_REGEN_PER_SECOND * TICK_SECONDS).min(u.stats.shield);
            }
            if u.energy < u.stats.max_energy {
                u.energy = (u.energy + ENERGY_PER_SECOND * TICK_SECONDS).min(u.stats.max_energy);
            }
        }
        // 7. Deaths.
        for u in &mut self.units {
            if u.alive && u.hp <= 0.0 {
                u.hp = 0.0;
                u.alive = false;
                u.vx = 0.0;
                u.vy = 0.0;
                u.cmd = Command::Noop;
                if u.enemy {
                    self.step_kills += 1;
                } else {
                    self.step_deaths += 1;
                }
            }
        }
    }

    fn attack(&mut self, i: usize, t: usize) {
        let (attacker, target) = (self.units[i].stats, self.units[t].stats);
        let per_hit = hit_damage(&attacker, &target);
        let mut dealt = 0.0;
        {
            let tu = &mut self.units[t];
            for _ in 0..attacker.attacks {
                let r = apply_hit(tu.hp, tu.shield, target.armor, per_hit);
                tu.hp = r.hp;
                tu.shield = r.shield;
                dealt += r.dealt;
            }
            if target.shield > 0.0 {
                tu.shield_delay = SHIELD_REGEN_DELAY;
            }
        }
        let jitter = if self.config.cooldown_jitter {
            (self.rng.next_f32() * 3.0 - 1.0) * TICK_SECONDS
        } else {
            0.0
        };
        let u = &mut self.units[i];
        u.cooldown = attacker.cooldown + jitter;
        u.fired = true;
        if self.units[t].enemy {
            let j = t - self.n_allies;
            let credit = dealt.min(self.credit_left[j]);
            self.credit_left[j] -= credit;
            self.step_damage += credit;
        } else {
            self.step_ally_damage += dealt;
        }
    }

    fn heal(&mut self, i: usize, t: usize) {
        // A unit killed by an attack in this tick stays dead.
        if self.units[t].hp <= 0.0 {
            return;
        }
        let missing = self.units[t].stats.hp - self.units[t].hp;
        let amount = (HEAL_PER_SECOND * TICK_SECONDS)
            .min(missing)
            .min(self.units[i].energy * HEAL_PER_ENERGY)
            .max(0.0);
        self.units[i].energy -= amount / HEAL_PER_ENERGY;
        self.units[i].fired = true;
        self.units[t].hp += amount;
    }
}

/// Place one army around `centre` in a square grid (side ⌈√n⌉, cell = largest diameter
/// plus 0.05, SMAClite's group buffer), row by row; enemies mirrored so that equal armies
/// are centre-symmetric (as SMAClite's `__place_group`). A unit whose jittered cell is not
/// pathable falls back to the unjittered cell around `exact`.
fn place_group(
    units: &mut Vec<Unit>,
    army: &[(UnitType, usize)],
    enemy: bool,
    centre: (f32, f32),
    exact: (f32, f32),
    terrain: Terrain,
) {
    let n: usize = army.iter().map(|&(_, c)| c).sum();
    let side = (1..=n).find(|s| s * s >= n).unwrap_or(1);
    let cell = army
        .iter()
        .map(|&(t, _)| t.stats().radius * 2.0)
        .fold(0.0_f32, f32::max)
        + 0.05;
    let m = if enemy { -1.0 } else { 1.0 };
    let half = (side as f32 - 1.0) / 2.0;
    let mut k = 0;
    for &(ty, count) in army {
        for _ in 0..count {
            let (col, row) = ((k % side) as f32, (k / side) as f32);
            let ox = m * (col - half) * cell;
            let oy = m * (row - half) * cell;
            let (mut x, mut y) = (centre.0 + ox, centre.1 + oy);
            if !terrain.pathable(x, y) {
                x = exact.0 + ox;
                y = exact.1 + oy;
            }
            units.push(Unit::new(ty, enemy, x, y));
            k += 1;
        }
    }
}
