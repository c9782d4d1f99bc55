//! The AGTRL policy and the centralised critic in burn.
//!
//! The policy computes exactly what the PyTorch reference `agtrl-core/fixtures/agtrl_reference.py` computes (and what
//! agtrl-core's f32 path computes): `x = relu(embed(obs))`, then per layer a post-norm
//! transformer block (`x = norm1(x + attn(x))`, `x = norm2(x + linear2(relu(linear1(x))))`,
//! LayerNorm eps 1e-5), and `q = head(x[:, 0])`. The policy is `softmax(q)` with unavailable
//! actions masked (paper Eq. 12).
//!
//! Ablations are switches on this one code path ([`Attention`], [`PolicyConfig::graph`]):
//! uniform weights over the allowed keys ("w/o Adaptive"), mean aggregation per Eq. 2
//! ("w/o Transformer"), or an MLP over the flat mpe2-layout vector ("w/o Graph").
//!
//! Parameters get stable [`ParamId`]s (their index in [`param_names`] order), so an optimizer
//! state saved in a checkpoint lines up with a model rebuilt from the same weights.

use burn::module::{Module, Param, ParamId};
use burn::tensor::activation::{relu, softmax};
use burn::tensor::{Bool, Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

/// How a transformer layer mixes its rows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Attention {
    /// Masked multi-head softmax attention (paper Eq. 11): the AGTRL default.
    #[default]
    Softmax,
    /// Every allowed key gets the same weight ("w/o Adaptive"); projections are kept.
    Uniform,
    /// Mean aggregation message passing per Eq. 2 ("w/o Transformer"), as agtrl-core reads
    /// it (FORMAT.md §4): `mix = relu(W_msg (x_v + mean_{u∈N(v)} x_u) + b_msg)` over the
    /// allowed rows other than v itself (0 when there are none), with its own tensors
    /// `layers.{l}.message.{weight,bias}` in place of the attention projections.
    Mean,
}

impl Attention {
    /// Numeric code of the attention kind (as the weight format stores it).
    pub fn code(self) -> usize {
        match self {
            Attention::Softmax => 0,
            Attention::Uniform => 1,
            Attention::Mean => 2,
        }
    }
}

/// Hyperparameters of the policy network (plain data, saved beside every run).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Features per entity row (role flags included).
    pub feat_dim: usize,
    /// Hidden size H.
    pub hidden: usize,
    /// Attention heads (H must be divisible by it).
    pub heads: usize,
    /// Transformer layers.
    pub layers: usize,
    /// Feed-forward width.
    pub ffn: usize,
    /// Number of discrete actions.
    pub n_actions: usize,
    /// Rows R per observation.
    pub max_rows: usize,
    /// Row mixing of each layer.
    pub attention: Attention,
    /// `false` = "w/o Graph": an MLP (embed → ReLU → `layers` hidden ReLU layers → head) over
    /// the flat mpe2-layout vector of length `feat_dim` (rows = 1).
    pub graph: bool,
}

impl PolicyConfig {
    /// The paper's defaults (hidden 32, 4 heads, 2 blocks, FFN 64) for the given sizes.
    pub fn paper(feat_dim: usize, max_rows: usize, n_actions: usize) -> Self {
        PolicyConfig {
            feat_dim,
            hidden: 32,
            heads: 4,
            layers: 2,
            ffn: 64,
            n_actions,
            max_rows,
            attention: Attention::Softmax,
            graph: true,
        }
    }

    /// Checks the sizes; returns a message naming the first bad one.
    pub fn validate(&self) -> Result<(), String> {
        let nz = [
            ("feat_dim", self.feat_dim),
            ("hidden", self.hidden),
            ("heads", self.heads),
            ("ffn", self.ffn),
            ("n_actions", self.n_actions),
            ("max_rows", self.max_rows),
        ];
        for (name, v) in nz {
            if v == 0 {
                return Err(format!("{name} must be > 0"));
            }
        }
        if !self.hidden.is_multiple_of(self.heads) {
            return Err(format!(
                "hidden ({}) must be divisible by heads ({})",
                self.hidden, self.heads
            ));
        }
        Ok(())
    }
}

/// A linear layer stored as burn stores it: weight `[in, out]`, bias `[out]`.
#[derive(Module, Debug)]
pub struct Dense {
    /// Weight `[d_in, d_out]`.
    pub weight: Param<Tensor<2>>,
    /// Bias `[d_out]`.
    pub bias: Param<Tensor<1>>,
}

