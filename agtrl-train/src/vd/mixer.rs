//! Mixing networks: per-agent chosen Q values (plus the global state, plus — for the
//! transformer mixer — the agents' row-0 embeddings) → `Q_tot`, monotonic in every `Q_i`.
//!
//! Both mixers compute `Q_tot = elu(q · |W1| + b1) · |W2| + b2` with weights produced from
//! the conditioning inputs; the absolute values keep `∂Q_tot/∂Q_i ≥ 0` (QMIX's IGM
//! condition), so the greedy joint action is the per-agent greedy actions.
//!
//! - [`Qmix`]: the standard QMIX hypernetwork (Rashid et al. 2018, pymarl's `QMixer`):
//!   `W1 = |hyper_w1(s)|` with a two-layer `hyper_w1` (S → 32 → N·E, ReLU), `b1 =
//!   hyper_b1(s)`, `W2 = |hyper_w2(s)|` (S → 32 → E), `b2 = V(s)` (S → E → 1, ReLU), ELU.
//!   Its `W1` rows are tied to agent slots, so it is *not* invariant to permuting agents.
//! - [`TransformerMixer`]: our reading of the paper's Fig. 2 (GEMA): "agent observations
//!   and Q-values are embedded and projected into query, key, and value representations;
//!   multi-head self-attention [...]; a feed-forward network [...]; these features are
//!   aggregated to compute `Q_tot`". Built TransfQMIX-style (Gallici et al. 2023, the
//!   paper's [31]): one token per agent (its row-0 hidden state from the policy, embedded)
//!   plus one token for the global state, one post-norm transformer block (4 heads, ReLU
//!   FFN) over the N + 1 tokens, then `W1[i] = |w1(z_i)|` from agent i's output token and
//!   `b1, W2, b2` from the state token. The Q values themselves enter only through the
//!   monotonic mixing, not as token features: feeding `Q_i` into the attention would make
//!   the weights depend on `Q_i` and break monotonicity (and IGM). No positional encoding,
//!   so permuting the agents (Q values and embeddings together) leaves `Q_tot` unchanged.
//!
//! Tensors are named PyTorch-style (`mixer.*`, Linear weights `[out, in]`) so checkpoints
//! hold them beside the policy's.

use burn::module::Module;
use burn::tensor::activation::{elu, relu};
use burn::tensor::{Bool, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

pub use crate::config::MixerKind;
pub(crate) use crate::model::Src;
use crate::model::{BuildError, Dense, EncoderLayer, Masks, NamedTensor, push_dense, push_norm};

/// Sizes of a mixer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MixerConfig {
    /// Which mixer.
    pub kind: MixerKind,
    /// Agents N.
    pub agents: usize,
    /// Global state size S.
    pub state_dim: usize,
    /// Agent embedding size H (the policy's hidden size; transformer mixer only).
    pub agent_hidden: usize,
    /// Mixing embedding E (QMIX `mixing_embed_dim`; the transformer mixer's token width).
    pub embed: usize,
    /// QMIX hypernetwork hidden width (`hypernet_embed`).
    pub hypernet_embed: usize,
    /// Transformer mixer attention heads.
    pub heads: usize,
    /// Transformer mixer FFN width.
    pub ffn: usize,
    /// Actions per agent (QPLEX's importance weights read the one-hot joint action).
    #[serde(default)]
    pub actions: usize,
    /// Features of a state entity row (TransfQMix's mixer tokens).
    #[serde(default)]
    pub entity_feat: usize,
    /// Transformer blocks (TransfQMix's mixer).
    #[serde(default)]
    pub layers: usize,
}

