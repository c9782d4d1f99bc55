//! Building environments for a run, and greedy evaluation of a policy.

use agtrl_env::{EnvOptions, MultiAgentEnv, ObsView, make_env};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::config::{Ablation, TrainConfig};
use crate::data::{Dims, EnvBatch, ObsBatch, StepReport, obs_tensors, to_vec};
use crate::model::Policy;
use crate::rnn::{RnnAgent, RnnConfig, with_agent_ids};

pub use agtrl_env::eval::EvalMetrics;

/// The paper's communication radius of an environment
/// ([`agtrl_env::registry::TrainingDefaults::radius`]).
pub fn default_radius(env: &str) -> f32 {
    agtrl_env::registry::training_defaults(env).map_or(1.0, |d| d.radius)
}

/// Changes to the environment at evaluation time (robustness protocols).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalOverrides {
    /// Independent edge dropout probability.
    pub comm_dropout: Option<f32>,
    /// Drop exactly this many edges per step.
    pub drop_edges: Option<usize>,
    /// Number of agents (generalisation to other team sizes).
    pub agents: Option<usize>,
    /// Field of view in degrees.
    pub fov: Option<f32>,
    /// A curriculum level to evaluate at instead of the real task (diagnostics:
    /// [`agtrl_env::MultiAgentEnv::set_handicap`]; SMAC: the enemies' start health).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub handicap: Option<f32>,
}

/// The entity view a run trains (or evaluates) with.
pub fn view_for(cfg: &TrainConfig, ov: &EvalOverrides) -> ObsView {
    let mut v = ObsView::with_radius(cfg.view.radius.unwrap_or_else(|| default_radius(&cfg.env)));
    v.fov_deg = ov.fov.unwrap_or(cfg.view.fov_deg);
    v.dropout = ov.comm_dropout.unwrap_or(cfg.view.dropout);
    v.drop_edges = ov.drop_edges;
    v.static_graph = cfg.has(Ablation::NoDynamic);
    v.ag_in = !cfg.has(Ablation::NoAgIn);
    v.is_ag = !cfg.has(Ablation::NoIsAg);
    v
}

/// The [`make_env`] options of the run's environment under `ov`.
pub fn env_options(cfg: &TrainConfig, ov: &EvalOverrides) -> EnvOptions {
    EnvOptions {
        n_agents: ov.agents.or(cfg.agents),
        tag_shaping: cfg.tag_shaping,
        smac_enemy_ids: cfg.smac_enemy_ids.then_some(true),
        ..EnvOptions::default()
    }
}

/// `n` copies of the run's environment, with its view set.
pub fn build_envs(
    cfg: &TrainConfig,
    ov: &EvalOverrides,
    n: usize,
) -> Result<EnvBatch, agtrl_env::EnvError> {
    let opts = env_options(cfg, ov);
    let view = view_for(cfg, ov);
    let mut envs: Vec<Box<dyn MultiAgentEnv + Send>> = Vec::with_capacity(n);
    for _ in 0..n.max(1) {
        let mut e = make_env(&cfg.env, &opts)?;
        e.set_view(view)?;
        if let Some(h) = ov.handicap {
            e.set_handicap(h)?;
        }
        envs.push(e);
    }
    EnvBatch::new(envs, !cfg.has(Ablation::NoGraph) && !cfg.algo.flat_obs())
}

/// How evaluation episode k is reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeSeeds {
    /// [`agtrl_env::eval::episode_seed`]`(seed, k)` (`agtrl eval --seed`, the protocol
    /// `agtrl-export eval` shares).
    Derived(u64),
    /// Seed `start + k`: agtrl-env's reference protocol (`agtrl_env::smac::evaluate`), so
    /// a trained policy plays exactly the reference policies' episodes (`agtrl eval
    /// --episode-seeds 1000`).
    Consecutive(u64),
}

impl EpisodeSeeds {
    /// The reset seed of episode `k` (whichever copy runs it).
    pub fn seed(self, k: u64) -> u64 {
        match self {
            EpisodeSeeds::Derived(s) => agtrl_env::eval::episode_seed(s, k),
            EpisodeSeeds::Consecutive(start) => start.wrapping_add(k),
        }
    }
}

