//! MPE Spread (`simple_spread_v3`) and Predator-Prey (`simple_tag_v3`), faithful to the
//! Farama mpe2 package in f64.
//!
//! * Physics: [`world`] (soft contact for every pair, `p += v·dt` before the velocity update).
//! * Actions: `Discrete(5)` for every agent — 0 no-op, 1 −x, 2 +x, 3 −y, 4 +y, times the
//!   agent's `accel` (5.0 Spread, 3.0 predators, 4.0 prey). All actions are always available.
//! * Rewards, flat observations: exactly mpe2's (see the scenario sections below); the trace
//!   tests replay mpe2 recordings and match them to ≤ 1e-9 (measured: 0.0 or a few ulp).
//! * Reset: [`seeding`] reproduces numpy's `PCG64(SeedSequence(seed))` and `uniform`, so
//!   `reset(seed)` gives **the same initial state as mpe2's `env.reset(seed=seed)`**
//!   (checked against the recorded `init` of every trace).
//!
//! # Spread (`simple_spread_v3`, N agents, N landmarks, local_ratio 0.5, 25 steps)
//! `r_i = 0.5·(−Σ_l min_a |p_a − p_l|) + 0.5·(−#{j ≠ i : |p_i − p_j| < 0.3})`.
//! Flat obs (6N): own vel, own pos, landmark − own pos (N), other agent − own pos (N−1),
//! 2(N−1) zeros (silent comm). State (6N): every agent's pos and vel, then every landmark's
//! pos.
//!
//! # Tag (`simple_tag_v3`, A predators, G prey, K obstacles, 25 steps)
//! The controlled agents are the A predators (mpe2 "adversaries"); the prey are moved by
//! a scripted [`PreyPolicy`] (fleeing by default, random optional). Predators all get
//! `+10` per (prey, predator) pair in contact; prey get `−10` per touching predator and a
//! bound penalty. Flat obs of a predator (4 + 2K + 2(A+G−1) + 2G): own vel, own pos,
//! obstacle − own pos, other agent − own pos (env order), velocities of the prey.
//! State: every agent's pos and vel (predators, then prey), then every obstacle's pos.
//!
//! Optional dense shaping ([`MpeEnv::set_tag_shaping`], off by default as in mpe2): with
//! coefficient `c` every predator's reward gets `−c·Σ_adv min_prey |p_adv − p_prey|`, mpe2's
//! `adversary_reward` with its hard-coded `shape = True` when `c = 0.1`. Episode returns
//! ([`MultiAgentEnv::episode_metrics`]) always count the unshaped reward.
//!
//! # Entity view (see [`crate::ObsView`])
//! Rows are built with agtrl-core's communication graph; see [`entity`] for the layout.

pub mod entity;
pub mod seeding;
pub mod world;

use agtrl_core::rng::Rng;

use crate::env::{check_actions, check_len};
use crate::{
    EntityStats, EnvError, EnvSpec, EpisodeMetrics, MultiAgentEnv, ObsView, StepInfo, StepStatus,
};
use seeding::Pcg64;
use world::{Body, World, dist};

/// Distance within which an agent occupies a landmark (mpe2's `CAPTURE_RADIUS` and the
/// threshold of its `benchmark_data`): POL = share of landmarks with some agent closer than
/// this at the last step.
pub const OCCUPY_RADIUS: f64 = 0.1;

/// Number of discrete actions of every MPE agent.
pub const N_ACTIONS: usize = 5;

/// How the prey of the tag scenario move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PreyPolicy {
    /// Scripted: pick the action whose predicted position is farthest from the nearest
    /// predator, avoiding the border (see [`crate::policy::flee_action`]).
    #[default]
    Flee,
    /// Uniformly random actions (seeded from the reset seed).
    Random,
    /// Always no-op.
    Still,
}

/// Spread parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SpreadConfig {
    /// Number of agents (= number of landmarks).
    pub n_agents: usize,
    /// Weight of the local (collision) reward; mpe2 default 0.5.
    pub local_ratio: f64,
    /// Episode length; mpe2 default 25.
    pub max_cycles: usize,
}

impl Default for SpreadConfig {
    fn default() -> Self {
        Self {
            n_agents: 3,
            local_ratio: 0.5,
            max_cycles: 25,
        }
    }
}

