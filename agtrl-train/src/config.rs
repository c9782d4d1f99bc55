//! Run configuration: what `config.json` in a run folder holds.

use serde::{Deserialize, Serialize};

use crate::model::{Attention, PolicyConfig};

/// The learner `agtrl train --algo` selects (`config.json` → `"algo"`, stored by its
/// [`Algo::name`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(try_from = "String", into = "String")]
#[non_exhaustive]
pub enum Algo {
    /// PPO with the AGTRL actor and a centralised critic (the paper's learner).
    #[default]
    Ppo,
    /// QMIX: pymarl2's GRU agent + the monotonic hypernetwork mixer.
    Qmix,
    /// VDN: pymarl2's GRU agent + the additive mixer.
    Vdn,
    /// The AGTRL graph-transformer agent + the paper's transformer mixer (Fig. 2).
    AgtrlVd,
    /// The AGTRL graph-transformer agent + the QMIX hypernetwork mixer.
    AgtrlQmix,
    /// QPLEX: pymarl2's GRU agent + the duplex dueling mixer.
    Qplex,
    /// TransfQMix: a recurrent transformer agent over entity tokens (no graph mask) + the
    /// recurrent transformer mixer.
    Transfqmix,
    /// UPDeT: the recurrent entity transformer agent with policy decoupling + the QMIX mixer.
    Updet,
}

/// An `--algo` name that names no learner.
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum AlgoError {
    /// The name is not one of [`Algo::ALL`] nor an alias.
    #[error(
        "unknown --algo `{0}`; valid: ppo, qmix, vdn, agtrl-vd, agtrl-qmix, qplex, transfqmix, updet (aliases: vd and vd:transformer = agtrl-vd, vd:qmix = agtrl-qmix)"
    )]
    Unknown(String),
}

impl Algo {
    /// Every learner with its `--algo` name.
    pub const ALL: [(Algo, &'static str); 8] = [
        (Algo::Ppo, "ppo"),
        (Algo::Qmix, "qmix"),
        (Algo::Vdn, "vdn"),
        (Algo::AgtrlVd, "agtrl-vd"),
        (Algo::AgtrlQmix, "agtrl-qmix"),
        (Algo::Qplex, "qplex"),
        (Algo::Transfqmix, "transfqmix"),
        (Algo::Updet, "updet"),
    ];

    /// Parses an `--algo` name or one of the older aliases `vd`, `vd:transformer`
    /// (= `agtrl-vd`) and `vd:qmix` (= `agtrl-qmix`).
    pub fn parse(s: &str) -> Result<Self, AlgoError> {
        match s {
            "vd" | "vd:transformer" => return Ok(Algo::AgtrlVd),
            "vd:qmix" => return Ok(Algo::AgtrlQmix),
            _ => {}
        }
        Algo::ALL
            .iter()
            .find(|(_, n)| *n == s)
            .map(|(a, _)| *a)
            .ok_or_else(|| AlgoError::Unknown(s.to_string()))
    }

    /// The `--algo` name.
    pub fn name(self) -> &'static str {
        Algo::ALL
            .iter()
            .find(|(a, _)| *a == self)
            .map(|(_, n)| *n)
            .unwrap_or("ppo")
    }

    /// Whether the learner's agent reads the flat observation (pymarl2's GRU agent of qmix,
    /// vdn and qplex) rather than entity rows.
    pub fn flat_obs(self) -> bool {
        matches!(self, Algo::Qmix | Algo::Vdn | Algo::Qplex)
    }

    /// Whether this is a value-decomposition learner ([`crate::vd`]).
    pub fn is_vd(self) -> bool {
        self != Algo::Ppo
    }

