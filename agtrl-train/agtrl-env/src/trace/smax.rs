//! Replay of JaxMARL SMAX traces (`smax-trace-v1`, the format of `tests/fixtures/smax/`,
//! described in that folder's README).
//!
//! A trace holds one episode of jaxmarl 0.2.0's `HeuristicEnemySMAX`: the initial state,
//! and per step both teams' discrete actions, the decoded actions, the state after each
//! of the 8 world ticks, the tapes of the random draws (cooldown jitter per shot, the
//! heuristic's pick of a visible enemy), then observations, world state, available
//! actions, rewards and dones. [`replay_text`] replays it twice with [`Smax`] and
//! [`Heuristic`]:
//!
//! * **per step**: every step starts from the recorded state after the previous step,
//!   computes the heuristic's actions (they must equal the recorded ones), then runs its
//!   8 ticks on its own with the recorded actions and tapes. Positions and cooldowns must
//!   agree within [`POS_TOLERANCE`], health, observations, world state, movement vectors
//!   and rewards within [`VALUE_TOLERANCE`]; alive flags, shots, decoded attacks,
//!   available actions, dones, heuristic actions and policy states exactly;
//! * **free-running**: from `init` alone, with the recorded ally actions (random allies)
//!   or our heuristic's (heuristic allies), our heuristic enemy and the tapes. Every
//!   discrete event must be exact: each shot, each death and its tick, the outcome and
//!   the step it comes on; positions must stay within [`FREE_POS_TOLERANCE`].
//!
//! The worst error of each field is reported per mode ([`SmaxReport`]).

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use super::mpe::malformed;
use crate::EnvError;
use crate::smax::heuristic::{Heuristic, HeuristicState, nth_set_bit};
use crate::smax::maps::SmaxMap;
use crate::smax::{N_UNIT_TYPES, SMAX_UNITS, Shot, Smax, SmaxConfig, State, UnitType};

/// The header `format` of a SMAX trace.
pub const FORMAT: &str = "smax-trace-v1";
/// Per step: max abs error of positions and weapon cooldowns.
pub const POS_TOLERANCE: f64 = 1e-4;
/// Per step: max abs error of health, observations, world state, movement and rewards.
pub const VALUE_TOLERANCE: f64 = 1e-5;
/// Free-running: max abs error of positions (pushes in clumps amplify 1-ulp differences).
pub const FREE_POS_TOLERANCE: f64 = 1e-2;

#[derive(Debug, Deserialize)]
struct TraceJson {
    scenario: String,
    env_kwargs: KwargsJson,
    derived: DerivedJson,
    num_allies: usize,
    num_enemies: usize,
    ally_policy: String,
    init: InitJson,
    steps: Vec<StepJson>,
    summary: SummaryJson,
}

#[derive(Debug, Deserialize)]
struct KwargsJson {
    num_allies: usize,
    num_enemies: usize,
    map_width: f32,
    map_height: f32,
    world_steps_per_env_step: usize,
    time_per_step: f32,
    unit_type_velocities: [f32; N_UNIT_TYPES],
    unit_type_attacks: [f32; N_UNIT_TYPES],
    unit_type_attack_ranges: [f32; N_UNIT_TYPES],
    unit_type_sight_ranges: [f32; N_UNIT_TYPES],
    unit_type_radiuses: [f32; N_UNIT_TYPES],
    unit_type_health: [f32; N_UNIT_TYPES],
    unit_type_weapon_cooldowns: [f32; N_UNIT_TYPES],
    use_self_play_reward: bool,
    see_enemy_actions: bool,
    won_battle_bonus: f32,
    walls_cause_death: bool,
    max_steps: u32,
    smacv2_position_generation: bool,
    smacv2_unit_type_generation: bool,
    observation_type: String,
    action_type: String,
    enemy_shoots: bool,
    attack_mode: String,
}

#[derive(Debug, Deserialize)]
struct DerivedJson {
    obs_size: usize,
}

#[derive(Debug, Clone, Deserialize)]
struct PolicyStateJson {
    default_target: Vec<[f32; 2]>,
    last_attacked_enemy: Vec<i32>,
}

#[derive(Debug, Deserialize)]
struct InitJson {
    unit_positions: Vec<[f32; 2]>,
    unit_health: Vec<f32>,
    unit_alive: Vec<bool>,
    unit_types: Vec<usize>,
    unit_teams: Vec<u8>,
    unit_weapon_cooldowns: Vec<f32>,
    prev_movement_actions: Vec<[f32; 2]>,
    prev_attack_actions: Vec<usize>,
    step: u32,
    enemy_policy_state: PolicyStateJson,
    ally_policy_state: Option<PolicyStateJson>,
    obs: Vec<Vec<f32>>,
    world_state: Vec<f32>,
    avail_actions: Vec<Vec<u8>>,
}

