//! Decentralised execution of an exported policy (an agtrl-core [`Model`], f32 or int8) in any
//! [`MultiAgentEnv`]: what the firmware on each robot does, run on the host.
//!
//! Every agent owns its observation and its [`Scratch`]: each step the environment's entity
//! view is built (the same agtrl-core `graph` + `obs` code, under the env's [`ObsView`](crate::ObsView):
//! radius, FOV, dropout, exact-k drops, static graph, role flags), each agent takes *its own*
//! `max_rows × feat_dim` rows and allow masks, and runs its own [`policy::step`] with its own
//! scratch and its own available-action mask. No agent sees another's observation, hidden
//! state or Q values; nothing is batched. (The env builds every agent's view in one call
//! because one graph serves all agents; each agent's rows depend only on what that agent
//! senses.)
//!
//! ```
//! use agtrl_core::{config::ModelConfig, model::Model};
//! use agtrl_env::deploy::{self, ActionMode, EvalConfig};
//! use agtrl_env::{make_env, EnvOptions, MultiAgentEnv};
//!
//! let mut env = make_env("spread", &EnvOptions::default())?;
//! let spec = env.spec().clone();
//! // An untrained model with seeded random weights whose config fits the env.
//! let mut config = ModelConfig::new(spec.feat_dim, spec.n_actions);
//! config.max_rows = spec.max_rows;
//! let bytes = deploy::random_model(&config, 7)?;
//! let model = Model::from_bytes(&bytes)?;
//!
//! let cfg = EvalConfig { episodes: 3, seed: 1, mode: ActionMode::Greedy };
//! let report = deploy::evaluate(&mut env, &model, &cfg, None)?;
//! assert_eq!(report.metrics.episodes, 3);
//! assert!(report.latency.agent_steps > 0);
//! // Same seed, same episodes, same metrics.
//! assert_eq!(deploy::evaluate(&mut env, &model, &cfg, None)?.metrics, report.metrics);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::time::Instant;

use agtrl_core::config::ModelConfig;
use agtrl_core::error::StepError;
use agtrl_core::format::{Precision, TensorData, TensorSpec, expected_tensors, required_len};
use agtrl_core::model::Model;
use agtrl_core::policy;
use agtrl_core::rng::Rng;
use agtrl_core::scratch::Scratch;
use serde::{Deserialize, Serialize};

use crate::eval::episode_seed;
use crate::vec_env::derive_seed;
use crate::{EnvError, EnvSpec, MultiAgentEnv};

/// The per-agent scratch of a deployment: up to 64 rows, hidden 256, FFN 1024, 256 actions
/// (agtrl-export's host scratch). Larger models are refused by [`check_model`].
pub type AgentScratch = Scratch<64, 256, 1024, 256>;

const SCRATCH_ROWS: usize = 64;
const SCRATCH_HIDDEN: usize = 256;
const SCRATCH_FFN: usize = 1024;
const SCRATCH_ACTIONS: usize = 256;

/// Why a model cannot be deployed in an environment, or a deployed step failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DeployError {
    /// The model's rows have a different number of features than the env's entity view.
    #[error(
        "model feat_dim {model} does not match the environment's entity rows ({env} features: {names}, AG_IN, IS_AG)"
    )]
    FeatDim {
        /// The model's `feat_dim`.
        model: usize,
        /// The environment's `feat_dim`.
        env: usize,
        /// The environment's base feature names.
        names: String,
    },
    /// The model has a different number of actions than the environment.
    #[error("model has {model} actions, the environment has {env}")]
    NActions {
        /// The model's `n_actions`.
        model: usize,
        /// The environment's `n_actions`.
        env: usize,
    },
    /// The env's entity view has more rows per agent than the model takes.
    #[error(
        "the environment's entity view has {env} rows per agent, the model takes at most {model} (a view with max_rows {model}, `--max-rows {model}` at the CLI, cuts the farthest rows)"
    )]
    MaxRows {
        /// The model's `max_rows`.
        model: usize,
        /// The environment's `max_rows` under its current view.
        env: usize,
    },
    /// A model dimension exceeds the deployment scratch ([`AgentScratch`]).
    #[error("model {dim} {needed} exceeds the deployment scratch capacity {capacity}")]
    ScratchTooSmall {
        /// Which dimension.
        dim: &'static str,
        /// The model's size.
        needed: usize,
        /// The scratch's capacity.
        capacity: usize,
    },
    /// `episodes` was 0.
    #[error("at least one episode is needed")]
    NoEpisodes,
    /// The environment rejected a call.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// An agent's policy step failed on its input.
    #[error("agent {agent} at step {t}: {source}")]
    Step {
        /// Agent index.
        agent: usize,
        /// Step of the episode.
        t: usize,
        /// The core's error.
        source: StepError,
    },
    /// Writing a random model failed (a config the format cannot hold).
    #[error("writing the model: {0}")]
    Write(agtrl_core::error::WriteError),
}

