//! Learners. [`Learner`] is the seam every algorithm plugs into (the run folder, the CLI and
//! the progress bar only talk to it); [`Ppo`] is the default: PPO with GAE as in the paper's
//! Algorithm 1 — parameter-shared decentralised actors (the AGTRL policy), a centralised
//! critic over the agent-specific global state, clipped surrogate objective, entropy bonus,
//! value loss with running value normalisation, advantage normalisation, minibatches and
//! epochs over vectorised rollouts.
//!
//! Determinism: every random draw (initial weights, environment reset seeds, action
//! sampling, minibatch shuffles) comes from [`SplitMix`] streams derived from the run seed;
//! the environments step in index order and burn-flex runs single-threaded here, so the
//! same seed gives the same run bit for bit.

use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::Module;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::config::{PpoConfig, Truncation};
use crate::data::{Dims, EnvBatch, ObsBatch, StepReport, mat_tensor, obs_tensors, to_vec};
use crate::model::{
    ActorCritic, Critic, NamedTensor, Policy, PolicyConfig, SplitMix, critic_names, init_tensors,
    masked_softmax, param_names,
};

/// Errors of a training update.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum TrainError {
    /// The environment rejected a call.
    #[error("environment: {0}")]
    Env(#[from] agtrl_env::EnvError),
    /// A loss became NaN or infinite.
    #[error(
        "non-finite {what} loss ({value}) at update {update}; the run stops here and the last checkpoint is kept"
    )]
    NonFinite {
        /// Which loss.
        what: &'static str,
        /// Its value.
        value: f32,
        /// Update index.
        update: u64,
    },
    /// Weights could not be built (bad checkpoint).
    #[error("model: {0}")]
    Build(#[from] crate::model::BuildError),
    /// A checkpoint is unusable.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// A learner's settings are invalid (the message names the field).
    #[error("invalid settings: {0}")]
    Config(String),
    /// An off-policy learner's replay buffer refused an episode or a sample.
    #[error("replay buffer: {0}")]
    Replay(#[from] crate::replay::ReplayError),
}

/// Statistics of one update (one rollout + its optimisation).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct UpdateStats {
    /// Update index (1-based).
    pub update: u64,
    /// Environment steps so far (summed over copies).
    pub env_steps: u64,
    /// Agent steps so far.
    pub agent_steps: u64,
    /// Episodes finished in this rollout.
    pub episodes: usize,
    /// Mean per-agent return of those episodes (NaN if none).
    pub mean_return: f64,
    /// Mean success (POL / capture / win) of those episodes (NaN if none).
    pub success: f64,
    /// Mean policy (clipped surrogate) loss.
    pub policy_loss: f64,
    /// Mean value loss (normalised targets).
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean approximate KL(old‖new).
    pub approx_kl: f64,
    /// Share of samples whose ratio was clipped.
    pub clip_frac: f64,
    /// Seconds in environment stepping and observation building.
    pub t_env: f64,
    /// Seconds in rollout forward passes (policy + critic, no autodiff).
    pub t_rollout_fwd: f64,
    /// Seconds in training forward passes (autodiff graph building).
    pub t_train_fwd: f64,
    /// Seconds in backward passes and optimiser steps.
    pub t_backward: f64,
    /// Learning rate used.
    pub lr: f64,
    /// Explained variance of the critic on this rollout, `1 − Var(G − V) / Var(G)` with
    /// `G` the GAE returns and `V` the rollout values (1 = perfect, ≤ 0 = no better than a
    /// constant).
    pub explained_var: f64,
    /// Entropy coefficient used.
    pub ent_coef: f64,
}

/// A learning algorithm as the run folder and CLI see it. PPO implements it; the value
/// decomposition learner (QMIX / transformer mixer) plugs in here too.
pub trait Learner {
    /// Collects one rollout and optimises on it.
    fn update(&mut self) -> Result<UpdateStats, TrainError>;
    /// Environment steps taken so far.
    fn env_steps(&self) -> u64;
    /// The policy's config.
    fn policy_config(&self) -> &PolicyConfig;
    /// The policy weights, PyTorch-named.
    fn policy_tensors(&self) -> Vec<NamedTensor>;
    /// The final model file's metadata entry when the agent is not the AGTRL network
    /// (key, config JSON); `None` = the policy config under `agtrl_config`.
    fn model_metadata(&self) -> Option<(String, String)> {
        None
    }
    /// Everything needed to continue: tensors (model + optimiser) and a JSON state.
    fn checkpoint(&self) -> Result<Checkpoint, TrainError>;
    /// A sample of recorded observations `(rows [R][D], allow [R][R])` for int8 calibration.
    fn calibration(&self) -> &[CalibRecord];
    /// Sets the training environments' curriculum handicap (from their next reset on; see
    /// [`agtrl_env::MultiAgentEnv::set_handicap`]).
    fn set_handicap(&mut self, level: f32) -> Result<(), TrainError>;
}

