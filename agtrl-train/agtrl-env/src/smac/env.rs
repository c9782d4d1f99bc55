//! [`SmacEnv`]: SMAX behind the crate's [`MultiAgentEnv`] interface.
//!
//! * **Agents** are SMAX's allies in unit order, named `<type>_<k>` (`marine_0`, ...).
//!   Actions are SMAX's: 0 north, 1 east, 2 south, 3 west, 4 stop, 5 + k attack enemy k
//!   (on `MMM2` the medivac's 5 + k heals ally k, see [`crate::smax::maps`]);
//!   an unavailable action (SMAX's mask, [`MultiAgentEnv::avail_actions`]) is an error.
//! * **Enemies** play SMAX's heuristic ([`Heuristic`]), stepped as `HeuristicEnemySMAX`
//!   steps it: decided from the enemies' observations before the step.
//! * **Randomness** (start positions, cooldown jitter, the heuristic's pick of a visible
//!   enemy) comes from agtrl's RNG seeded by [`MultiAgentEnv::reset`]'s seed; the
//!   distributions are SMAX's, the draws are not JAX's. Same seed, same episode.
//! * **Rewards** are SMAX's (shared by all agents, dead ones too): the enemies' health
//!   lost this step over their maximum, averaged over enemies, plus 1 for a won battle.
//!   The maximum return is 2.
//! * **Episode end**: `terminated` when a team is dead, `truncated` when SMAX's step
//!   limit ends it (on step 101, `episode_limit`).
//! * `flat_obs` is SMAX's `unit_list` observation, `state` SMAX's world state.
//!
//! **Entity view** (agtrl's addition). Built with agtrl-core's [`CommGraph`] and
//! [`ObsBuilder`], the code the deployed policy uses. Graph nodes are the agents; a
//! unit's heading is its last direction of motion (at the start +x, towards the
//! enemy). Dead agents are placed far outside the map for the graph, so they have no
//! edges. Rows: 0 = self, then teammates reached by graph edges (alive), then enemies the
//! agent sees (SMAX's visibility: alive and within its sight range), cut to `max_rows`
//! nearest first; features in [`super::features`]. A dead agent gets only its self row.
//! Dropout draws come from a stream derived from the reset seed and the step.
//!
//! **Enemy ids** (off by default, [`SmacEnv::set_enemy_ids`]): `n_enemies` more columns
//! `enemy_0 ..`, a one-hot of the enemy's index on enemy rows, so that a policy reading
//! only rows can tell which attack action `5 + k` hits which enemy it sees.
//!
//! **Handicap** (agtrl's addition, for training curricula only): with
//! [`MultiAgentEnv::set_handicap`] the enemies start with that fraction of their health.

use agtrl_core::graph::{CommGraph, GraphConfig, heading_from_velocity};
use agtrl_core::obs::{FLAG_COLUMNS, MAX_ROWS, ObsBuilder, RoleFlags};
use agtrl_core::rng::Rng;

use super::features::{
    MAX_ENTITY_FEAT_DIM, entity_feat_dim, entity_feature_names, offset, relative_columns,
    unit_columns_into,
};
use crate::env::{check_actions, check_handicap, check_len};
use crate::smax::heuristic::{Heuristic, HeuristicState, nth_set_bit};
use crate::smax::maps::SmaxMap;
use crate::smax::{Outcome, Smax, SmaxConfig, UnitType};
use crate::view_graph::{build_graph, dropout_rng, view_error};
use crate::{
    EntityStats, EnvError, EnvSpec, EpisodeMetrics, MultiAgentEnv, ObsView, StepInfo, StepStatus,
};

/// The paper's communication radius on the SMAC maps (in map units).
pub const SMAC_RADIUS: f32 = 15.0;
/// Largest team the entity view supports (27m_vs_30m has 27).
pub const MAX_AGENTS: usize = 32;
/// Most enemies [`SmacEnv::set_enemy_ids`] supports (27m_vs_30m has 30).
pub const MAX_ENEMY_IDS: usize = 32;

type Graph = CommGraph<MAX_AGENTS, { MAX_AGENTS - 1 }>;

/// Room for one entity row's caller columns, enemy ids included.
const ROW_BUF: usize = MAX_ENTITY_FEAT_DIM + MAX_ENEMY_IDS;

/// The salt of the SMAC environments' dropout streams ([`dropout_rng`]).
const DROPOUT_SALT: u64 = 0x534d_4143_5f44_524f;