    /// Whether the learner's agent is the AGTRL graph transformer (sized by
    /// [`TrainConfig::hidden`], `heads`, `layers`, `ffn`).
    pub fn uses_agtrl_agent(self) -> bool {
        matches!(self, Algo::Ppo | Algo::AgtrlVd | Algo::AgtrlQmix)
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Algo {
    type Err = AlgoError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Algo::parse(s)
    }
}

impl TryFrom<String> for Algo {
    type Error = AlgoError;
    fn try_from(s: String) -> Result<Self, Self::Error> {
        Algo::parse(&s)
    }
}

impl From<Algo> for String {
    fn from(a: Algo) -> String {
        a.name().to_string()
    }
}

/// The paper's ablations, each a switch on the one code path.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, PartialOrd, Ord, Hash)]
#[serde(rename_all = "kebab-case")]
pub enum Ablation {
    /// "w/o Graph": an MLP over the flat mpe2-layout vector.
    NoGraph,
    /// "w/o Transformer": mean aggregation message passing (Eq. 2).
    NoTransformer,
    /// "w/o AG_IN": the self flag column switched off.
    NoAgIn,
    /// "w/o IS_AG": the teammate flag column switched off.
    NoIsAg,
    /// "w/o Dynamic": the communication graph frozen at t = 0.
    NoDynamic,
    /// "w/o Adaptive": uniform attention over allowed keys.
    NoAdaptive,
}

impl Ablation {
    /// Every ablation with its CLI name.
    pub const ALL: [(Ablation, &'static str); 6] = [
        (Ablation::NoGraph, "no-graph"),
        (Ablation::NoTransformer, "no-transformer"),
        (Ablation::NoAgIn, "no-ag-in"),
        (Ablation::NoIsAg, "no-is-ag"),
        (Ablation::NoDynamic, "no-dynamic"),
        (Ablation::NoAdaptive, "no-adaptive"),
    ];

    /// Parses a CLI name (`no-graph`, ...); the error lists the valid names.
    pub fn parse(s: &str) -> Result<Self, String> {
        Self::ALL
            .iter()
            .find(|(_, n)| *n == s)
            .map(|(a, _)| *a)
            .ok_or_else(|| {
                let valid: Vec<&str> = Self::ALL.iter().map(|(_, n)| *n).collect();
                format!("unknown ablation `{s}`; valid: {}", valid.join(", "))
            })
    }

    /// The attention the ablation set implies.
    pub fn attention(set: &[Ablation]) -> Attention {
        if set.contains(&Ablation::NoTransformer) {
            Attention::Mean
        } else if set.contains(&Ablation::NoAdaptive) {
            Attention::Uniform
        } else {
            Attention::Softmax
        }
    }
}

/// The entity view the policy is trained with (mirrors `agtrl_env::ObsView`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewConfig {
    /// Communication radius; `None` = the paper's per-environment default.
    pub radius: Option<f32>,
    /// Field of view in degrees.
    pub fov_deg: f32,
    /// Independent edge dropout during training.
    pub dropout: f32,
}

impl Default for ViewConfig {
    fn default() -> Self {
        ViewConfig {
            radius: None,
            fov_deg: 120.0,
            dropout: 0.0,
        }
    }
}

impl ViewConfig {
    /// The training view an environment defaults to: its
    /// [`agtrl_env::registry::TrainingDefaults`] field of view (the radius stays `None`: the
    /// environment's default, read when the view is built).
    pub fn for_env(env: &str) -> Self {
        let fov_deg = agtrl_env::registry::training_defaults(env).map_or(120.0, |d| d.fov_deg);
        ViewConfig {
            fov_deg,
            ..ViewConfig::default()
        }
    }
}

/// PPO/GAE hyperparameters (defaults tuned on Spread N = 3 on a 2-core machine; the
/// sweeps and the 3-seed measurement are in agtrl-train's README, "Learning results").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PpoConfig {
    /// Adam learning rate.
    pub lr: f64,
    /// Adam weight decay.
    pub weight_decay: f64,
    /// Discount.
    pub gamma: f64,
    /// GAE λ.
    pub lambda: f64,
    /// Clip range ε of the ratio.
    pub clip: f64,
    /// Passes over each rollout.
    pub epochs: usize,
    /// Minibatches per epoch.
    pub minibatches: usize,
    /// Entropy bonus coefficient (at the start of the run).
    pub ent_coef: f64,
    /// If set, the entropy coefficient decays linearly from `ent_coef` to this over the run.
    #[serde(default)]
    pub ent_coef_end: Option<f64>,
    /// Value loss coefficient.
    pub vf_coef: f64,
    /// Per-parameter gradient norm clip (0 = off).
    pub max_grad_norm: f64,
    /// Environment copies stepped per rollout.
    pub n_envs: usize,
    /// Steps per environment per rollout (a multiple of the episode limit keeps every
    /// update on an episode boundary, which makes `--resume` bit-exact).
    pub rollout_len: usize,
    /// Critic hidden width.
    pub critic_hidden: usize,
    /// Critic hidden layers.
    pub critic_layers: usize,
    /// Scale of the initial policy head (small ⇒ near-uniform first policy).
    pub head_gain: f32,
    /// Normalise value targets with running statistics.
    pub value_norm: bool,
    /// Linearly decay the learning rate to 0 over the run.
    pub lr_decay: bool,
    /// How GAE treats an episode that ends by the time limit (see [`Truncation`]).
    /// Run folders written before the field existed read as [`Truncation::Terminal`], the
    /// behaviour they were trained with.
    #[serde(default = "Truncation::legacy")]
    pub truncation: Truncation,
}

