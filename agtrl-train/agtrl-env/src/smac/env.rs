//! [`SmacEnv`]: the simulator behind the crate's [`MultiAgentEnv`] interface.
//!
//! Agents are our units in scenario order (`marine_0`, `marine_1`, ...). Rewards are
//! SMAC's shared team reward (every agent gets the same number). The flat observation,
//! the state and the entity rows are documented in [`super::features`].
//!
//! **Entity view.** Built with agtrl-core's [`CommGraph`] and [`ObsBuilder`], the code the
//! deployed policy uses. Graph nodes are our agents; a unit's heading is its last
//! direction of motion (at the start: towards the enemy, +x). Dead agents are placed far
//! outside the map for the graph, so they have no edges, and are never pushed as rows.
//! Rows: 0 = self (columns `dx`, `dy` hold the position relative to the map centre, over
//! the sight range, since the relative position of self is always 0), then teammates
//! reached by graph edges, then living enemies within the sight range 9, cut to
//! `max_rows` nearest first. A dead agent gets only its (all-zero-health) self row.
//! Dropout draws come from a stream derived from the reset seed and the step, so they
//! do not depend on how often the view is asked for.
//!
//! **Enemy ids** (off by default, [`SmacEnv::set_enemy_ids`]): `n_enemies` more columns
//! `enemy_0 ..`, a one-hot of the enemy's index on enemy rows (zero on other rows). The
//! policy's action `6 + j` attacks enemy j, but rows are sorted by distance and carry no
//! index, so without these columns a policy that reads only the rows cannot tell which
//! attack action hits which enemy it sees.

use agtrl_core::graph::{CommGraph, GraphConfig, GraphMode, heading_from_velocity};
use agtrl_core::obs::{FLAG_COLUMNS, MAX_ROWS, ObsBuilder, RoleFlags};
use agtrl_core::rng::Rng;

use super::features::{
    ENTITY_FEAT_DIM, ENTITY_FEATURES, Layout, enemy_visible, entity_row_into, flat_obs_into,
    state_into,
};
use super::scenario::{MAP_HEIGHT, MAP_WIDTH, Scenario};
use super::sim::{Battle, SIGHT_RANGE, SmacConfig};
use crate::env::check_len;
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

fn view_error(e: impl std::fmt::Display) -> EnvError {
    EnvError::EntityView(e.to_string())
}

/// The SMAC-style simulator as a [`MultiAgentEnv`].
#[derive(Debug, Clone)]
pub struct SmacEnv {
    battle: Battle,
    layout: Layout,
    spec: EnvSpec,
    view: ObsView,
    seed: u64,
    returns: Vec<f64>,
    graph: Box<Graph>,
    graph_step: Option<usize>,
    pos: Vec<[f32; 2]>,
    headings: Vec<f32>,
    enemy_ids: bool,
}

impl SmacEnv {
    /// The scenario called `name` (e.g. `5m_vs_6m`) with `config`, reset with seed 0, and
    /// the paper's default view (r = 15, 120° FOV). Unknown names are
    /// [`EnvError::UnknownScenario`] with the list of valid names.
    pub fn new(name: &str, config: SmacConfig) -> Result<Self, EnvError> {
        let scenario = Scenario::by_name(name)?;
        let battle = Battle::new(scenario, config, 0)?;
        let n = battle.n_allies();
        if n > MAX_AGENTS {
            return Err(EnvError::InvalidParam {
                name: "scenario",
                reason: format!("{n} agents, the entity view supports {MAX_AGENTS}"),
            });
        }
        let layout = Layout::of(&battle);
        let mut counts = [0usize; super::units::N_UNIT_TYPES];
        let agent_names = battle.units()[..n]
            .iter()
            .map(|u| {
                let k = &mut counts[u.ty.index()];
                *k += 1;
                format!("{}_{}", u.ty.name(), *k - 1)
            })
            .collect();
        let spec = EnvSpec {
            name: format!("smac:{}", scenario.name),
            agent_names,
            n_agents: n,
            n_actions: battle.n_actions(),
            obs_dim: layout.obs_dim,
            state_dim: layout.state_dim,
            base_feat_dim: ENTITY_FEAT_DIM,
            feature_names: ENTITY_FEATURES.iter().map(|s| s.to_string()).collect(),
            feat_dim: 0,
            max_rows: 0,
            n_entities: n + battle.n_enemies(),
            episode_limit: scenario.episode_limit,
        };
        let mut env = Self {
            battle,
            layout,
            spec,
            view: ObsView::with_radius(SMAC_RADIUS),
            seed: 0,
            returns: vec![0.0; n],
            graph: Box::new(Graph::new(GraphConfig::new(SMAC_RADIUS)).map_err(view_error)?),
            graph_step: None,
            pos: Vec::with_capacity(n),
            headings: Vec::with_capacity(n),
            enemy_ids: false,
        };
        env.set_view(ObsView::with_radius(SMAC_RADIUS))?;
        Ok(env)
    }

