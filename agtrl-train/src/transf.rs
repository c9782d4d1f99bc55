//! TransfQMix (Gallici et al. 2023, AAMAS): a recurrent transformer agent over entity tokens
//! and a recurrent transformer mixer, as JaxMARL implements them
//! (`baselines/QLearning/transf_qmix.py`, `config/alg/transf_qmix_mpe.yaml`: hidden 32,
//! 2 blocks, 8 heads, FFN 128, in the agent and in the mixer).
//!
//! **Agent** ([`EntityAgent`], `ScannedTransformer` + `TransformerAgent`): the agent's
//! entity rows — the same rows the AGTRL network reads, **without** its graph mask: every
//! token attends to every token, as JaxMARL's MPE agent (no mask) — are embedded
//! (`Linear D → H`, no activation: `EMBEDDER_USE_RELU: False`), the previous hidden state
//! `h_{t−1}` (zeros at an episode's start) is prepended as token 0, `L` post-norm
//! transformer blocks run over the `R + 1` tokens, and the output token 0 is both `h_t` and
//! the input of the Q head (`Linear H → A`). The same agent with [`QFrom::SelfToken`] is
//! UPDeT's (Hu et al. 2021): the Q values of the basic action group come from the output
//! token of the agent's own entity (row 0), not from the hidden token.
//!
//! **Mixer** ([`TransfMixer`], `TransformerMixer`): tokens = the mixer's own recurrent
//! token (zeros at the sequence start, then its previous output token 0), the state
//! entities embedded (`Linear D → H`; here the entity rows of all agents, `N·R` tokens, since
//! agtrl's global state is a flat vector), and the agents' hidden states `h_t^i` (detached,
//! as JaxMARL's `stop_gradient`); `L` blocks; then with `z_0` = output token 0 and `z_i`
//! = the agents' output tokens: `W1 = |z_i|` (`[N, H]`), `b1 = z_0`, `W2 = |z_0|`,
//! `b2 = Linear(relu(z_0))`, `Q_tot = elu(q · W1 + b1) · W2 + b2` — monotonic in every
//! `Q_i`.
//!
//! Differences from JaxMARL, on purpose: no BatchNorm in the embedders (`SCALE_INPUTS`:
//! its running statistics would make a run depend on batch composition in a way a resume
//! cannot replay cheaply), exact softmax attention instead of the Performer ("fast")
//! attention, attention projections with biases (PyTorch's `nn.MultiheadAttention`
//! layout, which `crate::model::EncoderLayer` reads), and the standard post-norm block
//! (JaxMARL's block adds `x + dropout(x)` after each norm, which at dropout 0 doubles `x`).

use burn::module::Module;
use burn::tensor::activation::{elu, relu, softmax};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::model::Src;
use crate::model::{BuildError, Dense, EncoderLayer, NamedTensor, push_dense, push_norm};

/// Metadata key of an entity agent's config in `model.safetensors`.
pub const ENTITY_CONFIG_KEY: &str = "agtrl_entity_agent";

pub use crate::config::QFrom;

/// Sizes of the entity transformer agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EntityConfig {
    /// Features per entity row D.
    pub feat: usize,
    /// Token width H (also the hidden state).
    pub hidden: usize,
    /// Attention heads.
    pub heads: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// FFN width.
    pub ffn: usize,
    /// Actions.
    pub n_actions: usize,
    /// Which output token feeds the Q head.
    #[serde(default)]
    pub q_from: QFrom,
}