/// One recorded observation for int8 calibration: rows `[R][D]` and allow `[R][R]`.
pub type CalibRecord = (Vec<Vec<f32>>, Vec<Vec<bool>>);

/// A learner's resumable state.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// Model tensors (policy + critic).
    pub tensors: Vec<NamedTensor>,
    /// Optimiser state (burnpack bytes).
    pub optimizer: Vec<u8>,
    /// Trainer state as JSON.
    pub state: String,
}

impl Checkpoint {
    /// Packs a learner's resumable state: its tensors, the optimiser's state and the trainer
    /// state as JSON (the one packing every learner's [`Learner::checkpoint`] uses).
    pub fn pack(
        tensors: Vec<NamedTensor>,
        optim: &ModuleOptimizer,
        state: &impl Serialize,
    ) -> Result<Self, TrainError> {
        let optimizer = optim
            .into_bytes()
            .map_err(|e| TrainError::Checkpoint(format!("optimizer state: {e:?}")))?
            .to_vec();
        let state =
            serde_json::to_string(state).map_err(|e| TrainError::Checkpoint(e.to_string()))?;
        Ok(Checkpoint {
            tensors,
            optimizer,
            state,
        })
    }

    /// The trainer state [`Self::pack`] stored.
    pub fn trainer_state<T: serde::de::DeserializeOwned>(&self) -> Result<T, TrainError> {
        serde_json::from_str(&self.state)
            .map_err(|e| TrainError::Checkpoint(format!("trainer state: {e}")))
    }

    /// `optim`, freshly made with the run's settings, with the stored optimiser state.
    pub fn restore_optimizer(&self, optim: ModuleOptimizer) -> Result<ModuleOptimizer, TrainError> {
        optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(self.optimizer.clone()))
            .map_err(|e| TrainError::Checkpoint(format!("optimizer state: {e:?}")))
    }
}

/// Running mean/variance (exact, f64) for value normalisation.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct RunningStats {
    /// Samples seen.
    pub count: f64,
    /// Mean.
    pub mean: f64,
    /// Sum of squared deviations.
    pub m2: f64,
}

impl RunningStats {
    /// Adds a batch (Chan et al. parallel update).
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
        let m2 = xs.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>();
        let delta = mean - self.mean;
        let tot = self.count + n;
        self.mean += delta * n / tot;
        self.m2 += m2 + delta * delta * self.count * n / tot;
        self.count = tot;
    }
    /// `(x − mean) / std` of each value, in f64.
    pub fn normalize(&self, xs: &[f32]) -> Vec<f32> {
        let (m, s) = (self.mean, self.std());
        xs.iter().map(|&x| ((x as f64 - m) / s) as f32).collect()
    }
    /// Population standard deviation of everything seen (≥ 1e-4; 1 before two samples).
    pub fn std(&self) -> f64 {
        if self.count < 2.0 {
            1.0
        } else {
            (self.m2 / self.count).sqrt().max(1e-4)
        }
    }
}

/// Serializable trainer state (the JSON part of a checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct PpoState {
    /// Updates done.
    pub updates: u64,
    /// Environment steps done.
    pub env_steps: u64,
    /// Sampling RNG state.
    pub rng: u64,
    /// Episodes started per environment copy (reset seeds derive from it).
    pub episodes: Vec<u64>,
    /// Value normalisation statistics.
    pub value_stats: RunningStats,
}

/// The learning rate after `done` of `total` environment steps: `lr` itself, or with `decay`
/// decreased linearly to a floor of 5 % of it at the end of the run (`total == 0`: constant).
/// PPO and the value-decomposition learners share it.
pub fn scheduled_lr(lr: f64, decay: bool, done: u64, total: u64) -> f64 {
    if decay && total > 0 {
        lr * (1.0 - done as f64 / total as f64).max(0.05)
    } else {
        lr
    }
}

/// The seed of environment `env`'s `episode`-th reset in a run seeded `seed`.
pub fn reset_seed(seed: u64, env: usize, episode: u64) -> u64 {
    let mut r = SplitMix::new(seed ^ 0xA076_1D64_78BD_642F);
    let a = r.next_u64();
    let mut r = SplitMix::new(
        a ^ (env as u64).wrapping_mul(0xE703_7ED1_A0B4_28DB)
            ^ episode.wrapping_mul(0x8EBC_6AF0_9C88_C6E3),
    );
    r.next_u64()
}