/// How an episode end by the time limit (`truncated`, PettingZoo's convention) enters the
/// returns. A task end (`terminated`: SMAC's battle decided) always cuts them.
///
/// Each choice comes with the critic input it is consistent with (Pardo et al., 2018, "Time
/// Limits in Reinforcement Learning"): a critic that bootstraps the last step must value a
/// state alike at every step, so it is not shown the episode's progress; a critic that sees
/// `t / limit` has the limit in its state, and the last step is then really terminal.
/// Bootstrapping from a clock-aware critic asks it for `V(s, t = limit)`, a value it never
/// trains on (measured on Spread: the policy collapses).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Truncation {
    /// Bootstrap: the last step's target is `r + γ V(o_{T+1})`, with the critic's value of
    /// the observation after the last step (before the reset), and the advantage recursion
    /// is cut there (the next step belongs to a new episode). The critic's progress input
    /// is 0.
    Bootstrap,
    /// Treat it as a terminal state: the target is `r` alone. The critic sees `t / limit`.
    Terminal,
}

impl Truncation {
    /// The CLI names, in order.
    pub const NAMES: [&'static str; 2] = ["bootstrap", "terminal"];

    /// Parses a CLI name; the error lists the valid names.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "bootstrap" => Ok(Truncation::Bootstrap),
            "terminal" => Ok(Truncation::Terminal),
            _ => Err(format!(
                "unknown truncation `{s}`; valid: {}",
                Self::NAMES.join(", ")
            )),
        }
    }

    fn legacy() -> Self {
        Truncation::Terminal
    }
}

impl Default for PpoConfig {
    fn default() -> Self {
        PpoConfig {
            lr: 1e-3,
            weight_decay: 0.0,
            gamma: 0.99,
            lambda: 0.95,
            clip: 0.2,
            epochs: 2,
            minibatches: 2,
            ent_coef: 0.01,
            ent_coef_end: None,
            vf_coef: 0.5,
            max_grad_norm: 10.0,
            n_envs: 16,
            rollout_len: 25,
            critic_hidden: 64,
            critic_layers: 2,
            head_gain: 0.01,
            value_norm: true,
            lr_decay: true,
            truncation: Truncation::Terminal,
        }
    }
}

