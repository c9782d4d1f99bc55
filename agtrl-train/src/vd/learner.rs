//! The value-decomposition learner: ε-greedy episodes into the replay buffer, double-Q
//! TD(0) targets through the target mixer, Adam on the agent network and the mixer.

use std::time::Instant;

use burn::grad_clipping::GradientClippingConfig;
use burn::module::{Module, ModuleVisitor, Param};
use burn::optim::decay::WeightDecayConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Bool, Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use super::mixer::{MixExtra, Mixer, MixerConfig, MixerKind, mixer_names};
use super::replay::{Episode, EpisodeBuffer, EpisodeShape};
use super::rnn::{RNN_CONFIG_KEY, RnnAgent, RnnConfig, with_agent_ids};
use super::transf::{ENTITY_CONFIG_KEY, EntityAgent, EntityConfig};
use super::{AgentKind, VdConfig};
use crate::config::Truncation;
use crate::data::{EnvBatch, ObsBatch, obs_tensors, to_vec};
use crate::inference::Actor;
use crate::model::{
    Attention, Masks, NamedTensor, Policy, PolicyConfig, SplitMix, init_tensors, param_names,
};
use crate::training::{
    Checkpoint, Learner, TrainError, UpdateStats, reset_seed, scheduled_lr, train_device,
};

/// First [`burn::module::ParamId`] of the mixer's parameters (the policy's are 1..=K).
pub const MIXER_ID_BASE: u64 = 100_000;

/// Agent network and mixer, optimised together.
#[derive(Module, Debug)]
pub struct VdModel {
    /// The parameter-shared per-agent Q network.
    pub agent: Agent,
    /// The mixer.
    pub mixer: Mixer,
}

/// The per-agent Q network: exactly one field is `Some` ([`AgentKind`]).
#[derive(Module, Debug)]
pub struct Agent {
    /// The AGTRL graph-transformer network.
    pub agtrl: Option<Policy>,
    /// pymarl2's GRU agent.
    pub rnn: Option<RnnAgent>,
    /// The recurrent entity transformer (TransfQMix, UPDeT).
    pub entity: Option<EntityAgent>,
}

impl Agent {
    /// Q values and agent embeddings of whole episodes (every slot, from the start of the
    /// episode, (episode, step, agent) order); `rows`/`allow` as the replay stores them.
    /// `drop` = dropout masks of the AGTRL agent ([`agent_forward`]).
    ///
    /// # Shapes
    /// - output: (Q `[B·T·N, A]`, embedding `[B·T·N, H]`)
    #[allow(clippy::too_many_arguments)]
    fn episodes(
        &self,
        pcfg: &PolicyConfig,
        shape: &EpisodeShape,
        rows: Vec<f32>,
        allow: Vec<bool>,
        (b, t): (usize, usize),
        device: &Device,
        drop: &[Tensor<3>],
    ) -> (Tensor<2>, Tensor<2>) {
        let n = shape.agents;
        let m = b * t * n;
        if let Some(e) = &self.entity {
            return e.unroll(Tensor::<5>::from_data(
                TensorData::new(rows, [b, t, n, shape.rows, shape.feat]),
                device,
            ));
        }
        match (&self.agtrl, &self.rnn) {
            (Some(p), _) => {
                let dims = crate::data::Dims {
                    rows: shape.rows,
                    feat: shape.feat,
                    actions: shape.actions,
                    critic: 0,
                    agents: n,
                };
                let (o, al) = obs_tensors(rows, allow, m, &dims, device);
                agent_forward(p, pcfg, o, al, drop)
            }
            (None, Some(r)) => {
                let obs_dim = shape.rows * shape.feat;
                let x = with_agent_ids(&rows, obs_dim, n);
                let i = obs_dim + n;
                r.unroll(Tensor::<4>::from_data(
                    TensorData::new(x, [b, t, n, i]),
                    device,
                ))
            }
            (None, None) => unreachable!("Vd builds one agent network"),
        }
    }

    fn to_tensors(&self, pcfg: &PolicyConfig) -> Vec<NamedTensor> {
        if let Some(e) = &self.entity {
            return e.to_tensors();
        }
        match (&self.agtrl, &self.rnn) {
            (Some(p), _) => p.to_tensors(pcfg),
            (None, Some(r)) => r.to_tensors(),
            (None, None) => Vec::new(),
        }
    }
}

/// The mask code [`Masks::new`] expects for an attention kind.
pub fn attention_code(a: Attention) -> usize {
    match a {
        Attention::Softmax => 0,
        Attention::Uniform => 1,
        Attention::Mean => 2,
    }
}

/// The agent network's forward pass, also returning each sample's row-0 hidden state (the
/// transformer mixer's agent embedding), with optional dropout masks multiplied in after
/// the embedding and after every block (`drop.len() == layers + 1`, each `[B, R, H]`
/// holding 0 or 1/(1−p); empty = no dropout). With no dropout this computes exactly
/// [`Policy::forward`] (tested).
///
/// # Shapes
/// - obs: `[B, R, D]`, allow: `[B, R, R]`
/// - output: (Q `[B, A]`, row-0 hidden `[B, H]`)
pub fn agent_forward(
    policy: &Policy,
    cfg: &PolicyConfig,
    obs: Tensor<3>,
    allow: Tensor<3, Bool>,
    drop: &[Tensor<3>],
) -> (Tensor<2>, Tensor<2>) {
    let [b, _, _] = obs.dims();
    // A mask multiplies all of `x`'s rows (after the last layer only row 0 is left).
    let apply = |x: Tensor<3>, i: usize| match drop.get(i) {
        Some(m) => {
            let rows = x.dims()[1];
            x * m.clone().narrow(1, 0, rows)
        }
        None => x,
    };
    let mut x = apply(relu(policy.embed.forward(obs)), 0); // [B, R, H]
    if policy.mlp.is_empty() {
        let masks = Masks::new(allow, cfg.heads, attention_code(cfg.attention));
        // Only row 0 reaches the head (and the mixer): the last layer computes it alone,
        // as `Policy::forward` does.
        let last = policy.layers.len().saturating_sub(1);
        for (l, layer) in policy.layers.iter().enumerate() {
            x = if l == last {
                layer.forward_row0(x, &masks, cfg.heads)
            } else {
                layer.forward(x, &masks, cfg.heads)
            };
            x = apply(x, l + 1);
        }
    } else {
        for (l, layer) in policy.mlp.iter().enumerate() {
            x = apply(relu(layer.forward(x)), l + 1);
        }
    }
    let h = x.dims()[2];
    let row0: Tensor<2> = x.narrow(1, 0, 1).reshape([b, h]);
    (policy.head.forward(row0.clone()), row0)
}