#[derive(Debug, Deserialize)]
struct TickJson {
    pos: Vec<[f32; 2]>,
    health: Vec<f32>,
    alive: Vec<bool>,
    cooldown: Vec<f32>,
}

/// `[tick, unit, target, dev, new_cooldown, dev_derived]` (`dev_derived` unused).
#[derive(Debug, Deserialize)]
struct TapeJson(usize, usize, usize, f32, f32, serde::de::IgnoredAny);

#[derive(Debug, Deserialize)]
struct StepJson {
    t: usize,
    ally_actions: Vec<usize>,
    enemy_actions: Vec<usize>,
    movement: Vec<[f32; 2]>,
    attack: Vec<usize>,
    ticks: Vec<TickJson>,
    cooldown_tape: Vec<TapeJson>,
    enemy_move_choice: Vec<i64>,
    ally_move_choice: Option<Vec<i64>>,
    obs: Vec<Vec<f32>>,
    world_state: Vec<f32>,
    avail_actions: Vec<Vec<u8>>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    done: bool,
    state_step: u32,
    enemy_policy_state: PolicyStateJson,
    ally_policy_state: Option<PolicyStateJson>,
}

#[derive(Debug, Deserialize)]
struct SummaryJson {
    num_steps: usize,
    outcome: String,
    truncated: bool,
    deaths: Vec<[usize; 3]>,
}

/// Kinds of discrete mismatch, counted in [`SmaxErrors::mismatches`].
pub const DISCRETE_FIELDS: [&str; 12] = [
    "alive flags",
    "available actions",
    "dones",
    "episode done flag",
    "shots",
    "decoded attack actions",
    "heuristic enemy actions",
    "heuristic ally actions",
    "heuristic policy states",
    "heuristic move choices",
    "deaths",
    "outcome",
];

#[derive(Clone, Copy)]
enum Kind {
    Alive,
    Avail,
    Dones,
    Done,
    Shots,
    Attack,
    EnemyActions,
    AllyActions,
    PolicyState,
    MoveChoice,
    Deaths,
    Outcome,
}

/// The worst errors of one replay mode.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SmaxErrors {
    /// Positions after every tick.
    pub pos: f64,
    /// Weapon cooldowns after every tick.
    pub cooldown: f64,
    /// Health after every tick.
    pub health: f64,
    /// Decoded movement vectors.
    pub movement: f64,
    /// Ally observations (init and every step).
    pub obs: f64,
    /// World state.
    pub world_state: f64,
    /// Rewards.
    pub reward: f64,
    /// Mismatch counts of the discrete fields, in [`DISCRETE_FIELDS`] order.
    pub mismatches: [usize; 12],
    /// The first discrete mismatch, spelled out.
    pub first_mismatch: Option<String>,
}

fn abs_err(a: f32, b: f32) -> f64 {
    let e = (f64::from(a) - f64::from(b)).abs();
    if e.is_nan() { f64::INFINITY } else { e }
}

fn max_err(ours: &[f32], theirs: &[f32]) -> f64 {
    ours.iter()
        .zip(theirs)
        .fold(0.0, |m, (&a, &b)| m.max(abs_err(a, b)))
}

fn max_err2(ours: &[[f32; 2]], theirs: &[[f32; 2]]) -> f64 {
    ours.iter().zip(theirs).fold(0.0, |m, (a, b)| {
        m.max(abs_err(a[0], b[0])).max(abs_err(a[1], b[1]))
    })
}

impl SmaxErrors {
    fn miss(&mut self, kind: Kind, what: impl FnOnce() -> String) {
        self.mismatches[kind as usize] += 1;
        if self.first_mismatch.is_none() {
            self.first_mismatch = Some(what());
        }
    }

    /// Total number of discrete mismatches.
    pub fn total_mismatches(&self) -> usize {
        self.mismatches.iter().sum()
    }