/// Predator-Prey parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TagConfig {
    /// Predators (mpe2 `num_adversaries`), the controlled agents. Default 3.
    pub n_predators: usize,
    /// Prey (mpe2 `num_good`). Default 1.
    pub n_prey: usize,
    /// Obstacles (mpe2 `num_obstacles`). Default 2.
    pub n_obstacles: usize,
    /// Episode length; default 25.
    pub max_cycles: usize,
    /// How the prey move.
    pub prey: PreyPolicy,
}

impl Default for TagConfig {
    fn default() -> Self {
        Self {
            n_predators: 3,
            n_prey: 1,
            n_obstacles: 2,
            max_cycles: 25,
            prey: PreyPolicy::Flee,
        }
    }
}

/// Which MPE scenario an [`MpeEnv`] runs.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scenario {
    /// simple_spread_v3.
    Spread(SpreadConfig),
    /// simple_tag_v3.
    Tag(TagConfig),
}

/// An MPE environment (Spread or Tag), f64 physics, implementing [`MultiAgentEnv`].
#[derive(Debug, Clone)]
pub struct MpeEnv {
    scenario: Scenario,
    world: World,
    /// Number of controlled agents (all for Spread, the predators for Tag).
    n_ctrl: usize,
    limit: usize,
    t: usize,
    seed: u64,
    spec: EnvSpec,
    view: ObsView,
    /// Rewards of every world agent after the last step (f64, mpe2's values).
    rewards: Vec<f64>,
    returns: Vec<f64>,
    collisions: u64,
    captures: u64,
    world_actions: Vec<usize>,
    prey_rng: Rng,
    entity: entity::EntityState,
    /// Tag distance-shaping coefficient (0 = mpe2's default, no shaping).
    shape: f64,
}

fn invalid(name: &'static str, reason: impl Into<String>) -> EnvError {
    EnvError::InvalidParam {
        name,
        reason: reason.into(),
    }
}

impl MpeEnv {
    /// A Spread env, reset with seed 0.
    pub fn spread(cfg: SpreadConfig) -> Result<Self, EnvError> {
        if cfg.n_agents == 0 {
            return Err(invalid("n_agents", "Spread needs at least one agent"));
        }
        if cfg.max_cycles == 0 {
            return Err(invalid("max_cycles", "must be at least 1"));
        }
        if !(cfg.local_ratio.is_finite() && (0.0..=1.0).contains(&cfg.local_ratio)) {
            return Err(invalid(
                "local_ratio",
                format!("must be in [0, 1], got {}", cfg.local_ratio),
            ));
        }
        let n = cfg.n_agents;
        let agent = Body {
            pos: [0.0; 2],
            vel: [0.0; 2],
            size: 0.15,
            mass: 1.0,
            accel: 5.0,
            max_speed: None,
            collide: true,
            movable: true,
        };
        let landmark = Body {
            size: 0.05,
            collide: false,
            movable: false,
            ..agent
        };
        let mut entities = vec![agent; n];
        entities.extend(std::iter::repeat_n(landmark, n));
        let mut features = vec!["x", "y", "vx", "vy", "is_landmark"];
        features.truncate(entity::SPREAD_FEATS);
        let spec = EnvSpec {
            name: "spread".into(),
            agent_names: (0..n).map(|i| format!("agent_{i}")).collect(),
            n_agents: n,
            n_actions: N_ACTIONS,
            obs_dim: 6 * n,
            state_dim: 6 * n,
            base_feat_dim: entity::SPREAD_FEATS,
            feature_names: features.into_iter().map(String::from).collect(),
            feat_dim: 0,
            max_rows: 0,
            n_entities: 2 * n,
            episode_limit: cfg.max_cycles,
        };
        Self::build(
            Scenario::Spread(cfg),
            World::new(entities, n),
            n,
            spec,
            ObsView::with_radius(1.0),
        )
    }