impl Dense {
    /// # Shapes
    /// - x: `[..., d_in]` → `[..., d_out]`
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        burn::tensor::module::linear(x, self.weight.val(), Some(self.bias.val()))
    }
}

/// LayerNorm over the last axis, eps 1e-5, biased variance (as PyTorch).
#[derive(Module, Debug)]
pub struct Norm {
    /// Scale `[H]` (PyTorch `weight`).
    pub gamma: Param<Tensor<1>>,
    /// Shift `[H]` (PyTorch `bias`).
    pub beta: Param<Tensor<1>>,
}

impl Norm {
    /// # Shapes
    /// - x: `[B, R, H]` → `[B, R, H]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let (var, mean) = x.clone().var_mean_bias(2);
        let x = (x - mean) / (var + 1e-5).sqrt();
        x * self.gamma.val().unsqueeze::<3>() + self.beta.val().unsqueeze::<3>()
    }
}

/// One post-norm transformer encoder layer (PyTorch `TransformerEncoderLayer`, ReLU, dropout 0).
#[derive(Module, Debug)]
pub struct EncoderLayer {
    /// Packed q/k/v projection `[H, 3H]` (PyTorch `self_attn.in_proj_*`, packed `[3H, H]`);
    /// absent for [`Attention::Mean`].
    pub in_proj: Option<Dense>,
    /// Attention output projection `[H, H]`; absent for [`Attention::Mean`].
    pub out_proj: Option<Dense>,
    /// Message projection `[H, H]` of [`Attention::Mean`] (`layers.{l}.message.*`).
    pub message: Option<Dense>,
    /// FFN up `[H, ffn]`.
    pub linear1: Dense,
    /// FFN down `[ffn, H]`.
    pub linear2: Dense,
    /// Post-attention norm.
    pub norm1: Norm,
    /// Post-FFN norm.
    pub norm2: Norm,
}

/// Precomputed per-batch attention masks, shared by every layer.
#[derive(Clone, Debug)]
pub enum Masks {
    /// `true` where the key is blocked, `[B, heads, R, R]`.
    Softmax(Tensor<4, Bool>),
    /// Uniform weights over allowed keys, `[B, heads, R, R]`.
    Uniform(Tensor<4>),
    /// Mean over allowed rows other than self, `[B, R, R]` (rows with none are all 0).
    Mean(Tensor<3>),
}

impl Masks {
    /// Builds the masks of `attention` from `allow` `[B, R, R]` (row j may attend to key k).
    pub fn new(allow: Tensor<3, Bool>, heads: usize, attention: usize) -> Self {
        let [b, r, _] = allow.dims();
        if attention == Attention::Mean.code() {
            let device = allow.device();
            let eye = Tensor::<2>::eye(r, &device).unsqueeze::<3>();
            let nb = allow.float() * (eye.neg() + 1.0);
            let count = nb.clone().sum_dim(2).clamp_min(1.0);
            return Masks::Mean(nb / count);
        }
        let allow4: Tensor<4, Bool> = allow.unsqueeze_dim::<4>(1).expand([b, heads, r, r]);
        if attention == Attention::Uniform.code() {
            let f = allow4.float();
            let count = f.clone().sum_dim(3).clamp_min(1.0);
            Masks::Uniform(f / count)
        } else {
            Masks::Softmax(allow4.bool_not())
        }
    }
}

impl EncoderLayer {
    /// # Shapes
    /// - x: `[B, R, H]` → `[B, R, H]`
    pub fn forward(&self, x: Tensor<3>, masks: &Masks, heads: usize) -> Tensor<3> {
        self.forward_weights(x, masks, heads).0
    }