    fn check(&self, path: &Path, free: bool) -> Result<(), EnvError> {
        let (pos_tol, value_tol) = if free {
            (FREE_POS_TOLERANCE, f64::INFINITY)
        } else {
            (POS_TOLERANCE, VALUE_TOLERANCE)
        };
        let cont = [
            ("positions", self.pos, pos_tol),
            ("weapon cooldowns", self.cooldown, pos_tol),
            ("health", self.health, value_tol),
            ("movement vectors", self.movement, value_tol),
            ("observations", self.obs, value_tol),
            ("world state", self.world_state, value_tol),
            ("rewards", self.reward, value_tol),
        ];
        for (what, error, tolerance) in cont {
            if error.is_nan() || error > tolerance {
                return Err(EnvError::TraceMismatch {
                    path: path.to_path_buf(),
                    what,
                    error,
                    tolerance,
                });
            }
        }
        for (what, &count) in DISCRETE_FIELDS.iter().zip(&self.mismatches) {
            if count > 0 {
                return Err(EnvError::TraceMismatch {
                    path: path.to_path_buf(),
                    what,
                    error: count as f64,
                    tolerance: 0.0,
                });
            }
        }
        Ok(())
    }
}

impl fmt::Display for SmaxErrors {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "pos={:.1e} cooldown={:.1e} health={:.1e} movement={:.1e} obs={:.1e} world_state={:.1e} reward={:.1e}",
            self.pos,
            self.cooldown,
            self.health,
            self.movement,
            self.obs,
            self.world_state,
            self.reward
        )?;
        match &self.first_mismatch {
            None => write!(f, " discrete=exact"),
            Some(m) => write!(
                f,
                " discrete={} mismatches (first: {m})",
                self.total_mismatches()
            ),
        }
    }
}

/// The result of replaying one SMAX trace.
#[derive(Debug, Clone, PartialEq)]
pub struct SmaxReport {
    /// The file.
    pub path: PathBuf,
    /// The map.
    pub scenario: String,
    /// `random` or `heuristic`.
    pub ally_policy: String,
    /// Allies.
    pub n_allies: usize,
    /// Enemies.
    pub n_enemies: usize,
    /// Steps replayed.
    pub steps: usize,
    /// Shots in the trace.
    pub shots: usize,
    /// The recorded outcome.
    pub outcome: String,
    /// Each step from the recorded state.
    pub per_step: SmaxErrors,
    /// From `init` alone.
    pub free: SmaxErrors,
}

impl SmaxReport {
    /// `Ok` when both modes are within their tolerances (module docs), else the first
    /// deviating field as [`EnvError::TraceMismatch`].
    pub fn check(&self) -> Result<(), EnvError> {
        self.per_step.check(&self.path, false)?;
        self.free.check(&self.path, true)
    }
}

impl fmt::Display for SmaxReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: smax {} {}v{} allies={} steps={} shots={} outcome={}\n  per step:     {}\n  free-running: {}\n  {}",
            self.path.display(),
            self.scenario,
            self.n_allies,
            self.n_enemies,
            self.ally_policy,
            self.steps,
            self.shots,
            self.outcome,
            self.per_step,
            self.free,
            if self.check().is_ok() { "OK" } else { "FAIL" },
        )
    }
}