    /// A Predator-Prey env, reset with seed 0.
    pub fn tag(cfg: TagConfig) -> Result<Self, EnvError> {
        if cfg.n_predators == 0 {
            return Err(invalid("n_predators", "tag needs at least one predator"));
        }
        if cfg.max_cycles == 0 {
            return Err(invalid("max_cycles", "must be at least 1"));
        }
        let (a, g, k) = (cfg.n_predators, cfg.n_prey, cfg.n_obstacles);
        let predator = Body {
            pos: [0.0; 2],
            vel: [0.0; 2],
            size: 0.075,
            mass: 1.0,
            accel: 3.0,
            max_speed: Some(1.0),
            collide: true,
            movable: true,
        };
        let prey = Body {
            size: 0.05,
            accel: 4.0,
            max_speed: Some(1.3),
            ..predator
        };
        let obstacle = Body {
            size: 0.2,
            max_speed: None,
            collide: true,
            movable: false,
            ..predator
        };
        let mut entities = vec![predator; a];
        entities.extend(std::iter::repeat_n(prey, g));
        entities.extend(std::iter::repeat_n(obstacle, k));
        let n_world = a + g;
        let spec = EnvSpec {
            name: "tag".into(),
            agent_names: (0..a).map(|i| format!("adversary_{i}")).collect(),
            n_agents: a,
            n_actions: N_ACTIONS,
            obs_dim: 4 + 2 * k + 2 * (n_world - 1) + 2 * g,
            state_dim: 4 * n_world + 2 * k,
            base_feat_dim: entity::TAG_FEATS,
            feature_names: ["x", "y", "vx", "vy", "is_prey", "is_obstacle"]
                .into_iter()
                .map(String::from)
                .collect(),
            feat_dim: 0,
            max_rows: 0,
            n_entities: a + g + k,
            episode_limit: cfg.max_cycles,
        };
        Self::build(
            Scenario::Tag(cfg),
            World::new(entities, n_world),
            a,
            spec,
            ObsView::with_radius(2.0),
        )
    }

    fn build(
        scenario: Scenario,
        world: World,
        n_ctrl: usize,
        spec: EnvSpec,
        view: ObsView,
    ) -> Result<Self, EnvError> {
        let n_world = world.n_agents;
        let limit = spec.episode_limit;
        let mut env = Self {
            scenario,
            world,
            n_ctrl,
            limit,
            t: 0,
            seed: 0,
            spec,
            view,
            rewards: vec![0.0; n_world],
            returns: vec![0.0; n_ctrl],
            collisions: 0,
            captures: 0,
            world_actions: vec![0; n_world],
            prey_rng: Rng::new(0),
            entity: entity::EntityState::new(n_world)?,
            shape: 0.0,
        };
        env.set_view(view)?;
        env.reset(0);
        Ok(env)
    }

    /// The scenario and its parameters.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The physical world (agents first, then landmarks/obstacles).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Switch on the Predator-Prey distance shaping: every predator's step reward gets
    /// `−coef·Σ_adv min_prey |p_adv − p_prey|` (mpe2's `adversary_reward` with `shape = True`
    /// is `coef = 0.1`; 0 switches it off, the default). The episode returns in
    /// [`MultiAgentEnv::episode_metrics`] stay unshaped. Errors on a Spread env or a
    /// negative / non-finite `coef`.
    pub fn set_tag_shaping(&mut self, coef: f64) -> Result<(), EnvError> {
        if !matches!(self.scenario, Scenario::Tag(_)) {
            return Err(invalid("tag_shaping", "only the tag scenario has shaping"));
        }
        if !(coef.is_finite() && coef >= 0.0) {
            return Err(invalid(
                "tag_shaping",
                format!("must be finite and >= 0, got {coef}"),
            ));
        }
        self.shape = coef;
        Ok(())
    }

    /// The Predator-Prey distance-shaping coefficient (0 = off).
    pub fn tag_shaping(&self) -> f64 {
        self.shape
    }

    /// The seed of the current episode.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Number of agents in the world (Spread: N; Tag: predators + prey).
    pub fn n_world_agents(&self) -> usize {
        self.world.n_agents
    }

    /// Rewards of every world agent after the last step, f64 as mpe2 computes them.
    pub fn world_rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Start an episode from given positions (velocities zero), e.g. a trace's `init`.
    /// Errors if the counts differ from the world's or a value is not finite.
    pub fn reset_to(
        &mut self,
        agent_pos: &[[f64; 2]],
        landmark_pos: &[[f64; 2]],
    ) -> Result<(), EnvError> {
        let na = self.world.n_agents;
        let nl = self.world.entities.len() - na;
        check_len("agent_pos", agent_pos.len(), na)?;
        check_len("landmark_pos", landmark_pos.len(), nl)?;
        if agent_pos
            .iter()
            .chain(landmark_pos)
            .flatten()
            .any(|v| !v.is_finite())
        {
            return Err(invalid("positions", "non-finite value"));
        }
        for (e, p) in self
            .world
            .entities
            .iter_mut()
            .zip(agent_pos.iter().chain(landmark_pos))
        {
            e.pos = *p;
            e.vel = [0.0; 2];
        }
        self.start_episode();
        Ok(())
    }

