//! Value-decomposition math against an independent computation: the QMIX and VDN mixers,
//! the TD(λ) targets and the GRU agent match numpy transcriptions of pymarl2's code
//! (`tests/fixtures/gen_mixers.py` → `tests/fixtures/vd_math.json`) to 1e-5.

use agtrl_train::model::NamedTensor;
use agtrl_train::vd::mixer::{Mixer, MixerConfig, MixerKind};
use agtrl_train::vd::{RnnAgent, RnnConfig, lambda_returns};
use burn::tensor::{Tensor, TensorData};
use serde_json::Value;

const TOL: f32 = 1e-5;

fn fixture() -> Value {
    let text = include_str!("fixtures/vd_math.json");
    serde_json::from_str(text).expect("fixture parses")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

fn bools(v: &Value) -> Vec<bool> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_bool().expect("bool"))
        .collect()
}

fn usize_of(v: &Value) -> usize {
    v.as_u64().expect("integer") as usize
}

fn tensors(v: &Value) -> Vec<NamedTensor> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|t| NamedTensor {
            name: t["name"].as_str().expect("name").to_string(),
            shape: t["shape"]
                .as_array()
                .expect("shape")
                .iter()
                .map(usize_of)
                .collect(),
            data: floats(&t["data"]),
        })
        .collect()
}

fn close(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g - w).abs() <= TOL * (1.0 + w.abs()),
            "{what}[{i}]: got {g}, numpy {w}"
        );
    }
}

fn mixer_out(kind: MixerKind, f: &Value) -> Vec<f32> {
    let m = &f["mixers"];
    let (n, s) = (usize_of(&m["agents"]), usize_of(&m["state_dim"]));
    let cfg = MixerConfig {
        kind,
        agents: n,
        state_dim: s,
        agent_hidden: 1,
        embed: usize_of(&m["embed"]),
        hypernet_embed: usize_of(&m["hypernet_embed"]),
        heads: 1,
        actions: 0,
        entity_feat: 0,
        layers: 0,
        ffn: 1,
    };
    let dev = agtrl_train::backend::device();
    let t = if kind == MixerKind::Vdn {
        Vec::new()
    } else {
        tensors(&m["tensors"])
    };
    let mixer = Mixer::from_tensors(&cfg, &t, 1000, &dev).expect("mixer from fixture weights");
    let q = floats(&m["q"]);
    let rows = q.len() / n;
    let out = mixer.forward(
        Tensor::<2>::from_data(TensorData::new(q, [rows, n]), &dev),
        Tensor::<2>::from_data(TensorData::new(floats(&m["state"]), [rows, s]), &dev),
        Tensor::<3>::zeros([rows, n, 1], &dev),
    );
    agtrl_train::data::to_vec(out)
}

#[test]
fn qmix_mixer_matches_numpy() {
    let f = fixture();
    close(
        &mixer_out(MixerKind::Qmix, &f),
        &floats(&f["mixers"]["qmix"]),
        "QMIX Q_tot",
    );
}

#[test]
fn vdn_mixer_matches_numpy() {
    let f = fixture();
    close(
        &mixer_out(MixerKind::Vdn, &f),
        &floats(&f["mixers"]["vdn"]),
        "VDN Q_tot",
    );
}

#[test]
fn td_lambda_targets_match_pymarl2() {
    let f = fixture();
    let td = &f["td_lambda"];
    let (gamma, lambda) = (
        td["gamma"].as_f64().expect("gamma") as f32,
        td["lambda"].as_f64().expect("lambda") as f32,
    );
    for (k, ep) in td["episodes"]
        .as_array()
        .expect("episodes")
        .iter()
        .enumerate()
    {
        let got = lambda_returns(
            &floats(&ep["reward"]),
            &bools(&ep["terminated"]),
            &bools(&ep["filled"]),
            &floats(&ep["v_next"]),
            gamma,
            lambda,
        );
        close(
            &got,
            &floats(&ep["targets"]),
            &format!("episode {k} targets"),
        );
    }
}

#[test]
fn td_lambda_hand_worked() {
    // Two steps, truncated: G_1 = r_1 + γ V_2; G_0 = r_0 + γ((1 − λ) V_1 + λ G_1).
    let (g, l) = (0.5f32, 0.25f32);
    let got = lambda_returns(
        &[1.0, 2.0],
        &[false, false],
        &[true, true],
        &[4.0, 8.0],
        g,
        l,
    );
    let g1 = 2.0 + 0.5 * 8.0;
    let g0 = 1.0 + 0.5 * (0.75 * 4.0 + 0.25 * g1);
    close(&got, &[g0, g1], "hand-worked");
    // Terminated at step 1: no bootstrap there.
    let got = lambda_returns(
        &[1.0, 2.0],
        &[false, true],
        &[true, true],
        &[4.0, 8.0],
        g,
        l,
    );
    close(
        &got,
        &[1.0 + 0.5 * (0.75 * 4.0 + 0.25 * 2.0), 2.0],
        "terminated",
    );
}