/// Everything about the trace that must hold before it can be indexed safely.
fn validate(tr: &TraceJson, path: &Path) -> Result<(SmaxConfig, Vec<UnitType>), EnvError> {
    let bad = |why: String| malformed(path, why);
    let k = &tr.env_kwargs;
    let (na, ne) = (tr.num_allies, tr.num_enemies);
    if na == 0 || ne == 0 || k.num_allies != na || k.num_enemies != ne {
        return Err(bad(format!(
            "num_allies/num_enemies {na}/{ne}, env_kwargs {}/{}",
            k.num_allies, k.num_enemies
        )));
    }
    let n = na + ne;
    let cfg = SmaxConfig {
        map_width: k.map_width,
        map_height: k.map_height,
        time_per_step: k.time_per_step,
        ticks_per_step: k.world_steps_per_env_step,
        max_steps: k.max_steps,
        walls_cause_death: k.walls_cause_death,
        won_battle_bonus: k.won_battle_bonus,
        see_enemy_actions: k.see_enemy_actions,
        units: SMAX_UNITS,
    };
    // JaxMARL's tables have SMAX's six types; agtrl's medivac (type 6) is not in them.
    let s = &SMAX_UNITS;
    let six = |a: &[f32; crate::smax::MAX_UNIT_TYPES]| {
        let mut t = [0.0; N_UNIT_TYPES];
        t.copy_from_slice(&a[..N_UNIT_TYPES]);
        t
    };
    let tables = [
        (k.unit_type_velocities, six(&s.velocity)),
        (k.unit_type_attacks, six(&s.attack)),
        (k.unit_type_attack_ranges, six(&s.attack_range)),
        (k.unit_type_sight_ranges, six(&s.sight_range)),
        (k.unit_type_radiuses, six(&s.radius)),
        (k.unit_type_health, six(&s.health)),
        (k.unit_type_weapon_cooldowns, six(&s.weapon_cooldown)),
    ];
    if tables.iter().any(|(got, want)| got != want) {
        return Err(bad(format!(
            "unit tables {:?} differ from SMAX's defaults {:?}",
            tables.map(|t| t.0),
            tables.map(|t| t.1)
        )));
    }
    if !(cfg.ticks_per_step > 0 && cfg.time_per_step > 0.0) {
        return Err(bad(format!("bad tick settings in env_kwargs: {cfg:?}")));
    }
    let unsupported = [
        ("use_self_play_reward", k.use_self_play_reward),
        (
            "observation_type != unit_list",
            k.observation_type != "unit_list",
        ),
        ("action_type != discrete", k.action_type != "discrete"),
        ("attack_mode != closest", k.attack_mode != "closest"),
        (
            "smacv2 generation flags differ",
            k.smacv2_position_generation != k.smacv2_unit_type_generation,
        ),
    ];
    if let Some((what, _)) = unsupported.iter().find(|(_, on)| *on) {
        return Err(bad(format!("env_kwargs: {what} is not supported")));
    }
    if tr.ally_policy != "random" && tr.ally_policy != "heuristic" {
        return Err(bad(format!("ally_policy `{}`", tr.ally_policy)));
    }
    let heuristic = tr.ally_policy == "heuristic";
    let init = &tr.init;
    let types: Vec<UnitType> = init
        .unit_types
        .iter()
        .map(|&t| {
            UnitType::from_index(t)
                .filter(|t| t.index() < N_UNIT_TYPES)
                .ok_or_else(|| bad(format!("unit type {t}")))
        })
        .collect::<Result<_, _>>()?;
    let map = SmaxMap::by_name(&tr.scenario).map_err(|e| bad(e.to_string()))?;
    if !map.terrain.is_empty() {
        return Err(bad(format!("{} has terrain, which SMAX has not", map.name)));
    }
    if map.smacv2 != k.smacv2_position_generation
        || (!map.smacv2
            && (map.allies(), map.enemies())
                != (
                    types[..na.min(types.len())].to_vec(),
                    types[na.min(types.len())..].to_vec(),
                ))
    {
        return Err(bad(format!(
            "unit types {:?} are not those of {}",
            init.unit_types, tr.scenario
        )));
    }
    let obs_size = crate::smax::UNIT_FEATURES * (n - 1) + crate::smax::OWN_FEATURES;
    if tr.derived.obs_size != obs_size {
        return Err(bad(format!(
            "derived.obs_size {}, {na} vs {ne} units give {obs_size}",
            tr.derived.obs_size
        )));
    }
    let ws = (crate::smax::STATE_FEATURES + 2) * n;
    let len = |what: String, got: usize, want: usize| {
        if got == want {
            Ok(())
        } else {
            Err(bad(format!("{what} has {got} entries, expected {want}")))
        }
    };
    let ps_len = |what: String, ps: &Option<PolicyStateJson>, size: usize| match ps {
        Some(p) => {
            len(
                format!("{what}.default_target"),
                p.default_target.len(),
                size,
            )?;
            len(
                format!("{what}.last_attacked_enemy"),
                p.last_attacked_enemy.len(),
                size,
            )
        }
        None if heuristic => Err(bad(format!("{what} missing in a heuristic trace"))),
        None => Ok(()),
    };
    for (what, got) in [
        ("unit_positions", init.unit_positions.len()),
        ("unit_health", init.unit_health.len()),
        ("unit_alive", init.unit_alive.len()),
        ("unit_types", init.unit_types.len()),
        ("unit_teams", init.unit_teams.len()),
        ("unit_weapon_cooldowns", init.unit_weapon_cooldowns.len()),
        ("prev_movement_actions", init.prev_movement_actions.len()),
        ("prev_attack_actions", init.prev_attack_actions.len()),
    ] {
        len(format!("init.{what}"), got, n)?;
    }
    if init
        .unit_teams
        .iter()
        .enumerate()
        .any(|(i, &t)| usize::from(t) != usize::from(i >= na))
    {
        return Err(bad(format!("init.unit_teams {:?}", init.unit_teams)));
    }
    ps_len(
        "init.enemy_policy_state".into(),
        &Some(init.enemy_policy_state.clone()),
        ne,
    )?;
    ps_len("init.ally_policy_state".into(), &init.ally_policy_state, na)?;
    let rows = |what: String, v: &[Vec<f32>]| {
        len(what.clone(), v.len(), na)?;
        v.iter()
            .enumerate()
            .try_for_each(|(i, r)| len(format!("{what}[{i}]"), r.len(), obs_size))
    };
    let avail_rows = |what: String, v: &[Vec<u8>]| {
        len(what.clone(), v.len(), na)?;
        v.iter()
            .enumerate()
            .try_for_each(|(i, r)| len(format!("{what}[{i}]"), r.len(), 5 + ne))
    };
    rows("init.obs".into(), &init.obs)?;
    len("init.world_state".into(), init.world_state.len(), ws)?;
    avail_rows("init.avail_actions".into(), &init.avail_actions)?;
    if tr.steps.is_empty() || tr.summary.num_steps != tr.steps.len() {
        return Err(bad(format!(
            "{} steps, summary.num_steps = {}",
            tr.steps.len(),
            tr.summary.num_steps
        )));
    }
    for (t, st) in tr.steps.iter().enumerate() {
        let at = |w: &str| format!("steps[{t}].{w}");
        if st.t != t + 1 {
            return Err(bad(format!("{} = {}, expected {}", at("t"), st.t, t + 1)));
        }
        len(at("ally_actions"), st.ally_actions.len(), na)?;
        len(at("enemy_actions"), st.enemy_actions.len(), ne)?;
        len(at("movement"), st.movement.len(), n)?;
        len(at("attack"), st.attack.len(), n)?;
        len(at("ticks"), st.ticks.len(), cfg.ticks_per_step)?;
        for (k, tk) in st.ticks.iter().enumerate() {
            for (w, got) in [
                ("pos", tk.pos.len()),
                ("health", tk.health.len()),
                ("alive", tk.alive.len()),
                ("cooldown", tk.cooldown.len()),
            ] {
                len(format!("steps[{t}].ticks[{k}].{w}"), got, n)?;
            }
        }
        if let Some(e) = st
            .cooldown_tape
            .iter()
            .find(|e| e.0 >= cfg.ticks_per_step || e.1 >= n || e.2 >= n)
        {
            return Err(bad(format!(
                "{} entry {e:?} is out of range",
                at("cooldown_tape")
            )));
        }
        len(at("enemy_move_choice"), st.enemy_move_choice.len(), ne)?;
        if heuristic {
            match &st.ally_move_choice {
                Some(c) => len(at("ally_move_choice"), c.len(), na)?,
                None => return Err(bad(format!("{} missing", at("ally_move_choice")))),
            }
        }
        rows(at("obs"), &st.obs)?;
        len(at("world_state"), st.world_state.len(), ws)?;
        avail_rows(at("avail_actions"), &st.avail_actions)?;
        len(at("rewards"), st.rewards.len(), na)?;
        len(at("dones"), st.dones.len(), na)?;
        ps_len(
            at("enemy_policy_state"),
            &Some(st.enemy_policy_state.clone()),
            ne,
        )?;
        ps_len(at("ally_policy_state"), &st.ally_policy_state, na)?;
    }
    Ok((cfg, types))
}