    /// [`EncoderLayer::forward`] and the weights each row gave every row: the attention
    /// probabilities `[B, heads, R, R]` (query rows × key rows), or for
    /// [`Attention::Mean`] the mean-aggregation matrix as `[B, 1, R, R]`.
    pub fn forward_weights(
        &self,
        x: Tensor<3>,
        masks: &Masks,
        heads: usize,
    ) -> (Tensor<3>, Tensor<4>) {
        let [b, r, h] = x.dims();
        let dh = h / heads;
        let mix = match (masks, &self.in_proj, &self.out_proj, &self.message) {
            (Masks::Mean(nb), _, _, Some(message)) => {
                // Eq. 2: relu(W (x_v + mean of the neighbours' x_u) + b).
                let mean = nb.clone().matmul(x.clone());
                (
                    relu(message.forward(x.clone() + mean)),
                    nb.clone().unsqueeze_dim::<4>(1),
                )
            }
            (masks, Some(in_proj), Some(out_proj), _) => {
                let qkv = in_proj.forward(x.clone()); // [B, R, 3H]
                let split =
                    |t: Tensor<3>| -> Tensor<4> { t.reshape([b, r, heads, dh]).swap_dims(1, 2) };
                let v = split(qkv.clone().narrow(2, 2 * h, h)); // [B, heads, R, dh]
                let weights = match masks {
                    Masks::Softmax(blocked) => {
                        let q = split(qkv.clone().narrow(2, 0, h));
                        let k = split(qkv.narrow(2, h, h));
                        let scores = q.matmul(k.swap_dims(2, 3)) / (dh as f64).sqrt(); // [B, heads, R, R]
                        softmax(scores.mask_fill(blocked.clone(), f32::NEG_INFINITY), 3)
                    }
                    Masks::Uniform(w) => w.clone(),
                    Masks::Mean(_) => unreachable!("mean layers carry a message projection"),
                };
                let ctx = weights.clone().matmul(v).swap_dims(1, 2).reshape([b, r, h]);
                (out_proj.forward(ctx), weights)
            }
            _ => unreachable!("Policy::from_tensors builds every layer for its attention kind"),
        };
        let (mix, weights) = mix;
        let x = self.norm1.forward(x + mix);
        let ff = self.linear2.forward(relu(self.linear1.forward(x.clone())));
        (self.norm2.forward(x + ff), weights)
    }

    /// The layer's output for row 0 only (queries from row 0, keys/values from every row):
    /// what the last layer feeds the head. Equal to `forward(..).narrow(1, 0, 1)`; it skips
    /// the attention output, FFN and norms of the other rows (≈ a quarter of a training step).
    ///
    /// # Shapes
    /// - x: `[B, R, H]` → `[B, 1, H]`
    pub fn forward_row0(&self, x: Tensor<3>, masks: &Masks, heads: usize) -> Tensor<3> {
        let [b, r, h] = x.dims();
        let dh = h / heads;
        let x0 = x.clone().narrow(1, 0, 1); // [B, 1, H]
        let mix = match (masks, &self.in_proj, &self.out_proj, &self.message) {
            (Masks::Mean(nb), _, _, Some(message)) => {
                let mean = nb.clone().narrow(1, 0, 1).matmul(x); // [B, 1, H]
                relu(message.forward(x0.clone() + mean))
            }
            (masks, Some(in_proj), Some(out_proj), _) => {
                let qkv = in_proj.forward(x); // [B, R, 3H]
                let v = qkv
                    .clone()
                    .narrow(2, 2 * h, h)
                    .reshape([b, r, heads, dh])
                    .swap_dims(1, 2); // [B, heads, R, dh]
                let weights = match masks {
                    Masks::Softmax(blocked) => {
                        let q = qkv
                            .clone()
                            .narrow(1, 0, 1)
                            .narrow(2, 0, h)
                            .reshape([b, 1, heads, dh])
                            .swap_dims(1, 2); // [B, heads, 1, dh]
                        let k = qkv
                            .narrow(2, h, h)
                            .reshape([b, r, heads, dh])
                            .swap_dims(1, 2);
                        let scores = q.matmul(k.swap_dims(2, 3)) / (dh as f64).sqrt(); // [B, heads, 1, R]
                        softmax(
                            scores.mask_fill(blocked.clone().narrow(2, 0, 1), f32::NEG_INFINITY),
                            3,
                        )
                    }
                    Masks::Uniform(w) => w.clone().narrow(2, 0, 1),
                    Masks::Mean(_) => unreachable!("mean layers carry a message projection"),
                };
                let ctx = weights.matmul(v).swap_dims(1, 2).reshape([b, 1, h]);
                out_proj.forward(ctx)
            }
            _ => unreachable!("Policy::from_tensors builds every layer for its attention kind"),
        };
        let x = self.norm1.forward(x0 + mix);
        let ff = self.linear2.forward(relu(self.linear1.forward(x.clone())));
        self.norm2.forward(x + ff)
    }
}