/// The tensor names and `[out, in]` shapes of `layers` post-norm blocks of width `h`, FFN
/// `f`, named `{scope}layers.{l}.*` as PyTorch's `nn.TransformerEncoderLayer`.
fn block_names(
    out: &mut Vec<(String, Vec<usize>)>,
    scope: &str,
    layers: usize,
    h: usize,
    f: usize,
) {
    for l in 0..layers {
        let p = format!("{scope}layers.{l}");
        out.push((format!("{p}.self_attn.in_proj_weight"), vec![3 * h, h]));
        out.push((format!("{p}.self_attn.in_proj_bias"), vec![3 * h]));
        out.push((format!("{p}.self_attn.out_proj.weight"), vec![h, h]));
        out.push((format!("{p}.self_attn.out_proj.bias"), vec![h]));
        out.push((format!("{p}.linear1.weight"), vec![f, h]));
        out.push((format!("{p}.linear1.bias"), vec![f]));
        out.push((format!("{p}.linear2.weight"), vec![h, f]));
        out.push((format!("{p}.linear2.bias"), vec![h]));
        for nm in ["norm1", "norm2"] {
            out.push((format!("{p}.{nm}.weight"), vec![h]));
            out.push((format!("{p}.{nm}.bias"), vec![h]));
        }
    }
}

fn load_blocks(src: &Src<'_>, layers: usize) -> Result<Vec<EncoderLayer>, BuildError> {
    let s = src.scope;
    (0..layers)
        .map(|l| {
            Ok(EncoderLayer {
                in_proj: Some(src.dense_named(
                    &format!("{s}layers.{l}.self_attn.in_proj_weight"),
                    &format!("{s}layers.{l}.self_attn.in_proj_bias"),
                )?),
                out_proj: Some(src.dense(&format!("layers.{l}.self_attn.out_proj"))?),
                message: None,
                linear1: src.dense(&format!("layers.{l}.linear1"))?,
                linear2: src.dense(&format!("layers.{l}.linear2"))?,
                norm1: src.norm(&format!("layers.{l}.norm1"))?,
                norm2: src.norm(&format!("layers.{l}.norm2"))?,
            })
        })
        .collect()
}

fn push_blocks(out: &mut Vec<NamedTensor>, scope: &str, layers: &[EncoderLayer]) {
    for (l, b) in layers.iter().enumerate() {
        let p = format!("{scope}layers.{l}");
        if let Some(d) = &b.in_proj {
            push_dense(
                out,
                &format!("{p}.self_attn.in_proj_weight"),
                &format!("{p}.self_attn.in_proj_bias"),
                d,
            );
        }
        if let Some(d) = &b.out_proj {
            push_dense(
                out,
                &format!("{p}.self_attn.out_proj.weight"),
                &format!("{p}.self_attn.out_proj.bias"),
                d,
            );
        }
        for (nm, d) in [("linear1", &b.linear1), ("linear2", &b.linear2)] {
            push_dense(
                out,
                &format!("{p}.{nm}.weight"),
                &format!("{p}.{nm}.bias"),
                d,
            );
        }
        push_norm(out, &format!("{p}.norm1"), &b.norm1);
        push_norm(out, &format!("{p}.norm2"), &b.norm2);
    }
}

/// Multiply-adds of `layers` blocks over `t` tokens of width `h`, FFN `f`, the last block
/// computing its first `last_rows` tokens only (as [`block`] runs them): keys and values
/// for every token, queries, scores, context, output projection and FFN for the output rows.
fn block_macs(layers: usize, t: usize, h: usize, f: usize, last_rows: usize) -> usize {
    let one = |k: usize| t * h * 2 * h + k * h * h + 2 * k * t * h + k * h * h + 2 * k * h * f;
    (0..layers)
        .map(|l| one(if l + 1 == layers { last_rows.min(t) } else { t }))
        .sum()
}