fn policy_states(p: &PolicyStateJson) -> Vec<HeuristicState> {
    p.default_target
        .iter()
        .zip(&p.last_attacked_enemy)
        .map(|(&d, &l)| HeuristicState {
            default_target: d,
            last_attacked: l,
        })
        .collect()
}

/// The recorded state at the start of step `t` (0-based): `init`, or after step t − 1.
fn recorded_state(tr: &TraceJson, types: &[UnitType], t: usize) -> State {
    if t == 0 {
        let i = &tr.init;
        return State {
            pos: i.unit_positions.clone(),
            health: i.unit_health.clone(),
            alive: i.unit_alive.clone(),
            types: types.to_vec(),
            cooldown: i.unit_weapon_cooldowns.clone(),
            prev_move: i.prev_movement_actions.clone(),
            prev_attack: i.prev_attack_actions.clone(),
            step: i.step,
        };
    }
    let p = &tr.steps[t - 1];
    let last = &p.ticks[p.ticks.len() - 1];
    State {
        pos: last.pos.clone(),
        health: last.health.clone(),
        alive: last.alive.clone(),
        types: types.to_vec(),
        cooldown: last.cooldown.clone(),
        prev_move: p.movement.clone(),
        prev_attack: p.attack.clone(),
        step: p.state_step,
    }
}