/// Everything that defines a training run (saved as `config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// Environment name: `spread`, `tag` or `smac:<scenario>`.
    pub env: String,
    /// Agents (Spread N, tag predators); `None` = the environment default.
    pub agents: Option<usize>,
    /// Learner.
    pub algo: Algo,
    /// Ablations switched on.
    pub ablations: Vec<Ablation>,
    /// Entity view.
    pub view: ViewConfig,
    /// Total environment steps (summed over copies).
    pub steps: u64,
    /// Seed of everything random in the run.
    pub seed: u64,
    /// Policy sizes other than those the environment fixes.
    pub hidden: usize,
    /// Attention heads.
    pub heads: usize,
    /// Transformer layers.
    pub layers: usize,
    /// FFN width.
    pub ffn: usize,
    /// PPO hyperparameters.
    pub ppo: PpoConfig,
    /// Value-decomposition hyperparameters (`--algo vd*`; defaults = the paper's Table 3).
    #[serde(default)]
    pub vd: VdConfig,
    /// Checkpoint every this many updates.
    pub checkpoint_every: usize,
    /// Greedy evaluation episodes at the end of training.
    pub final_eval_episodes: usize,
    /// Predator-Prey: distance-shaping coefficient of the predators' training reward
    /// (`agtrl_env::mpe::MpeEnv::set_tag_shaping`; `None`/0 = unshaped, mpe2's default;
    /// [`Self::default_tag_shaping`] for new runs). Missing in a config.json = unshaped (a
    /// config written without the field describes an unshaped run).
    /// Evaluation reports the unshaped return and the capture rate either way.
    #[serde(default)]
    pub tag_shaping: Option<f64>,
    /// Behaviour-cloning warm start of the actor before PPO (`None` = off); see
    /// [`crate::bc`].
    #[serde(default)]
    pub warm_start: Option<BcConfig>,
    /// SMAC: enemy-id columns in the entity view (`agtrl_env::smac::SmacEnv::set_enemy_ids`),
    /// so the policy can tell which attack action hits which enemy row; off by default.
    #[serde(default)]
    pub smac_enemy_ids: bool,
    /// Curriculum: train on an easier version of the task first (`None` = off); see
    /// [`Handicap`].
    #[serde(default)]
    pub handicap: Option<Handicap>,
}

/// A training curriculum (`config.json` → `"handicap"`, `agtrl train --handicap START
/// [--handicap-until F]`): the training environments' handicap level
/// ([`agtrl_env::MultiAgentEnv::set_handicap`]; SMAC: the enemies' start-health fraction)
/// rises linearly from `start` at step 0 to 1 (the real task) at `until` × the run's steps,
/// and stays 1 after. It is a function of the step count only, so a resumed run continues
/// the same schedule. Evaluation always plays the real task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Handicap {
    /// Level at step 0, in (0, 1].
    pub start: f32,
    /// Share of the run's steps after which the level is 1, in (0, 1].
    pub until: f64,
}

impl Handicap {
    /// The level after `env_steps` of a run of `total` steps.
    pub fn level(&self, env_steps: u64, total: u64) -> f32 {
        let end = self.until * total as f64;
        if end <= 0.0 || env_steps as f64 >= end {
            return 1.0;
        }
        let t = env_steps as f64 / end;
        (self.start as f64 + (1.0 - self.start as f64) * t).min(1.0) as f32
    }

    /// Checks the settings; the message names the flag.
    pub fn validate(&self) -> Result<(), String> {
        if !(self.start.is_finite() && self.start > 0.0 && self.start <= 1.0) {
            return Err(format!("--handicap must be in (0, 1], got {}", self.start));
        }
        if !(self.until.is_finite() && self.until > 0.0 && self.until <= 1.0) {
            return Err(format!(
                "--handicap-until must be in (0, 1], got {}",
                self.until
            ));
        }
        Ok(())
    }
}

impl TrainConfig {
    /// The training length `agtrl train` uses when `--steps` is not given: the
    /// environment's [`agtrl_env::registry::TrainingDefaults::steps`].
    pub fn default_steps(env: &str) -> u64 {
        agtrl_env::registry::training_defaults(env).map_or(1_000_000, |d| d.steps)
    }

    /// The training reward's distance shaping `agtrl train` uses by default
    /// ([`agtrl_env::registry::TrainingDefaults::tag_shaping`]); `--tag-shaping 0` trains
    /// unshaped.
    pub fn default_tag_shaping(env: &str) -> Option<f64> {
        agtrl_env::registry::training_defaults(env)
            .ok()
            .and_then(|d| d.tag_shaping)
    }