/// One episode as a checkpoint stores it: the reset seed and the joint actions taken
/// (`[steps, N]` row-major); replaying them regenerates the episode exactly.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct EpisodeLog {
    /// Environment reset seed.
    pub seed: u64,
    /// Actions taken, step-major.
    pub actions: Vec<u32>,
}

impl EpisodeLog {
    fn of(ep: &Episode) -> Self {
        EpisodeLog {
            seed: ep.seed,
            actions: ep.actions[..ep.len() * ep.shape.agents].to_vec(),
        }
    }
}

/// The replay buffer and the episodes in progress, as a checkpoint stores them.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct ReplayLog {
    /// Buffered episodes in slot order.
    pub episodes: Vec<EpisodeLog>,
    /// The slot the next push writes.
    pub next: usize,
    /// Every copy's episode in progress.
    pub current: Vec<EpisodeLog>,
}

/// The JSON part of a VD checkpoint.
#[derive(Serialize, Deserialize)]
struct Saved {
    #[serde(flatten)]
    state: VdState,
    #[serde(default)]
    replay: ReplayLog,
    #[serde(default)]
    calib: Vec<CalibSample>,
}

/// Records the observation of copy `e` in `o` into `ep` (entity rows, allow masks,
/// available actions and the global state).
fn record_slot(
    ep: &mut Episode,
    o: &ObsBatch,
    d: &crate::data::Dims,
    s_dim: usize,
    e: usize,
) -> Result<(), super::ReplayError> {
    let n = d.agents;
    let st = &o.critic[e * n * d.critic..e * n * d.critic + s_dim];
    ep.record_obs(
        &o.rows[e * n * d.rows * d.feat..(e + 1) * n * d.rows * d.feat],
        &o.allow[e * n * d.rows * d.rows..(e + 1) * n * d.rows * d.rows],
        &o.avail[e * n * d.actions..(e + 1) * n * d.actions],
        st,
    )
}

/// Serializable trainer state (the JSON part of a checkpoint).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct VdState {
    /// Updates done.
    pub updates: u64,
    /// Environment steps done (summed over copies).
    pub env_steps: u64,
    /// Episodes finished (and pushed to the buffer).
    pub episodes_done: u64,
    /// Target network copies made (one every `target_every` episodes).
    pub target_copies: u64,
    /// Gradient steps done.
    pub train_steps: u64,
    /// Acting RNG state (ε-greedy).
    pub act_rng: u64,
    /// Training RNG state (batch sampling, dropout).
    pub train_rng: u64,
    /// Episodes started per environment copy (reset seeds derive from it).
    pub episodes: Vec<u64>,
    /// The recurrent agent's hidden state while acting, `[E·N, H]` (empty for the AGTRL
    /// agent).
    #[serde(default)]
    pub hidden: Vec<f32>,
    /// Running statistics of the sampled team rewards (`standardise_rewards`).
    #[serde(default)]
    pub reward_stats: RewardStats,
}

/// Running mean and variance of a stream of batches, merged with the parallel update of
/// OpenAI baselines' `RunningMeanStd` (EPyMARL's reward standardisation): it starts at
/// mean 0, variance 1 with a pseudo-count of 1e-4.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
pub struct RewardStats {
    /// Values seen (plus the 1e-4 pseudo-count).
    pub count: f64,
    /// Their mean.
    pub mean: f64,
    /// Their (population) variance.
    pub var: f64,
}

impl Default for RewardStats {
    fn default() -> Self {
        RewardStats {
            count: 1e-4,
            mean: 0.0,
            var: 1.0,
        }
    }
}

impl RewardStats {
    /// Merges a batch of values (population mean and variance of the batch).
    pub fn update(&mut self, batch: &[f32]) {
        if batch.is_empty() {
            return;
        }
        let bc = batch.len() as f64;
        let bm = batch.iter().map(|&x| f64::from(x)).sum::<f64>() / bc;
        let bv = batch
            .iter()
            .map(|&x| (f64::from(x) - bm).powi(2))
            .sum::<f64>()
            / bc;
        let delta = bm - self.mean;
        let tot = self.count + bc;
        let m2 = self.var * self.count + bv * bc + delta * delta * self.count * bc / tot;
        self.mean += delta * bc / tot;
        self.var = m2 / tot;
        self.count = tot;
    }

    /// `(x − mean) / sqrt(var)` (with 1e-8 under the root).
    pub fn standardise(&self, x: f32) -> f32 {
        ((f64::from(x) - self.mean) / (self.var + 1e-8).sqrt()) as f32
    }
}

/// One recorded observation for int8 calibration: rows `[R][D]`, allow `[R][R]`.
pub type CalibSample = (Vec<Vec<f32>>, Vec<Vec<bool>>);

/// Value decomposition (QMIX / transformer mixer) over an [`EnvBatch`].
pub struct Vd {
    cfg: VdConfig,
    policy_cfg: PolicyConfig,
    rnn_cfg: RnnConfig,
    entity_cfg: EntityConfig,
    mixer_cfg: MixerConfig,
    seed: u64,
    device: Device,
    shape: EpisodeShape,
    model: Option<VdModel>,
    target: VdModel,
    optim: ModuleOptimizer,
    envs: EnvBatch,
    buffer: EpisodeBuffer,
    current: Vec<Episode>,
    state: VdState,
    calib: Vec<CalibSample>,
    /// The run's environment-step target, for [`VdConfig::lr_decay`] (0 = unknown: constant).
    total_steps: u64,
}

/// The mixer config a run uses.
pub fn mixer_config(
    cfg: &VdConfig,
    policy: &PolicyConfig,
    agents: usize,
    state_dim: usize,
) -> MixerConfig {
    MixerConfig {
        kind: cfg.mixer,
        agents,
        state_dim,
        agent_hidden: match cfg.agent {
            AgentKind::Agtrl => policy.hidden,
            AgentKind::Rnn => cfg.rnn_hidden,
            AgentKind::Entity => cfg.entity_hidden,
        },
        embed: cfg.mixer_embed,
        hypernet_embed: cfg.hypernet_embed,
        heads: cfg.mixer_heads,
        ffn: cfg.mixer_ffn,
        actions: policy.n_actions,
        entity_feat: policy.feat_dim,
        layers: cfg.mixer_layers,
    }
}

fn make_optim(cfg: &VdConfig) -> ModuleOptimizer {
    let mut adam = AdamConfig::new();
    if cfg.weight_decay > 0.0 {
        adam = adam.with_weight_decay(Some(WeightDecayConfig::new(cfg.weight_decay as f32)));
    }
    if cfg.max_grad_norm > 0.0 && !cfg.global_grad_clip {
        adam =
            adam.with_grad_clipping(Some(GradientClippingConfig::Norm(cfg.max_grad_norm as f32)));
    }
    adam.init()
}