/// The AGTRL policy network (decentralised actor, parameters shared by all agents).
#[derive(Module, Debug)]
pub struct Policy {
    /// Row embedding `[D, H]`.
    pub embed: Dense,
    /// Transformer layers (graph mode) or hidden MLP layers stored as `linear1` (w/o Graph).
    pub layers: Vec<EncoderLayer>,
    /// MLP hidden layers for "w/o Graph" (empty in graph mode).
    pub mlp: Vec<Dense>,
    /// Q head `[H, A]`.
    pub head: Dense,
    heads: usize,
    attention: usize,
}

impl Policy {
    /// Q values for a batch of observations.
    ///
    /// # Shapes
    /// - obs: `[B, R, D]` (graph mode) or `[B, 1, D]` (w/o Graph, the flat vector)
    /// - allow: `[B, R, R]`
    /// - output: `[B, A]`
    pub fn forward(&self, obs: Tensor<3>, allow: Tensor<3, Bool>) -> Tensor<2> {
        let [b, _, _] = obs.dims();
        let mut x = relu(self.embed.forward(obs)); // [B, R, H]
        if self.mlp.is_empty() {
            let masks = Masks::new(allow, self.heads, self.attention);
            // Only row 0 reaches the head: the last layer computes that row alone.
            let last = self.layers.len().saturating_sub(1);
            for (l, layer) in self.layers.iter().enumerate() {
                x = if l == last {
                    layer.forward_row0(x, &masks, self.heads)
                } else {
                    layer.forward(x, &masks, self.heads)
                };
            }
        } else {
            for layer in &self.mlp {
                x = relu(layer.forward(x));
            }
        }
        let h = x.dims()[2];
        let row0: Tensor<2> = x.narrow(1, 0, 1).reshape([b, h]);
        self.head.forward(row0)
    }

    /// The weights of every layer for a batch of observations (every row of every layer
    /// computed, as [`EncoderLayer::forward`] does): one `[B, heads, R, R]` tensor per layer
    /// (query rows × key rows; `[B, 1, R, R]` for mean aggregation). Empty for w/o Graph,
    /// whose MLP has no rows.
    pub fn attention(&self, obs: Tensor<3>, allow: Tensor<3, Bool>) -> Vec<Tensor<4>> {
        if !self.mlp.is_empty() {
            return Vec::new();
        }
        let mut x = relu(self.embed.forward(obs));
        let masks = Masks::new(allow, self.heads, self.attention);
        let mut out = Vec::with_capacity(self.layers.len());
        for layer in &self.layers {
            let (next, w) = layer.forward_weights(x, &masks, self.heads);
            x = next;
            out.push(w);
        }
        out
    }
}

/// Centralised critic: an MLP over the (agent-specific) global state, `V(s, i)`.
#[derive(Module, Debug)]
pub struct Critic {
    /// Hidden layers.
    pub hidden: Vec<Dense>,
    /// Value head `[H, 1]`.
    pub out: Dense,
}

impl Critic {
    /// # Shapes
    /// - state: `[B, S]` → `[B]`
    pub fn forward(&self, state: Tensor<2>) -> Tensor<1> {
        let mut x = state;
        for layer in &self.hidden {
            x = relu(layer.forward(x));
        }
        let b = x.dims()[0];
        self.out.forward(x).reshape([b])
    }
}

/// Actor and critic trained together (one optimizer).
#[derive(Module, Debug)]
pub struct ActorCritic {
    /// The decentralised actor.
    pub policy: Policy,
    /// The centralised critic.
    pub critic: Critic,
}

/// A named f32 tensor in PyTorch layout (Linear weights `[out, in]`), the interchange unit.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    /// PyTorch state_dict name.
    pub name: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// Row-major values.
    pub data: Vec<f32>,
}

/// SplitMix64: the deterministic initialiser's source (the same seed gives the same weights).
#[derive(Clone, Debug)]
pub struct SplitMix(u64);