/// A greedy actor: the network whose argmax Q over available actions an agent plays.
#[derive(Clone, Debug)]
pub enum Actor {
    /// The AGTRL network (stateless), on entity rows or the flat vector.
    Policy(Box<Policy>),
    /// pymarl2's GRU agent on the flat observation ++ agent id; carries each agent's hidden
    /// state from step to step.
    Rnn {
        /// The network.
        agent: Box<RnnAgent>,
        /// Its sizes.
        cfg: RnnConfig,
        /// Hidden state `[B, H]` (zeros at an episode's start).
        hidden: Vec<f32>,
    },
    /// The recurrent entity transformer of `--algo transfqmix` / `updet` on entity rows
    /// (any number of rows); carries each agent's hidden state.
    Entity {
        /// The network.
        agent: Box<crate::transf::EntityAgent>,
        /// Hidden state `[B, H]` (zeros at an episode's start).
        hidden: Vec<f32>,
    },
}

impl Actor {
    /// A recurrent actor with zero hidden state.
    pub fn rnn(agent: RnnAgent, cfg: RnnConfig) -> Self {
        Actor::Rnn {
            agent: Box::new(agent),
            cfg,
            hidden: Vec::new(),
        }
    }

    /// A recurrent entity actor with zero hidden state.
    pub fn entity(agent: crate::transf::EntityAgent) -> Self {
        Actor::Entity {
            agent: Box::new(agent),
            hidden: Vec::new(),
        }
    }

    /// Q values `[B, A]` (row-major) for one step's observations; a recurrent actor
    /// advances its hidden state.
    pub fn q_values(&mut self, obs: &ObsBatch, d: &Dims, device: &Device) -> Vec<f32> {
        let b = obs.avail.len() / d.actions.max(1);
        match self {
            Actor::Policy(p) => {
                let (o, a) = obs_tensors(obs.rows.clone(), obs.allow.clone(), b, d, device);
                to_vec(p.forward(o, a))
            }
            Actor::Rnn { agent, cfg, hidden } => {
                let hd = cfg.hidden;
                if hidden.len() != b * hd {
                    *hidden = vec![0.0; b * hd];
                }
                let x = with_agent_ids(&obs.rows, d.rows * d.feat, d.agents);
                let x = Tensor::<2>::from_data(TensorData::new(x, [b, cfg.input_dim()]), device);
                let h = Tensor::<2>::from_data(
                    TensorData::new(std::mem::take(hidden), [b, hd]),
                    device,
                );
                let (q, h) = agent.step(x, h);
                *hidden = to_vec(h);
                to_vec(q)
            }
            Actor::Entity { agent, hidden } => {
                let hd = agent.hidden();
                if hidden.len() != b * hd {
                    *hidden = vec![0.0; b * hd];
                }
                let x = Tensor::<3>::from_data(
                    TensorData::new(obs.rows.clone(), [b, d.rows, d.feat]),
                    device,
                );
                let h = Tensor::<2>::from_data(
                    TensorData::new(std::mem::take(hidden), [b, hd]),
                    device,
                );
                let (q, h) = agent.step(x, h);
                *hidden = to_vec(h);
                to_vec(q)
            }
        }
    }

    /// Environment copy `copy` starts a new episode: zero its agents' hidden state.
    pub fn reset_copy(&mut self, copy: usize, agents: usize) {
        let (hd, hidden) = match self {
            Actor::Rnn { cfg, hidden, .. } => (cfg.hidden, hidden),
            Actor::Entity { agent, hidden } => (agent.hidden(), hidden),
            Actor::Policy(_) => return,
        };
        {
            let lo = (copy * agents * hd).min(hidden.len());
            let hi = ((copy + 1) * agents * hd).min(hidden.len());
            hidden[lo..hi].fill(0.0);
        }
    }

    /// Sets the recurrent hidden state (ignored by a stateless actor).
    pub fn set_hidden(&mut self, h: Vec<f32>) {
        if let Actor::Rnn { hidden, .. } | Actor::Entity { hidden, .. } = self {
            *hidden = h;
        }
    }