/// Builds the autodiff device the learner trains on.
pub fn train_device() -> Device {
    crate::backend::device().autodiff()
}

/// PPO with GAE over an [`EnvBatch`].
pub struct Ppo {
    cfg: PpoConfig,
    policy_cfg: PolicyConfig,
    seed: u64,
    total_steps: u64,
    device: Device,
    model: Option<ActorCritic>,
    optim: ModuleOptimizer,
    envs: EnvBatch,
    state: PpoState,
    calib: Vec<CalibRecord>,
}

struct Rollout {
    obs: Vec<ObsBatch>,
    actions: Vec<Vec<usize>>,
    logp: Vec<Vec<f32>>,
    values: Vec<Vec<f32>>,
    rewards: Vec<Vec<f32>>,
    dones: Vec<Vec<bool>>,
    terminated: Vec<Vec<bool>>,
    /// Per step: the critic's value of the observation after a truncated episode's last
    /// step (0 where no episode was truncated).
    final_values: Vec<Vec<f32>>,
    last_values: Vec<f32>,
}

impl Ppo {
    /// A new learner with fresh weights from `seed`, training for `total_steps` env steps.
    pub fn new(
        cfg: PpoConfig,
        policy_cfg: PolicyConfig,
        mut envs: EnvBatch,
        seed: u64,
        total_steps: u64,
    ) -> Result<Self, TrainError> {
        let device = train_device();
        let dims = envs.dims;
        let mut rng = SplitMix::new(seed);
        let mut tensors = init_tensors(&param_names(&policy_cfg), &mut rng, cfg.head_gain);
        tensors.extend(init_tensors(
            &critic_names(dims.critic, cfg.critic_hidden, cfg.critic_layers),
            &mut rng,
            1.0,
        ));
        let model = build_model(&policy_cfg, &cfg, dims, &tensors, &device)?;
        envs.set_critic_time(cfg.truncation == Truncation::Terminal);
        let episodes = vec![1; envs.len()];
        for i in 0..envs.len() {
            envs.reset(i, reset_seed(seed, i, 0));
        }
        let state = PpoState {
            updates: 0,
            env_steps: 0,
            rng: SplitMix::new(seed ^ 0x5851_F42D_4C95_7F2D).next_u64(),
            episodes,
            value_stats: RunningStats::default(),
        };
        Ok(Ppo {
            optim: make_optim(&cfg),
            cfg,
            policy_cfg,
            seed,
            total_steps,
            device,
            model: Some(model),
            envs,
            state,
            calib: Vec::new(),
        })
    }

    /// Restores a learner from a checkpoint (the environments restart their episodes from
    /// the checkpoint's reset-seed counters, so on episode boundaries the run continues
    /// exactly as if it had never stopped).
    pub fn resume(
        cfg: PpoConfig,
        policy_cfg: PolicyConfig,
        mut envs: EnvBatch,
        seed: u64,
        total_steps: u64,
        ckpt: &Checkpoint,
    ) -> Result<Self, TrainError> {
        let device = train_device();
        let state: PpoState = ckpt.trainer_state()?;
        if state.episodes.len() != envs.len() {
            return Err(TrainError::Checkpoint(format!(
                "checkpoint has {} environment copies, config has {}",
                state.episodes.len(),
                envs.len()
            )));
        }
        let model = build_model(&policy_cfg, &cfg, envs.dims, &ckpt.tensors, &device)?;
        envs.set_critic_time(cfg.truncation == Truncation::Terminal);
        let optim = ckpt.restore_optimizer(make_optim(&cfg))?;
        for i in 0..envs.len() {
            envs.reset(i, reset_seed(seed, i, state.episodes[i].saturating_sub(1)));
        }
        Ok(Ppo {
            cfg,
            policy_cfg,
            seed,
            total_steps,
            device,
            model: Some(model),
            optim,
            envs,
            state,
            calib: Vec::new(),
        })
    }

    fn model(&self) -> &ActorCritic {
        self.model
            .as_ref()
            .expect("model is always present between updates")
    }

    /// The current policy (no autodiff), for evaluation.
    pub fn policy(&self) -> Policy {
        self.model().valid().policy
    }

    /// Replaces the actor's weights (a warm start such as [`crate::bc::warm_start`], before
    /// the first update); the critic and the optimiser state stay. `policy` must live on
    /// [`Self::device`].
    pub fn set_policy(&mut self, policy: Policy) {
        if let Some(m) = self.model.as_mut() {
            m.policy = policy;
        }
    }