    /// Defaults for an environment.
    pub fn new(env: &str, steps: u64, seed: u64) -> Self {
        TrainConfig {
            env: env.to_string(),
            agents: None,
            algo: Algo::Ppo,
            ablations: Vec::new(),
            view: ViewConfig::for_env(env),
            steps,
            seed,
            hidden: 32,
            heads: 4,
            layers: 2,
            ffn: 64,
            ppo: PpoConfig::default(),
            vd: VdConfig::default(),
            checkpoint_every: 5,
            final_eval_episodes: 100,
            tag_shaping: Self::default_tag_shaping(env),
            warm_start: None,
            smac_enemy_ids: false,
            handicap: None,
        }
    }

    /// Whether an ablation is on.
    pub fn has(&self, a: Ablation) -> bool {
        self.ablations.contains(&a)
    }

    /// The policy config for an environment with these sizes.
    pub fn policy(&self, feat_dim: usize, max_rows: usize, n_actions: usize) -> PolicyConfig {
        PolicyConfig {
            feat_dim,
            hidden: self.hidden,
            heads: self.heads,
            layers: self.layers,
            ffn: self.ffn,
            n_actions,
            max_rows,
            attention: Ablation::attention(&self.ablations),
            graph: !self.has(Ablation::NoGraph),
        }
    }
}

/// The teachers and the environments they teach.
pub const TEACHERS: [(&str, &str); 2] = [("chase", "tag"), ("heuristic", "smac:<scenario>")];

/// Behaviour-cloning settings (`config.json` → `"warm_start"`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BcConfig {
    /// Teacher: `chase` (Predator-Prey's chase-nearest) or `heuristic` (SMAC: SMAX's
    /// heuristic as our side).
    pub teacher: String,
    /// Demonstration episodes (10 % of them are held out for the agreement check).
    pub episodes: usize,
    /// Passes over the training demonstrations.
    pub epochs: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Minibatch size (samples).
    pub minibatch: usize,
    /// Probability that a demonstration step executes a random action instead of the
    /// teacher's (the label stays the teacher's).
    pub noise: f64,
}

impl Default for BcConfig {
    fn default() -> Self {
        BcConfig {
            teacher: "chase".into(),
            episodes: 400,
            epochs: 8,
            lr: 1e-3,
            minibatch: 256,
            noise: 0.2,
        }
    }
}

impl BcConfig {
    /// Checks the settings; the message names the flag.
    pub fn validate(&self) -> Result<(), String> {
        if !TEACHERS.iter().any(|(t, _)| *t == self.teacher) {
            return Err(format!(
                "unknown --warm-start teacher `{}`; valid: chase, heuristic",
                self.teacher
            ));
        }
        if self.episodes < 2 || self.epochs == 0 || self.minibatch == 0 {
            return Err("--bc-episodes must be >= 2, --bc-epochs and the minibatch > 0".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(format!(
                "--bc-lr must be positive and finite, got {}",
                self.lr
            ));
        }
        if !(self.noise.is_finite() && (0.0..=1.0).contains(&self.noise)) {
            return Err(format!("--bc-noise must be in [0, 1], got {}", self.noise));
        }
        Ok(())
    }

    /// Checks that the teacher teaches `env`; the message names both.
    pub fn check_env(&self, env: &str) -> Result<(), String> {
        let ok = agtrl_env::registry::training_defaults(env)
            .is_ok_and(|d| d.teacher == Some(self.teacher.as_str()));
        if ok {
            Ok(())
        } else {
            let want = TEACHERS
                .iter()
                .find(|(t, _)| *t == self.teacher)
                .map_or("?", |(_, e)| e);
            Err(format!(
                "--warm-start {} needs --env {want}, not {env}",
                self.teacher
            ))
        }
    }
}

/// Which mixer combines the agents' Q values.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MixerKind {
    /// QMIX monotonic hypernetwork mixer.
    Qmix,
    /// The paper's transformer mixer (Fig. 2), TransfQMIX-style.
    #[default]
    Transformer,
    /// VDN (Sunehag et al. 2018): `Q_tot = Σ_i Q_i`, no parameters.
    Vdn,
    /// QPLEX's duplex dueling mixer (`vd::qplex`).
    Qplex,
    /// TransfQMix's recurrent transformer mixer (`vd::transf`).
    Transfqmix,
}