/// One post-norm block (PyTorch's `TransformerEncoderLayer`, as
/// [`EncoderLayer::forward`] computes it) with full attention — every token attends to every
/// token, so no mask is built — returning only the first `out_rows` tokens: queries, the
/// attention output, the FFN and the norms run for those rows alone (the last block needs
/// only the tokens read after it).
///
/// # Shapes
/// - x: `[B, T, H]` → `[B, out_rows, H]`
fn block(layer: &EncoderLayer, x: Tensor<3>, heads: usize, out_rows: usize) -> Tensor<3> {
    let [b, t, h] = x.dims();
    let k = out_rows.min(t);
    let dh = h / heads;
    let (Some(in_proj), Some(out_proj)) = (&layer.in_proj, &layer.out_proj) else {
        unreachable!("entity blocks are built with attention projections")
    };
    let x0 = if k == t {
        x.clone()
    } else {
        x.clone().narrow(1, 0, k)
    };
    let qkv = in_proj.forward(x); // [B, T, 3H]
    let split = |z: Tensor<3>, rows: usize| -> Tensor<4> {
        z.reshape([b, rows, heads, dh]).swap_dims(1, 2)
    };
    let q = split(qkv.clone().narrow(1, 0, k).narrow(2, 0, h), k); // [B, heads, k, dh]
    let keys = split(qkv.clone().narrow(2, h, h), t);
    let v = split(qkv.narrow(2, 2 * h, h), t);
    let scores = q.matmul(keys.swap_dims(2, 3)) / (dh as f64).sqrt(); // [B, heads, k, T]
    let ctx = softmax(scores, 3)
        .matmul(v)
        .swap_dims(1, 2)
        .reshape([b, k, h]);
    let x = layer.norm1.forward(x0 + out_proj.forward(ctx));
    let ff = layer
        .linear2
        .forward(relu(layer.linear1.forward(x.clone())));
    layer.norm2.forward(x + ff)
}

impl EntityConfig {
    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("feat", self.feat),
            ("hidden", self.hidden),
            ("heads", self.heads),
            ("layers", self.layers),
            ("ffn", self.ffn),
            ("n_actions", self.n_actions),
        ] {
            if v == 0 {
                return Err(format!("entity agent {name} must be > 0"));
            }
        }
        if !self.hidden.is_multiple_of(self.heads) {
            return Err(format!(
                "entity agent hidden ({}) must be divisible by its heads ({})",
                self.hidden, self.heads
            ));
        }
        Ok(())
    }

    /// The tensor names and `[out, in]` shapes, in id order.
    pub fn names(&self) -> Vec<(String, Vec<usize>)> {
        let (d, h, a) = (self.feat, self.hidden, self.n_actions);
        let mut out = vec![
            ("embed.weight".to_string(), vec![h, d]),
            ("embed.bias".to_string(), vec![h]),
        ];
        block_names(&mut out, "", self.layers, h, self.ffn);
        out.push(("head.weight".into(), vec![a, h]));
        out.push(("head.bias".into(), vec![a]));
        out
    }

    /// Parameter count.
    pub fn params(&self) -> usize {
        self.names()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }

    /// Multiply-adds of one agent's step over `rows` entity rows.
    pub fn macs(&self, rows: usize) -> usize {
        let h = self.hidden;
        let keep = match self.q_from {
            QFrom::Hidden => 1,
            QFrom::SelfToken => 2,
        };
        rows * self.feat * h
            + block_macs(self.layers, rows + 1, h, self.ffn, keep)
            + h * self.n_actions
    }
}

/// The entity transformer agent (TransfQMix's, or UPDeT's with [`QFrom::SelfToken`]).
#[derive(Module, Debug)]
pub struct EntityAgent {
    /// Entity embedding D → H.
    pub embed: Dense,
    /// Post-norm transformer blocks over `[h, entities...]`.
    pub layers: Vec<EncoderLayer>,
    /// Q head H → A.
    pub head: Dense,
    hidden: usize,
    heads: usize,
    self_token: bool,
}

impl EntityAgent {
    /// Builds the agent from its named tensors (other names are ignored); parameter ids are
    /// `id_base + index` in [`EntityConfig::names`] order.
    pub fn from_tensors(
        cfg: &EntityConfig,
        tensors: &[NamedTensor],
        id_base: u64,
        device: &Device,
    ) -> Result<Self, BuildError> {
        cfg.validate().map_err(BuildError::Config)?;
        let names = cfg.names();
        let src = Src {
            scope: "",
            tensors,
            names: &names,
            id_base,
            device,
        };
        Ok(EntityAgent {
            embed: src.dense("embed")?,
            layers: load_blocks(&src, cfg.layers)?,
            head: src.dense("head")?,
            hidden: cfg.hidden,
            heads: cfg.heads,
            self_token: cfg.q_from == QFrom::SelfToken,
        })
    }

