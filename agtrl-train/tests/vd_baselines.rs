//! QPLEX's mixer, TransfQMix's agent and mixer and UPDeT's agent against numpy
//! transcriptions of pymarl2's and JaxMARL's code (`tests/fixtures/gen_baselines.py` →
//! `tests/fixtures/vd_baselines.json`), to 1e-4 relative; plus the QPLEX IGM property.

use agtrl_train::model::NamedTensor;
use agtrl_train::vd::mixer::{MixExtra, Mixer, MixerConfig, MixerKind};
use agtrl_train::vd::{EntityAgent, EntityConfig, QFrom};
use burn::tensor::{Tensor, TensorData};
use serde_json::Value;

const TOL: f32 = 1e-4;

fn fixture() -> Value {
    serde_json::from_str(include_str!("fixtures/vd_baselines.json")).expect("fixture parses")
}

fn floats(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

fn u(v: &Value) -> usize {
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
                .map(u)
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

fn qplex_mixer(f: &Value) -> Mixer {
    let c = &f["qplex"];
    let cfg = MixerConfig {
        kind: MixerKind::Qplex,
        agents: u(&c["agents"]),
        state_dim: u(&c["state_dim"]),
        agent_hidden: 1,
        embed: 1,
        hypernet_embed: u(&c["hypernet_embed"]),
        heads: 1,
        actions: u(&c["actions"]),
        entity_feat: 0,
        layers: 0,
        ffn: 1,
    };
    let dev = agtrl_train::backend::device();
    Mixer::from_tensors(&cfg, &tensors(&c["tensors"]), 1000, &dev).expect("qplex from fixture")
}

#[test]
fn qplex_mixer_matches_pymarl2() {
    let f = fixture();
    let c = &f["qplex"];
    let mixer = qplex_mixer(&f);
    let (n, a, s) = (u(&c["agents"]), u(&c["actions"]), u(&c["state_dim"]));
    let q = floats(&c["q"]);
    let m = q.len() / n;
    let dev = agtrl_train::backend::device();
    let t2 = |v: Vec<f32>, w: usize| Tensor::<2>::from_data(TensorData::new(v, [m, w]), &dev);
    let extra = MixExtra {
        q_max: Some(t2(floats(&c["q_max"]), n)),
        actions: Some(t2(floats(&c["onehot"]), n * a)),
        entities: None,
        steps: 1,
    };
    let out = mixer.forward_ext(
        t2(q.clone(), n),
        t2(floats(&c["state"]), s),
        Tensor::<3>::zeros([m, n, 1], &dev),
        &extra,
    );
    close(
        &agtrl_train::data::to_vec(out),
        &floats(&c["q_tot"]),
        "QPLEX Q_tot",
    );
    let qp = mixer.qplex.as_ref().expect("qplex mixer");
    let lambda = qp.lambda(t2(floats(&c["state"]), s), t2(floats(&c["onehot"]), n * a));
    close(
        &agtrl_train::data::to_vec(lambda),
        &floats(&c["lambda"]),
        "QPLEX lambda",
    );
}

#[test]
fn qplex_greedy_joint_action_has_the_largest_q_tot() {
    // IGM: λ > 0 and Q_i − max Q_i ≤ 0, so any non-greedy action lowers Q_tot.
    let f = fixture();
    let c = &f["qplex"];
    let mixer = qplex_mixer(&f);
    let (n, a, s) = (u(&c["agents"]), u(&c["actions"]), u(&c["state_dim"]));
    let dev = agtrl_train::backend::device();
    let q_max = floats(&c["q_max"]);
    let m = q_max.len() / n;
    let t2 = |v: Vec<f32>, w: usize| Tensor::<2>::from_data(TensorData::new(v, [m, w]), &dev);
    let onehot = floats(&c["onehot"]);
    let st = floats(&c["state"]);
    let run = |q: Vec<f32>| {
        agtrl_train::data::to_vec(mixer.forward_ext(
            t2(q, n),
            t2(st.clone(), s),
            Tensor::<3>::zeros([m, n, 1], &dev),
            &MixExtra {
                q_max: Some(t2(q_max.clone(), n)),
                actions: Some(t2(onehot.clone(), n * a)),
                entities: None,
                steps: 1,
            },
        ))
    };
    let greedy = run(q_max.clone());
    let lower: Vec<f32> = q_max.iter().map(|x| x - 0.5).collect();
    let worse = run(lower);
    for (g, w) in greedy.iter().zip(&worse) {
        assert!(g > w, "greedy Q_tot {g} must exceed {w}");
    }
}

fn entity_agent(f: &Value, q_from: QFrom) -> (EntityAgent, EntityConfig) {
    let c = &f["entity_agent"];
    let cfg = EntityConfig {
        feat: u(&c["feat"]),
        hidden: u(&c["hidden"]),
        heads: u(&c["heads"]),
        layers: u(&c["layers"]),
        ffn: u(&c["ffn"]),
        n_actions: u(&c["n_actions"]),
        q_from,
    };
    let dev = agtrl_train::backend::device();
    let a = EntityAgent::from_tensors(&cfg, &tensors(&c["tensors"]), 1, &dev)
        .expect("entity agent from fixture");
    (a, cfg)
}

#[test]
fn transfqmix_and_updet_agents_match_numpy() {
    let f = fixture();
    let c = &f["entity_agent"];
    let (t, n, r, d) = (
        u(&c["steps"]),
        u(&c["agents"]),
        u(&c["rows"]),
        u(&c["feat"]),
    );
    let dev = agtrl_train::backend::device();
    for (q_from, key) in [
        (QFrom::Hidden, "q_transfqmix"),
        (QFrom::SelfToken, "q_updet"),
    ] {
        let (agent, _) = entity_agent(&f, q_from);
        // One batch of one episode, unrolled.
        let x = Tensor::<5>::from_data(TensorData::new(floats(&c["obs"]), [1, t, n, r, d]), &dev);
        let (q, h) = agent.unroll(x);
        close(&agtrl_train::data::to_vec(q), &floats(&c[key]), key);
        if q_from == QFrom::Hidden {
            close(
                &agtrl_train::data::to_vec(h),
                &floats(&c["hidden_transfqmix"]),
                "TransfQMix hidden",
            );
        }
    }
}

#[test]
fn transfqmix_mixer_matches_numpy() {
    let f = fixture();
    let c = &f["transf_mixer"];
    let (b, t, n, k, d, h) = (
        u(&c["batch"]),
        u(&c["steps"]),
        u(&c["agents"]),
        u(&c["entities"]),
        u(&c["feat"]),
        u(&c["hidden"]),
    );
    let cfg = MixerConfig {
        kind: MixerKind::Transfqmix,
        agents: n,
        state_dim: 1,
        agent_hidden: h,
        embed: h,
        hypernet_embed: 1,
        heads: u(&c["heads"]),
        actions: 0,
        entity_feat: d,
        layers: u(&c["layers"]),
        ffn: u(&c["ffn"]),
    };
    let dev = agtrl_train::backend::device();
    let mixer =
        Mixer::from_tensors(&cfg, &tensors(&c["tensors"]), 1000, &dev).expect("mixer from fixture");
    let m = b * t;
    let out = mixer.forward_ext(
        Tensor::<2>::from_data(TensorData::new(floats(&c["q"]), [m, n]), &dev),
        Tensor::<2>::zeros([m, 1], &dev),
        Tensor::<3>::from_data(TensorData::new(floats(&c["h"]), [m, n, h]), &dev),
        &MixExtra {
            entities: Some(Tensor::<3>::from_data(
                TensorData::new(floats(&c["entity_rows"]), [m, k, d]),
                &dev,
            )),
            steps: t,
            ..MixExtra::default()
        },
    );
    close(
        &agtrl_train::data::to_vec(out),
        &floats(&c["q_tot"]),
        "TransfQMix Q_tot",
    );
}
