//! pymarl2's recurrent agent (`src/modules/agents/n_rnn_agent.py`), the per-agent Q network
//! of `--algo qmix` and `--algo vdn`: `q, h' = fc2(GRUCell(relu(fc1(x)), h))` with hidden
//! 64, parameters shared by all agents, on `x` = the agent's flat observation (the mpe2
//! vector Spread's "w/o Graph" view gives) ++ one-hot(agent id), as pymarl2 adds with
//! `obs_agent_id: True`. pymarl2's `obs_last_action` input is not added.
//!
//! The GRU cell is PyTorch's `nn.GRUCell` (gates r, z, n in that order in the packed
//! `weight_ih` `[3H, in]` / `weight_hh` `[3H, H]`):
//! `r = σ(W_ir x + b_ir + W_hr h + b_hr)`, `z = σ(W_iz x + b_iz + W_hz h + b_hz)`,
//! `n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))`, `h' = (1 − z) ⊙ n + z ⊙ h`.
//! Tensors are named as pymarl2's state_dict (`fc1.*`, `rnn.weight_ih`, `rnn.bias_hh`,
//! `fc2.*`). Initialisation: weights uniform in ±1/√fan_in (PyTorch's bound for Linear
//! and GRUCell weights), biases 0.
//!
//! This agent is host-only: agtrl-export exports the AGTRL network, not this one (the model
//! file carries the metadata key [`RNN_CONFIG_KEY`] instead of `agtrl_config`, and
//! agtrl-export refuses it by name).

use burn::module::Module;
use burn::tensor::activation::{relu, sigmoid, tanh};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};

use crate::model::{BuildError, Dense, NamedTensor, Src, push_dense};

/// Metadata key of a recurrent agent's config in `model.safetensors`.
pub const RNN_CONFIG_KEY: &str = "agtrl_rnn_agent";

/// Sizes of the recurrent agent.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RnnConfig {
    /// Flat observation size per agent.
    pub obs_dim: usize,
    /// Agents N (the one-hot id's width).
    pub agents: usize,
    /// GRU hidden size (`rnn_hidden_dim`, pymarl2: 64).
    pub hidden: usize,
    /// Actions.
    pub n_actions: usize,
}

impl RnnConfig {
    /// The network's input width: observation ++ one-hot(agent id).
    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.agents
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), String> {
        for (name, v) in [
            ("obs_dim", self.obs_dim),
            ("agents", self.agents),
            ("hidden", self.hidden),
            ("n_actions", self.n_actions),
        ] {
            if v == 0 {
                return Err(format!("rnn agent {name} must be > 0"));
            }
        }
        Ok(())
    }

    /// The PyTorch-style names and `[out, in]` shapes of the agent's tensors, in id order.
    pub fn names(&self) -> Vec<(String, Vec<usize>)> {
        let (i, h, a) = (self.input_dim(), self.hidden, self.n_actions);
        vec![
            ("fc1.weight".into(), vec![h, i]),
            ("fc1.bias".into(), vec![h]),
            ("rnn.weight_ih".into(), vec![3 * h, h]),
            ("rnn.bias_ih".into(), vec![3 * h]),
            ("rnn.weight_hh".into(), vec![3 * h, h]),
            ("rnn.bias_hh".into(), vec![3 * h]),
            ("fc2.weight".into(), vec![a, h]),
            ("fc2.bias".into(), vec![a]),
        ]
    }

    /// Parameter count.
    pub fn params(&self) -> usize {
        self.names()
            .iter()
            .map(|(_, s)| s.iter().product::<usize>())
            .sum()
    }

    /// Multiply-adds of one agent's forward step (the three matrix products).
    pub fn macs(&self) -> usize {
        let (i, h, a) = (self.input_dim(), self.hidden, self.n_actions);
        i * h + 2 * 3 * h * h + h * a
    }
}

