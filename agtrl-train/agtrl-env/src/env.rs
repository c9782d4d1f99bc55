//! The common multi-agent interface every environment implements.
//!
//! In the spirit of PettingZoo's parallel API: [`MultiAgentEnv::reset`] with a seed, then
//! [`MultiAgentEnv::step`] with one action per controlled agent. Observations are *pulled*
//! into caller buffers (so a trainer can batch many agents and many environments into one
//! tensor without copies):
//!
//! * [`MultiAgentEnv::flat_obs`]: the flat mpe2-layout vector per agent (`obs_dim` floats),
//!   for the "w/o Graph" MLP baseline;
//! * [`MultiAgentEnv::entity_obs`]: the AGTRL entity view, `max_rows × feat_dim` floats and
//!   `max_rows` allow bitmasks per agent, built with agtrl-core's `graph` and `obs` under
//!   the [`ObsView`] the caller set;
//! * [`MultiAgentEnv::state`]: the global state for centralised critics and mixers;
//! * [`MultiAgentEnv::avail_actions`]: the per-agent available-action masks.
//!
//! All buffer lengths are checked; a wrong length is an [`EnvError::BufferSize`].

use crate::EnvError;

/// Static description of an environment instance.
///
/// `max_rows` describes the entity view under the current [`ObsView`] and changes when
/// [`MultiAgentEnv::set_view`] changes the row budget.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvSpec {
    /// Registry name, e.g. `spread`, `tag`, `smac:5m_vs_6m`.
    pub name: String,
    /// Names of the controlled agents, in action/observation order.
    pub agent_names: Vec<String>,
    /// Number of controlled agents (the length of a joint action).
    pub n_agents: usize,
    /// Number of discrete actions of every agent.
    pub n_actions: usize,
    /// Length of one agent's flat observation vector (the mpe2 layout for MPE).
    pub obs_dim: usize,
    /// Length of the global state vector.
    pub state_dim: usize,
    /// Number of per-row features the environment writes, *without* the role flags.
    pub base_feat_dim: usize,
    /// Names of the `base_feat_dim` feature columns (the layout of one entity row).
    pub feature_names: Vec<String>,
    /// Columns per entity row: `base_feat_dim` + 2, the last two being AG_IN and IS_AG
    /// (always present, as in agtrl-core's `obs`; a flag switched off writes 0).
    pub feat_dim: usize,
    /// Rows per agent in the entity view under the current view (≤ 64).
    pub max_rows: usize,
    /// Rows needed to show every entity to one agent (self + teammates + others).
    pub n_entities: usize,
    /// Steps after which the episode is truncated.
    pub episode_limit: usize,
}

/// How the AGTRL entity view is built: communication graph and observation rows.
///
/// Edge i→j of the communication graph exists iff `|p_j − p_i| ≤ radius` and j lies
/// within ±`fov_deg`/2 of i's heading (the direction of motion; see each environment's
/// docs for the heading at rest). Teammates appear as rows only through graph edges;
/// non-agent entities (landmarks, prey, obstacles, enemies) are always sensed, as in the
/// flat mpe2 observation. Rows beyond `max_rows` are cut nearest first.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ObsView {
    /// Communication radius (paper: 1.0 Spread, 2.0 Predator-Prey, 15 SMAC map units).
    pub radius: f32,
    /// Field of view in degrees, centred on the heading (paper: 120; 360 = omnidirectional).
    pub fov_deg: f32,
    /// Probability that each edge is dropped independently (communication dropout).
    pub dropout: f32,
    /// Drop exactly this many edges (the paper's "#drop" protocol); `None` = off,
    /// `Some(usize::MAX)` = all. Applied after `dropout`.
    pub drop_edges: Option<usize>,
    /// Freeze the graph built at reset (t = 0) for the whole episode ("w/o Dynamic").
    pub static_graph: bool,
    /// Write the AG_IN column (1 on the self row); off = column stays 0 ("w/o AG_IN").
    pub ag_in: bool,
    /// Write the IS_AG column (1 on the self and teammate rows); off = column stays 0.
    pub is_ag: bool,
    /// Rows per agent; `0` means "as many as entities, capped at 64".
    pub max_rows: usize,
}