/// Buffers and state of one replay.
struct Replay<'a> {
    tr: &'a TraceJson,
    world: Smax,
    enemy_h: Heuristic,
    ally_h: Option<Heuristic>,
    enemy_ps: Vec<HeuristicState>,
    ally_ps: Vec<HeuristicState>,
    obs: Vec<f32>,
    ws: Vec<f32>,
    avail: Vec<bool>,
    movement: Vec<[f32; 2]>,
    attack: Vec<usize>,
    actions: Vec<usize>,
    shots: Vec<Shot>,
    deaths: Vec<[usize; 3]>,
    errs: SmaxErrors,
}

impl Replay<'_> {
    /// Ally observations, world state and avail actions against the recorded ones.
    fn compare_outputs(&mut self, obs: &[Vec<f32>], ws: &[f32], avail: &[Vec<u8>], when: &str) {
        let na = self.world.n_allies();
        for (i, rec) in obs.iter().enumerate().take(na) {
            self.world.obs_into(i, &mut self.obs);
            self.errs.obs = self.errs.obs.max(max_err(&self.obs, rec));
        }
        self.world.world_state_into(&mut self.ws);
        self.errs.world_state = self.errs.world_state.max(max_err(&self.ws, ws));
        for (i, rec) in avail.iter().enumerate().take(na) {
            self.world.ally_avail_into(i, &mut self.avail);
            if self.avail.iter().zip(rec).any(|(&a, &b)| a != (b != 0)) {
                let ours: Vec<u8> = self.avail.iter().map(|&a| u8::from(a)).collect();
                self.errs.miss(Kind::Avail, || {
                    format!("{when}: avail actions of ally {i}: ours {ours:?}, trace {rec:?}")
                });
            }
        }
    }

    /// One team's heuristic decisions from the current state, with the recorded move
    /// choices; writes the actions to `self.actions` and compares them with `recorded`.
    fn heuristic_team(&mut self, t: usize, team: usize, choices: &[i64], recorded: &[usize]) {
        let na = self.world.n_allies();
        let (h, first) = if team == 0 {
            (self.ally_h.expect("heuristic allies"), 0)
        } else {
            (self.enemy_h, na)
        };
        self.actions.clear();
        for (u, &choice) in choices.iter().enumerate() {
            self.world.obs_into(first + u, &mut self.obs);
            let ps = if team == 0 {
                &mut self.ally_ps[u]
            } else {
                &mut self.enemy_ps[u]
            };
            let mut bad_pick = false;
            let d = h.act(u, &self.obs, ps, |visible, _| {
                if (0..64).contains(&choice) && visible >> choice & 1 == 1 {
                    choice as usize
                } else {
                    bad_pick = true;
                    nth_set_bit(visible, 0)
                }
            });
            let who = if team == 0 { "ally" } else { "enemy" };
            if bad_pick || (d.visible == 0 && choice != -1) {
                let vis = d.visible;
                self.errs.miss(Kind::MoveChoice, || {
                    format!("step {}: {who} {u}'s recorded move choice {choice} is not a visible slot (visible mask {vis:#b})", t + 1)
                });
            }
            if d.action != recorded[u] {
                let kind = if team == 0 {
                    Kind::AllyActions
                } else {
                    Kind::EnemyActions
                };
                let rec = recorded[u];
                self.errs.miss(kind, || {
                    format!(
                        "step {}: heuristic {who} {u} chose {}, the trace has {rec}",
                        t + 1,
                        d.action
                    )
                });
            }
            self.actions.push(d.action);
        }
    }

    fn compare_policy(
        &mut self,
        t: usize,
        ours: &[HeuristicState],
        rec: &PolicyStateJson,
        who: &str,
    ) {
        if ours != policy_states(rec).as_slice() {
            self.errs.miss(Kind::PolicyState, || {
                format!(
                    "step {}: {who} heuristic states differ: ours {ours:?}",
                    t + 1
                )
            });
        }
    }

    /// Replay step `t` (0-based) from the world's current state. `free`: act with our
    /// heuristic's actions instead of the recorded ones.
    fn step(&mut self, t: usize, free: bool) -> Result<crate::smax::StepResult, EnvError> {
        let tr = self.tr;
        let st = &tr.steps[t];
        let na = self.world.n_allies();
        // Heuristic decisions (from the state at the start of the step).
        self.heuristic_team(t, 1, &st.enemy_move_choice, &st.enemy_actions);
        let enemy_actions = if free {
            self.actions.clone()
        } else {
            st.enemy_actions.clone()
        };
        let mut ally_actions = st.ally_actions.clone();
        if let Some(choices) = &st.ally_move_choice
            && self.ally_h.is_some()
        {
            self.heuristic_team(t, 0, choices, &st.ally_actions);
            if free {
                ally_actions.clone_from(&self.actions);
            }
        }
        // Decoding.
        let (mv, at) = self.movement.split_at_mut(na);
        let (aa, ae) = self.attack.split_at_mut(na);
        let bad_action = |e: EnvError| malformed(Path::new(""), format!("steps[{t}]: {e}"));
        self.world
            .decode_into(0, &ally_actions, mv, aa)
            .map_err(bad_action)?;
        self.world
            .decode_into(1, &enemy_actions, at, ae)
            .map_err(bad_action)?;
        self.errs.movement = self
            .errs
            .movement
            .max(max_err2(&self.movement, &st.movement));
        if self.attack != st.attack {
            let ours = self.attack.clone();
            self.errs.miss(Kind::Attack, || {
                format!(
                    "step {}: decoded attacks ours {ours:?}, trace {:?}",
                    t + 1,
                    st.attack
                )
            });
        }
        // The ticks.
        self.world.begin_step();
        for (k, rec) in st.ticks.iter().enumerate() {
            let alive_before = self.world.state().alive.clone();
            self.shots.clear();
            let shots = &mut self.shots;
            let tape = &st.cooldown_tape;
            self.world
                .tick(k, &self.movement, &self.attack, &mut |shot| {
                    shots.push(shot);
                    tape.iter()
                        .find(|e| e.0 == k && e.1 == shot.unit)
                        .map_or(0.0, |e| e.3)
                });
            let mut ours: Vec<(usize, usize)> =
                self.shots.iter().map(|s| (s.unit, s.target)).collect();
            let mut theirs: Vec<(usize, usize)> = tape
                .iter()
                .filter(|e| e.0 == k)
                .map(|e| (e.1, e.2))
                .collect();
            ours.sort_unstable();
            theirs.sort_unstable();
            if ours != theirs {
                self.errs.miss(Kind::Shots, || {
                    format!(
                        "step {} tick {k}: shots (unit, target) ours {ours:?}, trace {theirs:?}",
                        t + 1
                    )
                });
            }
            let s = self.world.state();
            for e in tape.iter().filter(|e| e.0 == k) {
                self.errs.cooldown = self.errs.cooldown.max(abs_err(s.cooldown[e.1], e.4));
            }
            self.errs.pos = self.errs.pos.max(max_err2(&s.pos, &rec.pos));
            self.errs.health = self.errs.health.max(max_err(&s.health, &rec.health));
            self.errs.cooldown = self.errs.cooldown.max(max_err(&s.cooldown, &rec.cooldown));
            if s.alive != rec.alive {
                let ours = s.alive.clone();
                self.errs.miss(Kind::Alive, || {
                    format!(
                        "step {} tick {k}: alive ours {ours:?}, trace {:?}",
                        t + 1,
                        rec.alive
                    )
                });
            }
            let alive_now = &self.world.state().alive;
            for (u, (&was, &is)) in alive_before.iter().zip(alive_now).enumerate() {
                if was && !is {
                    self.deaths.push([t + 1, k, u]);
                }
            }
        }
        let r = self.world.end_step();
        // Outputs after the step.
        self.compare_outputs(
            &st.obs,
            &st.world_state,
            &st.avail_actions,
            &format!("step {}", t + 1),
        );
        for &rw in &st.rewards {
            self.errs.reward = self.errs.reward.max(abs_err(r.reward, rw));
        }
        let s = self.world.state();
        if st.dones.iter().zip(&s.alive).any(|(&d, &a)| d == a) {
            let ours: Vec<bool> = s.alive[..na].iter().map(|a| !a).collect();
            self.errs.miss(Kind::Dones, || {
                format!("step {}: dones ours {ours:?}, trace {:?}", t + 1, st.dones)
            });
        }
        if r.done != st.done || s.step != st.state_step {
            let step = s.step;
            self.errs.miss(Kind::Done, || {
                format!(
                    "step {}: done/step ours {}/{step}, trace {}/{}",
                    t + 1,
                    r.done,
                    st.done,
                    st.state_step
                )
            });
        }
        let ours = self.enemy_ps.clone();
        self.compare_policy(t, &ours, &st.enemy_policy_state, "enemy");
        if let Some(rec) = &st.ally_policy_state
            && self.ally_h.is_some()
        {
            let ours = self.ally_ps.clone();
            self.compare_policy(t, &ours, rec, "ally");
        }
        Ok(r)
    }
}