/// Checks that `config` can run in an environment with `spec` (under its current view):
/// the same `feat_dim` and `n_actions`, no more rows than the model's `max_rows`, and
/// dimensions within [`AgentScratch`].
pub fn check_model(config: &ModelConfig, spec: &EnvSpec) -> Result<(), DeployError> {
    if config.feat_dim != spec.feat_dim {
        return Err(DeployError::FeatDim {
            model: config.feat_dim,
            env: spec.feat_dim,
            names: spec.feature_names.join(", "),
        });
    }
    if config.n_actions != spec.n_actions {
        return Err(DeployError::NActions {
            model: config.n_actions,
            env: spec.n_actions,
        });
    }
    if spec.max_rows > config.max_rows {
        return Err(DeployError::MaxRows {
            model: config.max_rows,
            env: spec.max_rows,
        });
    }
    for (dim, needed, capacity) in [
        ("max_rows", spec.max_rows, SCRATCH_ROWS),
        ("hidden", config.hidden, SCRATCH_HIDDEN),
        ("ffn", config.ffn, SCRATCH_FFN),
        ("feat_dim", config.feat_dim, SCRATCH_FFN),
        ("n_actions", config.n_actions, SCRATCH_ACTIONS),
    ] {
        if needed > capacity {
            return Err(DeployError::ScratchTooSmall {
                dim,
                needed,
                capacity,
            });
        }
    }
    Ok(())
}

/// How each agent picks its action from its policy output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum ActionMode {
    /// The available action with the largest Q.
    Greedy,
    /// Sampled from the masked softmax with the agent's own PRNG; agent `i` in episode `k`
    /// draws from `Rng::new(derive_seed(seed, i, k))`, so runs are reproducible.
    Sampled {
        /// Base seed of the agents' PRNGs.
        seed: u64,
    },
}

/// A team of agents each running the same model with its own scratch, in one environment.
pub struct Team<'m> {
    model: Model<'m>,
    scratch: Vec<Box<AgentScratch>>,
    rngs: Vec<Rng>,
    mode: ActionMode,
    n_agents: usize,
    n_actions: usize,
    rows_per_agent: usize,
    feat_dim: usize,
    rows: Vec<f32>,
    allow: Vec<u64>,
    avail: Vec<bool>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    /// Wall time of each agent's `policy::step` in the last [`Team::act`], nanoseconds.
    step_ns: Vec<u64>,
}

impl std::fmt::Debug for Team<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Team")
            .field("config", self.model.config())
            .field("precision", &self.model.precision())
            .field("n_agents", &self.n_agents)
            .field("mode", &self.mode)
            .finish_non_exhaustive()
    }
}

/// One step's observation of one agent as the recorder keeps it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordedSample {
    /// `rows × feat_dim`, row 0 = the agent itself (padding rows included, as the step saw
    /// them).
    pub obs: Vec<Vec<f32>>,
    /// `rows × rows`; `allow[j][k]` ⇔ row `j` may attend to row `k`.
    pub allow: Vec<Vec<bool>>,
    /// The agent's available actions at that step.
    pub available: Vec<bool>,
}

/// Records the observations the deployed agents saw, in the `calib.json` layout
/// (`{"samples": [{"obs": [[...]], "allow": [[bool...]], "available": [bool...]}]}`; the
/// `available` key is optional for readers of that layout).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Recorder {
    /// The recorded samples, in order (episode, step, agent).
    pub samples: Vec<RecordedSample>,
    /// Keep at most this many samples (`0` = no limit).
    #[serde(skip)]
    pub limit: usize,
}

impl Recorder {
    /// A recorder keeping at most `limit` samples (`0` = all).
    pub fn new(limit: usize) -> Self {
        Self {
            samples: Vec::new(),
            limit,
        }
    }

    fn full(&self) -> bool {
        self.limit != 0 && self.samples.len() >= self.limit
    }

    /// The samples as `calib.json` text.
    pub fn to_json(&self) -> String {
        // Serializing plain vectors of finite floats and bools cannot fail.
        serde_json::to_string(self).unwrap_or_default()
    }

    /// Writes [`Recorder::to_json`] to `path`.
    pub fn save(&self, path: &std::path::Path) -> std::io::Result<()> {
        std::fs::write(path, self.to_json())
    }
}