impl MixerConfig {
    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("agents", self.agents),
            ("state_dim", self.state_dim),
            ("agent_hidden", self.agent_hidden),
            ("embed", self.embed),
            ("hypernet_embed", self.hypernet_embed),
            ("heads", self.heads),
            ("ffn", self.ffn),
        ] {
            if v == 0 {
                return Err(format!("mixer {name} must be > 0"));
            }
        }
        if self.kind == MixerKind::Qplex && self.actions == 0 {
            return Err("the QPLEX mixer needs actions > 0".into());
        }
        if self.kind == MixerKind::Transfqmix {
            if self.entity_feat == 0 || self.layers == 0 {
                return Err("the TransfQMix mixer needs entity_feat > 0 and layers > 0".into());
            }
            if self.embed != self.agent_hidden {
                return Err(format!(
                    "the TransfQMix mixer's width ({}) must equal the agents' hidden size ({}): their hidden states are its tokens",
                    self.embed, self.agent_hidden
                ));
            }
        }
        if matches!(self.kind, MixerKind::Transformer | MixerKind::Transfqmix)
            && !self.embed.is_multiple_of(self.heads)
        {
            return Err(format!(
                "mixer embed ({}) must be divisible by its heads ({})",
                self.embed, self.heads
            ));
        }
        Ok(())
    }
}

/// The PyTorch-style names and `[out, in]` shapes of a mixer's tensors, in id order.
pub fn mixer_names(cfg: &MixerConfig) -> Vec<(String, Vec<usize>)> {
    let (n, s, h, e, he, f) = (
        cfg.agents,
        cfg.state_dim,
        cfg.agent_hidden,
        cfg.embed,
        cfg.hypernet_embed,
        cfg.ffn,
    );
    let mut out = Vec::new();
    let mut lin = |name: &str, o: usize, i: usize| {
        out.push((format!("mixer.{name}.weight"), vec![o, i]));
        out.push((format!("mixer.{name}.bias"), vec![o]));
    };
    match cfg.kind {
        MixerKind::Vdn => {}
        MixerKind::Qplex => out = super::qplex::names(n, cfg.actions, s, he),
        MixerKind::Transfqmix => {
            out = super::transf::mixer_names(cfg.entity_feat, e, cfg.layers, f)
        }
        MixerKind::Qmix => {
            lin("hyper_w1.0", he, s);
            lin("hyper_w1.2", n * e, he);
            lin("hyper_b1", e, s);
            lin("hyper_w2.0", he, s);
            lin("hyper_w2.2", e, he);
            lin("v.0", e, s);
            lin("v.2", 1, e);
        }
        MixerKind::Transformer => {
            lin("agent_embed", e, h);
            lin("state_embed", e, s);
            out.push((
                "mixer.block.self_attn.in_proj_weight".into(),
                vec![3 * e, e],
            ));
            out.push(("mixer.block.self_attn.in_proj_bias".into(), vec![3 * e]));
            out.push(("mixer.block.self_attn.out_proj.weight".into(), vec![e, e]));
            out.push(("mixer.block.self_attn.out_proj.bias".into(), vec![e]));
            out.push(("mixer.block.linear1.weight".into(), vec![f, e]));
            out.push(("mixer.block.linear1.bias".into(), vec![f]));
            out.push(("mixer.block.linear2.weight".into(), vec![e, f]));
            out.push(("mixer.block.linear2.bias".into(), vec![e]));
            for nm in ["norm1", "norm2"] {
                out.push((format!("mixer.block.{nm}.weight"), vec![e]));
                out.push((format!("mixer.block.{nm}.bias"), vec![e]));
            }
            let mut lin = |name: &str, o: usize, i: usize| {
                out.push((format!("mixer.{name}.weight"), vec![o, i]));
                out.push((format!("mixer.{name}.bias"), vec![o]));
            };
            lin("w1", e, e);
            lin("b1", e, e);
            lin("w2", e, e);
            lin("v.0", e, e);
            lin("v.2", 1, e);
        }
    }
    out
}

/// QMIX hypernetwork mixer.
#[derive(Module, Debug)]
pub struct Qmix {
    /// `hyper_w1`: S → hypernet_embed (ReLU) → N·E.
    pub hyper_w1: Vec<Dense>,
    /// `hyper_b1`: S → E.
    pub hyper_b1: Dense,
    /// `hyper_w2`: S → hypernet_embed (ReLU) → E.
    pub hyper_w2: Vec<Dense>,
    /// State value `V`: S → E (ReLU) → 1.
    pub v: Vec<Dense>,
    agents: usize,
    embed: usize,
}

