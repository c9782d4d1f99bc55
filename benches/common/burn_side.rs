//! The burn-vs-core protocol shared by `benches/burn.rs` and `benches/compare.rs`: the R-row
//! entity views of a synthetic team (padding rows included, as burn's batched forward computes
//! them), agtrl-core stepping them one by one, burn's `Policy` built from the same tensors.
#![allow(dead_code)] // each bench uses a subset

use agtrl_core::model::Model;
use agtrl_core::obs::Observation;
use agtrl_core::policy::step;
use agtrl_core::scratch::Scratch;
use agtrl_export::state_dict::StateDict;
use agtrl_train::model::{NamedTensor, Policy, PolicyConfig};
use burn::tensor::{Bool, Tensor, TensorData};

use crate::common::{A, F, FFN, Graphs, H, N_ACTIONS, Scene, agent_step};

/// Rows per view.
pub const R: usize = 16;

/// `b` recorded-style inputs: rows `[b, R, F]` and allow masks (bits and booleans).
pub struct Inputs {
    pub rows: Vec<f32>,
    pub masks: Vec<u64>,
    pub allow: Vec<bool>,
}

/// The views of the first `b` agents of a synthetic team.
pub fn inputs(model: &Model<'_>, b: usize) -> Inputs {
    let scene = Scene::new(b.max(5), 11);
    let mut graphs = Graphs::new();
    graphs.build(&scene);
    let mut obs: Box<Observation<R, F>> = Box::default();
    let mut scratch: Box<Scratch<R, H, FFN, A>> = Box::default();
    let (mut rows, mut masks, mut allow) = (Vec::new(), Vec::new(), Vec::new());
    for me in 0..b {
        agent_step(model, &scene, &graphs, me, &mut obs, &mut scratch);
        rows.extend_from_slice(obs.rows());
        for &m in obs.allow() {
            masks.push(m);
            allow.extend((0..R).map(|k| m >> k & 1 == 1));
        }
    }
    Inputs { rows, masks, allow }
}

/// agtrl-core on the first `b` views, one step each; Q values into `q` (`[b, N_ACTIONS]`).
pub fn core_batch(
    model: &Model<'_>,
    x: &Inputs,
    b: usize,
    s: &mut Scratch<R, H, FFN, A>,
    q: &mut [f32],
) {
    for i in 0..b {
        let out = step(
            model,
            &x.rows[i * R * F..(i + 1) * R * F],
            &x.masks[i * R..(i + 1) * R],
            None,
            s,
        )
        .expect("core step");
        q[i * N_ACTIONS..(i + 1) * N_ACTIONS].copy_from_slice(out.q);
    }
}

/// burn's `Policy` (the backend agtrl-train selects) from the tensors of `sd`.
pub fn burn_policy(sd: &StateDict, device: &burn::tensor::Device) -> Policy {
    let named: Vec<NamedTensor> = sd
        .tensors
        .iter()
        .map(|(name, t)| NamedTensor {
            name: name.clone(),
            shape: t.shape.clone(),
            data: t.data.clone(),
        })
        .collect();
    Policy::from_tensors(&PolicyConfig::paper(F, R, N_ACTIONS), &named, device)
        .expect("burn policy from the same tensors")
}

/// One batched burn forward of the first `b` views; the Q values `[b, N_ACTIONS]`.
pub fn burn_batch(
    policy: &Policy,
    x: &Inputs,
    b: usize,
    device: &burn::tensor::Device,
) -> Vec<f32> {
    let rows = x.rows[..b * R * F].to_vec();
    let allow = x.allow[..b * R * R].to_vec();
    let obs = Tensor::<3>::from_data(TensorData::new(rows, [b, R, F]), device);
    let allow = Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, R, R]), device);
    agtrl_train::data::to_vec(policy.forward(obs, allow))
}