impl ObsView {
    /// The paper's defaults with the given radius: 120° FOV, no dropout, dynamic graph,
    /// both role flags, automatic row budget.
    pub const fn with_radius(radius: f32) -> Self {
        Self {
            radius,
            fov_deg: 120.0,
            dropout: 0.0,
            drop_edges: None,
            static_graph: false,
            ag_in: true,
            is_ag: true,
            max_rows: 0,
        }
    }

    /// Check the numeric fields; `Err` names the first bad one.
    pub fn validate(&self) -> Result<(), EnvError> {
        if !(self.radius.is_finite() && self.radius > 0.0) {
            return Err(EnvError::InvalidParam {
                name: "radius",
                reason: format!("must be finite and > 0, got {}", self.radius),
            });
        }
        if !(self.fov_deg.is_finite() && self.fov_deg > 0.0 && self.fov_deg <= 360.0) {
            return Err(EnvError::InvalidParam {
                name: "fov_deg",
                reason: format!("must be in (0, 360], got {}", self.fov_deg),
            });
        }
        if !(self.dropout.is_finite() && (0.0..=1.0).contains(&self.dropout)) {
            return Err(EnvError::InvalidParam {
                name: "dropout",
                reason: format!("must be in [0, 1], got {}", self.dropout),
            });
        }
        if self.max_rows > 64 {
            return Err(EnvError::InvalidParam {
                name: "max_rows",
                reason: format!(
                    "at most 64 rows (one u64 allow mask per row), got {}",
                    self.max_rows
                ),
            });
        }
        Ok(())
    }
}

/// Per-step information beyond rewards (counts for this step only).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
#[non_exhaustive]
pub struct StepInfo {
    /// Spread: agent pairs closer than the sum of their sizes. Others: 0.
    pub collisions: u32,
    /// Tag: (prey, predator) pairs in contact (each gives the predators +10). Others: 0.
    pub captures: u32,
    /// SMAC-style: `Some(true)` when the episode ended with our team winning,
    /// `Some(false)` when it ended otherwise, `None` while it runs or for MPE.
    pub won: Option<bool>,
}

/// What a step returns besides the rewards (see [`MultiAgentEnv::step_into`]).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StepStatus {
    /// The episode ended by the task (SMAC: one side dead). Applies to every agent.
    pub terminated: bool,
    /// The episode hit `episode_limit`. Applies to every agent.
    pub truncated: bool,
    /// Counts for this step.
    pub info: StepInfo,
}

impl StepStatus {
    /// `terminated || truncated`.
    pub const fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// Result of [`MultiAgentEnv::step`]: per-agent rewards plus the status.
#[derive(Debug, Clone, PartialEq)]
pub struct StepOutcome {
    /// One reward per controlled agent.
    pub rewards: Vec<f32>,
    /// The episode ended by the task.
    pub terminated: bool,
    /// The episode hit `episode_limit`.
    pub truncated: bool,
    /// Counts for this step.
    pub info: StepInfo,
}

/// Metrics of the current (or just finished) episode.
#[derive(Debug, Clone, Default, PartialEq)]
#[non_exhaustive]
pub struct EpisodeMetrics {
    /// Steps taken.
    pub steps: usize,
    /// Sum of rewards per controlled agent (f64 accumulation).
    pub agent_returns: Vec<f64>,
    /// Spread: share of landmarks occupied at the last step (POL, in [0, 1]).
    pub pol: Option<f64>,
    /// Spread: sum over steps of colliding agent pairs.
    pub collisions: Option<u64>,
    /// Tag: sum over steps of (prey, predator) contacts.
    pub captures: Option<u64>,
    /// SMAC-style: whether our team won.
    pub won: Option<bool>,
}

impl EpisodeMetrics {
    /// Mean over agents of the per-agent return.
    pub fn mean_agent_return(&self) -> f64 {
        if self.agent_returns.is_empty() {
            0.0
        } else {
            self.agent_returns.iter().sum::<f64>() / self.agent_returns.len() as f64
        }
    }