/// The recurrent agent network.
#[derive(Module, Debug)]
pub struct RnnAgent {
    /// `fc1`: input → H.
    pub fc1: Dense,
    /// GRU input projection, packed r|z|n: H → 3H.
    pub ih: Dense,
    /// GRU hidden projection, packed r|z|n: H → 3H.
    pub hh: Dense,
    /// `fc2`: H → actions.
    pub fc2: Dense,
    hidden: usize,
}

impl RnnAgent {
    /// Builds the agent from its named tensors (other names are ignored); parameter ids are
    /// `id_base + index` in [`RnnConfig::names`] order.
    pub fn from_tensors(
        cfg: &RnnConfig,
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
        Ok(RnnAgent {
            fc1: src.dense("fc1")?,
            ih: src.dense_named("rnn.weight_ih", "rnn.bias_ih")?,
            hh: src.dense_named("rnn.weight_hh", "rnn.bias_hh")?,
            fc2: src.dense("fc2")?,
            hidden: cfg.hidden,
        })
    }

    /// The weights, pymarl2-named (`fc1.weight`, `rnn.weight_ih`, ...).
    pub fn to_tensors(&self) -> Vec<NamedTensor> {
        let mut out = Vec::new();
        push_dense(&mut out, "fc1.weight", "fc1.bias", &self.fc1);
        push_dense(&mut out, "rnn.weight_ih", "rnn.bias_ih", &self.ih);
        push_dense(&mut out, "rnn.weight_hh", "rnn.bias_hh", &self.hh);
        push_dense(&mut out, "fc2.weight", "fc2.bias", &self.fc2);
        out
    }

    /// GRU hidden size.
    pub fn hidden(&self) -> usize {
        self.hidden
    }

    /// One step for `M` agents.
    ///
    /// # Shapes
    /// - x: `[M, input]`, h: `[M, H]` → (Q `[M, A]`, h' `[M, H]`)
    pub fn step(&self, x: Tensor<2>, h: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let hd = self.hidden;
        let x = relu(self.fc1.forward(x));
        let gi = self.ih.forward(x); // [M, 3H]
        let gh = self.hh.forward(h.clone()); // [M, 3H]
        let r = sigmoid(gi.clone().narrow(1, 0, hd) + gh.clone().narrow(1, 0, hd));
        let z = sigmoid(gi.clone().narrow(1, hd, hd) + gh.clone().narrow(1, hd, hd));
        let n = tanh(gi.narrow(1, 2 * hd, hd) + r * gh.narrow(1, 2 * hd, hd));
        let h_new = n.clone() - z.clone() * n + z * h;
        (self.fc2.forward(h_new.clone()), h_new)
    }

    /// Whole episodes from a zero hidden state.
    ///
    /// # Shapes
    /// - x: `[B, T, N, input]` → (Q `[B·T·N, A]`, hidden `[B·T·N, H]`), rows in
    ///   (episode, step, agent) order
    pub fn unroll(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let [b, t, n, i] = x.dims();
        let hd = self.hidden;
        let mut h = Tensor::<2>::zeros([b * n, hd], &x.device());
        let (mut qs, mut hs) = (Vec::with_capacity(t), Vec::with_capacity(t));
        for k in 0..t {
            let xk: Tensor<2> = x.clone().narrow(1, k, 1).reshape([b * n, i]);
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

/// The agent's input rows for `m` observations laid out agent-fastest (`[.., N]`):
/// each flat observation (`obs_dim` floats) followed by one-hot(index mod N).
pub fn with_agent_ids(obs: &[f32], obs_dim: usize, agents: usize) -> Vec<f32> {
    let m = obs.len() / obs_dim.max(1);
    let mut out = Vec::with_capacity(m * (obs_dim + agents));
    for (k, row) in obs.chunks(obs_dim.max(1)).enumerate() {
        out.extend_from_slice(row);
        out.extend((0..agents).map(|j| if j == k % agents { 1.0 } else { 0.0 }));
    }
    out
}