    fn start_episode(&mut self) {
        self.t = 0;
        self.rewards.fill(0.0);
        self.returns.fill(0.0);
        self.collisions = 0;
        self.captures = 0;
        // Prey randomness and graph dropout get their own streams derived from the seed.
        self.prey_rng = Rng::new(self.seed ^ 0x5052_4559_5052_4559);
        self.entity.on_reset();
        if self.view.static_graph {
            // Freeze the t = 0 graph now. A failure (team larger than the graph capacity)
            // resurfaces, as an error, at the next `entity_obs`.
            let _ = entity::ensure_graph(self);
        }
    }

    /// Step every world agent (Tag: predators *and* prey, in env order) with the given
    /// actions; this is what trace replay uses. Rewards: [`Self::world_rewards`].
    pub fn step_world(&mut self, actions: &[usize]) -> Result<StepStatus, EnvError> {
        if self.t >= self.limit {
            return Err(EnvError::EpisodeOver {
                t: self.t,
                limit: self.limit,
            });
        }
        check_actions(actions, self.world.n_agents, N_ACTIONS, None)?;
        self.world.step(actions);
        self.t += 1;
        let info = self.compute_rewards();
        // Shaped Tag runs: the predators' returns count the unshaped reward, 10 per contact.
        let unshaped_pred = match self.scenario {
            Scenario::Tag(cfg) if self.shape != 0.0 => cfg.n_predators,
            _ => 0,
        };
        for (i, (ret, r)) in self.returns.iter_mut().zip(&self.rewards).enumerate() {
            *ret += if i < unshaped_pred {
                10.0 * f64::from(info.captures)
            } else {
                *r
            };
        }
        self.collisions += u64::from(info.collisions);
        self.captures += u64::from(info.captures);
        Ok(StepStatus {
            terminated: false,
            truncated: self.t >= self.limit,
            info,
        })
    }

    fn compute_rewards(&mut self) -> StepInfo {
        let mut info = StepInfo::default();
        match self.scenario {
            Scenario::Spread(cfg) => {
                let n = self.world.n_agents;
                let (agents, landmarks) = self.world.entities.split_at(n);
                // global = -sum_l min_a |p_a - p_l| (mpe2: rew = 0; rew -= min(dists))
                let mut global = 0.0f64;
                for l in landmarks {
                    let mut m = f64::INFINITY;
                    for a in agents {
                        let d = dist(a.pos, l.pos);
                        if d < m {
                            m = d;
                        }
                    }
                    global -= m;
                }
                let mut pairs = 0u32;
                for i in 0..n {
                    let mut local = 0.0f64;
                    for j in 0..n {
                        if j != i {
                            let d = dist(agents[j].pos, agents[i].pos);
                            if d < agents[j].size + agents[i].size {
                                local -= 1.0;
                                if j > i {
                                    pairs += 1;
                                }
                            }
                        }
                    }
                    self.rewards[i] = global * (1.0 - cfg.local_ratio) + local * cfg.local_ratio;
                }
                info.collisions = pairs;
            }
            Scenario::Tag(cfg) => {
                let a = cfg.n_predators;
                let n = self.world.n_agents;
                let agents = &self.world.entities[..n];
                let touching = |g: &Body, adv: &Body| dist(g.pos, adv.pos) < g.size + adv.size;
                let mut contacts = 0u32;
                for g in &agents[a..n] {
                    for adv in &agents[..a] {
                        if touching(g, adv) {
                            contacts += 1;
                        }
                    }
                }
                let mut adv_reward = 10.0 * f64::from(contacts);
                if self.shape != 0.0 {
                    // mpe2's order: rew = 0; rew -= c·min_g |g − adv| per adversary; then
                    // rew += 10 per contact.
                    let mut rew = 0.0f64;
                    for adv in &agents[..a] {
                        let m = agents[a..n]
                            .iter()
                            .map(|g| dist(g.pos, adv.pos))
                            .fold(f64::INFINITY, f64::min);
                        if m.is_finite() {
                            rew -= self.shape * m;
                        }
                    }
                    for _ in 0..contacts {
                        rew += 10.0;
                    }
                    adv_reward = rew;
                }
                for r in &mut self.rewards[..a] {
                    *r = adv_reward;
                }
                for gi in a..n {
                    let g = &agents[gi];
                    let mut rew = 0.0f64;
                    for adv in &agents[..a] {
                        if touching(adv, g) {
                            rew -= 10.0;
                        }
                    }
                    for d in 0..2 {
                        rew -= bound(g.pos[d].abs());
                    }
                    self.rewards[gi] = rew;
                }
                info.captures = contacts;
            }
        }
        info
    }

