//! Observations out of the environments and into tensors.
//!
//! [`EnvBatch`] owns `E` environment copies and pulls every agent's observation into one
//! batch: entity rows `[E·N, R, D]` with allow masks `[E·N, R, R]` (or, for "w/o Graph",
//! the flat mpe2 vector as one row), available actions `[E·N, A]`, and the critic input
//! `[E·N, S + N + 1]` = global state ++ one-hot(agent) ++ t/limit. The environments step
//! sequentially in index order, so a run does not depend on the thread count.

use agtrl_env::{EnvError, EpisodeMetrics, MultiAgentEnv};
use burn::tensor::{Bool, Device, Tensor, TensorData};

/// One step's observations for every agent of every environment (host memory).
#[derive(Clone, Debug, Default)]
pub struct ObsBatch {
    /// `[B, R, D]` row-major.
    pub rows: Vec<f32>,
    /// `[B, R, R]` (`true` = may attend).
    pub allow: Vec<bool>,
    /// `[B, A]`.
    pub avail: Vec<bool>,
    /// `[B, C]` critic input.
    pub critic: Vec<f32>,
}

/// Shapes of an [`ObsBatch`] sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Dims {
    /// Rows per observation.
    pub rows: usize,
    /// Features per row.
    pub feat: usize,
    /// Actions.
    pub actions: usize,
    /// Critic input size.
    pub critic: usize,
    /// Agents per environment.
    pub agents: usize,
}

/// `E` copies of one environment, observed as one batch.
pub struct EnvBatch {
    envs: Vec<Box<dyn MultiAgentEnv + Send>>,
    /// Sample shapes.
    pub dims: Dims,
    graph: bool,
    scratch_rows: Vec<f32>,
    scratch_allow: Vec<u64>,
    scratch_state: Vec<f32>,
    scratch_avail: Vec<bool>,
    rewards: Vec<f32>,
    critic_time: bool,
}

/// What [`EnvBatch::step`] reports.
#[derive(Debug, Default)]
pub struct StepReport {
    /// Per sample (`E·N`): reward.
    pub rewards: Vec<f32>,
    /// Per sample: the episode ended with this step (terminated or truncated).
    pub done: Vec<bool>,
    /// Per sample: the episode ended with this step by the task itself (not the time
    /// limit), so nothing follows it to bootstrap from.
    pub terminated: Vec<bool>,
    /// Metrics of the episodes that ended with this step.
    pub finished: Vec<EpisodeMetrics>,
}

impl EnvBatch {
    /// Sets every copy's curriculum handicap ([`MultiAgentEnv::set_handicap`]).
    pub fn set_handicap(&mut self, level: f32) -> Result<(), EnvError> {
        self.envs.iter_mut().try_for_each(|e| e.set_handicap(level))
    }

    /// Wraps environment copies (all built the same way). `graph = false` observes the flat
    /// mpe2 vector ("w/o Graph").
    pub fn new(envs: Vec<Box<dyn MultiAgentEnv + Send>>, graph: bool) -> Result<Self, EnvError> {
        let first = envs.first().ok_or(EnvError::InvalidParam {
            name: "envs",
            reason: "need at least one environment".into(),
        })?;
        let spec = first.spec().clone();
        let (rows, feat) = if graph {
            (spec.max_rows, spec.feat_dim)
        } else {
            (1, spec.obs_dim)
        };
        let dims = Dims {
            rows,
            feat,
            actions: spec.n_actions,
            critic: spec.state_dim + spec.n_agents + 1,
            agents: spec.n_agents,
        };
        let n = spec.n_agents;
        Ok(EnvBatch {
            envs,
            dims,
            graph,
            scratch_rows: vec![0.0; n * spec.max_rows.max(1) * spec.feat_dim.max(spec.obs_dim)],
            scratch_allow: vec![0; n * spec.max_rows.max(1)],
            scratch_state: vec![0.0; spec.state_dim],
            scratch_avail: vec![false; n * spec.n_actions],
            rewards: vec![0.0; n],
            critic_time: true,
        })
    }

    /// Whether the critic inputs carry the episode's progress `t / limit` (the default) or
    /// 0 in that column: a critic that must bootstrap truncated episodes has to value a
    /// state the same at every time step, so it is not shown the clock.
    pub fn set_critic_time(&mut self, on: bool) {
        self.critic_time = on;
    }

    /// Number of environment copies.
    pub fn len(&self) -> usize {
        self.envs.len()
    }

    /// Whether there are no environments (never, after [`Self::new`]).
    pub fn is_empty(&self) -> bool {
        self.envs.is_empty()
    }

    /// Samples per step, `E·N`.
    pub fn batch(&self) -> usize {
        self.envs.len() * self.dims.agents
    }

    /// The first environment (for its spec).
    pub fn env(&self, i: usize) -> Option<&(dyn MultiAgentEnv + Send)> {
        self.envs.get(i).map(|b| b.as_ref())
    }

    /// Environment `i`, mutably (to step one copy on its own, e.g. to replay recorded
    /// actions).
    pub fn env_mut(&mut self, i: usize) -> Option<&mut (dyn MultiAgentEnv + Send + 'static)> {
        self.envs.get_mut(i).map(|b| b.as_mut())
    }

    /// Resets environment `i` with `seed`.
    pub fn reset(&mut self, i: usize, seed: u64) {
        if let Some(e) = self.envs.get_mut(i) {
            e.reset(seed);
        }
    }