/// Scales `grads` so that their global L2 norm over `module`'s parameters is at most
/// `max_norm` (PyTorch's `clip_grad_norm_`, as pymarl2's learners call it); returns the norm
/// before clipping.
pub fn clip_global_norm<M: Module>(module: &M, grads: &mut GradientsParams, max_norm: f64) -> f64 {
    struct SumSq<'a> {
        grads: &'a GradientsParams,
        sum: f64,
    }
    impl ModuleVisitor for SumSq<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.get::<D>(param.id) {
                let s: f32 = g.powi_scalar(2).sum().into_scalar();
                self.sum += s as f64;
            }
        }
    }
    struct Scale<'a> {
        grads: &'a mut GradientsParams,
        by: f32,
    }
    impl ModuleVisitor for Scale<'_> {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            if let Some(g) = self.grads.remove::<D>(param.id) {
                self.grads.register(param.id, g * self.by);
            }
        }
    }
    let mut acc = SumSq { grads, sum: 0.0 };
    module.visit(&mut acc);
    let norm = acc.sum.sqrt();
    if norm > max_norm {
        let by = (max_norm / (norm + 1e-6)) as f32;
        module.visit(&mut Scale { grads, by });
    }
    norm
}

fn build(
    kind: AgentKind,
    (policy_cfg, rnn_cfg, entity_cfg): (&PolicyConfig, &RnnConfig, &EntityConfig),
    mixer_cfg: &MixerConfig,
    tensors: &[NamedTensor],
    device: &Device,
) -> Result<VdModel, TrainError> {
    let policy_only: Vec<NamedTensor> = tensors
        .iter()
        .filter(|t| !t.name.starts_with("mixer."))
        .cloned()
        .collect();
    let agent = match kind {
        AgentKind::Agtrl => Agent {
            agtrl: Some(Policy::from_tensors(policy_cfg, &policy_only, device)?),
            rnn: None,
            entity: None,
        },
        AgentKind::Rnn => Agent {
            agtrl: None,
            rnn: Some(RnnAgent::from_tensors(rnn_cfg, &policy_only, 1, device)?),
            entity: None,
        },
        AgentKind::Entity => Agent {
            agtrl: None,
            rnn: None,
            entity: Some(EntityAgent::from_tensors(
                entity_cfg,
                &policy_only,
                1,
                device,
            )?),
        },
    };
    Ok(VdModel {
        agent,
        mixer: Mixer::from_tensors(mixer_cfg, tensors, MIXER_ID_BASE, device)?,
    })
}

/// The recurrent agent's sizes for these environments.
pub fn rnn_config(cfg: &VdConfig, envs: &EnvBatch) -> RnnConfig {
    let d = envs.dims;
    RnnConfig {
        obs_dim: d.rows * d.feat,
        agents: d.agents,
        hidden: cfg.rnn_hidden,
        n_actions: d.actions,
    }
}

/// The entity agent's sizes for these environments.
pub fn entity_config(cfg: &VdConfig, envs: &EnvBatch) -> EntityConfig {
    let d = envs.dims;
    EntityConfig {
        feat: d.feat,
        hidden: cfg.entity_hidden,
        heads: cfg.entity_heads,
        layers: cfg.entity_layers,
        ffn: cfg.entity_ffn,
        n_actions: d.actions,
        q_from: cfg.entity_q,
    }
}

/// Hidden state size of a recurrent agent (0 for the stateless AGTRL agent).
fn recurrent_hidden(cfg: &VdConfig) -> usize {
    match cfg.agent {
        AgentKind::Agtrl => 0,
        AgentKind::Rnn => cfg.rnn_hidden,
        AgentKind::Entity => cfg.entity_hidden,
    }
}

/// One-hot rows of `idx` over `a` classes, `[idx.len(), a]` row-major (flattened).
fn one_hot(idx: impl Iterator<Item = usize>, a: usize) -> Vec<f32> {
    let mut out = Vec::new();
    for k in idx {
        let start = out.len();
        out.resize(start + a, 0.0);
        out[start + k.min(a.saturating_sub(1))] = 1.0;
    }
    out
}

/// Max over the available actions (none available → the max over all).
fn max_available(q: &[f32], avail: &[bool]) -> f32 {
    q[greedy(q, avail)]
}

const TARGET: &str = "target.";

impl Vd {
    /// A new learner with fresh weights from `seed`.
    pub fn new(
        cfg: VdConfig,
        policy_cfg: PolicyConfig,
        mut envs: EnvBatch,
        seed: u64,
    ) -> Result<Self, TrainError> {
        let (_, mixer_cfg) = Self::shapes(&cfg, &policy_cfg, &envs)?;
        let rnn_cfg = rnn_config(&cfg, &envs);
        let entity_cfg = entity_config(&cfg, &envs);
        let device = train_device();
        let mut rng = SplitMix::new(seed);
        let agent_names = match cfg.agent {
            AgentKind::Agtrl => param_names(&policy_cfg),
            AgentKind::Rnn => rnn_cfg.names(),
            AgentKind::Entity => entity_cfg.names(),
        };
        let mut tensors = init_tensors(&agent_names, &mut rng, cfg.head_gain);
        tensors.extend(init_tensors(&mixer_names(&mixer_cfg), &mut rng, 1.0));
        let model = build(
            cfg.agent,
            (&policy_cfg, &rnn_cfg, &entity_cfg),
            &mixer_cfg,
            &tensors,
            &device,
        )?;
        let target = model.valid();
        for i in 0..envs.len() {
            envs.reset(i, reset_seed(seed, i, 0));
        }
        let state = VdState {
            updates: 0,
            env_steps: 0,
            episodes_done: 0,
            target_copies: 0,
            train_steps: 0,
            act_rng: SplitMix::new(seed ^ 0x5851_F42D_4C95_7F2D).next_u64(),
            train_rng: SplitMix::new(seed ^ 0x1405_7B7E_F767_814F).next_u64(),
            episodes: vec![1; envs.len()],
            hidden: vec![0.0; envs.batch() * recurrent_hidden(&cfg)],
            reward_stats: RewardStats::default(),
        };
        let optim = make_optim(&cfg);
        let mut vd = Self::assemble(cfg, policy_cfg, envs, seed, (model, target, optim), state)?;
        for (i, ep) in vd.current.iter_mut().enumerate() {
            ep.seed = reset_seed(seed, i, 0);
        }
        Ok(vd)
    }