impl Qmix {
    /// # Shapes
    /// - q: `[M, N]` chosen per-agent Q values
    /// - state: `[M, S]`
    /// - output: `[M]` `Q_tot`
    pub fn forward(&self, q: Tensor<2>, state: Tensor<2>) -> Tensor<1> {
        let [m, n] = q.dims();
        let e = self.embed;
        debug_assert_eq!(n, self.agents);
        let w1 = self.hyper_w1[1]
            .forward(relu(self.hyper_w1[0].forward(state.clone())))
            .abs()
            .reshape([m, n, e]);
        let b1: Tensor<3> = self.hyper_b1.forward(state.clone()).reshape([m, 1, e]);
        let hidden = elu(q.reshape([m, 1, n]).matmul(w1) + b1, 1.0); // [M, 1, E]
        let w2 = self.hyper_w2[1]
            .forward(relu(self.hyper_w2[0].forward(state.clone())))
            .abs()
            .reshape([m, e, 1]);
        let v: Tensor<3> = self.v[1]
            .forward(relu(self.v[0].forward(state)))
            .reshape([m, 1, 1]);
        (hidden.matmul(w2) + v).reshape([m])
    }
}

/// The transformer mixer (see the module docs for the design).
#[derive(Module, Debug)]
pub struct TransformerMixer {
    /// Agent token embedding: H → E.
    pub agent_embed: Dense,
    /// State token embedding: S → E.
    pub state_embed: Dense,
    /// One post-norm transformer block over the N + 1 tokens.
    pub block: EncoderLayer,
    /// Agent output token → its row of `W1` (E).
    pub w1: Dense,
    /// State output token → `b1` (E).
    pub b1: Dense,
    /// State output token → `W2` (E).
    pub w2: Dense,
    /// State output token → `b2`: E → E (ReLU) → 1.
    pub v: Vec<Dense>,
    heads: usize,
}

impl TransformerMixer {
    /// # Shapes
    /// - q: `[M, N]` chosen per-agent Q values
    /// - state: `[M, S]`
    /// - h: `[M, N, H]` per-agent row-0 hidden states of the policy
    /// - output: `[M]` `Q_tot`
    pub fn forward(&self, q: Tensor<2>, state: Tensor<2>, h: Tensor<3>) -> Tensor<1> {
        let [m, n] = q.dims();
        let device = q.device();
        // Tokens: N agent tokens, then the state token.
        let agents = relu(self.agent_embed.forward(h)); // [M, N, E]
        let st: Tensor<3> = relu(self.state_embed.forward(state)).unsqueeze_dim(1); // [M, 1, E]
        let tokens = Tensor::cat(vec![agents, st], 1); // [M, N+1, E]
        // Every token attends to every token.
        let allow = Tensor::<3, Bool>::from_data(
            TensorData::new(vec![true; m * (n + 1) * (n + 1)], [m, n + 1, n + 1]),
            &device,
        );
        let masks = Masks::new(allow, self.heads, 0);
        let z = self.block.forward(tokens, &masks, self.heads); // [M, N+1, E]
        let e = z.dims()[2];
        let za = z.clone().narrow(1, 0, n); // [M, N, E]
        let zs: Tensor<2> = z.narrow(1, n, 1).reshape([m, e]); // [M, E]
        // Monotonic mixing with attention-produced weights.
        let w1 = self.w1.forward(za).abs(); // [M, N, E]
        let b1: Tensor<3> = self.b1.forward(zs.clone()).reshape([m, 1, e]);
        let hidden = elu(q.reshape([m, 1, n]).matmul(w1) + b1, 1.0); // [M, 1, E]
        let w2: Tensor<3> = self.w2.forward(zs.clone()).abs().reshape([m, e, 1]);
        let v: Tensor<3> = self.v[1]
            .forward(relu(self.v[0].forward(zs)))
            .reshape([m, 1, 1]);
        (hidden.matmul(w2) + v).reshape([m])
    }
}