    /// Takes the recurrent hidden state out (empty for a stateless actor).
    pub fn take_hidden(&mut self) -> Vec<f32> {
        match self {
            Actor::Rnn { hidden, .. } | Actor::Entity { hidden, .. } => std::mem::take(hidden),
            Actor::Policy(_) => Vec::new(),
        }
    }
}

/// The greedy joint action: per agent `i < b`, the first action with the highest Q among
/// its available ones (`q`, `avail`: `[b, actions]` row-major); 0 when none is available.
pub fn greedy(q: &[f32], avail: &[bool], b: usize, actions: usize) -> Vec<usize> {
    (0..b)
        .map(|i| {
            let (qs, av) = (
                &q[i * actions..(i + 1) * actions],
                &avail[i * actions..(i + 1) * actions],
            );
            let mut best = None;
            for k in 0..actions {
                if av[k] && best.is_none_or(|j: usize| qs[k] > qs[j]) {
                    best = Some(k);
                }
            }
            best.unwrap_or(0)
        })
        .collect()
}

/// Runs `episodes` greedy (argmax Q over available actions) episodes of `policy` on `envs`,
/// episode k reset with [`agtrl_env::eval::episode_seed`]`(seed, k)`. Deterministic, and
/// the same for any number of copies in `envs`.
pub fn evaluate(
    policy: &Policy,
    envs: &mut EnvBatch,
    episodes: usize,
    seed: u64,
    device: &Device,
) -> Result<EvalMetrics, agtrl_env::EnvError> {
    evaluate_seeded(policy, envs, episodes, EpisodeSeeds::Derived(seed), device)
}

/// [`evaluate`] with the episodes' reset seeds chosen by `seeds`.
pub fn evaluate_seeded(
    policy: &Policy,
    envs: &mut EnvBatch,
    episodes: usize,
    seeds: EpisodeSeeds,
    device: &Device,
) -> Result<EvalMetrics, agtrl_env::EnvError> {
    let mut actor = Actor::Policy(Box::new(policy.clone()));
    evaluate_actor(&mut actor, envs, episodes, seeds, device)
}

/// [`evaluate_seeded`] for any [`Actor`] (a recurrent one's hidden state restarts with
/// every episode).
pub fn evaluate_actor(
    actor: &mut Actor,
    envs: &mut EnvBatch,
    episodes: usize,
    seeds: EpisodeSeeds,
    device: &Device,
) -> Result<EvalMetrics, agtrl_env::EnvError> {
    let d = envs.dims;
    actor.set_hidden(Vec::new());
    let n_envs = envs.len();
    let mut next = 0usize;
    // `running[e]`: the episode index copy `e` plays, if any.
    let mut running: Vec<Option<usize>> = vec![None; n_envs];
    for (e, slot) in running.iter_mut().enumerate() {
        if next < episodes {
            envs.reset(e, seeds.seed(next as u64));
            *slot = Some(next);
            next += 1;
        }
    }
    let mut finished: Vec<Option<agtrl_env::EpisodeMetrics>> = vec![None; episodes];
    let mut obs = ObsBatch::default();
    let mut report = StepReport::default();
    while running.iter().any(Option::is_some) {
        envs.observe(&mut obs)?;
        let b = envs.batch();
        let q = actor.q_values(&obs, &d, device);
        let actions = greedy(&q, &obs.avail, b, d.actions);
        // Finished-but-inactive environments would error on step; keep them reset and
        // ignore their results.
        envs.step(&actions, &mut report)?;
        for (e, slot) in running.iter_mut().enumerate() {
            if !envs.is_done(e) {
                continue;
            }
            if let Some(k) = slot.take() {
                finished[k] = envs.env(e).map(|x| x.episode_metrics());
            }
            if next < episodes {
                envs.reset(e, seeds.seed(next as u64));
                *slot = Some(next);
                next += 1;
            } else {
                envs.reset(e, seeds.seed(u64::MAX));
            }
            actor.reset_copy(e, d.agents);
        }
    }
    let finished: Vec<agtrl_env::EpisodeMetrics> = finished.into_iter().flatten().collect();
    let spec = envs.env(0).map(|x| x.spec().clone());
    Ok(match spec {
        Some(spec) => EvalMetrics::from_episodes(&spec, &finished),
        None => EvalMetrics::default(),
    })
}