impl SplitMix {
    /// Seeded generator.
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }
    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1) with 24 bits.
    pub fn next_f32(&mut self) -> f32 {
        (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32
    }
    /// Uniform in [0, 1) with 53 bits.
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// The PyTorch state_dict names and shapes of a policy, in a fixed order (the order defines
/// the stable [`ParamId`]s).
pub fn param_names(cfg: &PolicyConfig) -> Vec<(String, Vec<usize>)> {
    let (d, h, f, a) = (cfg.feat_dim, cfg.hidden, cfg.ffn, cfg.n_actions);
    let mut out = vec![
        ("embed.weight".to_string(), vec![h, d]),
        ("embed.bias".to_string(), vec![h]),
    ];
    if cfg.graph {
        for l in 0..cfg.layers {
            let p = format!("layers.{l}");
            if cfg.attention == Attention::Mean {
                out.push((format!("{p}.message.weight"), vec![h, h]));
                out.push((format!("{p}.message.bias"), vec![h]));
            } else {
                out.push((format!("{p}.self_attn.in_proj_weight"), vec![3 * h, h]));
                out.push((format!("{p}.self_attn.in_proj_bias"), vec![3 * h]));
                out.push((format!("{p}.self_attn.out_proj.weight"), vec![h, h]));
                out.push((format!("{p}.self_attn.out_proj.bias"), vec![h]));
            }
            out.push((format!("{p}.linear1.weight"), vec![f, h]));
            out.push((format!("{p}.linear1.bias"), vec![f]));
            out.push((format!("{p}.linear2.weight"), vec![h, f]));
            out.push((format!("{p}.linear2.bias"), vec![h]));
            out.push((format!("{p}.norm1.weight"), vec![h]));
            out.push((format!("{p}.norm1.bias"), vec![h]));
            out.push((format!("{p}.norm2.weight"), vec![h]));
            out.push((format!("{p}.norm2.bias"), vec![h]));
        }
    } else {
        for l in 0..cfg.layers {
            out.push((format!("mlp.{l}.weight"), vec![h, h]));
            out.push((format!("mlp.{l}.bias"), vec![h]));
        }
    }
    out.push(("head.weight".to_string(), vec![a, h]));
    out.push(("head.bias".to_string(), vec![a]));
    out
}

/// Critic parameter names (`critic.{i}.weight` `[out, in]`), after the policy's.
pub fn critic_names(state_dim: usize, hidden: usize, layers: usize) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    let mut d_in = state_dim;
    for l in 0..layers {
        out.push((format!("critic.{l}.weight"), vec![hidden, d_in]));
        out.push((format!("critic.{l}.bias"), vec![hidden]));
        d_in = hidden;
    }
    out.push((format!("critic.{layers}.weight"), vec![1, d_in]));
    out.push((format!("critic.{layers}.bias"), vec![1]));
    out
}

/// Random initial tensors in PyTorch layout: uniform ±1/sqrt(fan_in) for weights (the head
/// scaled by `head_gain`, so the first policy is near uniform), zero biases, LayerNorm (1, 0).
pub fn init_tensors(
    names: &[(String, Vec<usize>)],
    rng: &mut SplitMix,
    head_gain: f32,
) -> Vec<NamedTensor> {
    names
        .iter()
        .map(|(name, shape)| {
            let n: usize = shape.iter().product();
            let data = if name.contains("norm") && name.ends_with("weight") {
                vec![1.0; n]
            } else if shape.len() == 1 || name.ends_with("bias") {
                vec![0.0; n]
            } else {
                let fan_in = shape[1] as f32;
                let gain = if name.starts_with("head.") {
                    head_gain
                } else {
                    1.0
                };
                let bound = gain / fan_in.sqrt();
                (0..n)
                    .map(|_| (rng.next_f32() * 2.0 - 1.0) * bound)
                    .collect()
            };
            NamedTensor {
                name: name.clone(),
                shape: shape.clone(),
                data,
            }
        })
        .collect()
}

/// Errors building a module from named tensors.
#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum BuildError {
    /// A tensor the config needs is absent.
    #[error("missing tensor `{0}`")]
    Missing(String),
    /// A tensor has the wrong shape.
    #[error("tensor `{name}` has shape {got:?}, expected {want:?}")]
    Shape {
        /// Tensor name.
        name: String,
        /// Shape found.
        got: Vec<usize>,
        /// Shape the config implies.
        want: Vec<usize>,
    },
    /// A tensor the config doesn't use is present.
    #[error("unexpected tensor `{0}`")]
    Extra(String),
    /// A value is NaN or infinite.
    #[error("tensor `{0}` holds a non-finite value")]
    NonFinite(String),
    /// The config itself is invalid.
    #[error("invalid config: {0}")]
    Config(String),
}

struct Source<'a> {
    tensors: &'a [NamedTensor],
    device: &'a Device,
    id_base: u64,
    order: Vec<String>,
}