/// What some mixers read besides the chosen Q values, the state and the agents' hidden
/// states.
#[derive(Clone, Debug, Default)]
pub struct MixExtra {
    /// QPLEX: each agent's greedy maximum `max_a Q_i(a)` over its available actions,
    /// `[M, N]`. Without it the chosen actions are taken to be the greedy ones (the
    /// advantage term is 0).
    pub q_max: Option<Tensor<2>>,
    /// QPLEX: the joint action, one-hot per agent, `[M, N·A]`.
    pub actions: Option<Tensor<2>>,
    /// TransfQMix: the state entity rows `[M, K, D]` (required by that mixer).
    pub entities: Option<Tensor<3>>,
    /// TransfQMix: steps per sequence T (`M = B·T`, (sequence, step) order; the mixer's
    /// recurrent token restarts at each sequence). 0 = every sample its own sequence.
    pub steps: usize,
}

/// One of the mixers: the one whose field is `Some`, VDN's parameter-free sum when all
/// are `None`.
#[derive(Module, Debug)]
pub struct Mixer {
    /// QMIX, when selected.
    pub qmix: Option<Qmix>,
    /// The transformer mixer, when selected.
    pub transformer: Option<TransformerMixer>,
    /// QPLEX, when selected.
    pub qplex: Option<super::qplex::Qplex>,
    /// TransfQMix's mixer, when selected.
    pub transf: Option<super::transf::TransfMixer>,
}

impl Mixer {
    /// [`Self::forward_ext`] without extras (QPLEX then takes the chosen actions as greedy;
    /// TransfQMix's mixer panics: it needs the state entities).
    ///
    /// # Shapes
    /// - q: `[M, N]`, state: `[M, S]`, h: `[M, N, H]` (ignored by QMIX) → `[M]`
    pub fn forward(&self, q: Tensor<2>, state: Tensor<2>, h: Tensor<3>) -> Tensor<1> {
        self.forward_ext(q, state, h, &MixExtra::default())
    }

    /// `Q_tot`.
    ///
    /// # Shapes
    /// - q: `[M, N]`, state: `[M, S]`, h: `[M, N, H]` (ignored by QMIX and QPLEX), extra
    ///   as [`MixExtra`] documents → `[M]`
    ///
    /// # Panics
    /// TransfQMix's mixer without `extra.entities`.
    pub fn forward_ext(
        &self,
        q: Tensor<2>,
        state: Tensor<2>,
        h: Tensor<3>,
        extra: &MixExtra,
    ) -> Tensor<1> {
        if let Some(m) = &self.qplex {
            let [rows, n] = q.dims();
            let q_max = extra.q_max.clone().unwrap_or_else(|| q.clone());
            let a = m.actions[0].l0.weight.dims()[0] - state.dims()[1];
            let actions = extra
                .actions
                .clone()
                .unwrap_or_else(|| Tensor::<2>::zeros([rows, a], &q.device()));
            debug_assert_eq!(a % n.max(1), 0);
            return m.forward(q, q_max, actions, state);
        }
        if let Some(m) = &self.transf {
            let ent = extra
                .entities
                .clone()
                .expect("the TransfQMix mixer reads the state entities (MixExtra::entities)");
            let steps = if extra.steps == 0 { 1 } else { extra.steps };
            return m.forward(q, h.detach(), ent, steps);
        }
        match (&self.qmix, &self.transformer) {
            (Some(m), _) => m.forward(q, state),
            (None, Some(m)) => m.forward(q, state, h),
            (None, None) => {
                let [m, _] = q.dims();
                q.sum_dim(1).reshape([m])
            }
        }
    }