    /// The learner around its networks and state; every environment copy starts an empty
    /// current episode (the caller resets or replays them).
    fn assemble(
        cfg: VdConfig,
        policy_cfg: PolicyConfig,
        envs: EnvBatch,
        seed: u64,
        (model, target, optim): (VdModel, VdModel, ModuleOptimizer),
        state: VdState,
    ) -> Result<Self, TrainError> {
        let (shape, mixer_cfg) = Self::shapes(&cfg, &policy_cfg, &envs)?;
        let rnn_cfg = rnn_config(&cfg, &envs);
        let entity_cfg = entity_config(&cfg, &envs);
        let hd = recurrent_hidden(&cfg);
        if hd > 0 && state.hidden.len() != envs.batch() * hd {
            return Err(TrainError::Checkpoint(format!(
                "the recurrent agent's hidden state has {} values, expected {}",
                state.hidden.len(),
                envs.batch() * hd
            )));
        }
        Ok(Vd {
            rnn_cfg,
            entity_cfg,
            optim,
            buffer: EpisodeBuffer::new(shape, cfg.buffer_episodes),
            current: vec![Episode::new(shape); envs.len()],
            cfg,
            policy_cfg,
            mixer_cfg,
            seed,
            device: train_device(),
            shape,
            model: Some(model),
            target,
            envs,
            state,
            calib: Vec::new(),
            total_steps: 0,
        })
    }

    /// Restores a learner from a checkpoint: weights, target network, optimiser, counters,
    /// RNG streams, the calibration sample, the replay buffer and every copy's episode in
    /// progress, so a resumed run continues exactly as an uninterrupted one (tested). The
    /// checkpoint stores each episode as its reset seed and actions (a few hundred bytes)
    /// and the episodes are regenerated here by replaying them — environments are
    /// deterministic. A checkpoint without that record (older runs) resumes with an empty
    /// buffer that refills before training continues.
    pub fn resume(
        cfg: VdConfig,
        policy_cfg: PolicyConfig,
        envs: EnvBatch,
        seed: u64,
        ckpt: &Checkpoint,
    ) -> Result<Self, TrainError> {
        let (_, mixer_cfg) = Self::shapes(&cfg, &policy_cfg, &envs)?;
        let device = train_device();
        let saved: Saved = ckpt.trainer_state()?;
        let state = saved.state;
        if state.episodes.len() != envs.len() {
            return Err(TrainError::Checkpoint(format!(
                "checkpoint has {} environment copies, config has {}",
                state.episodes.len(),
                envs.len()
            )));
        }
        let (target_t, online_t): (Vec<NamedTensor>, Vec<NamedTensor>) = ckpt
            .tensors
            .iter()
            .cloned()
            .partition(|t| t.name.starts_with(TARGET));
        let target_t: Vec<NamedTensor> = target_t
            .into_iter()
            .map(|mut t| {
                t.name = t.name[TARGET.len()..].to_string();
                t
            })
            .collect();
        let rnn_cfg = rnn_config(&cfg, &envs);
        let entity_cfg = entity_config(&cfg, &envs);
        let sizes = (&policy_cfg, &rnn_cfg, &entity_cfg);
        let model = build(cfg.agent, sizes, &mixer_cfg, &online_t, &device)?;
        let target = build(
            cfg.agent,
            sizes,
            &mixer_cfg,
            &target_t,
            &device.clone().inner(),
        )?;
        let optim = ckpt.restore_optimizer(make_optim(&cfg))?;
        let mut vd = Self::assemble(cfg, policy_cfg, envs, seed, (model, target, optim), state)?;
        let n = vd.shape.agents;
        let bad = |what: &str| TrainError::Checkpoint(format!("replay record: {what}"));
        // The buffer, regenerated in copy 0 (which is then set up again below).
        let mut eps = Vec::with_capacity(saved.replay.episodes.len());
        for log in &saved.replay.episodes {
            let ep = vd.replay_episode(0, log)?;
            if !ep.is_complete() {
                return Err(bad(
                    "a buffered episode does not end where it was recorded to",
                ));
            }
            eps.push(ep);
        }
        if !eps.is_empty() {
            let pushed = vd.state.episodes_done;
            vd.buffer.restore(eps, saved.replay.next, pushed)?;
        }
        // Every copy's episode in progress: replay its actions so far.
        for e in 0..vd.envs.len() {
            let k = vd.state.episodes[e].saturating_sub(1);
            let log = match saved.replay.current.get(e) {
                Some(log) => log.clone(),
                None => EpisodeLog {
                    seed: reset_seed(seed, e, k),
                    actions: Vec::new(),
                },
            };
            if log.actions.len() % n.max(1) != 0 {
                return Err(bad("an episode's actions do not split into joint actions"));
            }
            let ep = vd.replay_episode(e, &log)?;
            if vd.envs.is_done(e) {
                return Err(bad("an episode in progress had already ended"));
            }
            vd.current[e] = ep;
        }
        vd.calib = saved.calib;
        Ok(vd)
    }

    /// Resets copy `copy` with `log.seed` and steps it with `log.actions`, recording the
    /// episode exactly as [`Self::collect`] does (with the observation after the last
    /// step if the episode ended). Returns the episode.
    fn replay_episode(&mut self, copy: usize, log: &EpisodeLog) -> Result<Episode, TrainError> {
        let n = self.shape.agents;
        self.envs.reset(copy, log.seed);
        let mut ep = Episode::new(self.shape);
        ep.seed = log.seed;
        let mut obs = ObsBatch::default();
        let mut rewards = vec![0.0f32; n];
        let mut actions = vec![0usize; n];
        for joint in log.actions.chunks(n.max(1)) {
            self.envs.observe(&mut obs)?;
            record_slot(&mut ep, &obs, &self.envs.dims, self.shape.state, copy)?;
            for (a, &x) in actions.iter_mut().zip(joint) {
                *a = x as usize;
            }
            let (team, terminated, _) = self.step_copy(copy, &actions, &mut rewards)?;
            ep.record_step(&actions, team, terminated)?;
        }
        if self.envs.is_done(copy) {
            self.envs.observe(&mut obs)?;
            record_slot(&mut ep, &obs, &self.envs.dims, self.shape.state, copy)?;
        }
        Ok(ep)
    }