impl MixerKind {
    /// Parses a mixer name; the error lists the valid names.
    pub fn parse(s: &str) -> Result<Self, String> {
        match s {
            "qmix" => Ok(MixerKind::Qmix),
            "transformer" => Ok(MixerKind::Transformer),
            "vdn" => Ok(MixerKind::Vdn),
            "qplex" => Ok(MixerKind::Qplex),
            "transfqmix" => Ok(MixerKind::Transfqmix),
            _ => Err(format!(
                "unknown mixer `{s}`; valid: qmix, transformer, vdn, qplex, transfqmix"
            )),
        }
    }
}

/// Value-decomposition hyperparameters; the defaults are the paper's Table 3 (the agent
/// network's hidden 32 / 4 heads / 2 blocks live in [`TrainConfig`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VdConfig {
    /// Which per-agent Q network.
    pub agent: AgentKind,
    /// Which mixer.
    pub mixer: MixerKind,
    /// GRU hidden size of the recurrent agent (pymarl2's `rnn_hidden_dim`).
    pub rnn_hidden: usize,
    /// Adam learning rate.
    pub lr: f64,
    /// Adam weight decay.
    pub weight_decay: f64,
    /// Discount γ.
    pub gamma: f64,
    /// λ of the TD(λ) targets (0 = one-step TD(0), QMIX's original target; default 0.6,
    /// pymarl2's fine-tuned QMIX, whose other settings are the paper's Table 3).
    pub td_lambda: f64,
    /// Replay buffer capacity in episodes.
    pub buffer_episodes: usize,
    /// Episodes per gradient step.
    pub batch_episodes: usize,
    /// Copy the target networks every this many finished episodes.
    pub target_every_episodes: u64,
    /// ε at the start.
    pub eps_start: f64,
    /// ε after annealing.
    pub eps_end: f64,
    /// Environment steps over which ε anneals linearly.
    pub eps_anneal_steps: u64,
    /// Dropout probability on the agent network's activations (training forward only).
    pub dropout: f64,
    /// Environment copies stepped in parallel (sequentially, in index order).
    pub n_envs: usize,
    /// Finished episodes collected per update.
    pub episodes_per_update: usize,
    /// Gradient steps per update.
    pub train_steps_per_update: usize,
    /// Gradient norm clip (0 = off): per parameter (burn's clip), or over all parameters
    /// together with [`Self::global_grad_clip`].
    pub max_grad_norm: f64,
    /// Clip the global gradient norm (PyTorch's `clip_grad_norm_`, pymarl2's) instead of
    /// each parameter's.
    pub global_grad_clip: bool,
    /// Mixing embedding E (QMIX `mixing_embed_dim`, transformer-mixer token width).
    pub mixer_embed: usize,
    /// QMIX hypernetwork hidden width.
    pub hypernet_embed: usize,
    /// Transformer mixer heads.
    pub mixer_heads: usize,
    /// Transformer mixer FFN width.
    pub mixer_ffn: usize,
    /// Transformer blocks of TransfQMix's mixer.
    pub mixer_layers: usize,
    /// Entity agent (transfqmix, updet): token width = hidden state size.
    pub entity_hidden: usize,
    /// Entity agent: attention heads.
    pub entity_heads: usize,
    /// Entity agent: transformer blocks.
    pub entity_layers: usize,
    /// Entity agent: FFN width.
    pub entity_ffn: usize,
    /// Entity agent: which output token feeds the Q head.
    pub entity_q: QFrom,
    /// Scale of the initial Q head.
    pub head_gain: f32,
    /// Refuse replay buffers whose padded episodes would need more bytes than this.
    pub max_buffer_bytes: u64,
    /// Standardise the team reward in the TD targets with running statistics of the sampled
    /// batches, `(r − mean) / std` (EPyMARL's `standardise_rewards`; off by default).
    pub standardise_rewards: bool,
    /// How an episode end by the time limit enters the TD targets: [`Truncation::Bootstrap`]
    /// (the default, pymarl's convention: the last step bootstraps from the observation
    /// after it) or [`Truncation::Terminal`] (JaxMARL's Q-learning baselines: the target of
    /// the last step is its reward alone). A task end always cuts the targets.
    pub truncation: Truncation,
    /// Decay the learning rate linearly over the run's environment steps, to a floor of 5 %
    /// as PPO's does (JaxMARL's Q-learning baselines decay theirs; pymarl2's is constant,
    /// the default).
    pub lr_decay: bool,
}