impl Source<'_> {
    fn get(&self, name: &str, want: &[usize]) -> Result<(&NamedTensor, u64), BuildError> {
        let t = self
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| BuildError::Missing(name.to_string()))?;
        if t.shape != want {
            return Err(BuildError::Shape {
                name: name.to_string(),
                got: t.shape.clone(),
                want: want.to_vec(),
            });
        }
        if t.data.iter().any(|v| !v.is_finite()) {
            return Err(BuildError::NonFinite(name.to_string()));
        }
        let idx = self.order.iter().position(|n| n == name).unwrap_or(0) as u64;
        Ok((t, self.id_base + idx))
    }

    fn param<const D: usize>(
        &self,
        id: u64,
        data: Vec<f32>,
        shape: [usize; D],
    ) -> Param<Tensor<D>> {
        let t = Tensor::<D>::from_data(TensorData::new(data, shape), self.device);
        let (_, value, mapper) = Param::from_tensor(t).consume();
        Param::from_mapped_value(ParamId::from(id), value, mapper)
    }

    /// A PyTorch Linear `[out, in]` (+ bias) as a burn [`Dense`] `[in, out]`.
    fn dense(&self, prefix: &str, d_out: usize, d_in: usize) -> Result<Dense, BuildError> {
        self.dense_named(
            &format!("{prefix}.weight"),
            &format!("{prefix}.bias"),
            d_out,
            d_in,
        )
    }

    fn dense_named(
        &self,
        w: &str,
        b: &str,
        d_out: usize,
        d_in: usize,
    ) -> Result<Dense, BuildError> {
        let (wt, wid) = self.get(w, &[d_out, d_in])?;
        let (bt, bid) = self.get(b, &[d_out])?;
        Ok(Dense {
            weight: self.param(wid, transpose(&wt.data, d_out, d_in), [d_in, d_out]),
            bias: self.param(bid, bt.data.clone(), [d_out]),
        })
    }

    fn norm(&self, prefix: &str, h: usize) -> Result<Norm, BuildError> {
        let (g, gid) = self.get(&format!("{prefix}.weight"), &[h])?;
        let (b, bid) = self.get(&format!("{prefix}.bias"), &[h])?;
        Ok(Norm {
            gamma: self.param(gid, g.data.clone(), [h]),
            beta: self.param(bid, b.data.clone(), [h]),
        })
    }
}

/// Row-major `[rows, cols]` → `[cols, rows]`.
pub fn transpose(data: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; data.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = data[r * cols + c];
        }
    }
    out
}

fn check_extra(
    tensors: &[NamedTensor],
    names: &[(String, Vec<usize>)],
    prefix_filter: &dyn Fn(&str) -> bool,
) -> Result<(), BuildError> {
    for t in tensors.iter().filter(|t| prefix_filter(&t.name)) {
        if !names.iter().any(|(n, _)| *n == t.name) {
            return Err(BuildError::Extra(t.name.clone()));
        }
    }
    Ok(())
}

impl Policy {
    /// Builds the policy from PyTorch-named tensors (exactly the set [`param_names`] lists).
    pub fn from_tensors(
        cfg: &PolicyConfig,
        tensors: &[NamedTensor],
        device: &Device,
    ) -> Result<Self, BuildError> {
        cfg.validate().map_err(BuildError::Config)?;
        let names = param_names(cfg);
        check_extra(tensors, &names, &|n| !n.starts_with("critic."))?;
        let src = Source {
            tensors,
            device,
            id_base: 1,
            order: names.iter().map(|(n, _)| n.clone()).collect(),
        };
        let (d, h, f, a) = (cfg.feat_dim, cfg.hidden, cfg.ffn, cfg.n_actions);
        let embed = src.dense("embed", h, d)?;
        let mut layers = Vec::new();
        let mut mlp = Vec::new();
        if cfg.graph {
            for l in 0..cfg.layers {
                let p = format!("layers.{l}");
                let mean = cfg.attention == Attention::Mean;
                layers.push(EncoderLayer {
                    in_proj: if mean {
                        None
                    } else {
                        Some(src.dense_named(
                            &format!("{p}.self_attn.in_proj_weight"),
                            &format!("{p}.self_attn.in_proj_bias"),
                            3 * h,
                            h,
                        )?)
                    },
                    out_proj: if mean {
                        None
                    } else {
                        Some(src.dense(&format!("{p}.self_attn.out_proj"), h, h)?)
                    },
                    message: if mean {
                        Some(src.dense(&format!("{p}.message"), h, h)?)
                    } else {
                        None
                    },
                    linear1: src.dense(&format!("{p}.linear1"), f, h)?,
                    linear2: src.dense(&format!("{p}.linear2"), h, f)?,
                    norm1: src.norm(&format!("{p}.norm1"), h)?,
                    norm2: src.norm(&format!("{p}.norm2"), h)?,
                });
            }
        } else {
            for l in 0..cfg.layers {
                mlp.push(src.dense(&format!("mlp.{l}"), h, h)?);
            }
        }
        let head = src.dense("head", a, h)?;
        Ok(Policy {
            embed,
            layers,
            mlp,
            head,
            heads: cfg.heads,
            attention: cfg.attention.code(),
        })
    }