    /// The scenario's headline success number for this episode: POL for Spread, 1/0 for
    /// "at least one capture" in tag, 1/0 for a win in SMAC. Averaged over episodes this
    /// gives POL, capture success rate and win rate.
    pub fn success(&self) -> Option<f64> {
        if let Some(p) = self.pol {
            Some(p)
        } else if let Some(c) = self.captures {
            Some(if c > 0 { 1.0 } else { 0.0 })
        } else {
            self.won.map(|w| if w { 1.0 } else { 0.0 })
        }
    }
}

/// Counts from building the entity view of every agent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct EntityStats {
    /// Graph edges used (after dropout), summed over agents.
    pub edges: usize,
    /// Visible entities that did not fit in `max_rows`, summed over agents.
    pub rows_cut: usize,
}

/// Where the bodies of an episode are, in world coordinates, for drawing (trajectory
/// figures): the controlled agents in agent order, then everything else with its kind.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Layout {
    /// Each controlled agent's position.
    pub agents: Vec<[f32; 2]>,
    /// Every other body: its position and what it is (`landmark`, `prey`, `obstacle`).
    pub others: Vec<([f32; 2], &'static str)>,
}

/// A parallel multi-agent environment with discrete actions. Object safe: the CLI picks
/// one at run time as `Box<dyn MultiAgentEnv + Send>` (see [`crate::make_env`]).
pub trait MultiAgentEnv {
    /// Metadata (agents, actions, dimensions, feature layout).
    fn spec(&self) -> &EnvSpec;

    /// Start a new episode. The same seed gives the same episode, bit for bit.
    fn reset(&mut self, seed: u64);

    /// Apply one action per agent and advance one step; rewards go into `rewards`
    /// (length `n_agents`). Allocation-free. Errors (nothing is changed on error): wrong
    /// number of actions, an action out of range or unavailable, a wrong `rewards` length,
    /// stepping after the episode ended.
    fn step_into(&mut self, actions: &[usize], rewards: &mut [f32])
    -> Result<StepStatus, EnvError>;

    /// [`Self::step_into`] returning the rewards in a fresh vector.
    fn step(&mut self, actions: &[usize]) -> Result<StepOutcome, EnvError> {
        let mut rewards = vec![0.0; self.spec().n_agents];
        let s = self.step_into(actions, &mut rewards)?;
        Ok(StepOutcome {
            rewards,
            terminated: s.terminated,
            truncated: s.truncated,
            info: s.info,
        })
    }

    /// Steps taken in the current episode.
    fn t(&self) -> usize;

    /// Whether the current episode has ended (terminated or truncated).
    fn is_done(&self) -> bool;

    /// Available actions, `n_agents × n_actions` (row-major, `true` = allowed).
    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError>;

    /// Flat observations, `n_agents × obs_dim` (row-major), as f32.
    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError>;

    /// Global state, `state_dim` values.
    fn state(&self, out: &mut [f32]) -> Result<(), EnvError>;

    /// The current entity-view configuration.
    fn view(&self) -> ObsView;

    /// Change the entity view (takes effect from the next `entity_obs`; a static graph is
    /// frozen at the next `reset`). Updates `spec().feat_dim` and `spec().max_rows`.
    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError>;

    /// The entity view of every agent: `rows` gets `n_agents × max_rows × feat_dim` floats
    /// (agent-major, then row, then feature; padding rows are zero), `allow` gets
    /// `n_agents × max_rows` bitmasks (bit k of `allow[a*max_rows + r]` set ⇔ row r of
    /// agent a may attend to row k; padding rows allow only themselves).
    ///
    /// Deterministic: the dropout randomness is a function of the reset seed and the step,
    /// not of how often this is called.
    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError>;