    /// Steps copy `copy` alone: returns (team reward = mean of the agents' rewards,
    /// terminated — the task ended, or the time limit with [`Truncation::Terminal`]: no
    /// bootstrap — and the episode's metrics if it ended).
    fn step_copy(
        &mut self,
        copy: usize,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<(f32, bool, Option<agtrl_env::EpisodeMetrics>), TrainError> {
        let n = self.shape.agents;
        let env = self
            .envs
            .env_mut(copy)
            .ok_or_else(|| TrainError::Config(format!("no environment copy {copy}")))?;
        let status = env.step_into(actions, rewards)?;
        let team = rewards.iter().sum::<f32>() / n.max(1) as f32;
        let metrics = status.done().then(|| env.episode_metrics());
        let cut =
            status.terminated || (status.done() && self.cfg.truncation == Truncation::Terminal);
        Ok((team, cut, metrics))
    }

    fn shapes(
        cfg: &VdConfig,
        policy_cfg: &PolicyConfig,
        envs: &EnvBatch,
    ) -> Result<(EpisodeShape, MixerConfig), TrainError> {
        cfg.validate().map_err(TrainError::Config)?;
        let d = envs.dims;
        let state_dim = d.critic - d.agents - 1;
        let limit = envs.env(0).map(|e| e.spec().episode_limit).unwrap_or(0);
        if limit == 0 {
            return Err(TrainError::Config(
                "the environment has no episode limit; value decomposition stores whole episodes"
                    .into(),
            ));
        }
        let shape = EpisodeShape {
            agents: d.agents,
            rows: d.rows,
            feat: d.feat,
            actions: d.actions,
            state: state_dim,
            limit,
        };
        let bytes = shape.bytes() as f64 * cfg.buffer_episodes as f64;
        if bytes > cfg.max_buffer_bytes as f64 {
            return Err(TrainError::Config(format!(
                "a replay buffer of {} episodes of this environment needs {:.1} GiB (> the {:.1} GiB limit); lower buffer_episodes",
                cfg.buffer_episodes,
                bytes / (1u64 << 30) as f64,
                cfg.max_buffer_bytes as f64 / (1u64 << 30) as f64
            )));
        }
        let mixer_cfg = mixer_config(cfg, policy_cfg, d.agents, state_dim);
        mixer_cfg.validate().map_err(TrainError::Config)?;
        Ok((shape, mixer_cfg))
    }

    fn model(&self) -> &VdModel {
        self.model
            .as_ref()
            .expect("model is always present between updates")
    }

    /// The current AGTRL agent network (no autodiff), for evaluation; `None` for the
    /// recurrent agent (see [`Self::actor`]).
    pub fn policy(&self) -> Option<Policy> {
        self.model().valid().agent.agtrl
    }

    /// The current agent network as a greedy evaluation actor.
    pub fn actor(&self) -> Actor {
        let a = self.model().valid().agent;
        if let Some(e) = a.entity {
            return Actor::entity(e);
        }
        match (a.agtrl, a.rnn) {
            (Some(p), _) => Actor::Policy(Box::new(p)),
            (None, Some(r)) => Actor::rnn(r, self.rnn_cfg.clone()),
            (None, None) => unreachable!("Vd builds one agent network"),
        }
    }

    /// The run's environment-step target, which [`VdConfig::lr_decay`] decays the learning
    /// rate over (the driver sets it; without it the rate stays constant).
    pub fn set_total_steps(&mut self, steps: u64) {
        self.total_steps = steps;
    }

    /// The learning rate at the current environment step.
    pub fn lr(&self) -> f64 {
        scheduled_lr(
            self.cfg.lr,
            self.cfg.lr_decay,
            self.state.env_steps,
            self.total_steps,
        )
    }

    /// Width of the agent embedding the mixer sees.
    fn agent_hidden(&self) -> usize {
        match self.cfg.agent {
            AgentKind::Agtrl => self.policy_cfg.hidden,
            AgentKind::Rnn => self.cfg.rnn_hidden,
            AgentKind::Entity => self.cfg.entity_hidden,
        }
    }

    /// The trainer state.
    pub fn state(&self) -> &VdState {
        &self.state
    }

    /// The mixer's sizes.
    pub fn mixer_config(&self) -> &MixerConfig {
        &self.mixer_cfg
    }

    /// The shapes of this learner's episodes.
    pub fn episode_shape(&self) -> EpisodeShape {
        self.shape
    }

    /// `Q_tot` of the online networks (no dropout) for the joint actions recorded in `ep`,
    /// one value per real step: what the learner believes those actions are worth.
    pub fn q_tot(&self, ep: &Episode) -> Result<Vec<f32>, TrainError> {
        if ep.shape != self.shape {
            return Err(super::ReplayError::Shape.into());
        }
        let sh = self.shape;
        let (n, a, s, l) = (sh.agents, sh.actions, sh.state, sh.limit);
        let tt = l + 1;
        let model = self.model().valid();
        let inner = self.device.clone().inner();
        let (q, h) = model.agent.episodes(
            &self.policy_cfg,
            &sh,
            ep.rows.clone(),
            ep.allow.clone(),
            (1, tt),
            &inner,
            &[],
        );
        let q = to_vec(q);
        let chosen: Vec<f32> = (0..l * n)
            .map(|k| q[k * a + ep.actions[k] as usize])
            .collect();
        let hd = self.agent_hidden();
        let h_now: Tensor<3> = h.reshape([tt, n, hd]).narrow(0, 0, l);
        let st =
            Tensor::<2>::from_data(TensorData::new(ep.state[..l * s].to_vec(), [l, s]), &inner);
        let (r, dd) = (sh.rows, sh.feat);
        let extra = match self.mixer_cfg.kind {
            MixerKind::Qplex => {
                let q_max: Vec<f32> = (0..l * n)
                    .map(|k| max_available(&q[k * a..(k + 1) * a], &ep.avail[k * a..(k + 1) * a]))
                    .collect();
                let taken = one_hot(ep.actions[..l * n].iter().map(|&x| x as usize), a);
                MixExtra {
                    q_max: Some(Tensor::<2>::from_data(
                        TensorData::new(q_max, [l, n]),
                        &inner,
                    )),
                    actions: Some(Tensor::<2>::from_data(
                        TensorData::new(taken, [l, n * a]),
                        &inner,
                    )),
                    entities: None,
                    steps: l,
                }
            }
            MixerKind::Transfqmix => MixExtra {
                entities: Some(
                    Tensor::<3>::from_data(
                        TensorData::new(ep.rows.clone(), [tt, n * r, dd]),
                        &inner,
                    )
                    .narrow(0, 0, l),
                ),
                steps: l,
                ..MixExtra::default()
            },
            _ => MixExtra::default(),
        };
        let q_tot = to_vec(model.mixer.forward_ext(
            Tensor::<2>::from_data(TensorData::new(chosen, [l, n]), &inner),
            st,
            h_now,
            &extra,
        ));
        Ok(q_tot[..ep.len()].to_vec())
    }

    /// Episodes in the replay buffer.
    pub fn buffer_len(&self) -> usize {
        self.buffer.len()
    }

    /// ε after `env_steps` steps: linear from `eps_start` to `eps_end` over
    /// `eps_anneal_steps`, then constant.
    pub fn epsilon(cfg: &VdConfig, env_steps: u64) -> f64 {
        let frac = if cfg.eps_anneal_steps == 0 {
            1.0
        } else {
            (env_steps as f64 / cfg.eps_anneal_steps as f64).min(1.0)
        };
        cfg.eps_start + (cfg.eps_end - cfg.eps_start) * frac
    }

    /// Steps every environment ε-greedily until `episodes_per_update` episodes have
    /// finished; returns them (complete, padded).
    fn collect(&mut self, stats: &mut UpdateStats) -> Result<Vec<Episode>, TrainError> {
        let d = self.envs.dims;
        let n = d.agents;
        let b = self.envs.batch();
        let n_envs = self.envs.len();
        let s_dim = self.shape.state;
        let mut actor = self.actor();
        actor.set_hidden(std::mem::take(&mut self.state.hidden));
        let inner = self.device.clone().inner();
        let mut rng = SplitMix::new(self.state.act_rng);
        let mut obs = ObsBatch::default();
        let mut fin = ObsBatch::default();
        let mut rewards = vec![0.0f32; n];
        let mut done_eps = Vec::new();
        let (mut ret_sum, mut succ_sum, mut n_succ) = (0.0, 0.0, 0usize);
        let want = self.cfg.episodes_per_update.max(1);
        while done_eps.len() < want {
            let t0 = Instant::now();
            self.envs.observe(&mut obs)?;
            for e in 0..n_envs {
                record_slot(&mut self.current[e], &obs, &d, s_dim, e)?;
            }
            stats.t_env += t0.elapsed().as_secs_f64();
            let t1 = Instant::now();
            let q = actor.q_values(&obs, &d, &inner);
            stats.t_rollout_fwd += t1.elapsed().as_secs_f64();
            let eps = Self::epsilon(&self.cfg, self.state.env_steps);
            let mut actions = Vec::with_capacity(b);
            for i in 0..b {
                let av = &obs.avail[i * d.actions..(i + 1) * d.actions];
                let explore = rng.next_f64() < eps;
                let pick = rng.next_u64();
                actions.push(if explore {
                    random_available(av, pick)
                } else {
                    greedy(&q[i * d.actions..(i + 1) * d.actions], av)
                });
            }
            let t2 = Instant::now();
            let mut any_done = false;
            for e in 0..n_envs {
                let joint = &actions[e * n..(e + 1) * n];
                let (team, terminated, metrics) = self.step_copy(e, joint, &mut rewards)?;
                self.current[e].record_step(joint, team, terminated)?;
                if let Some(m) = metrics {
                    any_done = true;
                    ret_sum += m.mean_agent_return();
                    if let Some(s) = m.success() {
                        succ_sum += s;
                        n_succ += 1;
                    }
                }
            }
            self.state.env_steps += n_envs as u64;
            if any_done {
                self.envs.observe(&mut fin)?;
                for e in 0..n_envs {
                    if !self.envs.is_done(e) {
                        continue;
                    }
                    record_slot(&mut self.current[e], &fin, &d, s_dim, e)?;
                    let k = self.state.episodes[e];
                    let seed = reset_seed(self.seed, e, k);
                    let mut next = Episode::new(self.shape);
                    next.seed = seed;
                    done_eps.push(std::mem::replace(&mut self.current[e], next));
                    self.envs.reset(e, seed);
                    actor.reset_copy(e, n);
                    self.state.episodes[e] = k + 1;
                }
            }
            stats.t_env += t2.elapsed().as_secs_f64();
            if self.calib.len() < 256 && self.policy_cfg.graph && self.cfg.agent == AgentKind::Agtrl
            {
                self.calib.push(sample_row(&obs, &d, self.calib.len() % b));
            }
        }
        self.state.act_rng = rng.next_u64();
        self.state.hidden = actor.take_hidden();
        stats.episodes = done_eps.len();
        stats.mean_return = ret_sum / done_eps.len().max(1) as f64;
        stats.success = if n_succ > 0 {
            succ_sum / n_succ as f64
        } else {
            f64::NAN
        };
        Ok(done_eps)
    }

    /// One gradient step on `batch_episodes` sampled episodes; returns (TD loss, mean Q_tot).
    fn train_step(
        &mut self,
        rng: &mut SplitMix,
        stats: &mut UpdateStats,
    ) -> Result<(f32, f32), TrainError> {
        let t0 = Instant::now();
        let sh = self.shape;
        let (n, r, dd, a, s, l) = (sh.agents, sh.rows, sh.feat, sh.actions, sh.state, sh.limit);
        let tt = l + 1;
        let bsz = self.cfg.batch_episodes;
        let eps = self.buffer.sample(bsz, rng)?;
        if self.cfg.standardise_rewards {
            let real: Vec<f32> = eps
                .iter()
                .flat_map(|e| {
                    e.reward
                        .iter()
                        .zip(&e.filled)
                        .filter(|(_, f)| **f)
                        .map(|(r, _)| *r)
                })
                .collect();
            self.state.reward_stats.update(&real);
        }
        let mb = bsz * tt * n;
        let kind = self.mixer_cfg.kind;
        let (qplex, transf) = (kind == MixerKind::Qplex, kind == MixerKind::Transfqmix);
        let mut rows = Vec::with_capacity(mb * r * dd);
        let mut allow = Vec::with_capacity(mb * r * r);
        for e in &eps {
            rows.extend_from_slice(&e.rows);
            allow.extend_from_slice(&e.allow);
        }
        let (mut st_now, mut st_next) = (
            Vec::with_capacity(bsz * l * s),
            Vec::with_capacity(bsz * l * s),
        );
        let mut acts = Vec::with_capacity(bsz * l * n);
        for e in &eps {
            st_now.extend_from_slice(&e.state[..l * s]);
            st_next.extend_from_slice(&e.state[s..]);
            acts.extend(e.actions.iter().map(|&x| x as i64));
        }
        let dev = self.device.clone();
        let inner = dev.clone().inner();
        let h = self.agent_hidden();
        // TransfQMix's mixer tokens: every agent's entity rows at slots 0..L (online) and
        // 1..=L (target).
        let entities = |device: &Device, from: usize| -> Tensor<3> {
            Tensor::<4>::from_data(TensorData::new(rows.clone(), [bsz, tt, n * r, dd]), device)
                .narrow(1, from, l)
                .reshape([bsz * l, n * r, dd])
        };
        let (ent_now, ent_next) = if transf {
            (Some(entities(&dev, 0)), Some(entities(&inner, 1)))
        } else {
            (None, None)
        };
        // Dropout masks of the AGTRL agent (host RNG, so the run stays deterministic).
        let p = self.cfg.dropout;
        let drop: Vec<Tensor<3>> = if p > 0.0 && self.cfg.agent == AgentKind::Agtrl {
            let keep = 1.0 / (1.0 - p);
            (0..self.policy_cfg.layers + 1)
                .map(|_| {
                    let v: Vec<f32> = (0..mb * r * h)
                        .map(|_| if rng.next_f64() < p { 0.0 } else { keep as f32 })
                        .collect();
                    Tensor::<3>::from_data(TensorData::new(v, [mb, r, h]), &dev)
                })
                .collect()
        } else {
            Vec::new()
        };
        // Target network: Q and row-0 embeddings at every slot.
        let (qt, ht) = self.target.agent.episodes(
            &self.policy_cfg,
            &sh,
            rows.clone(),
            allow.clone(),
            (bsz, tt),
            &inner,
            &[],
        );
        let qt = to_vec(qt);
        // Online network (autodiff, dropout).
        let model = self.model.take().expect("model present");
        let (q_all, h_all) =
            model
                .agent
                .episodes(&self.policy_cfg, &sh, rows, allow, (bsz, tt), &dev, &drop);
        let q_host = to_vec(q_all.clone().inner());
        // Double Q: the online network picks a* at t+1, the target network values it.
        // QPLEX also reads the target's greedy maxima and a* (one-hot) at t+1, and the
        // online maxima at t.
        let mut q_next = vec![0.0f32; bsz * l * n];
        let (mut best_next, mut qt_max_next, mut q_max_now) = (Vec::new(), Vec::new(), Vec::new());
        for (bi, e) in eps.iter().enumerate() {
            for t in 0..l {
                for ag in 0..n {
                    let slot = (bi * tt + t + 1) * n + ag;
                    let av = &e.avail[((t + 1) * n + ag) * a..((t + 1) * n + ag + 1) * a];
                    let best = greedy(&q_host[slot * a..(slot + 1) * a], av);
                    q_next[(bi * l + t) * n + ag] = qt[slot * a + best];
                    if qplex {
                        best_next.push(best);
                        qt_max_next.push(max_available(&qt[slot * a..(slot + 1) * a], av));
                        let now = slot - n;
                        let av_now = &e.avail[(t * n + ag) * a..(t * n + ag + 1) * a];
                        q_max_now.push(max_available(&q_host[now * a..(now + 1) * a], av_now));
                    }
                }
            }
        }
        let qplex_extra = |device: &Device, q_max: Vec<f32>, onehot: Vec<f32>| MixExtra {
            q_max: Some(Tensor::<2>::from_data(
                TensorData::new(q_max, [bsz * l, n]),
                device,
            )),
            actions: Some(Tensor::<2>::from_data(
                TensorData::new(onehot, [bsz * l, n * a]),
                device,
            )),
            entities: None,
            steps: l,
        };
        let extra_next = if qplex {
            qplex_extra(&inner, qt_max_next, one_hot(best_next.into_iter(), a))
        } else {
            MixExtra {
                entities: ent_next,
                steps: l,
                ..MixExtra::default()
            }
        };
        let ht_next: Tensor<3> =
            ht.reshape([bsz, tt, n, h])
                .narrow(1, 1, l)
                .reshape([bsz * l, n, h]);
        let qtot_next = to_vec(self.target.mixer.forward_ext(
            Tensor::<2>::from_data(TensorData::new(q_next, [bsz * l, n]), &inner),
            Tensor::<2>::from_data(TensorData::new(st_next, [bsz * l, s]), &inner),
            ht_next,
            &extra_next,
        ));
        let (gamma, lambda) = (self.cfg.gamma as f32, self.cfg.td_lambda as f32);
        let mut y = Vec::with_capacity(bsz * l);
        let mut mask = Vec::with_capacity(bsz * l);
        for (bi, e) in eps.iter().enumerate() {
            let v_next = &qtot_next[bi * l..(bi + 1) * l];
            let standardised: Vec<f32>;
            let reward = if self.cfg.standardise_rewards {
                let st = self.state.reward_stats;
                standardised = e.reward.iter().map(|&x| st.standardise(x)).collect();
                &standardised
            } else {
                &e.reward
            };
            y.extend(lambda_returns(
                reward,
                &e.terminated,
                &e.filled,
                v_next,
                gamma,
                lambda,
            ));
            mask.extend(e.filled.iter().map(|&f| if f { 1.0f32 } else { 0.0 }));
        }
        let n_filled: f32 = mask.iter().sum::<f32>().max(1.0);
        // Online chosen Q and Q_tot.
        let extra_now = if qplex {
            let taken = one_hot(acts.iter().map(|&x| x as usize), a);
            qplex_extra(&dev, q_max_now, taken)
        } else {
            MixExtra {
                entities: ent_now,
                steps: l,
                ..MixExtra::default()
            }
        };
        let acts = Tensor::<2, Int>::from_data(TensorData::new(acts, [bsz * l * n, 1]), &dev);
        let q_chosen: Tensor<2> = q_all
            .reshape([bsz, tt, n, a])
            .narrow(1, 0, l)
            .reshape([bsz * l * n, a])
            .gather(1, acts)
            .reshape([bsz * l, n]);
        let h_now: Tensor<3> = h_all
            .reshape([bsz, tt, n, h])
            .narrow(1, 0, l)
            .reshape([bsz * l, n, h])
            .detach();
        let st_now = Tensor::<2>::from_data(TensorData::new(st_now, [bsz * l, s]), &dev);
        let qtot = model.mixer.forward_ext(q_chosen, st_now, h_now, &extra_now);
        let y = Tensor::<1>::from_data(TensorData::new(y, [bsz * l]), &dev);
        let mask_t = Tensor::<1>::from_data(TensorData::new(mask, [bsz * l]), &dev);
        let qtot_mean = (qtot.clone() * mask_t.clone()).sum() / n_filled;
        let loss = ((qtot - y).powi_scalar(2) * mask_t).sum() / n_filled;
        let t1 = Instant::now();
        stats.t_train_fwd += (t1 - t0).as_secs_f64();
        let mut grads = GradientsParams::from_grads(loss.backward(), &model);
        if self.cfg.global_grad_clip && self.cfg.max_grad_norm > 0.0 {
            clip_global_norm(&model, &mut grads, self.cfg.max_grad_norm);
        }
        self.model = Some(self.optim.step(self.lr(), model, grads));
        stats.t_backward += t1.elapsed().as_secs_f64();
        let lv: f32 = loss.into_scalar();
        let qm: f32 = qtot_mean.into_scalar();
        if !lv.is_finite() {
            return Err(TrainError::NonFinite {
                what: "TD",
                value: lv,
                update: self.state.updates + 1,
            });
        }
        self.state.train_steps += 1;
        Ok((lv, qm))
    }
}

/// TD(λ) targets of one episode (Watkins-free, as pymarl2's `build_td_lambda_targets`):
/// `G_t = r_t + γ (1 − terminated_t) [(1 − λ) V_{t+1} + λ G_{t+1}]`, where `V_{t+1}` =
/// `v_next[t]` is the target network's `Q̄_tot(s_{t+1}, ā_{t+1})`; at the last real step
/// `G_t = r_t + γ (1 − terminated_t) V_{t+1}` (a truncated episode bootstraps from the
/// observation after its last step, a terminated one doesn't). `λ = 0` is one-step TD(0).
/// Padding steps (`filled[t] == false`) get 0 (the loss masks them out). All slices have
/// the episode limit's length.
pub fn lambda_returns(
    reward: &[f32],
    terminated: &[bool],
    filled: &[bool],
    v_next: &[f32],
    gamma: f32,
    lambda: f32,
) -> Vec<f32> {
    let l = reward.len();
    let mut out = vec![0.0f32; l];
    let mut later: Option<f32> = None; // G_{t+1} if step t+1 is real
    for t in (0..l).rev() {
        if !filled.get(t).copied().unwrap_or(false) {
            later = None;
            continue;
        }
        let v = v_next.get(t).copied().unwrap_or(0.0);
        let boot = if terminated.get(t).copied().unwrap_or(false) {
            0.0
        } else {
            match later {
                Some(g) => (1.0 - lambda) * v + lambda * g,
                None => v,
            }
        };
        let g = reward[t] + gamma * boot;
        out[t] = g;
        later = Some(g);
    }
    out
}

/// argmax over the available actions (ties → the lowest index; none available → 0).
pub fn greedy(q: &[f32], avail: &[bool]) -> usize {
    let mut best: Option<usize> = None;
    for k in 0..q.len() {
        if avail.get(k).copied().unwrap_or(true) && best.is_none_or(|j| q[k] > q[j]) {
            best = Some(k);
        }
    }
    best.unwrap_or(0)
}

/// A uniformly random available action from 64 random bits (none available → 0).
pub fn random_available(avail: &[bool], bits: u64) -> usize {
    let count = avail.iter().filter(|&&x| x).count();
    if count == 0 {
        return 0;
    }
    let k = (bits % count as u64) as usize;
    avail
        .iter()
        .enumerate()
        .filter(|(_, x)| **x)
        .nth(k)
        .map(|(i, _)| i)
        .unwrap_or(0)
}

fn sample_row(obs: &ObsBatch, d: &crate::data::Dims, i: usize) -> CalibSample {
    let rows = (0..d.rows)
        .map(|r| obs.rows[(i * d.rows + r) * d.feat..(i * d.rows + r + 1) * d.feat].to_vec())
        .collect();
    let allow = (0..d.rows)
        .map(|r| obs.allow[(i * d.rows + r) * d.rows..(i * d.rows + r + 1) * d.rows].to_vec())
        .collect();
    (rows, allow)
}

impl Learner for Vd {
    fn update(&mut self) -> Result<UpdateStats, TrainError> {
        let mut stats = UpdateStats::default();
        let eps = self.collect(&mut stats)?;
        for e in eps {
            self.buffer.push(e)?;
            self.state.episodes_done += 1;
        }
        let copies = self.state.episodes_done / self.cfg.target_every_episodes.max(1);
        if copies > self.state.target_copies {
            self.target = self.model().valid();
            self.state.target_copies = copies;
        }
        let (mut loss, mut qm, mut k) = (0.0f64, 0.0f64, 0usize);
        if self.buffer.len() >= self.cfg.batch_episodes {
            let mut rng = SplitMix::new(self.state.train_rng);
            for _ in 0..self.cfg.train_steps_per_update {
                let (l, q) = self.train_step(&mut rng, &mut stats)?;
                loss += l as f64;
                qm += q as f64;
                k += 1;
            }
            self.state.train_rng = rng.next_u64();
        }
        self.state.updates += 1;
        stats.update = self.state.updates;
        stats.env_steps = self.state.env_steps;
        stats.agent_steps = self.state.env_steps * self.envs.dims.agents as u64;
        let kf = k.max(1) as f64;
        stats.policy_loss = if k > 0 { loss / kf } else { f64::NAN };
        stats.value_loss = if k > 0 { qm / kf } else { f64::NAN };
        stats.entropy = Self::epsilon(&self.cfg, self.state.env_steps);
        stats.lr = self.lr();
        Ok(stats)
    }