#[test]
fn gru_agent_matches_numpy_grucell() {
    let f = fixture();
    let g = &f["gru"];
    let cfg = RnnConfig {
        obs_dim: usize_of(&g["obs_dim"]),
        agents: usize_of(&g["agents"]),
        hidden: usize_of(&g["hidden"]),
        n_actions: usize_of(&g["n_actions"]),
    };
    let t = usize_of(&g["steps"]);
    let dev = agtrl_train::backend::device();
    let agent =
        RnnAgent::from_tensors(&cfg, &tensors(&g["tensors"]), 1, &dev).expect("agent from fixture");
    let x = agtrl_train::vd::rnn::with_agent_ids(&floats(&g["obs"]), cfg.obs_dim, cfg.agents);
    let (q, _) = agent.unroll(Tensor::<4>::from_data(
        TensorData::new(x, [1, t, cfg.agents, cfg.input_dim()]),
        &dev,
    ));
    close(
        &agtrl_train::data::to_vec(q),
        &floats(&g["q"]),
        "GRU agent Q",
    );
    // The tensors round-trip under pymarl2's names.
    let back = agent.to_tensors();
    for want in tensors(&g["tensors"]) {
        let got = back
            .iter()
            .find(|b| b.name == want.name)
            .expect("same names");
        assert_eq!(got.shape, want.shape, "{}", want.name);
        close(&got.data, &want.data, &want.name);
    }
}

#[test]
fn global_gradient_clip_scales_all_parameters_together() {
    use agtrl_train::model::Dense;
    use burn::module::Param;
    use burn::optim::GradientsParams;
    let dev = agtrl_train::backend::device().autodiff();
    let d = Dense {
        weight: Param::from_tensor(Tensor::<2>::from_data(
            TensorData::new(vec![0.5f32, -1.0], [2, 1]),
            &dev,
        )),
        bias: Param::from_tensor(Tensor::<1>::from_data(
            TensorData::new(vec![0.0f32], [1]),
            &dev,
        )),
    };
    // loss = sum(x·W + b) with x = [3, 4]: dL/dW = [3, 4], dL/db = 1, global norm √26.
    let x = Tensor::<2>::from_data(TensorData::new(vec![3.0f32, 4.0], [1, 2]), &dev);
    let loss = d.forward(x).sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &d);
    let norm = agtrl_train::vd::clip_global_norm(&d, &mut grads, 1.0);
    assert!((norm - 26f64.sqrt()).abs() < 1e-5, "{norm}");
    let s = 1.0 / 26f32.sqrt();
    let gw = agtrl_train::data::to_vec(grads.get::<2>(d.weight.id).expect("weight grad"));
    let gb = agtrl_train::data::to_vec(grads.get::<1>(d.bias.id).expect("bias grad"));
    close(&gw, &[3.0 * s, 4.0 * s], "clipped weight grad");
    close(&gb, &[s], "clipped bias grad");
    // Under the limit: unchanged.
    let loss = d
        .forward(Tensor::<2>::from_data(
            TensorData::new(vec![3.0f32, 4.0], [1, 2]),
            &dev,
        ))
        .sum();
    let mut grads = GradientsParams::from_grads(loss.backward(), &d);
    agtrl_train::vd::clip_global_norm(&d, &mut grads, 100.0);
    let gw = agtrl_train::data::to_vec(grads.get::<2>(d.weight.id).expect("weight grad"));
    close(&gw, &[3.0, 4.0], "unclipped weight grad");
}

/// EPyMARL's reward standardisation (OpenAI baselines' `RunningMeanStd`), worked by hand:
/// from the prior (count 1e-4, mean 0, var 1), the batch [1, 2, 3] (mean 2, population
/// variance 2/3) gives count 3.0001, mean 6/3.0001 and
/// var (1e-4 + 2 + 4 · 1e-4 · 3 / 3.0001) / 3.0001.
#[test]
fn reward_standardisation_merges_batches_as_running_mean_std() {
    use agtrl_train::vd::RewardStats;
    let mut s = RewardStats::default();
    s.update(&[1.0, 2.0, 3.0]);
    let tot = 3.0001f64;
    assert!((s.count - tot).abs() < 1e-12);
    assert!((s.mean - 6.0 / tot).abs() < 1e-12);
    let var = (1e-4 + 2.0 + 4.0 * 1e-4 * 3.0 / tot) / tot;
    assert!((s.var - var).abs() < 1e-12, "{} vs {var}", s.var);
    // A second batch merges as if both had come at once (up to the pseudo-count).
    s.update(&[5.0]);
    let all = [1.0f64, 2.0, 3.0, 5.0];
    let m = all.iter().sum::<f64>() / 4.0;
    let v = all.iter().map(|x| (x - m).powi(2)).sum::<f64>() / 4.0;
    assert!((s.mean - m).abs() < 1e-4 && (s.var - v).abs() < 1e-3);
    let z = s.standardise(5.0);
    assert!((f64::from(z) - (5.0 - s.mean) / (s.var + 1e-8).sqrt()).abs() < 1e-6);
    // Empty batches change nothing.
    let before = s;
    s.update(&[]);
    assert_eq!(s, before);
}