impl<'m> Team<'m> {
    /// One scratch (and, for sampling, one PRNG) per agent of `spec`, after [`check_model`].
    pub fn new(model: Model<'m>, spec: &EnvSpec, mode: ActionMode) -> Result<Self, DeployError> {
        check_model(model.config(), spec)?;
        let n = spec.n_agents;
        Ok(Self {
            model,
            scratch: (0..n).map(|_| Box::new(AgentScratch::new())).collect(),
            rngs: (0..n).map(|_| Rng::new(0)).collect(),
            mode,
            n_agents: n,
            n_actions: spec.n_actions,
            rows_per_agent: spec.max_rows,
            feat_dim: spec.feat_dim,
            rows: vec![0.0; n * spec.max_rows * spec.feat_dim],
            allow: vec![0; n * spec.max_rows],
            avail: vec![false; n * spec.n_actions],
            actions: vec![0; n],
            rewards: vec![0.0; n],
            step_ns: vec![0; n],
        })
    }

    /// Resets the environment with `seed` for episode `episode` and re-seeds the agents'
    /// sampling PRNGs.
    pub fn reset(&mut self, env: &mut dyn MultiAgentEnv, seed: u64, episode: u64) {
        env.reset(seed);
        if let ActionMode::Sampled { seed } = self.mode {
            for (i, rng) in self.rngs.iter_mut().enumerate() {
                *rng = Rng::new(derive_seed(seed, i, episode));
            }
        }
    }

    /// Observes, and lets every agent decide with its own step: returns the joint action.
    /// Per-agent step times land in [`Team::last_step_ns`]; with `recorder`, every agent's
    /// observation is recorded.
    pub fn act(
        &mut self,
        env: &mut dyn MultiAgentEnv,
        mut recorder: Option<&mut Recorder>,
    ) -> Result<&[usize], DeployError> {
        env.entity_obs(&mut self.rows, &mut self.allow)?;
        env.avail_actions(&mut self.avail)?;
        let (r, d, a) = (self.rows_per_agent, self.feat_dim, self.n_actions);
        let t = env.t();
        for agent in 0..self.n_agents {
            let obs = &self.rows[agent * r * d..(agent + 1) * r * d];
            let allow = &self.allow[agent * r..(agent + 1) * r];
            let avail = &self.avail[agent * a..(agent + 1) * a];
            let step_err = |source| DeployError::Step { agent, t, source };
            let start = Instant::now();
            let out = policy::step(
                &self.model,
                obs,
                allow,
                Some(avail),
                &mut self.scratch[agent],
            )
            .map_err(step_err)?;
            let action = match self.mode {
                ActionMode::Greedy => out.greedy,
                ActionMode::Sampled { .. } => {
                    out.sample(self.rngs[agent].next_f32()).map_err(step_err)?
                }
            };
            self.step_ns[agent] = u64::try_from(start.elapsed().as_nanos()).unwrap_or(u64::MAX);
            self.actions[agent] = action;
            if let Some(rec) = recorder.as_deref_mut()
                && !rec.full()
            {
                rec.samples.push(RecordedSample {
                    obs: obs.chunks_exact(d).map(<[f32]>::to_vec).collect(),
                    allow: allow
                        .iter()
                        .map(|&m| (0..r).map(|k| policy::mask_allows(m, k)).collect())
                        .collect(),
                    available: avail.to_vec(),
                });
            }
        }
        Ok(&self.actions)
    }

    /// Per-agent `policy::step` wall time of the last [`Team::act`], nanoseconds.
    pub fn last_step_ns(&self) -> &[u64] {
        &self.step_ns
    }

    /// [`Team::act`], then steps the environment with the joint action.
    pub fn step(
        &mut self,
        env: &mut dyn MultiAgentEnv,
        recorder: Option<&mut Recorder>,
    ) -> Result<crate::StepStatus, DeployError> {
        self.act(env, recorder)?;
        Ok(env.step_into(&self.actions, &mut self.rewards)?)
    }
}

/// What [`evaluate`] runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct EvalConfig {
    /// Episodes to run.
    pub episodes: usize,
    /// Episode `k` is reset with [`episode_seed`]`(seed, k)`.
    pub seed: u64,
    /// Greedy or sampled actions.
    pub mode: ActionMode,
}

pub use crate::eval::EvalMetrics;

/// Host wall-clock latency of the agents' decision steps (not deterministic).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Latency {
    /// `policy::step` calls timed (one per agent per env step).
    pub agent_steps: usize,
    /// Mean per-agent step, microseconds.
    pub mean_us: f64,
    /// Median, microseconds.
    pub p50_us: f64,
    /// 99th percentile, microseconds.
    pub p99_us: f64,
    /// Largest, microseconds.
    pub max_us: f64,
    /// Mean time per env step of the whole team's decision (entity view of every agent +
    /// every agent's step), microseconds.
    pub team_decision_mean_us: f64,
}