    fn env_steps(&self) -> u64 {
        self.state.env_steps
    }

    fn policy_config(&self) -> &PolicyConfig {
        &self.policy_cfg
    }

    fn policy_tensors(&self) -> Vec<NamedTensor> {
        self.model().agent.to_tensors(&self.policy_cfg)
    }

    fn model_metadata(&self) -> Option<(String, String)> {
        match self.cfg.agent {
            AgentKind::Agtrl => None,
            AgentKind::Rnn => Some((
                RNN_CONFIG_KEY.to_string(),
                serde_json::to_string(&self.rnn_cfg).unwrap_or_default(),
            )),
            AgentKind::Entity => Some((
                ENTITY_CONFIG_KEY.to_string(),
                serde_json::to_string(&self.entity_cfg).unwrap_or_default(),
            )),
        }
    }

    fn checkpoint(&self) -> Result<Checkpoint, TrainError> {
        let model = self.model();
        let mut tensors = model.agent.to_tensors(&self.policy_cfg);
        tensors.extend(model.mixer.to_tensors());
        let mut target = self.target.agent.to_tensors(&self.policy_cfg);
        target.extend(self.target.mixer.to_tensors());
        tensors.extend(target.into_iter().map(|mut t| {
            t.name = format!("{TARGET}{}", t.name);
            t
        }));
        let saved = Saved {
            state: self.state.clone(),
            replay: ReplayLog {
                episodes: self.buffer.episodes().iter().map(EpisodeLog::of).collect(),
                next: self.buffer.next_slot(),
                current: self.current.iter().map(EpisodeLog::of).collect(),
            },
            calib: self.calib.clone(),
        };
        Checkpoint::pack(tensors, &self.optim, &saved)
    }

    fn calibration(&self) -> &[(Vec<Vec<f32>>, Vec<Vec<bool>>)] {
        &self.calib
    }

    fn set_handicap(&mut self, level: f32) -> Result<(), TrainError> {
        Ok(self.envs.set_handicap(level)?)
    }
}