impl Default for VdConfig {
    fn default() -> Self {
        VdConfig {
            agent: AgentKind::Agtrl,
            mixer: MixerKind::Transformer,
            rnn_hidden: 64,
            lr: 1e-3,
            weight_decay: 1e-8,
            gamma: 0.99,
            td_lambda: 0.6,
            buffer_episodes: 5000,
            batch_episodes: 32,
            target_every_episodes: 200,
            eps_start: 1.0,
            eps_end: 0.05,
            eps_anneal_steps: 100_000,
            dropout: 0.01,
            n_envs: 8,
            episodes_per_update: 8,
            train_steps_per_update: 1,
            max_grad_norm: 10.0,
            global_grad_clip: false,
            mixer_embed: 32,
            hypernet_embed: 32,
            mixer_heads: 4,
            mixer_ffn: 64,
            mixer_layers: 2,
            entity_hidden: 32,
            entity_heads: 8,
            entity_layers: 2,
            entity_ffn: 128,
            entity_q: QFrom::Hidden,
            head_gain: 1.0,
            max_buffer_bytes: 8 << 30,
            standardise_rewards: false,
            truncation: Truncation::Bootstrap,
            lr_decay: false,
        }
    }
}

impl VdConfig {
    /// The defaults of a value-decomposition `algo`: the paper's Table 3 for everything
    /// shared, plus the algorithm's own settings where its paper / pymarl2 fixes them
    /// (qmix / vdn: pymarl2's GRU agent with hidden 64, `hypernet_embed` 64, no dropout).
    /// `ppo` is an error.
    pub fn for_algo(algo: Algo) -> Result<Self, String> {
        // The AGTRL agent's gradient step costs ~20x the GRU agent's on one core; one step
        // per 24 finished episodes keeps its learners at >= 2 000 env steps/s.
        let agtrl = VdConfig {
            n_envs: 24,
            episodes_per_update: 24,
            ..VdConfig::default()
        };
        let base = VdConfig::default();
        let rnn = VdConfig {
            agent: AgentKind::Rnn,
            dropout: 0.0,
            global_grad_clip: true,
            hypernet_embed: 64,
            ..base.clone()
        };
        // A gradient step of the entity transformers costs 5-12x the GRU agent's (their
        // FFNs over every token at every step): one step per 24 episodes, as for agtrl-vd.
        let entity = VdConfig {
            agent: AgentKind::Entity,
            dropout: 0.0,
            global_grad_clip: true,
            n_envs: 24,
            episodes_per_update: 24,
            ..base.clone()
        };
        Ok(match algo {
            Algo::AgtrlVd => agtrl,
            Algo::AgtrlQmix => VdConfig {
                mixer: MixerKind::Qmix,
                ..agtrl
            },
            Algo::Qmix => VdConfig {
                mixer: MixerKind::Qmix,
                ..rnn
            },
            Algo::Vdn => VdConfig {
                mixer: MixerKind::Vdn,
                ..rnn
            },
            // pymarl2's qplex.yaml: hypernet_embed = adv_hypernet_embed = 64, TD(λ) 0.6.
            Algo::Qplex => VdConfig {
                mixer: MixerKind::Qplex,
                ..rnn
            },
            // JaxMARL's transf_qmix_mpe.yaml: hidden 32, 2 blocks, 8 heads, FFN 128 in the
            // agent and the mixer; the rest is Table 3 (its γ 0.9 for MPE is not taken).
            Algo::Transfqmix => VdConfig {
                agent: AgentKind::Entity,
                mixer: MixerKind::Transfqmix,
                mixer_embed: 32,
                mixer_heads: 8,
                mixer_ffn: 128,
                mixer_layers: 2,
                ..entity
            },
            // UPDeT (Hu et al. 2021): the entity agent, Q from the agent's own token; its
            // pymarl config's emb 32, depth 2; 4 heads (32 must split evenly into them);
            // pymarl's QMIX mixer (hypernet_embed 64).
            Algo::Updet => VdConfig {
                agent: AgentKind::Entity,
                mixer: MixerKind::Qmix,
                entity_heads: 4,
                entity_q: QFrom::SelfToken,
                hypernet_embed: 64,
                ..entity
            },
            other => return Err(format!("`{other}` is not a value-decomposition algo")),
        })
    }