    /// Observes every agent of every environment into `out` (resized as needed).
    pub fn observe(&mut self, out: &mut ObsBatch) -> Result<(), EnvError> {
        let d = self.dims;
        let b = self.batch();
        out.rows.resize(b * d.rows * d.feat, 0.0);
        out.allow.resize(b * d.rows * d.rows, false);
        out.avail.resize(b * d.actions, false);
        out.critic.resize(b * d.critic, 0.0);
        for (e, env) in self.envs.iter_mut().enumerate() {
            let n = env.spec().n_agents;
            let per_env_rows = n * d.rows * d.feat;
            if self.graph {
                let rows = &mut self.scratch_rows[..per_env_rows];
                let allow = &mut self.scratch_allow[..n * d.rows];
                env.entity_obs(rows, allow)?;
                out.rows[e * per_env_rows..(e + 1) * per_env_rows].copy_from_slice(rows);
                let base = e * n * d.rows * d.rows;
                for (i, mask) in allow.iter().enumerate() {
                    for k in 0..d.rows {
                        out.allow[base + i * d.rows + k] = (mask >> k) & 1 == 1;
                    }
                }
            } else {
                let rows = &mut self.scratch_rows[..per_env_rows];
                env.flat_obs(rows)?;
                out.rows[e * per_env_rows..(e + 1) * per_env_rows].copy_from_slice(rows);
                for a in 0..n {
                    out.allow[e * n + a] = true;
                }
            }
            env.avail_actions(&mut self.scratch_avail)?;
            out.avail[e * n * d.actions..(e + 1) * n * d.actions]
                .copy_from_slice(&self.scratch_avail);
            critic_inputs(
                env.as_ref(),
                &mut self.scratch_state,
                self.critic_time,
                &mut out.critic[e * n * d.critic..(e + 1) * n * d.critic],
            )?;
        }
        Ok(())
    }

    /// The centralised critic's inputs of environment `i`'s agents (`N · critic` floats,
    /// the layout of [`ObsBatch::critic`]) in its current state — after the last step of an
    /// episode and before its reset, that is the observation a truncated episode
    /// bootstraps from.
    pub fn critic_obs(&mut self, i: usize, out: &mut [f32]) -> Result<(), EnvError> {
        let env = self.envs.get(i).ok_or(EnvError::InvalidParam {
            name: "env",
            reason: format!("no environment copy {i} of {}", self.envs.len()),
        })?;
        critic_inputs(env.as_ref(), &mut self.scratch_state, self.critic_time, out)
    }

    /// Steps every environment with its agents' slice of `actions` (`E·N`). Environments
    /// whose episode ends are *not* reset here (the caller resets them with its seeds).
    pub fn step(&mut self, actions: &[usize], report: &mut StepReport) -> Result<(), EnvError> {
        let n = self.dims.agents;
        report.rewards.clear();
        report.done.clear();
        report.terminated.clear();
        report.finished.clear();
        for (e, env) in self.envs.iter_mut().enumerate() {
            let status = env.step_into(&actions[e * n..(e + 1) * n], &mut self.rewards)?;
            report.rewards.extend_from_slice(&self.rewards);
            let done = status.done();
            report.done.extend(std::iter::repeat_n(done, n));
            report
                .terminated
                .extend(std::iter::repeat_n(status.terminated, n));
            if done {
                report.finished.push(env.episode_metrics());
            }
        }
        Ok(())
    }

    /// Whether environment `i`'s episode has ended.
    pub fn is_done(&self, i: usize) -> bool {
        self.envs.get(i).is_some_and(|e| e.is_done())
    }
}

/// Writes one environment's critic inputs: per agent the global state, the agent's one-hot
/// id and the episode's progress `t / limit` (0 without `time`).
fn critic_inputs(
    env: &(dyn MultiAgentEnv + Send),
    state: &mut [f32],
    time: bool,
    out: &mut [f32],
) -> Result<(), EnvError> {
    let spec = env.spec();
    let (n, state_dim) = (spec.n_agents, spec.state_dim);
    let width = state_dim + n + 1;
    agtrl_env::env::check_len("critic inputs", out.len(), n * width)?;
    env.state(state)?;
    let t = if time {
        env.t() as f32 / spec.episode_limit.max(1) as f32
    } else {
        0.0
    };
    for (a, c) in out.chunks_exact_mut(width).enumerate() {
        c[..state_dim].copy_from_slice(state);
        for (j, v) in c[state_dim..state_dim + n].iter_mut().enumerate() {
            *v = if j == a { 1.0 } else { 0.0 };
        }
        c[state_dim + n] = t;
    }
    Ok(())
}

/// Host rows/allow → tensors `[B, R, D]`, `[B, R, R]`.
pub fn obs_tensors(
    rows: Vec<f32>,
    allow: Vec<bool>,
    b: usize,
    d: &Dims,
    device: &Device,
) -> (Tensor<3>, Tensor<3, Bool>) {
    let obs = Tensor::<3>::from_data(TensorData::new(rows, [b, d.rows, d.feat]), device);
    let allow = Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, d.rows, d.rows]), device);
    (obs, allow)
}

/// Host `[B, C]` → tensor.
pub fn mat_tensor(data: Vec<f32>, b: usize, c: usize, device: &Device) -> Tensor<2> {
    Tensor::<2>::from_data(TensorData::new(data, [b, c]), device)
}

/// Host tensor values.
pub fn to_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_default()
}