    /// The weights, in [`EntityConfig::names`] order.
    pub fn to_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        push_dense(&mut out, "embed.weight", "embed.bias", &self.embed);
        push_blocks(&mut out, "", &self.layers);
        push_dense(&mut out, "head.weight", "head.bias", &self.head);
        out
    }

    /// Hidden size H.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// One step for `M` agents.
    ///
    /// # Shapes
    /// - x: `[M, R, D]` entity rows, h: `[M, H]` → (Q `[M, A]`, h' `[M, H]`)
    pub fn step(&self, x: Tensor<3>, h: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let [m, r, _] = x.dims();
        let hd = self.hidden;
        let emb = self.embed.forward(x); // [M, R, H]
        let mut z = Tensor::cat(vec![h.reshape([m, 1, hd]), emb], 1); // [M, R+1, H]
        // After the last block only the hidden token (and, for UPDeT, the self token) is
        // read.
        let last = self.layers.len().saturating_sub(1);
        let keep = if self.self_token { 2 } else { 1 };
        for (l, layer) in self.layers.iter().enumerate() {
            let rows = if l == last { keep } else { r + 1 };
            z = block(layer, z, self.heads, rows);
        }
        let h_new: Tensor<2> = z.clone().narrow(1, 0, 1).reshape([m, hd]);
        let q_in = if self.self_token {
            z.narrow(1, 1, 1).reshape([m, hd])
        } else {
            h_new.clone()
        };
        (self.head.forward(q_in), h_new)
    }

    /// Whole episodes from a zero hidden state.
    ///
    /// # Shapes
    /// - x: `[B, T, N, R, D]` → (Q `[B·T·N, A]`, hidden `[B·T·N, H]`), rows in
    ///   (episode, step, agent) order
    pub fn unroll(&self, x: Tensor<5>) -> (Tensor<2>, Tensor<2>) {
        let [b, t, n, r, d] = x.dims();
        let hd = self.hidden;
        let device = x.device();
        let mut h = Tensor::<2>::zeros([b * n, hd], &device);
        let (mut qs, mut hs) = (Vec::with_capacity(t), Vec::with_capacity(t));
        for k in 0..t {
            let xk: Tensor<3> = x.clone().narrow(1, k, 1).reshape([b * n, r, d]);
            let (q, h2) = self.step(xk, h);
            let a = q.dims()[1];
            qs.push(q.reshape([b, 1, n, a]));
            hs.push(h2.clone().reshape([b, 1, n, hd]));
            h = h2;
        }
        let q: Tensor<4> = Tensor::cat(qs, 1);
        let a = q.dims()[3];
        let hh: Tensor<4> = Tensor::cat(hs, 1);
        (q.reshape([b * t * n, a]), hh.reshape([b * t * n, hd]))
    }
}

/// The mixer's tensor names and `[out, in]` shapes: entity features `d`, width `h`,
/// `layers` blocks with FFN `f`.
pub fn mixer_names(d: usize, h: usize, layers: usize, f: usize) -> Vec<(String, Vec<usize>)> {
    let mut out = vec![
        ("mixer.state_embed.weight".to_string(), vec![h, d]),
        ("mixer.state_embed.bias".to_string(), vec![h]),
    ];
    block_names(&mut out, "mixer.", layers, h, f);
    out.push(("mixer.b2.weight".into(), vec![1, h]));
    out.push(("mixer.b2.bias".into(), vec![1]));
    out
}

/// Multiply-adds of one mixer step (one `Q_tot`) over `k` state entities and `n` agents.
pub fn mixer_macs(d: usize, h: usize, layers: usize, f: usize, k: usize, n: usize) -> usize {
    k * d * h + block_macs(layers, 1 + k + n, h, f, 1 + n) + h + n * h + h
}