    /// Checks every field; the message names the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let pos = [
            ("lr", self.lr),
            ("gamma", self.gamma),
            ("eps_start", self.eps_start),
        ];
        for (name, v) in pos {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive finite number, got {v}"));
            }
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(format!(
                "weight_decay must be >= 0, got {}",
                self.weight_decay
            ));
        }
        if !(0.0..=1.0).contains(&self.td_lambda) {
            return Err(format!(
                "td_lambda must be in [0, 1], got {}",
                self.td_lambda
            ));
        }
        if self.gamma > 1.0 {
            return Err(format!("gamma must be <= 1, got {}", self.gamma));
        }
        if !(0.0..=self.eps_start).contains(&self.eps_end) || self.eps_start > 1.0 {
            return Err(format!(
                "need 0 <= eps_end ({}) <= eps_start ({}) <= 1",
                self.eps_end, self.eps_start
            ));
        }
        if !(0.0..1.0).contains(&self.dropout) {
            return Err(format!("dropout must be in [0, 1), got {}", self.dropout));
        }
        if self.agent != AgentKind::Agtrl && self.mixer == MixerKind::Transformer {
            return Err("the transformer mixer reads the AGTRL agent's embeddings; use it with agent = agtrl".into());
        }
        if self.mixer == MixerKind::Transfqmix && self.agent != AgentKind::Entity {
            return Err("the TransfQMix mixer reads the entity agent's hidden states; use it with agent = entity".into());
        }
        for (name, v) in [
            ("rnn_hidden", self.rnn_hidden),
            ("entity_hidden", self.entity_hidden),
            ("entity_heads", self.entity_heads),
            ("entity_layers", self.entity_layers),
            ("entity_ffn", self.entity_ffn),
            ("buffer_episodes", self.buffer_episodes),
            ("batch_episodes", self.batch_episodes),
            ("n_envs", self.n_envs),
            ("episodes_per_update", self.episodes_per_update),
            ("target_every_episodes", self.target_every_episodes as usize),
        ] {
            if v == 0 {
                return Err(format!("{name} must be > 0"));
            }
        }
        if self.batch_episodes > self.buffer_episodes {
            return Err(format!(
                "batch_episodes ({}) exceeds buffer_episodes ({})",
                self.batch_episodes, self.buffer_episodes
            ));
        }
        Ok(())
    }
}

/// The per-agent Q network of a value-decomposition learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum AgentKind {
    /// The AGTRL graph-transformer network ([`crate::model::Policy`]) on entity rows.
    #[default]
    Agtrl,
    /// pymarl2's GRU agent ([`crate::vd::RnnAgent`]) on the flat observation ++ agent id.
    Rnn,
    /// The recurrent entity transformer (`vd::EntityAgent`) on the entity rows, no graph
    /// mask (TransfQMix, UPDeT).
    Entity,
}

/// Which output token of the entity agent feeds its Q head.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QFrom {
    /// The recurrent hidden token (TransfQMix).
    #[default]
    Hidden,
    /// The agent's own entity token, row 0 (UPDeT's basic action group).
    SelfToken,
}