fn replay(
    tr: &TraceJson,
    path: &Path,
    cfg: SmaxConfig,
    types: &[UnitType],
    free: bool,
) -> Result<SmaxErrors, EnvError> {
    let na = tr.num_allies;
    let mut world =
        Smax::new(cfg, &types[..na], &types[na..]).map_err(|e| malformed(path, e.to_string()))?;
    let enemy_h = Heuristic::new(&world, 1, tr.env_kwargs.enemy_shoots)
        .map_err(|e| malformed(path, e.to_string()))?;
    let ally_h = if tr.ally_policy == "heuristic" {
        Some(Heuristic::new(&world, 0, true).map_err(|e| malformed(path, e.to_string()))?)
    } else {
        None
    };
    world
        .set_state(recorded_state(tr, types, 0))
        .map_err(|e| malformed(path, e.to_string()))?;
    let n = world.n_units();
    let mut rp = Replay {
        tr,
        enemy_h,
        ally_h,
        enemy_ps: policy_states(&tr.init.enemy_policy_state),
        ally_ps: tr
            .init
            .ally_policy_state
            .as_ref()
            .map(policy_states)
            .unwrap_or_default(),
        obs: vec![0.0; world.obs_size()],
        ws: vec![0.0; world.world_state_size()],
        avail: vec![false; world.n_ally_actions()],
        movement: vec![[0.0; 2]; n],
        attack: vec![0; n],
        actions: Vec::with_capacity(n),
        shots: Vec::with_capacity(n),
        deaths: Vec::new(),
        errs: SmaxErrors::default(),
        world,
    };
    let i = &tr.init;
    rp.compare_outputs(&i.obs, &i.world_state, &i.avail_actions, "init");
    let mut end = None;
    for t in 0..tr.steps.len() {
        if !free && t > 0 {
            rp.world
                .set_state(recorded_state(tr, types, t))
                .map_err(|e| malformed(path, e.to_string()))?;
            rp.enemy_ps = policy_states(&tr.steps[t - 1].enemy_policy_state);
            if let Some(p) = &tr.steps[t - 1].ally_policy_state {
                rp.ally_ps = policy_states(p);
            }
        }
        let r = rp.step(t, free).map_err(|e| match e {
            EnvError::MalformedTrace { reason, .. } => malformed(path, reason),
            other => other,
        })?;
        if end.is_none() && r.done {
            end = Some((t + 1, r.outcome));
        }
    }
    if free {
        if rp.deaths != tr.summary.deaths {
            let ours = rp.deaths.clone();
            rp.errs.miss(Kind::Deaths, || {
                format!(
                    "deaths [step, tick, unit] ours {ours:?}, trace {:?}",
                    tr.summary.deaths
                )
            });
        }
        let want = if tr.summary.truncated {
            None
        } else {
            Some(tr.summary.outcome.as_str())
        };
        let (ours_step, ours_outcome) = match end {
            Some((s, o)) => (Some(s), o.map(|o| o.name())),
            None => (None, None),
        };
        let want_step = want.map(|_| tr.summary.num_steps);
        if ours_outcome != want || ours_step != want_step {
            rp.errs.miss(Kind::Outcome, || {
                format!(
                    "outcome ours {ours_outcome:?} on step {ours_step:?}, trace {want:?} on step {want_step:?}"
                )
            });
        }
    }
    Ok(rp.errs)
}

/// Replay a SMAX trace's text in both modes (module docs). `Err` for a malformed trace;
/// deviations are in the report ([`SmaxReport::check`]).
pub fn replay_text(path: &Path, text: &str) -> Result<SmaxReport, EnvError> {
    let tr: TraceJson =
        serde_json::from_str(text).map_err(|e| malformed(path, format!("JSON: {e}")))?;
    let (cfg, types) = validate(&tr, path)?;
    let per_step = replay(&tr, path, cfg, &types, false)?;
    let free = replay(&tr, path, cfg, &types, true)?;
    Ok(SmaxReport {
        path: path.to_path_buf(),
        scenario: tr.scenario.clone(),
        ally_policy: tr.ally_policy.clone(),
        n_allies: tr.num_allies,
        n_enemies: tr.num_enemies,
        steps: tr.steps.len(),
        shots: tr.steps.iter().map(|s| s.cooldown_tape.len()).sum(),
        outcome: tr.summary.outcome.clone(),
        per_step,
        free,
    })
}