    /// The autodiff device the learner trains on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// The trainer state.
    pub fn state(&self) -> &PpoState {
        &self.state
    }

    fn lr(&self) -> f64 {
        scheduled_lr(
            self.cfg.lr,
            self.cfg.lr_decay,
            self.state.env_steps,
            self.total_steps,
        )
    }

    /// The entropy coefficient of the coming update: `ent_coef`, decayed linearly to
    /// `ent_coef_end` over the run when that is set.
    fn ent_coef(&self) -> f64 {
        match self.cfg.ent_coef_end {
            Some(end) if self.total_steps > 0 => {
                let frac = (self.state.env_steps as f64 / self.total_steps as f64).min(1.0);
                self.cfg.ent_coef + (end - self.cfg.ent_coef) * frac
            }
            _ => self.cfg.ent_coef,
        }
    }

    fn collect(&mut self, stats: &mut UpdateStats) -> Result<Rollout, TrainError> {
        let d = self.envs.dims;
        let b = self.envs.batch();
        let inference = self.model().valid();
        let inner = self.device.clone().inner();
        let t_len = self.cfg.rollout_len;
        let mut ro = Rollout {
            obs: Vec::with_capacity(t_len),
            actions: Vec::with_capacity(t_len),
            logp: Vec::with_capacity(t_len),
            values: Vec::with_capacity(t_len),
            rewards: Vec::with_capacity(t_len),
            dones: Vec::with_capacity(t_len),
            terminated: Vec::with_capacity(t_len),
            final_values: Vec::with_capacity(t_len),
            last_values: Vec::new(),
        };
        let mut rng = SplitMix::new(self.state.rng);
        let mut report = StepReport::default();
        let (mut ret_sum, mut succ_sum, mut n_ep, mut n_succ) = (0.0, 0.0, 0usize, 0usize);
        let mut probs = vec![0.0f32; d.actions];
        let vs = &self.state.value_stats;
        let (vmean, vstd) = if self.cfg.value_norm {
            (vs.mean, vs.std())
        } else {
            (0.0, 1.0)
        };
        for _ in 0..t_len {
            let t0 = Instant::now();
            let mut obs = ObsBatch::default();
            self.envs.observe(&mut obs)?;
            stats.t_env += t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let (o, a) = obs_tensors(obs.rows.clone(), obs.allow.clone(), b, &d, &inner);
            let q = to_vec(inference.policy.forward(o, a));
            let v = to_vec(inference.critic.forward(mat_tensor(
                obs.critic.clone(),
                b,
                d.critic,
                &inner,
            )));
            stats.t_rollout_fwd += t1.elapsed().as_secs_f64();
            let mut actions = Vec::with_capacity(b);
            let mut logp = Vec::with_capacity(b);
            for i in 0..b {
                masked_softmax(
                    &q[i * d.actions..(i + 1) * d.actions],
                    &obs.avail[i * d.actions..(i + 1) * d.actions],
                    &mut probs,
                );
                let u = rng.next_f64() as f32;
                let act = sample(&probs, u);
                actions.push(act);
                logp.push(probs[act].max(1e-30).ln());
            }
            let values: Vec<f32> = v
                .iter()
                .map(|&x| (x as f64 * vstd + vmean) as f32)
                .collect();
            let t2 = Instant::now();
            self.envs.step(&actions, &mut report)?;
            let mut final_values = vec![0.0f32; b];
            let mut t_final_fwd = 0.0;
            if self.cfg.truncation == Truncation::Bootstrap {
                // The observation after a truncated episode's last step, before its reset.
                let n = d.agents;
                let truncated: Vec<usize> = (0..self.envs.len())
                    .filter(|&e| report.done[e * n] && !report.terminated[e * n])
                    .collect();
                if !truncated.is_empty() {
                    let mut crit = vec![0.0f32; truncated.len() * n * d.critic];
                    for (k, &e) in truncated.iter().enumerate() {
                        self.envs
                            .critic_obs(e, &mut crit[k * n * d.critic..(k + 1) * n * d.critic])?;
                    }
                    let t3 = Instant::now();
                    let v = to_vec(inference.critic.forward(mat_tensor(
                        crit,
                        truncated.len() * n,
                        d.critic,
                        &inner,
                    )));
                    t_final_fwd = t3.elapsed().as_secs_f64();
                    for (k, &e) in truncated.iter().enumerate() {
                        for a in 0..n {
                            final_values[e * n + a] = (v[k * n + a] as f64 * vstd + vmean) as f32;
                        }
                    }
                }
            }
            for m in &report.finished {
                ret_sum += m.mean_agent_return();
                n_ep += 1;
                if let Some(s) = m.success() {
                    succ_sum += s;
                    n_succ += 1;
                }
            }
            for e in 0..self.envs.len() {
                if self.envs.is_done(e) {
                    let k = self.state.episodes[e];
                    self.envs.reset(e, reset_seed(self.seed, e, k));
                    self.state.episodes[e] = k + 1;
                }
            }
            stats.t_env += t2.elapsed().as_secs_f64() - t_final_fwd;
            stats.t_rollout_fwd += t_final_fwd;
            if self.calib.len() < 256 && self.policy_cfg.graph {
                self.calib.push(sample_row(&obs, &d, self.calib.len() % b));
            }
            ro.obs.push(obs);
            ro.actions.push(actions);
            ro.logp.push(logp);
            ro.values.push(values);
            ro.rewards.push(report.rewards.clone());
            ro.dones.push(report.done.clone());
            ro.terminated.push(report.terminated.clone());
            ro.final_values.push(final_values);
        }
        let t0 = Instant::now();
        let mut obs = ObsBatch::default();
        self.envs.observe(&mut obs)?;
        stats.t_env += t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let v = to_vec(
            inference
                .critic
                .forward(mat_tensor(obs.critic, b, d.critic, &inner)),
        );
        ro.last_values = v
            .iter()
            .map(|&x| (x as f64 * vstd + vmean) as f32)
            .collect();
        stats.t_rollout_fwd += t1.elapsed().as_secs_f64();
        self.state.rng = rng.next_u64();
        stats.episodes = n_ep;
        stats.mean_return = if n_ep > 0 {
            ret_sum / n_ep as f64
        } else {
            f64::NAN
        };
        stats.success = if n_succ > 0 {
            succ_sum / n_succ as f64
        } else {
            f64::NAN
        };
        Ok(ro)
    }
}