/// A SMAX battle as a [`MultiAgentEnv`] (module docs).
#[derive(Debug, Clone)]
pub struct SmacEnv {
    map: &'static SmaxMap,
    world: Smax,
    enemy: Heuristic,
    enemy_states: Vec<HeuristicState>,
    rng: Rng,
    handicap: f32,
    done: bool,
    outcome: Option<Outcome>,
    spec: EnvSpec,
    view: ObsView,
    seed: u64,
    returns: Vec<f64>,
    graph: Box<Graph>,
    graph_step: Option<usize>,
    pos: Vec<[f32; 2]>,
    headings: Vec<f32>,
    enemy_ids: bool,
    // Scratch, allocated once.
    obs: Vec<f32>,
    /// Per unit, the observer-independent columns of its entity row (enemy id included).
    unit_rows: Vec<[f32; ROW_BUF]>,
    enemy_actions: Vec<usize>,
    avail: Vec<bool>,
}

fn agent_names(types: &[UnitType]) -> Vec<String> {
    let mut counts = [0usize; crate::smax::MAX_UNIT_TYPES];
    types
        .iter()
        .map(|t| {
            let k = &mut counts[t.index()];
            *k += 1;
            format!("{}_{}", t.name(), *k - 1)
        })
        .collect()
}

impl SmacEnv {
    /// The map called `name` (e.g. `5m_vs_6m`, see [`crate::smax::maps::MAPS`]) with
    /// SMAX's default settings, reset with seed 0, and the paper's default view (r = 15,
    /// 120° FOV). Unknown names are [`EnvError::UnknownScenario`] listing the valid ones.
    pub fn new(name: &str) -> Result<Self, EnvError> {
        Self::with_config(name, SmaxConfig::default())
    }

    /// [`SmacEnv::new`] with other SMAX settings.
    pub fn with_config(name: &str, config: SmaxConfig) -> Result<Self, EnvError> {
        let map = SmaxMap::by_name(name)?;
        let allies = map.allies();
        let world = Smax::with_terrain(config, &allies, &map.enemies(), map.terrain)?;
        let n = world.n_allies();
        if n > MAX_AGENTS {
            return Err(EnvError::InvalidParam {
                name: "scenario",
                reason: format!("{n} agents, the entity view supports {MAX_AGENTS}"),
            });
        }
        let enemy = Heuristic::new(&world, 1, true)?;
        let spec = EnvSpec {
            name: format!("smac:{}", map.name),
            agent_names: agent_names(&allies),
            n_agents: n,
            n_actions: world.n_ally_actions(),
            obs_dim: world.obs_size(),
            state_dim: world.world_state_size(),
            base_feat_dim: entity_feat_dim(world.type_bits()),
            feature_names: entity_feature_names(world.type_bits()),
            feat_dim: 0,
            max_rows: 0,
            n_entities: world.n_units(),
            episode_limit: config.max_steps as usize + 1,
        };
        let ne = world.n_enemies();
        let mut env = Self {
            map,
            enemy,
            enemy_states: vec![HeuristicState::default(); ne],
            rng: Rng::new(0),
            handicap: 1.0,
            done: false,
            outcome: None,
            spec,
            view: ObsView::with_radius(SMAC_RADIUS),
            seed: 0,
            returns: vec![0.0; n],
            graph: Box::new(Graph::new(GraphConfig::new(SMAC_RADIUS)).map_err(view_error)?),
            graph_step: None,
            pos: Vec::with_capacity(n),
            headings: vec![0.0; n],
            enemy_ids: false,
            obs: vec![0.0; world.obs_size()],
            unit_rows: vec![[0.0; ROW_BUF]; world.n_units()],
            enemy_actions: vec![0; ne],
            avail: vec![false; n * world.n_ally_actions()],
            world,
        };
        env.set_view(ObsView::with_radius(SMAC_RADIUS))?;
        env.reset(0);
        Ok(env)
    }