    /// The underlying battle (units, scenario, masks).
    pub fn battle(&self) -> &Battle {
        &self.battle
    }

    /// Mutable access to the battle, for tests and custom set-ups (the entity view's
    /// graph is rebuilt on the next request).
    pub fn battle_mut(&mut self) -> &mut Battle {
        self.graph_step = None;
        &mut self.battle
    }

    /// The flat observation and state layout.
    pub fn layout(&self) -> &Layout {
        &self.layout
    }

    /// Switch the enemy-id columns of the entity view on or off (module docs): with them,
    /// `base_feat_dim` = [`ENTITY_FEAT_DIM`] + `n_enemies` and the extra columns are named
    /// `enemy_0`, `enemy_1`, ... More than [`MAX_ENEMY_IDS`] enemies is
    /// [`EnvError::InvalidParam`] (nothing changes).
    pub fn set_enemy_ids(&mut self, on: bool) -> Result<(), EnvError> {
        let ne = self.battle.n_enemies();
        if on && ne > MAX_ENEMY_IDS {
            return Err(EnvError::InvalidParam {
                name: "enemy_ids",
                reason: format!("{ne} enemies, at most {MAX_ENEMY_IDS} ids are supported"),
            });
        }
        self.enemy_ids = on;
        let mut names: Vec<String> = ENTITY_FEATURES.iter().map(|s| s.to_string()).collect();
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

    fn dropout_rng(&self) -> Rng {
        let mut h = Rng::new(self.seed ^ 0x534d_4143_5f44_524f);
        let base = h.next_u64();
        let mut r = Rng::new(base ^ (self.battle.t() as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        r.next_u64();
        r
    }

    fn ensure_graph(&mut self) -> Result<(), EnvError> {
        let t = self.battle.t();
        if self.graph_step == Some(t) {
            return Ok(());
        }
        let view = self.view;
        let cfg = GraphConfig::new(view.radius)
            .with_fov(view.fov_deg)
            .with_mode(if view.static_graph {
                GraphMode::Static
            } else {
                GraphMode::Dynamic
            });
        self.graph.set_config(cfg).map_err(view_error)?;
        self.pos.clear();
        self.headings.clear();
        let far = 4.0 * (MAP_WIDTH + MAP_HEIGHT) + 2.0 * view.radius;
        for (i, u) in self.battle.units()[..self.spec.n_agents].iter().enumerate() {
            if u.alive {
                self.pos.push([u.x, u.y]);
            } else {
                // Far outside the map and from each other: no edges.
                self.pos.push([-far * (i as f32 + 1.0), -far]);
            }
            self.headings
                .push(heading_from_velocity([u.heading.0, u.heading.1], 0.0));
        }
        self.graph
            .build(&self.pos, &self.headings)
            .map_err(view_error)?;
        let mut rng = self.dropout_rng();
        if view.dropout > 0.0 {
            self.graph
                .drop_with_probability(view.dropout, &mut rng)
                .map_err(view_error)?;
        }
        if let Some(k) = view.drop_edges {
            self.graph.drop_exactly(k, &mut rng);
        }
        self.graph_step = Some(t);
        Ok(())
    }
}

impl MultiAgentEnv for SmacEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The enemies start with `level` of their health and shield (see
    /// [`Battle::set_enemy_health`]).
    fn set_handicap(&mut self, level: f32) -> Result<(), EnvError> {
        self.battle.set_enemy_health(level)
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.battle.reset(seed);
        self.returns.iter_mut().for_each(|r| *r = 0.0);
        self.graph.unfreeze();
        self.graph_step = None;
    }

    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        check_len("rewards", rewards.len(), self.spec.n_agents)?;
        let s = self.battle.step(actions)?;
        rewards.iter_mut().for_each(|r| *r = s.reward);
        self.returns
            .iter_mut()
            .for_each(|r| *r += f64::from(s.reward));
        let done = s.terminated || s.truncated;
        Ok(StepStatus {
            terminated: s.terminated,
            truncated: s.truncated,
            info: StepInfo {
                won: done.then_some(s.won),
                ..StepInfo::default()
            },
        })
    }

    fn t(&self) -> usize {
        self.battle.t()
    }

    fn is_done(&self) -> bool {
        self.battle.is_done()
    }

    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        let na = self.spec.n_actions;
        check_len("avail_actions", out.len(), self.spec.n_agents * na)?;
        for (i, row) in out.chunks_exact_mut(na).enumerate() {
            self.battle.avail_actions_into(i, row);
        }
        Ok(())
    }

    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        let d = self.spec.obs_dim;
        check_len("flat_obs", out.len(), self.spec.n_agents * d)?;
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            flat_obs_into(&self.battle, &self.layout, i, row);
        }
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", out.len(), self.spec.state_dim)?;
        state_into(&self.battle, &self.layout, out);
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
        let battle = &self.battle;
        let graph = &self.graph;
        let units = battle.units();
        let na = battle.n_allies();
        let mut stats = EntityStats {
            edges: graph.edge_count(),
            rows_cut: 0,
        };
        let mut feat_buf = [0.0f32; ENTITY_FEAT_DIM + MAX_ENEMY_IDS];
        let feat = &mut feat_buf[..self.spec.base_feat_dim];
        let ids = self.enemy_ids;
        for (i, (rows_i, allow_i)) in rows
            .chunks_exact_mut(r * f)
            .zip(allow.chunks_exact_mut(r))
            .enumerate()
        {
            let me = &units[i];
            entity_row_into(battle, i, i, feat);
            feat[0] = (me.x - MAP_WIDTH / 2.0) / SIGHT_RANGE;
            feat[1] = (me.y - MAP_HEIGHT / 2.0) / SIGHT_RANGE;
            let mut b = ObsBuilder::new(rows_i, allow_i, f, flags, i, [me.x, me.y], feat)
                .map_err(view_error)?;
            if me.alive {
                for &j in graph.neighbours(i) {
                    let j = usize::from(j);
                    let o = &units[j];
                    if !o.alive {
                        continue;
                    }
                    entity_row_into(battle, i, j, feat);
                    b.push_teammate(j, [o.x, o.y], feat).map_err(view_error)?;
                }
                for (e, eu) in units.iter().enumerate().skip(na) {
                    if enemy_visible(battle, i, e) {
                        entity_row_into(battle, i, e, feat);
                        if ids {
                            feat[ENTITY_FEAT_DIM + e - na] = 1.0;
                        }
                        b.push_entity([eu.x, eu.y], feat).map_err(view_error)?;
                    }
                }
            }
            stats.rows_cut += b.finish(&**graph).cut();
        }
        Ok(stats)
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        EpisodeMetrics {
            steps: self.battle.t(),
            agent_returns: self.returns.clone(),
            won: Some(self.battle.won()),
            ..EpisodeMetrics::default()
        }
    }
}
