//! QPLEX's duplex dueling mixer (Wang et al. 2021, ICLR), as pymarl2 ships it
//! (`src/modules/mixers/dmaq_general.py` `DMAQer` + `dmaq_si_weight.py` `DMAQ_SI_Weight`,
//! `src/config/algs/qplex.yaml`: `hypernet_embed` 64, `adv_hypernet_layers` 2,
//! `adv_hypernet_embed` 64, `num_kernel` 4, `weighted_head`, `is_minus_one`).
//!
//! For chosen per-agent values `Q_i`, their greedy maxima `V_i = max_a Q_i(a)` (over the
//! available actions), the joint action `u` (one-hot, `[N·A]`) and the state `s`:
//!
//! 1. transformation: `w(s) = |hyper_w_final(s)| + 1e-10`, `b(s) = V(s)` (each S → 64 → N,
//!    ReLU); `Q_i' = w_i Q_i + b_i`, `V_i' = w_i V_i + b_i`;
//! 2. dueling mixing: `Q_tot = Σ_i Q_i' + Σ_i (λ_i(s, u) − 1) · sg(Q_i' − V_i')`, with
//!    `sg` = stop-gradient (pymarl2 detaches the advantage) and the multi-head importance
//!    `λ_i = Σ_k (|key_k(s)| + 1e-10) · σ(agents_k(s))_i · σ(action_k([s, u]))_i`
//!    (`k` = 1..4 kernels, each extractor S (or S + N·A) → 64 → 1 or N, ReLU).
//!
//! `λ_i > 0` and `Q_i' − V_i' ≤ 0` give IGM: the greedy joint action maximises `Q_tot`.
//! Tensors are named as pymarl2's state_dict under `mixer.` (`mixer.hyper_w_final.0.weight`,
//! `mixer.si_weight.key_extractors.0.2.bias`, ...).

use burn::module::Module;
use burn::tensor::Tensor;
use burn::tensor::activation::{relu, sigmoid};

use super::mixer::Src;
use crate::model::{BuildError, Dense, NamedTensor};

/// Attention kernels of the importance weights (`num_kernel`).
pub const KERNELS: usize = 4;

/// The tensor names and `[out, in]` shapes of a QPLEX mixer with `n` agents, `a` actions,
/// state size `s`, `he` = `hypernet_embed` = `adv_hypernet_embed` (pymarl2: 64 both).
pub fn names(n: usize, a: usize, s: usize, he: usize) -> Vec<(String, Vec<usize>)> {
    let mut out = Vec::new();
    let mut two = |name: &str, i: usize, o: usize| {
        out.push((format!("mixer.{name}.0.weight"), vec![he, i]));
        out.push((format!("mixer.{name}.0.bias"), vec![he]));
        out.push((format!("mixer.{name}.2.weight"), vec![o, he]));
        out.push((format!("mixer.{name}.2.bias"), vec![o]));
    };
    two("hyper_w_final", s, n);
    two("V", s, n);
    for k in 0..KERNELS {
        two(&format!("si_weight.key_extractors.{k}"), s, 1);
        two(&format!("si_weight.agents_extractors.{k}"), s, n);
        two(&format!("si_weight.action_extractors.{k}"), s + n * a, n);
    }
    out
}

/// Multiply-adds of one `Q_tot`.
pub fn macs(n: usize, a: usize, s: usize, he: usize) -> usize {
    let two = |i: usize, o: usize| i * he + he * o;
    2 * two(s, n) + KERNELS * (two(s, 1) + two(s, n) + two(s + n * a, n))
}

/// A two-layer extractor `Linear → ReLU → Linear`.
#[derive(Module, Debug)]
pub struct Mlp2 {
    /// First layer.
    pub l0: Dense,
    /// Second layer.
    pub l2: Dense,
}

impl Mlp2 {
    fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        self.l2.forward(relu(self.l0.forward(x)))
    }

    fn load(src: &Src<'_>, name: &str) -> Result<Self, BuildError> {
        Ok(Mlp2 {
            l0: src.dense(&format!("{name}.0"))?,
            l2: src.dense(&format!("{name}.2"))?,
        })
    }

    fn push(&self, out: &mut Vec<NamedTensor>, name: &str) {
        for (k, d) in [(0, &self.l0), (2, &self.l2)] {
            crate::model::push_dense(
                out,
                &format!("mixer.{name}.{k}.weight"),
                &format!("mixer.{name}.{k}.bias"),
                d,
            );
        }
    }
}