    /// The map.
    pub fn map(&self) -> &'static SmaxMap {
        self.map
    }

    /// The SMAX world (state, observations, masks).
    pub fn world(&self) -> &Smax {
        &self.world
    }

    /// Mutable access to the world, for tests and custom set-ups (the entity view's graph
    /// is rebuilt on the next request).
    pub fn world_mut(&mut self) -> &mut Smax {
        self.graph_step = None;
        &mut self.world
    }

    /// The enemies' heuristic states.
    pub fn enemy_states(&self) -> &[HeuristicState] {
        &self.enemy_states
    }

    /// How the episode ended (`None` while it runs).
    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    /// Switch the enemy-id columns of the entity view on or off (module docs): with them,
    /// `base_feat_dim` = [`entity_feat_dim`] + `n_enemies` and the extra columns are named
    /// `enemy_0`, `enemy_1`, ... More than [`MAX_ENEMY_IDS`] enemies is
    /// [`EnvError::InvalidParam`] (nothing changes).
    pub fn set_enemy_ids(&mut self, on: bool) -> Result<(), EnvError> {
        let ne = self.world.n_enemies();
        if on && ne > MAX_ENEMY_IDS {
            return Err(EnvError::InvalidParam {
                name: "enemy_ids",
                reason: format!("{ne} enemies, at most {MAX_ENEMY_IDS} ids are supported"),
            });
        }
        self.enemy_ids = on;
        let mut names = entity_feature_names(self.world.type_bits());
        if on {
            names.extend((0..ne).map(|j| format!("enemy_{j}")));
        }
        self.spec.base_feat_dim = names.len();
        self.spec.feature_names = names;
        self.spec.feat_dim = self.spec.base_feat_dim + FLAG_COLUMNS;
        self.graph_step = None;
        Ok(())
    }

    /// Whether the entity view has the enemy-id columns.
    pub fn enemy_ids(&self) -> bool {
        self.enemy_ids
    }

    fn ensure_graph(&mut self) -> Result<(), EnvError> {
        let t = self.world.state().step as usize;
        if self.graph_step == Some(t) {
            return Ok(());
        }
        let view = self.view;
        self.pos.clear();
        let c = self.world.config();
        let far = 4.0 * (c.map_width + c.map_height) + 2.0 * view.radius;
        let s = self.world.state();
        for i in 0..self.spec.n_agents {
            if s.alive[i] {
                self.pos.push(s.pos[i]);
            } else {
                // Far outside the map and from each other: no edges.
                self.pos.push([-far * (i as f32 + 1.0), -far]);
            }
        }
        let rng = dropout_rng(DROPOUT_SALT, self.seed, t as u64);
        build_graph(&mut self.graph, &view, &self.pos, &self.headings, rng)?;
        self.graph_step = Some(t);
        Ok(())
    }

    fn fill_avail(&mut self) {
        let na = self.spec.n_actions;
        for (i, row) in self.avail.chunks_exact_mut(na).enumerate() {
            self.world.ally_avail_into(i, row);
        }
    }
}