    /// Builds a mixer from `mixer.*` tensors (other names are ignored). Parameter ids are
    /// `id_base + index` in [`mixer_names`] order, so optimizer state lines up on resume.
    pub fn from_tensors(
        cfg: &MixerConfig,
        tensors: &[NamedTensor],
        id_base: u64,
        device: &Device,
    ) -> Result<Self, BuildError> {
        cfg.validate().map_err(BuildError::Config)?;
        let names = mixer_names(cfg);
        for t in tensors.iter().filter(|t| t.name.starts_with("mixer.")) {
            if !names.iter().any(|(n, _)| *n == t.name) {
                return Err(BuildError::Extra(t.name.clone()));
            }
        }
        let src = Src {
            scope: "mixer.",
            tensors,
            names: &names,
            id_base,
            device,
        };
        let none = Mixer {
            qmix: None,
            transformer: None,
            qplex: None,
            transf: None,
        };
        Ok(match cfg.kind {
            MixerKind::Vdn => none,
            MixerKind::Qplex => Mixer {
                qplex: Some(super::qplex::Qplex::load(&src)?),
                ..none
            },
            MixerKind::Transfqmix => Mixer {
                transf: Some(super::transf::TransfMixer::load(
                    &src, cfg.layers, cfg.heads,
                )?),
                ..none
            },
            MixerKind::Qmix => Mixer {
                qmix: Some(Qmix {
                    hyper_w1: vec![src.dense("hyper_w1.0")?, src.dense("hyper_w1.2")?],
                    hyper_b1: src.dense("hyper_b1")?,
                    hyper_w2: vec![src.dense("hyper_w2.0")?, src.dense("hyper_w2.2")?],
                    v: vec![src.dense("v.0")?, src.dense("v.2")?],
                    agents: cfg.agents,
                    embed: cfg.embed,
                }),
                ..none
            },
            MixerKind::Transformer => Mixer {
                transformer: Some(TransformerMixer {
                    agent_embed: src.dense("agent_embed")?,
                    state_embed: src.dense("state_embed")?,
                    block: EncoderLayer {
                        in_proj: Some(src.dense_named(
                            "mixer.block.self_attn.in_proj_weight",
                            "mixer.block.self_attn.in_proj_bias",
                        )?),
                        out_proj: Some(src.dense("block.self_attn.out_proj")?),
                        message: None,
                        linear1: src.dense("block.linear1")?,
                        linear2: src.dense("block.linear2")?,
                        norm1: src.norm("block.norm1")?,
                        norm2: src.norm("block.norm2")?,
                    },
                    w1: src.dense("w1")?,
                    b1: src.dense("b1")?,
                    w2: src.dense("w2")?,
                    v: vec![src.dense("v.0")?, src.dense("v.2")?],
                    heads: cfg.heads,
                }),
                ..none
            },
        })
    }

    /// The weights as `mixer.*` named tensors (PyTorch layout).
    pub fn to_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        if let Some(m) = &self.qplex {
            m.to_tensors(&mut out);
        }
        if let Some(m) = &self.transf {
            m.to_tensors(&mut out);
        }
        if let Some(m) = &self.qmix {
            push(&mut out, "hyper_w1.0", &m.hyper_w1[0]);
            push(&mut out, "hyper_w1.2", &m.hyper_w1[1]);
            push(&mut out, "hyper_b1", &m.hyper_b1);
            push(&mut out, "hyper_w2.0", &m.hyper_w2[0]);
            push(&mut out, "hyper_w2.2", &m.hyper_w2[1]);
            push(&mut out, "v.0", &m.v[0]);
            push(&mut out, "v.2", &m.v[1]);
        }
        if let Some(m) = &self.transformer {
            push(&mut out, "agent_embed", &m.agent_embed);
            push(&mut out, "state_embed", &m.state_embed);
            let b = &m.block;
            if let Some(d) = &b.in_proj {
                push_dense(
                    &mut out,
                    "mixer.block.self_attn.in_proj_weight",
                    "mixer.block.self_attn.in_proj_bias",
                    d,
                );
            }
            if let Some(d) = &b.out_proj {
                push(&mut out, "block.self_attn.out_proj", d);
            }
            push(&mut out, "block.linear1", &b.linear1);
            push(&mut out, "block.linear2", &b.linear2);
            push_norm(&mut out, "mixer.block.norm1", &b.norm1);
            push_norm(&mut out, "mixer.block.norm2", &b.norm2);
            push(&mut out, "w1", &m.w1);
            push(&mut out, "b1", &m.b1);
            push(&mut out, "w2", &m.w2);
            push(&mut out, "v.0", &m.v[0]);
            push(&mut out, "v.2", &m.v[1]);
        }
        out
    }
}

fn push(out: &mut Vec<NamedTensor>, name: &str, d: &Dense) {
    push_dense(
        out,
        &format!("mixer.{name}.weight"),
        &format!("mixer.{name}.bias"),
        d,
    );
}