    /// Metrics of the current episode so far (the finished one right after the last step).
    fn episode_metrics(&self) -> EpisodeMetrics;

    /// The current positions, for drawing; `None` (the default) for an environment that
    /// does not expose them.
    fn layout(&self) -> Option<Layout> {
        None
    }

    /// A training curriculum's handicap, from the next [`reset`](Self::reset) on: `1.0` is
    /// the real task, a level in `(0, 1)` an easier version of it (SMAC: the enemies start
    /// with that fraction of their health and shield). Evaluation never sets it.
    ///
    /// Errors with [`EnvError::InvalidParam`] for a level outside `(0, 1]` or not finite,
    /// and, for any level but `1.0`, for environments without a handicap (the default).
    fn set_handicap(&mut self, level: f32) -> Result<(), EnvError> {
        check_handicap(level)?;
        if level == 1.0 {
            Ok(())
        } else {
            Err(EnvError::InvalidParam {
                name: "handicap",
                reason: format!("{} has no handicap", self.spec().name),
            })
        }
    }
}

/// Checks a [`MultiAgentEnv::set_handicap`] level: finite and in `(0, 1]`.
pub fn check_handicap(level: f32) -> Result<(), EnvError> {
    if level.is_finite() && level > 0.0 && level <= 1.0 {
        Ok(())
    } else {
        Err(EnvError::InvalidParam {
            name: "handicap",
            reason: format!("must be in (0, 1], got {level}"),
        })
    }
}

impl<T: MultiAgentEnv + ?Sized> MultiAgentEnv for Box<T> {
    fn spec(&self) -> &EnvSpec {
        (**self).spec()
    }
    fn reset(&mut self, seed: u64) {
        (**self).reset(seed);
    }
    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        (**self).step_into(actions, rewards)
    }
    fn step(&mut self, actions: &[usize]) -> Result<StepOutcome, EnvError> {
        (**self).step(actions)
    }
    fn t(&self) -> usize {
        (**self).t()
    }
    fn is_done(&self) -> bool {
        (**self).is_done()
    }
    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        (**self).avail_actions(out)
    }
    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        (**self).flat_obs(out)
    }
    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        (**self).state(out)
    }
    fn view(&self) -> ObsView {
        (**self).view()
    }
    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError> {
        (**self).set_view(view)
    }
    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError> {
        (**self).entity_obs(rows, allow)
    }
    fn episode_metrics(&self) -> EpisodeMetrics {
        (**self).episode_metrics()
    }
    fn set_handicap(&mut self, level: f32) -> Result<(), EnvError> {
        (**self).set_handicap(level)
    }
    fn layout(&self) -> Option<Layout> {
        (**self).layout()
    }
}

/// Check a joint action against counts and (optionally) an availability mask; shared by
/// the implementations so every env reports the same errors.
pub fn check_actions(
    actions: &[usize],
    n_agents: usize,
    n_actions: usize,
    avail: Option<&[bool]>,
) -> Result<(), EnvError> {
    if actions.len() != n_agents {
        return Err(EnvError::WrongActionCount {
            expected: n_agents,
            got: actions.len(),
        });
    }
    for (agent, &action) in actions.iter().enumerate() {
        if action >= n_actions {
            return Err(EnvError::ActionOutOfRange {
                agent,
                action,
                n_actions,
            });
        }
        if let Some(mask) = avail {
            let row = mask
                .get(agent * n_actions..(agent + 1) * n_actions)
                .unwrap_or(&[]);
            if !row.get(action).copied().unwrap_or(false) {
                return Err(EnvError::ActionUnavailable {
                    agent,
                    action,
                    available: row
                        .iter()
                        .enumerate()
                        .filter_map(|(i, &ok)| ok.then_some(i))
                        .collect(),
                });
            }
        }
    }
    Ok(())
}

/// Check a caller buffer length.
pub fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), EnvError> {
    if got == expected {
        Ok(())
    } else {
        Err(EnvError::BufferSize {
            what,
            expected,
            got,
        })
    }
}