/// Result of [`evaluate`].
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Environment name.
    pub env: String,
    /// Agents in the team.
    pub n_agents: usize,
    /// `"F32"` or `"Int8"`.
    pub precision: String,
    /// The aggregated episode metrics.
    pub metrics: EvalMetrics,
    /// The measured host latency.
    pub latency: Latency,
}

/// Runs `cfg.episodes` episodes of `model` deployed decentralised in `env` (under the env's
/// current view), episode `k` reset with [`episode_seed`]`(cfg.seed, k)`. With `recorder`,
/// every agent's observation of every step is recorded (up to its limit).
pub fn evaluate(
    env: &mut dyn MultiAgentEnv,
    model: &Model<'_>,
    cfg: &EvalConfig,
    mut recorder: Option<&mut Recorder>,
) -> Result<EvalReport, DeployError> {
    if cfg.episodes == 0 {
        return Err(DeployError::NoEpisodes);
    }
    let spec = env.spec().clone();
    let mut team = Team::new(*model, &spec, cfg.mode)?;
    let mut episodes = Vec::with_capacity(cfg.episodes);
    let mut step_ns: Vec<u64> = Vec::new();
    let mut team_ns = 0u128;
    for k in 0..cfg.episodes as u64 {
        team.reset(env, episode_seed(cfg.seed, k), k);
        while !env.is_done() {
            let start = Instant::now();
            team.act(env, recorder.as_deref_mut())?;
            team_ns += start.elapsed().as_nanos();
            step_ns.extend_from_slice(team.last_step_ns());
            env.step_into(&team.actions, &mut team.rewards)?;
        }
        episodes.push(env.episode_metrics());
    }
    let steps: usize = episodes.iter().map(|m| m.steps).sum();
    step_ns.sort_unstable();
    let pct = |p: f64| -> f64 {
        let i = ((step_ns.len() as f64 - 1.0) * p).round() as usize;
        step_ns.get(i).map_or(0.0, |&v| v as f64 / 1e3)
    };
    let latency = Latency {
        agent_steps: step_ns.len(),
        mean_us: step_ns.iter().sum::<u64>() as f64 / step_ns.len().max(1) as f64 / 1e3,
        p50_us: pct(0.5),
        p99_us: pct(0.99),
        max_us: step_ns.last().map_or(0.0, |&v| v as f64 / 1e3),
        team_decision_mean_us: team_ns as f64 / steps.max(1) as f64 / 1e3,
    };
    Ok(EvalReport {
        env: spec.name.clone(),
        n_agents: spec.n_agents,
        precision: format!("{:?}", model.precision()),
        metrics: EvalMetrics::from_episodes(&spec, &episodes),
        latency,
    })
}

/// Writes an **untrained** f32 model file with seeded random weights for `config`
/// (PyTorch-like `U(−1/√fan_in, 1/√fan_in)` for weights and biases, LayerNorm gain 1 and
/// bias 0). For wiring and tests only: it has learned nothing. (int8 files need
/// calibration: agtrl-export quantizes this one.)
pub fn random_model(config: &ModelConfig, seed: u64) -> Result<Vec<u8>, DeployError> {
    let precision = Precision::F32;
    let mut rng = Rng::new(seed);
    let tensors: Vec<(String, Vec<u32>, Vec<f32>)> = expected_tensors(config)
        .map(|key| {
            let name = key.to_string();
            let dims = key
                .expected_shape(config)
                .map(|s| s.dims().to_vec())
                .unwrap_or_default();
            let numel = dims.iter().map(|&d| d as usize).product::<usize>();
            // Biases: the matching weight's fan_in, approximated by hidden.
            let fan_in = dims.get(1).copied().unwrap_or(config.hidden as u32);
            let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
            let is_norm = name.contains("norm");
            let data = (0..numel)
                .map(|_| {
                    if is_norm {
                        if name.ends_with("weight") { 1.0 } else { 0.0 }
                    } else {
                        (rng.next_f32() * 2.0 - 1.0) * bound
                    }
                })
                .collect();
            (name, dims, data)
        })
        .collect();
    let specs: Vec<TensorSpec<'_>> = tensors
        .iter()
        .map(|(name, shape, data)| TensorSpec {
            name,
            shape,
            data: TensorData::F32(data),
        })
        .collect();
    let len = required_len(config, precision, &specs).map_err(DeployError::Write)?;
    let mut out = vec![0u8; len];
    let n = agtrl_core::format::write_model(&mut out, config, precision, &specs)
        .map_err(DeployError::Write)?;
    out.truncate(n);
    Ok(out)
}