/// TransfQMix's recurrent transformer mixer.
#[derive(Module, Debug)]
pub struct TransfMixer {
    /// State entity embedding D → H.
    pub state_embed: Dense,
    /// Post-norm transformer blocks over `[h_mix, entities..., agents...]`.
    pub layers: Vec<EncoderLayer>,
    /// `b2`: H → 1 on `relu(z_0)`.
    pub b2: Dense,
    heads: usize,
}

impl TransfMixer {
    /// Builds the mixer from `mixer.*` tensors of [`mixer_names`].
    pub(crate) fn load(src: &Src<'_>, layers: usize, heads: usize) -> Result<Self, BuildError> {
        Ok(TransfMixer {
            state_embed: src.dense("state_embed")?,
            layers: load_blocks(src, layers)?,
            b2: src.dense("b2")?,
            heads,
        })
    }

    /// The weights, in [`mixer_names`] order.
    pub fn to_tensors(&self, out: &mut Vec<NamedTensor>) {
        push_dense(
            out,
            "mixer.state_embed.weight",
            "mixer.state_embed.bias",
            &self.state_embed,
        );
        push_blocks(out, "mixer.", &self.layers);
        push_dense(out, "mixer.b2.weight", "mixer.b2.bias", &self.b2);
    }

    /// `Q_tot` of `M = B·T` samples laid out (sequence, step), the mixer's recurrent token
    /// starting from zeros at each sequence's first step.
    ///
    /// # Shapes
    /// - q: `[M, N]` chosen per-agent Q values; h: `[M, N, H]` the agents' hidden states
    /// - entities: `[M, K, D]` state entity rows; `steps` = T (divides M)
    /// - output: `[M]`
    pub fn forward(
        &self,
        q: Tensor<2>,
        h: Tensor<3>,
        entities: Tensor<3>,
        steps: usize,
    ) -> Tensor<1> {
        let [m, n] = q.dims();
        let [_, k, d] = entities.dims();
        let hd = h.dims()[2];
        let t = steps.max(1);
        let b = m / t;
        let device = q.device();
        let q = q.reshape([b, t, n]);
        let h = h.reshape([b, t, n, hd]);
        let emb = self.state_embed.forward(entities.reshape([b, t, k, d])); // [B, T, K, H]
        let last = self.layers.len().saturating_sub(1);
        let mut carry = Tensor::<3>::zeros([b, 1, hd], &device);
        let mut out = Vec::with_capacity(t);
        for s in 0..t {
            let es: Tensor<3> = emb.clone().narrow(1, s, 1).reshape([b, k, hd]);
            let hs: Tensor<3> = h.clone().narrow(1, s, 1).reshape([b, n, hd]);
            // Token order [h_mix, agents, entities] (attention has no positions, so the
            // order changes nothing): after the last block only the first 1 + N are read.
            let mut z = Tensor::cat(vec![carry, hs, es], 1); // [B, 1+N+K, H]
            for (l, layer) in self.layers.iter().enumerate() {
                let rows = if l == last { 1 + n } else { 1 + n + k };
                z = block(layer, z, self.heads, rows);
            }
            let main = z.clone().narrow(1, 0, 1); // [B, 1, H]
            let w1 = z.narrow(1, 1, n).abs(); // [B, N, H]
            let w2 = main.clone().abs().reshape([b, hd, 1]);
            let b2: Tensor<3> = self.b2.forward(relu(main.clone())); // [B, 1, 1]
            let qs: Tensor<3> = q.clone().narrow(1, s, 1); // [B, 1, N]
            let hidden = elu(qs.matmul(w1) + main.clone(), 1.0); // [B, 1, H]
            out.push((hidden.matmul(w2) + b2).reshape([b, 1]));
            carry = main;
        }
        Tensor::cat(out, 1).reshape([m])
    }
}