    /// Length of world agent `i`'s flat observation.
    pub fn world_obs_dim(&self, i: usize) -> usize {
        match self.scenario {
            Scenario::Spread(_) => 6 * self.world.n_agents,
            Scenario::Tag(cfg) => {
                let n = self.world.n_agents;
                let k = cfg.n_obstacles;
                let other_prey = if i < cfg.n_predators {
                    cfg.n_prey
                } else {
                    cfg.n_prey.saturating_sub(1)
                };
                4 + 2 * k + 2 * (n - 1) + 2 * other_prey
            }
        }
    }

    /// World agent `i`'s flat observation in f64 (mpe2's vector before the f32 cast),
    /// written through `push` value by value.
    pub fn world_obs_with(&self, i: usize, mut push: impl FnMut(f64)) {
        let n = self.world.n_agents;
        let ents = &self.world.entities;
        let me = &ents[i];
        push(me.vel[0]);
        push(me.vel[1]);
        push(me.pos[0]);
        push(me.pos[1]);
        for l in &ents[n..] {
            push(l.pos[0] - me.pos[0]);
            push(l.pos[1] - me.pos[1]);
        }
        for (j, o) in ents[..n].iter().enumerate() {
            if j != i {
                push(o.pos[0] - me.pos[0]);
                push(o.pos[1] - me.pos[1]);
            }
        }
        match self.scenario {
            Scenario::Spread(_) => {
                for _ in 0..2 * (n - 1) {
                    push(0.0);
                }
            }
            Scenario::Tag(cfg) => {
                for (j, o) in ents[..n].iter().enumerate() {
                    if j != i && j >= cfg.n_predators {
                        push(o.vel[0]);
                        push(o.vel[1]);
                    }
                }
            }
        }
    }

    /// World agent `i`'s flat observation in f64 as a vector.
    pub fn world_obs(&self, i: usize) -> Vec<f64> {
        let mut v = Vec::with_capacity(self.world_obs_dim(i));
        self.world_obs_with(i, |x| v.push(x));
        v
    }

    /// Sample the initial state exactly as mpe2's `reset(seed)`.
    fn sample_initial_state(&mut self) {
        let mut rng = Pcg64::from_seed(self.seed);
        let n = self.world.n_agents;
        let lm_range = match self.scenario {
            Scenario::Spread(_) => 1.0,
            Scenario::Tag(_) => 0.9,
        };
        for (i, e) in self.world.entities.iter_mut().enumerate() {
            let r = if i < n { 1.0 } else { lm_range };
            e.pos = [rng.uniform(-r, r), rng.uniform(-r, r)];
            e.vel = [0.0; 2];
        }
    }

    fn fill_prey_actions(&mut self) {
        let Scenario::Tag(cfg) = self.scenario else {
            return;
        };
        for i in cfg.n_predators..self.world.n_agents {
            self.world_actions[i] = match cfg.prey {
                PreyPolicy::Flee => crate::policy::flee_action(&self.world, cfg.n_predators, i),
                PreyPolicy::Random => self.prey_rng.below(N_ACTIONS as u32) as usize,
                PreyPolicy::Still => 0,
            };
        }
    }