/// The QPLEX mixer.
#[derive(Module, Debug)]
pub struct Qplex {
    /// `|hyper_w_final(s)|`: the transformation's per-agent scale.
    pub hyper_w_final: Mlp2,
    /// `V(s)`: the transformation's per-agent offset.
    pub v: Mlp2,
    /// Key extractors (S → 1), one per kernel.
    pub keys: Vec<Mlp2>,
    /// Agent extractors (S → N), one per kernel.
    pub agents: Vec<Mlp2>,
    /// Action extractors (S + N·A → N), one per kernel.
    pub actions: Vec<Mlp2>,
}

impl Qplex {
    /// Builds the mixer from `mixer.*` tensors of [`names`].
    pub(crate) fn load(src: &Src<'_>) -> Result<Self, BuildError> {
        let each = |what: &str| -> Result<Vec<Mlp2>, BuildError> {
            (0..KERNELS)
                .map(|k| Mlp2::load(src, &format!("si_weight.{what}_extractors.{k}")))
                .collect()
        };
        Ok(Qplex {
            hyper_w_final: Mlp2::load(src, "hyper_w_final")?,
            v: Mlp2::load(src, "V")?,
            keys: each("key")?,
            agents: each("agents")?,
            actions: each("action")?,
        })
    }

    /// The weights, pymarl2-named, in [`names`] order.
    pub fn to_tensors(&self, out: &mut Vec<NamedTensor>) {
        self.hyper_w_final.push(out, "hyper_w_final");
        self.v.push(out, "V");
        let kernels = self.keys.iter().zip(&self.agents).zip(&self.actions);
        for (k, ((key, ag), ac)) in kernels.enumerate() {
            key.push(out, &format!("si_weight.key_extractors.{k}"));
            ag.push(out, &format!("si_weight.agents_extractors.{k}"));
            ac.push(out, &format!("si_weight.action_extractors.{k}"));
        }
    }

    /// The importance weights `λ` (`DMAQ_SI_Weight.forward`).
    ///
    /// # Shapes
    /// - state: `[M, S]`, actions: `[M, N·A]` one-hot → `[M, N]`
    pub fn lambda(&self, state: Tensor<2>, actions: Tensor<2>) -> Tensor<2> {
        let data = Tensor::cat(vec![state.clone(), actions], 1);
        let mut sum: Option<Tensor<2>> = None;
        let kernels = self.keys.iter().zip(&self.agents).zip(&self.actions);
        for ((key, ag), ac) in kernels {
            let key = key.forward(state.clone()).abs() + 1e-10; // [M, 1]
            let ag = sigmoid(ag.forward(state.clone())); // [M, N]
            let ac = sigmoid(ac.forward(data.clone())); // [M, N]
            let w = ag * ac * key; // key broadcasts over agents
            sum = Some(match sum {
                Some(s) => s + w,
                None => w,
            });
        }
        sum.expect("Qplex::load builds KERNELS > 0 kernels")
    }

    /// `Q_tot`.
    ///
    /// # Shapes
    /// - q: `[M, N]` chosen per-agent Q values; q_max: `[M, N]` their greedy maxima
    /// - actions: `[M, N·A]` the joint action, one-hot per agent; state: `[M, S]`
    /// - output: `[M]`
    pub fn forward(
        &self,
        q: Tensor<2>,
        q_max: Tensor<2>,
        actions: Tensor<2>,
        state: Tensor<2>,
    ) -> Tensor<1> {
        let [m, _] = q.dims();
        let w = self.hyper_w_final.forward(state.clone()).abs() + 1e-10;
        let b = self.v.forward(state.clone());
        let qt = q * w.clone() + b.clone();
        let vt = q_max * w + b;
        let adv = (qt.clone() - vt).detach();
        let lambda = self.lambda(state, actions);
        let v_tot = qt.sum_dim(1);
        let adv_tot = (adv * (lambda - 1.0)).sum_dim(1);
        (v_tot + adv_tot).reshape([m])
    }
}