fn sample(probs: &[f32], u: f32) -> usize {
    let mut acc = 0.0;
    let mut last = 0;
    for (i, &p) in probs.iter().enumerate() {
        if p > 0.0 {
            acc += p;
            last = i;
            if u < acc {
                return i;
            }
        }
    }
    last
}

fn sample_row(obs: &ObsBatch, d: &Dims, i: usize) -> (Vec<Vec<f32>>, Vec<Vec<bool>>) {
    let rows = (0..d.rows)
        .map(|r| obs.rows[(i * d.rows + r) * d.feat..(i * d.rows + r + 1) * d.feat].to_vec())
        .collect();
    let allow = (0..d.rows)
        .map(|r| obs.allow[(i * d.rows + r) * d.rows..(i * d.rows + r + 1) * d.rows].to_vec())
        .collect();
    (rows, allow)
}

/// PPO's gradient clipping: each parameter tensor's gradient is scaled down to L2 norm
/// `max_grad_norm` when it is longer (burn's per-parameter `Norm` clipping); `None` when
/// `max_grad_norm` is 0.
pub fn grad_clipping(cfg: &PpoConfig) -> Option<GradientClippingConfig> {
    (cfg.max_grad_norm > 0.0).then_some(GradientClippingConfig::Norm(cfg.max_grad_norm as f32))
}

fn make_optim(cfg: &PpoConfig) -> ModuleOptimizer {
    let mut adam = AdamConfig::new().with_epsilon(1e-5);
    if cfg.weight_decay > 0.0 {
        adam = adam.with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)));
    }
    adam.with_grad_clipping(grad_clipping(cfg)).init()
}

fn build_model(
    policy_cfg: &PolicyConfig,
    cfg: &PpoConfig,
    dims: Dims,
    tensors: &[NamedTensor],
    device: &Device,
) -> Result<ActorCritic, TrainError> {
    let policy = Policy::from_tensors(policy_cfg, tensors, device)?;
    let base = param_names(policy_cfg).len() as u64 + 1;
    let critic = Critic::from_tensors(
        dims.critic,
        cfg.critic_hidden,
        cfg.critic_layers,
        tensors,
        base,
        device,
    )?;
    Ok(ActorCritic { policy, critic })
}

/// `1 − Var(returns − values) / Var(returns)` over a rollout (`values` time-major
/// `[T][B]`, `returns` `[T·B]`); NaN when the returns have no variance.
pub fn explained_variance(returns: &[f32], values: &[Vec<f32>]) -> f64 {
    let v: Vec<f64> = values.iter().flatten().map(|&x| x as f64).collect();
    let n = returns.len().min(v.len());
    if n == 0 {
        return f64::NAN;
    }
    let var = |xs: &mut dyn Iterator<Item = f64>| {
        let xs: Vec<f64> = xs.collect();
        let m = xs.iter().sum::<f64>() / xs.len() as f64;
        xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / xs.len() as f64
    };
    let var_g = var(&mut returns[..n].iter().map(|&g| g as f64));
    let var_r = var(&mut returns[..n].iter().zip(&v).map(|(&g, &x)| g as f64 - x));
    if var_g > 0.0 {
        1.0 - var_r / var_g
    } else {
        f64::NAN
    }
}