    /// Landmarks with some agent within [`OCCUPY_RADIUS`] now (Spread; 0 for Tag).
    pub fn occupied_landmarks(&self) -> usize {
        if !matches!(self.scenario, Scenario::Spread(_)) {
            return 0;
        }
        let (agents, landmarks) = self.world.entities.split_at(self.world.n_agents);
        landmarks
            .iter()
            .filter(|l| agents.iter().any(|a| dist(a.pos, l.pos) < OCCUPY_RADIUS))
            .count()
    }
}

/// mpe2's tag bound penalty for one coordinate `x = |p[d]|`.
fn bound(x: f64) -> f64 {
    if x < 0.9 {
        0.0
    } else if x < 1.0 {
        (x - 0.9) * 10.0
    } else {
        (2.0 * x - 2.0).exp().min(10.0)
    }
}

impl MultiAgentEnv for MpeEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    /// The controlled agents (Spread's agents, Tag's predators), then Tag's prey and the
    /// landmarks (Spread) or obstacles (Tag).
    fn layout(&self) -> Option<crate::Layout> {
        let xy = |b: &Body| [b.pos[0] as f32, b.pos[1] as f32];
        let agents = self.world.agents();
        let landmark = match self.scenario {
            Scenario::Spread(_) => "landmark",
            Scenario::Tag(_) => "obstacle",
        };
        Some(crate::Layout {
            agents: agents[..self.n_ctrl].iter().map(xy).collect(),
            others: agents[self.n_ctrl..]
                .iter()
                .map(|b| (xy(b), "prey"))
                .chain(self.world.landmarks().iter().map(|b| (xy(b), landmark)))
                .collect(),
        })
    }

    fn reset(&mut self, seed: u64) {
        self.seed = seed;
        self.sample_initial_state();
        self.start_episode();
    }

    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        check_actions(actions, self.n_ctrl, N_ACTIONS, None)?;
        check_len("rewards", rewards.len(), self.n_ctrl)?;
        if self.t >= self.limit {
            return Err(EnvError::EpisodeOver {
                t: self.t,
                limit: self.limit,
            });
        }
        self.world_actions[..self.n_ctrl].copy_from_slice(actions);
        self.fill_prey_actions();
        let actions = std::mem::take(&mut self.world_actions);
        let status = self.step_world(&actions);
        self.world_actions = actions;
        let status = status?;
        for (o, r) in rewards.iter_mut().zip(&self.rewards) {
            *o = *r as f32;
        }
        Ok(status)
    }

    fn t(&self) -> usize {
        self.t
    }

    fn is_done(&self) -> bool {
        self.t >= self.limit
    }

    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        check_len("avail_actions", out.len(), self.n_ctrl * N_ACTIONS)?;
        out.fill(true);
        Ok(())
    }

    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        let d = self.spec.obs_dim;
        check_len("flat_obs", out.len(), self.n_ctrl * d)?;
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            let mut k = 0;
            self.world_obs_with(i, |x| {
                row[k] = x as f32;
                k += 1;
            });
        }
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("state", out.len(), self.spec.state_dim)?;
        let n = self.world.n_agents;
        let mut k = 0;
        let mut put = |x: f64| {
            out[k] = x as f32;
            k += 1;
        };
        for e in &self.world.entities[..n] {
            put(e.pos[0]);
            put(e.pos[1]);
            put(e.vel[0]);
            put(e.vel[1]);
        }
        for e in &self.world.entities[n..] {
            put(e.pos[0]);
            put(e.pos[1]);
        }
        Ok(())
    }

    fn view(&self) -> ObsView {
        self.view
    }

    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError> {
        view.validate()?;
        let rows = if view.max_rows == 0 {
            self.spec.n_entities.min(64)
        } else {
            view.max_rows
        };
        self.view = view;
        self.spec.max_rows = rows;
        self.spec.feat_dim = entity::feat_dim(self.spec.base_feat_dim);
        self.entity.on_view_change();
        Ok(())
    }

    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError> {
        entity::build(self, rows, allow)
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        let mut m = EpisodeMetrics {
            steps: self.t,
            agent_returns: self.returns.clone(),
            ..EpisodeMetrics::default()
        };
        match self.scenario {
            Scenario::Spread(cfg) => {
                m.pol = Some(self.occupied_landmarks() as f64 / cfg.n_agents as f64);
                m.collisions = Some(self.collisions);
            }
            Scenario::Tag(_) => m.captures = Some(self.captures),
        }
        m
    }
}