    /// The weights as PyTorch-named tensors ([`param_names`] order, Linear `[out, in]`).
    pub fn to_tensors(&self, cfg: &PolicyConfig) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        push_dense(&mut out, "embed.weight", "embed.bias", &self.embed);
        for (l, layer) in self.layers.iter().enumerate() {
            let p = format!("layers.{l}");
            if let Some(m) = &layer.message {
                push_dense(
                    &mut out,
                    &format!("{p}.message.weight"),
                    &format!("{p}.message.bias"),
                    m,
                );
            }
            if let Some(d) = &layer.in_proj {
                push_dense(
                    &mut out,
                    &format!("{p}.self_attn.in_proj_weight"),
                    &format!("{p}.self_attn.in_proj_bias"),
                    d,
                );
            }
            if let Some(d) = &layer.out_proj {
                push_dense(
                    &mut out,
                    &format!("{p}.self_attn.out_proj.weight"),
                    &format!("{p}.self_attn.out_proj.bias"),
                    d,
                );
            }
            push_dense(
                &mut out,
                &format!("{p}.linear1.weight"),
                &format!("{p}.linear1.bias"),
                &layer.linear1,
            );
            push_dense(
                &mut out,
                &format!("{p}.linear2.weight"),
                &format!("{p}.linear2.bias"),
                &layer.linear2,
            );
            push_norm(&mut out, &format!("{p}.norm1"), &layer.norm1);
            push_norm(&mut out, &format!("{p}.norm2"), &layer.norm2);
        }
        for (l, d) in self.mlp.iter().enumerate() {
            push_dense(
                &mut out,
                &format!("mlp.{l}.weight"),
                &format!("mlp.{l}.bias"),
                d,
            );
        }
        push_dense(&mut out, "head.weight", "head.bias", &self.head);
        debug_assert_eq!(out.len(), param_names(cfg).len());
        out
    }
}

fn tensor_vec<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap_or_default()
}

/// Appends `d` as PyTorch-layout tensors `w` (`[out, in]`) and `b` (`[out]`).
pub(crate) fn push_dense(out: &mut Vec<NamedTensor>, w: &str, b: &str, d: &Dense) {
    let [d_in, d_out] = d.weight.val().dims();
    out.push(NamedTensor {
        name: w.to_string(),
        shape: vec![d_out, d_in],
        data: transpose(&tensor_vec(d.weight.val()), d_in, d_out),
    });
    out.push(NamedTensor {
        name: b.to_string(),
        shape: vec![d_out],
        data: tensor_vec(d.bias.val()),
    });
}

/// Appends `n` as `{p}.weight` and `{p}.bias`.
pub(crate) fn push_norm(out: &mut Vec<NamedTensor>, p: &str, n: &Norm) {
    let g = tensor_vec(n.gamma.val());
    let h = g.len();
    out.push(NamedTensor {
        name: format!("{p}.weight"),
        shape: vec![h],
        data: g,
    });
    out.push(NamedTensor {
        name: format!("{p}.bias"),
        shape: vec![h],
        data: tensor_vec(n.beta.val()),
    });
}

impl Critic {
    /// Builds the critic from `critic.*` tensors; ids continue after the policy's.
    pub fn from_tensors(
        state_dim: usize,
        hidden: usize,
        layers: usize,
        tensors: &[NamedTensor],
        id_base: u64,
        device: &Device,
    ) -> Result<Self, BuildError> {
        let names = critic_names(state_dim, hidden, layers);
        check_extra(tensors, &names, &|n| n.starts_with("critic."))?;
        let src = Source {
            tensors,
            device,
            id_base,
            order: names.iter().map(|(n, _)| n.clone()).collect(),
        };
        let mut hid = Vec::new();
        let mut d_in = state_dim;
        for l in 0..layers {
            hid.push(src.dense(&format!("critic.{l}"), hidden, d_in)?);
            d_in = hidden;
        }
        let out = src.dense(&format!("critic.{layers}"), 1, d_in)?;
        Ok(Critic { hidden: hid, out })
    }