impl MultiAgentEnv for SmacEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The enemies start with `level` of their health from the next reset on.
    fn set_handicap(&mut self, level: f32) -> Result<(), EnvError> {
        check_handicap(level)?;
        self.handicap = level;
        Ok(())
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.rng = Rng::new(seed ^ 0x534d_4158_5f52_5354);
        self.world.reset(self.map, &mut self.rng);
        if self.handicap != 1.0 {
            self.world.scale_enemy_health(self.handicap);
        }
        self.enemy_states
            .iter_mut()
            .for_each(|s| *s = HeuristicState::default());
        self.returns.iter_mut().for_each(|r| *r = 0.0);
        self.headings.iter_mut().for_each(|h| *h = 0.0);
        self.done = false;
        self.outcome = None;
        self.graph.unfreeze();
        self.graph_step = None;
    }

    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        check_len("rewards", rewards.len(), self.spec.n_agents)?;
        if self.done {
            return Err(EnvError::EpisodeOver {
                t: self.world.state().step as usize,
                limit: self.spec.episode_limit,
            });
        }
        self.fill_avail();
        check_actions(
            actions,
            self.spec.n_agents,
            self.spec.n_actions,
            Some(&self.avail),
        )?;
        // The heuristic enemy decides from the state before the step.
        let na = self.world.n_allies();
        let rng = &mut self.rng;
        for (e, (a, st)) in self
            .enemy_actions
            .iter_mut()
            .zip(&mut self.enemy_states)
            .enumerate()
        {
            // A shooter's heuristic reads no block of its own team.
            let w = &self.world;
            if w.config().units.is_healer(w.state().types[na + e]) {
                w.obs_into(na + e, &mut self.obs);
            } else {
                w.obs_other_team_into(na + e, &mut self.obs);
            }
            let d = self.enemy.act(e, &self.obs, st, |vis, count| {
                nth_set_bit(vis, rng.below(count))
            });
            *a = d.action;
        }
        let tps = self.world.config().time_per_step;
        let r = self
            .world
            .step_discrete(actions, &self.enemy_actions, |_| {
                -tps + 3.0 * tps * rng.next_f32()
            })?;
        let s = self.world.state();
        for (h, m) in self.headings.iter_mut().zip(&s.prev_move) {
            if m[0] != 0.0 || m[1] != 0.0 {
                *h = heading_from_velocity(*m, *h);
            }
        }
        rewards.iter_mut().for_each(|x| *x = r.reward);
        self.returns
            .iter_mut()
            .for_each(|x| *x += f64::from(r.reward));
        self.done = r.done;
        self.outcome = r.outcome;
        let truncated = r.outcome == Some(Outcome::TimeLimit);
        Ok(StepStatus {
            terminated: r.done && !truncated,
            truncated,
            info: StepInfo {
                won: r.done.then_some(r.outcome == Some(Outcome::Win)),
                ..StepInfo::default()
            },
        })
    }

    fn t(&self) -> usize {
        self.world.state().step as usize
    }

    fn is_done(&self) -> bool {
        self.done
    }

    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        let na = self.spec.n_actions;
        check_len("avail_actions", out.len(), self.spec.n_agents * na)?;
        for (i, row) in out.chunks_exact_mut(na).enumerate() {
            self.world.ally_avail_into(i, row);
        }
        Ok(())
    }

    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        let d = self.spec.obs_dim;
        check_len("flat_obs", out.len(), self.spec.n_agents * d)?;
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            self.world.obs_into(i, row);
        }
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", out.len(), self.spec.state_dim)?;
        self.world.world_state_into(out);
        Ok(())
    }

    fn view(&self) -> ObsView {
        self.view
    }

    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError> {
        view.validate()?;
        let rows = if view.max_rows == 0 {
            self.spec.n_entities.min(MAX_ROWS)
        } else {
            view.max_rows
        };
        if rows == 0 {
            return Err(EnvError::InvalidParam {
                name: "max_rows",
                reason: "must be at least 1".into(),
            });
        }
        self.view = view;
        self.spec.max_rows = rows;
        self.spec.feat_dim = self.spec.base_feat_dim + FLAG_COLUMNS;
        self.graph_step = None;
        Ok(())
    }

    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError> {
        let n = self.spec.n_agents;
        let r = self.spec.max_rows;
        let f = self.spec.feat_dim;
        check_len("entity rows", rows.len(), n * r * f)?;
        check_len("entity allow", allow.len(), n * r)?;
        self.ensure_graph()?;
        let flags = RoleFlags {
            ag_in: self.view.ag_in,
            is_ag: self.view.is_ag,
        };
        let world = &self.world;
        let graph = &self.graph;
        let s = world.state();
        let cfg = world.config();
        let u = &cfg.units;
        let centre = [cfg.map_width / 2.0, cfg.map_height / 2.0];
        let mut stats = EntityStats {
            edges: graph.edge_count(),
            rows_cut: 0,
        };
        let bfd = self.spec.base_feat_dim;
        let id_at = entity_feat_dim(world.type_bits());
        // Once per step: every unit's observer-independent columns.
        for (k, row) in self.unit_rows.iter_mut().enumerate() {
            let row = &mut row[..bfd];
            unit_columns_into(world, k, row);
            if self.enemy_ids && k >= n {
                row[id_at + k - n] = 1.0;
            }
        }
        let unit_rows = &self.unit_rows;
        let mut feat_buf = [0.0f32; ROW_BUF];
        let feat = &mut feat_buf[..bfd];
        for (i, (rows_i, allow_i)) in rows
            .chunks_exact_mut(r * f)
            .zip(allow.chunks_exact_mut(r))
            .enumerate()
        {
            let me = s.pos[i];
            let ti = s.types[i];
            let sight = u.sight_range[ti.index()];
            let range = u.attack_range[ti.index()];
            let healer = u.is_healer(ti);
            // Self row: position relative to the map centre, distance 0, not a target.
            feat.copy_from_slice(&unit_rows[i][..bfd]);
            relative_columns(feat, sight, [0.0; 3], false);
            feat[0] = (me[0] - centre[0]) / sight;
            feat[1] = (me[1] - centre[1]) / sight;
            let mut b =
                ObsBuilder::new(rows_i, allow_i, f, flags, i, me, feat).map_err(view_error)?;
            if s.alive[i] {
                for &j in graph.neighbours(i) {
                    let j = usize::from(j);
                    if !s.alive[j] {
                        continue;
                    }
                    // A teammate is a target only of a healer's heal.
                    let attackable = healer && world.can_target(i, j);
                    feat.copy_from_slice(&unit_rows[j][..bfd]);
                    relative_columns(feat, sight, offset(world, i, j), attackable);
                    b.push_teammate(j, s.pos[j], feat).map_err(view_error)?;
                }
                for (e, unit_row) in unit_rows.iter().enumerate().skip(n) {
                    // SMAX's visibility: alive and closer than the observer's sight.
                    let o = offset(world, i, e);
                    if !(s.alive[e] && o[2] < sight) {
                        continue;
                    }
                    // `can_target` for a shooter: the same distance against its range.
                    let attackable = if healer {
                        world.can_target(i, e)
                    } else {
                        u.can_hit(ti, s.types[e]) && o[2] < range
                    };
                    feat.copy_from_slice(&unit_row[..bfd]);
                    relative_columns(feat, sight, o, attackable);
                    b.push_entity(s.pos[e], feat).map_err(view_error)?;
                }
            }
            stats.rows_cut += b.finish(&**graph).cut();
        }
        Ok(stats)
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            steps: self.t(),
            agent_returns: self.returns.clone(),
            won: Some(self.outcome == Some(Outcome::Win)),
            ..EpisodeMetrics::default()
        }
    }
}