/// Normalises advantages over the whole rollout in place: `(A − mean) / max(std, 1e-8)`,
/// with the population standard deviation, in f64.
pub fn normalize_advantages(adv: &mut [f32]) {
    if adv.is_empty() {
        return;
    }
    let n = adv.len() as f64;
    let mean = adv.iter().map(|&x| x as f64).sum::<f64>() / n;
    let std = (adv.iter().map(|&x| (x as f64 - mean).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-8);
    for a in adv.iter_mut() {
        *a = ((*a as f64 - mean) / std) as f32;
    }
}

/// One minibatch of the PPO objective.
///
/// # Shapes
/// `logits` `[M, A]` (the policy's action values), `unavail` `[M, A]` (true = unavailable:
/// masked to −1e9 before the softmax), `actions` `[M, 1]`, every other tensor `[M]`.
#[derive(Debug)]
pub struct PpoBatch {
    /// The policy's action values.
    pub logits: Tensor<2>,
    /// Unavailable actions.
    pub unavail: Tensor<2, Bool>,
    /// The actions taken.
    pub actions: Tensor<2, Int>,
    /// Their log-probabilities under the rollout policy.
    pub old_logp: Tensor<1>,
    /// Normalised advantages.
    pub advantages: Tensor<1>,
    /// The critic's values (normalised scale when value normalisation is on).
    pub values: Tensor<1>,
    /// The value targets (same scale as `values`).
    pub targets: Tensor<1>,
}

/// The PPO losses of one minibatch (scalars as 1-element tensors).
#[derive(Debug)]
pub struct PpoLoss {
    /// `policy + vf_coef · value − ent_coef · entropy`, what is minimised.
    pub total: Tensor<1>,
    /// `−mean(min(ρ A, clip(ρ, 1 − ε, 1 + ε) A))`, `ρ = exp(log π(a|o) − log π_old(a|o))`.
    pub policy: Tensor<1>,
    /// `mean((V − target)²)` (no value clipping).
    pub value: Tensor<1>,
    /// `mean(−Σ_a π log π)` of the masked policy.
    pub entropy: Tensor<1>,
    /// `log ρ` per sample `[M]`.
    pub log_ratio: Tensor<1>,
}

/// PPO's clipped surrogate, value loss and entropy bonus for one minibatch.
pub fn ppo_loss(batch: PpoBatch, clip: f64, vf_coef: f64, ent_coef: f64) -> PpoLoss {
    let m = batch.old_logp.dims()[0];
    let logp_all = log_softmax(batch.logits.mask_fill(batch.unavail, -1e9), 1);
    let logp: Tensor<1> = logp_all.clone().gather(1, batch.actions).reshape([m]);
    let log_ratio = logp - batch.old_logp;
    let ratio = log_ratio.clone().exp();
    let adv = batch.advantages;
    let surr = (ratio.clone() * adv.clone()).min_pair(ratio.clamp(1.0 - clip, 1.0 + clip) * adv);
    let policy = surr.mean().neg();
    let entropy = (logp_all.clone().exp() * logp_all).sum_dim(1).mean().neg();
    let value = (batch.values - batch.targets).powi_scalar(2).mean();
    let total = policy.clone() + value.clone() * vf_coef - entropy.clone() * ent_coef;
    PpoLoss {
        total,
        policy,
        value,
        entropy,
        log_ratio,
    }
}

/// `(approx KL(old‖new), clip fraction)` of a minibatch from its log-ratios: the KL
/// estimator `mean((ρ − 1) − log ρ)` and the share of samples with `|ρ − 1| > ε`.
pub fn ratio_stats(log_ratio: &[f32], clip: f64) -> (f64, f64) {
    if log_ratio.is_empty() {
        return (0.0, 0.0);
    }
    let m = log_ratio.len() as f64;
    let (mut kl, mut clipped) = (0.0f64, 0usize);
    for &l in log_ratio {
        let r = l.exp();
        kl += ((r - 1.0) - l) as f64;
        if (r as f64 - 1.0).abs() > clip {
            clipped += 1;
        }
    }
    (kl / m, clipped as f64 / m)
}

/// The per-step inputs of [`gae`], time-major `[T][B]` (B samples per step: environment
/// copies × agents).
#[derive(Clone, Copy, Debug)]
pub struct GaeInput<'a> {
    /// `r_t`.
    pub rewards: &'a [Vec<f32>],
    /// `V(o_t)`.
    pub values: &'a [Vec<f32>],
    /// The episode ended with step `t`, by the task or by the time limit.
    pub dones: &'a [Vec<bool>],
    /// The episode ended with step `t` by the task: its target is `r_t` alone.
    pub terminated: &'a [Vec<bool>],
    /// `V(o_{t+1})` of the observation after step `t`, read where the episode was
    /// truncated at `t` (done and not terminated); ignored elsewhere.
    pub final_values: &'a [Vec<f32>],
    /// `V` of the observation after the rollout's last step (episodes still running).
    pub last: &'a [f32],
}