    /// The weights as named tensors (`critic.{i}.weight` `[out, in]`).
    pub fn to_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        for (l, d) in self
            .hidden
            .iter()
            .chain(std::iter::once(&self.out))
            .enumerate()
        {
            push_dense(
                &mut out,
                &format!("critic.{l}.weight"),
                &format!("critic.{l}.bias"),
                d,
            );
        }
        out
    }
}

/// Masked softmax over Q values on the host (Eq. 12): unavailable actions get probability 0.
pub fn masked_softmax(q: &[f32], avail: &[bool], out: &mut [f32]) {
    let mut max = f32::NEG_INFINITY;
    for (i, &v) in q.iter().enumerate() {
        if avail.get(i).copied().unwrap_or(true) && v > max {
            max = v;
        }
    }
    let mut sum = 0.0f32;
    for (i, &v) in q.iter().enumerate() {
        let e = if avail.get(i).copied().unwrap_or(true) {
            (v - max).exp()
        } else {
            0.0
        };
        out[i] = e;
        sum += e;
    }
    if sum > 0.0 {
        for o in out.iter_mut() {
            *o /= sum;
        }
    }
}

/// Reads named tensors `{scope}{layer}.weight|bias` into burn layers with fixed
/// parameter ids (`id_base + index` in `names` order).
pub(crate) struct Src<'a> {
    pub(crate) scope: &'static str,
    pub(crate) tensors: &'a [NamedTensor],
    pub(crate) names: &'a [(String, Vec<usize>)],
    pub(crate) id_base: u64,
    pub(crate) device: &'a Device,
}

impl Src<'_> {
    fn get(&self, name: &str) -> Result<(&NamedTensor, &[usize], u64), BuildError> {
        let idx = self
            .names
            .iter()
            .position(|(n, _)| n == name)
            .ok_or_else(|| BuildError::Missing(name.to_string()))?;
        let want = &self.names[idx].1;
        let t = self
            .tensors
            .iter()
            .find(|t| t.name == name)
            .ok_or_else(|| BuildError::Missing(name.to_string()))?;
        if t.shape != *want || t.data.len() != want.iter().product::<usize>() {
            return Err(BuildError::Shape {
                name: name.to_string(),
                got: t.shape.clone(),
                want: want.clone(),
            });
        }
        if t.data.iter().any(|v| !v.is_finite()) {
            return Err(BuildError::NonFinite(name.to_string()));
        }
        Ok((t, want, self.id_base + idx as u64))
    }

    fn param<const D: usize>(
        &self,
        id: u64,
        data: Vec<f32>,
        shape: [usize; D],
    ) -> Param<Tensor<D>> {
        let t = Tensor::<D>::from_data(TensorData::new(data, shape), self.device);
        let (_, value, mapper) = Param::from_tensor(t).consume();
        Param::from_mapped_value(ParamId::from(id), value, mapper)
    }

    pub(crate) fn dense(&self, prefix: &str) -> Result<Dense, BuildError> {
        self.dense_named(
            &format!("{}{prefix}.weight", self.scope),
            &format!("{}{prefix}.bias", self.scope),
        )
    }

    pub(crate) fn dense_named(&self, w: &str, b: &str) -> Result<Dense, BuildError> {
        let (wt, shape, wid) = self.get(w)?;
        let (d_out, d_in) = (shape[0], shape[1]);
        let (bt, _, bid) = self.get(b)?;
        Ok(Dense {
            weight: self.param(wid, transpose(&wt.data, d_out, d_in), [d_in, d_out]),
            bias: self.param(bid, bt.data.clone(), [d_out]),
        })
    }

    pub(crate) fn norm(&self, prefix: &str) -> Result<Norm, BuildError> {
        let (g, shape, gid) = self.get(&format!("{}{prefix}.weight", self.scope))?;
        let h = shape[0];
        let (b, _, bid) = self.get(&format!("{}{prefix}.bias", self.scope))?;
        Ok(Norm {
            gamma: self.param(gid, g.data.clone(), [h]),
            beta: self.param(bid, b.data.clone(), [h]),
        })
    }
}
