//! Building environments for a run, and greedy evaluation of a policy.

use agtrl_env::{EnvOptions, MultiAgentEnv, ObsView, make_env};
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::config::{Ablation, TrainConfig};
use crate::data::{Dims, EnvBatch, ObsBatch, StepReport, obs_tensors, to_vec};
use crate::model::Policy;
use crate::training::reset_seed;
use crate::vd::rnn::{RnnAgent, RnnConfig, with_agent_ids};

/// The paper's communication radius per environment (Spread 1.0, Predator-Prey 2.0, SMAC 15).
pub fn default_radius(env: &str) -> f32 {
    if env == "tag" {
        2.0
    } else if env.starts_with("smac:") {
        15.0
    } else {
        1.0
    }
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
    /// SMAC: the built-in opponent (default: the one the run trained against).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub smac_opponent: Option<agtrl_env::smac::OpponentAi>,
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
        smac_opponent: ov.smac_opponent.or(cfg.smac_opponent),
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

/// Results of a greedy evaluation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Episodes run.
    pub episodes: usize,
    /// Mean per-agent return.
    pub mean_return: f64,
    /// Standard deviation of the per-episode mean per-agent return.
    pub std_return: f64,
    /// Mean success: POL (Spread), capture success rate (tag), win rate (SMAC).
    pub success: f64,
    /// Name of the success metric.
    pub success_name: String,
    /// Spread: collisions per episode.
    pub collisions_per_episode: Option<f64>,
    /// Tag: captures per episode.
    pub captures_per_episode: Option<f64>,
}

/// Name of the headline metric of an environment.
pub fn success_name(env: &str) -> &'static str {
    if env == "spread" {
        "POL"
    } else if env == "tag" {
        "capture rate"
    } else {
        "win rate"
    }
}

/// How evaluation episode k is reset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum EpisodeSeeds {
    /// A seed derived from this seed, the copy and k (`agtrl eval --seed`).
    Derived(u64),
    /// Seed `start + k`: agtrl-env's scripted win-rate protocol
    /// (`agtrl_env::smac::evaluate`, seeds 1000..1200), so a trained policy plays exactly
    /// the scripted policies' episodes (`agtrl eval --episode-seeds 1000`).
    Consecutive(u64),
}

impl EpisodeSeeds {
    /// The reset seed of episode `k`, run on copy `env`.
    pub fn seed(self, env: usize, k: u64) -> u64 {
        match self {
            EpisodeSeeds::Derived(s) => reset_seed(s ^ 0xE7A1, env, k),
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
        }
    }

    /// Environment copy `copy` starts a new episode: zero its agents' hidden state.
    pub fn reset_copy(&mut self, copy: usize, agents: usize) {
        if let Actor::Rnn { cfg, hidden, .. } = self {
            let hd = cfg.hidden;
            let lo = (copy * agents * hd).min(hidden.len());
            let hi = ((copy + 1) * agents * hd).min(hidden.len());
            hidden[lo..hi].fill(0.0);
        }
    }

    /// Sets the recurrent hidden state (ignored by a stateless actor).
    pub fn set_hidden(&mut self, h: Vec<f32>) {
        if let Actor::Rnn { hidden, .. } = self {
            *hidden = h;
        }
    }

    /// Takes the recurrent hidden state out (empty for a stateless actor).
    pub fn take_hidden(&mut self) -> Vec<f32> {
        match self {
            Actor::Rnn { hidden, .. } => std::mem::take(hidden),
            Actor::Policy(_) => Vec::new(),
        }
    }
}

/// Runs `episodes` greedy (argmax Q over available actions) episodes of `policy` on `envs`,
/// episode k reset with a seed derived from `seed` and k. Deterministic.
pub fn evaluate(
    policy: &Policy,
    envs: &mut EnvBatch,
    episodes: usize,
    seed: u64,
    device: &Device,
    env_name: &str,
) -> Result<EvalReport, agtrl_env::EnvError> {
    evaluate_seeded(
        policy,
        envs,
        episodes,
        EpisodeSeeds::Derived(seed),
        device,
        env_name,
    )
}

/// [`evaluate`] with the episodes' reset seeds chosen by `seeds`.
pub fn evaluate_seeded(
    policy: &Policy,
    envs: &mut EnvBatch,
    episodes: usize,
    seeds: EpisodeSeeds,
    device: &Device,
    env_name: &str,
) -> Result<EvalReport, agtrl_env::EnvError> {
    let mut actor = Actor::Policy(Box::new(policy.clone()));
    evaluate_actor(&mut actor, envs, episodes, seeds, device, env_name)
}

/// [`evaluate_seeded`] for any [`Actor`] (a recurrent one's hidden state restarts with
/// every episode).
pub fn evaluate_actor(
    actor: &mut Actor,
    envs: &mut EnvBatch,
    episodes: usize,
    seeds: EpisodeSeeds,
    device: &Device,
    env_name: &str,
) -> Result<EvalReport, agtrl_env::EnvError> {
    let d = envs.dims;
    actor.set_hidden(Vec::new());
    let n_envs = envs.len();
    let mut next = 0usize;
    let mut active = vec![false; n_envs];
    for (e, a) in active.iter_mut().enumerate() {
        if next < episodes {
            envs.reset(e, seeds.seed(e, next as u64));
            next += 1;
            *a = true;
        }
    }
    let mut rets = Vec::new();
    let (mut succ, mut coll, mut capt) = (0.0, 0.0, 0.0);
    let (mut has_coll, mut has_capt) = (false, false);
    let mut obs = ObsBatch::default();
    let mut report = StepReport::default();
    while active.iter().any(|&a| a) {
        envs.observe(&mut obs)?;
        let b = envs.batch();
        let q = actor.q_values(&obs, &d, device);
        let mut actions = vec![0usize; b];
        for (i, act) in actions.iter_mut().enumerate() {
            let (qs, av) = (
                &q[i * d.actions..(i + 1) * d.actions],
                &obs.avail[i * d.actions..(i + 1) * d.actions],
            );
            let mut best = None;
            for k in 0..d.actions {
                if av[k] && best.is_none_or(|j: usize| qs[k] > qs[j]) {
                    best = Some(k);
                }
            }
            *act = best.unwrap_or(0);
        }
        // Finished-but-inactive environments would error on step; keep them reset and
        // ignore their results.
        envs.step(&actions, &mut report)?;
        for (e, act) in active.iter_mut().enumerate() {
            if !envs.is_done(e) {
                continue;
            }
            if *act {
                let m = envs.env(e).map(|x| x.episode_metrics()).unwrap_or_default();
                rets.push(m.mean_agent_return());
                succ += m.success().unwrap_or(0.0);
                if let Some(c) = m.collisions {
                    coll += c as f64;
                    has_coll = true;
                }
                if let Some(c) = m.captures {
                    capt += c as f64;
                    has_capt = true;
                }
            }
            if next < episodes {
                envs.reset(e, seeds.seed(e, next as u64));
                next += 1;
                *act = true;
            } else {
                envs.reset(e, seeds.seed(e, u64::MAX));
                *act = false;
            }
            actor.reset_copy(e, d.agents);
        }
    }
    let n = rets.len().max(1) as f64;
    let mean = rets.iter().sum::<f64>() / n;
    let std = (rets.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
    Ok(EvalReport {
        episodes: rets.len(),
        mean_return: mean,
        std_return: std,
        success: succ / n,
        success_name: success_name(env_name).to_string(),
        collisions_per_episode: has_coll.then_some(coll / n),
        captures_per_episode: has_capt.then_some(capt / n),
    })
}