/// GAE(γ, λ) over a rollout: returns (advantages, returns), both `[T·B]` time-major.
///
/// `δ_t = r_t + γ V_next − V(o_t)` with `V_next` = 0 at a termination, the final
/// observation's value at a truncation, `V(o_{t+1})` inside an episode and `last` after the
/// rollout's last step; `A_t = δ_t + γλ A_{t+1}`, cut at every episode end; returns
/// `A_t + V(o_t)`. Accumulated in f64. Passing `terminated = dones` treats every episode
/// end as terminal ([`crate::config::Truncation::Terminal`]).
pub fn gae(input: GaeInput<'_>, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let GaeInput {
        rewards,
        values,
        dones,
        terminated,
        final_values,
        last,
    } = input;
    let t_len = rewards.len();
    let b = last.len();
    let mut adv = vec![0.0f32; t_len * b];
    let mut ret = vec![0.0f32; t_len * b];
    for i in 0..b {
        let mut g = 0.0f64;
        for t in (0..t_len).rev() {
            let next_v = if dones[t][i] {
                if terminated[t][i] {
                    0.0
                } else {
                    final_values[t][i] as f64
                }
            } else if t + 1 == t_len {
                last[i] as f64
            } else {
                values[t + 1][i] as f64
            };
            let carry = if dones[t][i] { 0.0 } else { g };
            let delta = rewards[t][i] as f64 + gamma * next_v - values[t][i] as f64;
            g = delta + gamma * lambda * carry;
            adv[t * b + i] = g as f32;
            ret[t * b + i] = (g + values[t][i] as f64) as f32;
        }
    }
    (adv, ret)
}

impl Learner for Ppo {
    fn update(&mut self) -> Result<UpdateStats, TrainError> {
        let mut stats = UpdateStats::default();
        let ro = self.collect(&mut stats)?;
        let d = self.envs.dims;
        let b = self.envs.batch();
        let t_len = ro.obs.len();
        let terminated = match self.cfg.truncation {
            Truncation::Bootstrap => &ro.terminated,
            Truncation::Terminal => &ro.dones,
        };
        let (mut adv, ret) = gae(
            GaeInput {
                rewards: &ro.rewards,
                values: &ro.values,
                dones: &ro.dones,
                terminated,
                final_values: &ro.final_values,
                last: &ro.last_values,
            },
            self.cfg.gamma,
            self.cfg.lambda,
        );
        stats.explained_var = explained_variance(&ret, &ro.values);
        normalize_advantages(&mut adv);
        let targets: Vec<f32> = if self.cfg.value_norm {
            self.state.value_stats.update(&ret);
            self.state.value_stats.normalize(&ret)
        } else {
            ret.clone()
        };
        let total = t_len * b;
        let mb_size = total.div_ceil(self.cfg.minibatches.max(1));
        let mut order: Vec<usize> = (0..total).collect();
        let mut rng = SplitMix::new(self.state.rng);
        let lr = self.lr();
        let ent_coef = self.ent_coef();
        let (mut pl, mut vl, mut ent, mut kl, mut cf, mut nmb) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let update_idx = self.state.updates + 1;
        for _ in 0..self.cfg.epochs {
            for i in (1..total).rev() {
                let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                order.swap(i, j);
            }
            for chunk in order.chunks(mb_size) {
                let m = chunk.len();
                let t0 = Instant::now();
                let mut rows = Vec::with_capacity(m * d.rows * d.feat);
                let mut allow = Vec::with_capacity(m * d.rows * d.rows);
                let mut unavail = Vec::with_capacity(m * d.actions);
                let mut crit = Vec::with_capacity(m * d.critic);
                let mut acts = Vec::with_capacity(m);
                let (mut old, mut a_mb, mut t_mb) = (
                    Vec::with_capacity(m),
                    Vec::with_capacity(m),
                    Vec::with_capacity(m),
                );
                for &k in chunk {
                    let (t, i) = (k / b, k % b);
                    let o = &ro.obs[t];
                    rows.extend_from_slice(&o.rows[i * d.rows * d.feat..(i + 1) * d.rows * d.feat]);
                    allow.extend_from_slice(
                        &o.allow[i * d.rows * d.rows..(i + 1) * d.rows * d.rows],
                    );
                    unavail.extend(
                        o.avail[i * d.actions..(i + 1) * d.actions]
                            .iter()
                            .map(|&x| !x),
                    );
                    crit.extend_from_slice(&o.critic[i * d.critic..(i + 1) * d.critic]);
                    acts.push(ro.actions[t][i] as i64);
                    old.push(ro.logp[t][i]);
                    a_mb.push(adv[k]);
                    t_mb.push(targets[k]);
                }
                let dev = &self.device;
                let (o, al) = obs_tensors(rows, allow, m, &d, dev);
                let unavail =
                    Tensor::<2, Bool>::from_data(TensorData::new(unavail, [m, d.actions]), dev);
                let acts = Tensor::<2, Int>::from_data(TensorData::new(acts, [m, 1]), dev);
                let old = Tensor::<1>::from_data(TensorData::new(old, [m]), dev);
                let a_t = Tensor::<1>::from_data(TensorData::new(a_mb, [m]), dev);
                let t_t = Tensor::<1>::from_data(TensorData::new(t_mb, [m]), dev);
                let crit = mat_tensor(crit, m, d.critic, dev);
                let model = self.model.take().expect("model present");
                let q = model.policy.forward(o, al);
                let v = model.critic.forward(crit);
                let clip = self.cfg.clip;
                let PpoLoss {
                    total: loss,
                    policy: policy_loss,
                    value: value_loss,
                    entropy,
                    log_ratio,
                } = ppo_loss(
                    PpoBatch {
                        logits: q,
                        unavail,
                        actions: acts,
                        old_logp: old,
                        advantages: a_t,
                        values: v,
                        targets: t_t,
                    },
                    clip,
                    self.cfg.vf_coef,
                    ent_coef,
                );
                let t1 = Instant::now();
                stats.t_train_fwd += (t1 - t0).as_secs_f64();
                let grads = loss.backward();
                let grads = GradientsParams::from_grads(grads, &model);
                self.model = Some(self.optim.step(lr, model, grads));
                stats.t_backward += t1.elapsed().as_secs_f64();
                let lv: f32 = loss.into_scalar();
                let (p, vv, e): (f32, f32, f32) = (
                    policy_loss.into_scalar(),
                    value_loss.into_scalar(),
                    entropy.into_scalar(),
                );
                for (what, value) in [("total", lv), ("policy", p), ("value", vv), ("entropy", e)] {
                    if !value.is_finite() {
                        return Err(TrainError::NonFinite {
                            what,
                            value,
                            update: update_idx,
                        });
                    }
                }
                let (k, c) = ratio_stats(&to_vec(log_ratio.inner()), clip);
                kl += k;
                cf += c;
                pl += p as f64;
                vl += vv as f64;
                ent += e as f64;
                nmb += 1.0;
            }
        }
        self.state.rng = rng.next_u64();
        self.state.updates = update_idx;
        self.state.env_steps += (t_len * self.envs.len()) as u64;
        stats.update = update_idx;
        stats.env_steps = self.state.env_steps;
        stats.agent_steps = self.state.env_steps * d.agents as u64;
        stats.policy_loss = pl / nmb;
        stats.value_loss = vl / nmb;
        stats.entropy = ent / nmb;
        stats.approx_kl = kl / nmb;
        stats.clip_frac = cf / nmb;
        stats.lr = lr;
        stats.ent_coef = ent_coef;
        Ok(stats)
    }

    fn env_steps(&self) -> u64 {
        self.state.env_steps
    }

    fn policy_config(&self) -> &PolicyConfig {
        &self.policy_cfg
    }

    fn policy_tensors(&self) -> Vec<NamedTensor> {
        self.model().policy.to_tensors(&self.policy_cfg)
    }

    fn checkpoint(&self) -> Result<Checkpoint, TrainError> {
        let model = self.model();
        let mut tensors = model.policy.to_tensors(&self.policy_cfg);
        tensors.extend(model.critic.to_tensors());
        Checkpoint::pack(tensors, &self.optim, &self.state)
    }

    fn calibration(&self) -> &[CalibRecord] {
        &self.calib
    }

    fn set_handicap(&mut self, level: f32) -> Result<(), TrainError> {
        Ok(self.envs.set_handicap(level)?)
    }
}
