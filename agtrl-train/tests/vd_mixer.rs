//! The mixers: shapes, monotonicity (∂Q_tot/∂Q_i ≥ 0, by finite differences and by
//! autodiff, on random inputs), permutation behaviour, and the named-tensor round trip.

use agtrl_train::model::{BuildError, SplitMix, init_tensors};
use agtrl_train::vd::mixer::{Mixer, MixerConfig, MixerKind, mixer_names};
use burn::tensor::{Device, Tensor, TensorData};

const M: usize = 16;
const N: usize = 4;
const S: usize = 11;
const H: usize = 32;

fn cfg(kind: MixerKind) -> MixerConfig {
    MixerConfig {
        kind,
        agents: N,
        state_dim: S,
        agent_hidden: H,
        embed: 32,
        hypernet_embed: 32,
        heads: 4,
        actions: 0,
        entity_feat: 0,
        layers: 0,
        ffn: 64,
    }
}

fn dev() -> Device {
    agtrl_train::backend::device()
}

fn mixer(kind: MixerKind, seed: u64, device: &Device) -> Mixer {
    let c = cfg(kind);
    let mut rng = SplitMix::new(seed);
    let t = init_tensors(&mixer_names(&c), &mut rng, 1.0);
    Mixer::from_tensors(&c, &t, 1000, device).expect("valid mixer")
}

fn randn(n: usize, scale: f32, rng: &mut SplitMix) -> Vec<f32> {
    (0..n)
        .map(|_| (rng.next_f32() * 2.0 - 1.0) * scale)
        .collect()
}

struct Inputs {
    q: Vec<f32>,
    s: Vec<f32>,
    h: Vec<f32>,
}

fn inputs(seed: u64) -> Inputs {
    let mut rng = SplitMix::new(seed);
    Inputs {
        q: randn(M * N, 5.0, &mut rng),
        s: randn(M * S, 2.0, &mut rng),
        h: randn(M * N * H, 2.0, &mut rng),
    }
}

fn qtot(m: &Mixer, x: &Inputs, device: &Device) -> Vec<f32> {
    let out = m.forward(
        Tensor::<2>::from_data(TensorData::new(x.q.clone(), [M, N]), device),
        Tensor::<2>::from_data(TensorData::new(x.s.clone(), [M, S]), device),
        Tensor::<3>::from_data(TensorData::new(x.h.clone(), [M, N, H]), device),
    );
    assert_eq!(out.dims(), [M]);
    agtrl_train::data::to_vec(out)
}

#[test]
fn shapes_and_finite_outputs() {
    let d = dev();
    for kind in [MixerKind::Qmix, MixerKind::Transformer] {
        let y = qtot(&mixer(kind, 1, &d), &inputs(2), &d);
        assert_eq!(y.len(), M, "{kind:?}");
        assert!(y.iter().all(|v| v.is_finite()), "{kind:?}: {y:?}");
        // Not a constant: different inputs give different outputs.
        let y2 = qtot(&mixer(kind, 1, &d), &inputs(3), &d);
        assert!(
            y.iter().zip(&y2).any(|(a, b)| (a - b).abs() > 1e-4),
            "{kind:?}"
        );
    }
}

#[test]
fn monotone_in_every_agent_q_finite_differences() {
    let d = dev();
    for kind in [MixerKind::Qmix, MixerKind::Transformer] {
        for seed in 0..4u64 {
            let m = mixer(kind, 10 + seed, &d);
            let x = inputs(100 + seed);
            let base = qtot(&m, &x, &d);
            let mut max_gain = 0.0f32;
            for i in 0..N {
                for delta in [1e-2f32, 0.5, 3.0] {
                    let mut xp = Inputs {
                        q: x.q.clone(),
                        s: x.s.clone(),
                        h: x.h.clone(),
                    };
                    for s in 0..M {
                        xp.q[s * N + i] += delta;
                    }
                    let up = qtot(&m, &xp, &d);
                    for s in 0..M {
                        let diff = up[s] - base[s];
                        assert!(
                            diff >= -1e-5 * (1.0 + base[s].abs()),
                            "{kind:?} seed {seed}: raising Q_{i} by {delta} lowered Q_tot[{s}] by {diff}"
                        );
                        max_gain = max_gain.max(diff);
                    }
                }
            }
            // And Q_tot really depends on the Q values (strictly increasing somewhere).
            assert!(max_gain > 1e-3, "{kind:?}: Q_tot ignores the Q values");
        }
    }
}

#[test]
fn monotone_in_every_agent_q_autodiff() {
    let d = dev().autodiff();
    for kind in [MixerKind::Qmix, MixerKind::Transformer] {
        let m = mixer(kind, 7, &d);
        let x = inputs(8);
        let q = Tensor::<2>::from_data(TensorData::new(x.q.clone(), [M, N]), &d).require_grad();
        let y = m
            .forward(
                q.clone(),
                Tensor::<2>::from_data(TensorData::new(x.s.clone(), [M, S]), &d),
                Tensor::<3>::from_data(TensorData::new(x.h.clone(), [M, N, H]), &d),
            )
            .sum();
        let grads = y.backward();
        let g = agtrl_train::data::to_vec(q.grad(&grads).expect("q has a gradient"));
        assert_eq!(g.len(), M * N);
        assert!(
            g.iter().all(|&v| v >= 0.0),
            "{kind:?}: negative ∂Q_tot/∂Q_i in {g:?}"
        );
        assert!(g.iter().any(|&v| v > 0.0), "{kind:?}: all-zero gradient");
    }
}

fn permuted(x: &Inputs, perm: &[usize]) -> Inputs {
    let mut p = Inputs {
        q: x.q.clone(),
        s: x.s.clone(),
        h: x.h.clone(),
    };
    for s in 0..M {
        for (dst, &src) in perm.iter().enumerate() {
            p.q[s * N + dst] = x.q[s * N + src];
            p.h[(s * N + dst) * H..(s * N + dst + 1) * H]
                .copy_from_slice(&x.h[(s * N + src) * H..(s * N + src + 1) * H]);
        }
    }
    p
}

#[test]
fn transformer_mixer_is_permutation_invariant() {
    let d = dev();
    let m = mixer(MixerKind::Transformer, 21, &d);
    let x = inputs(22);
    let base = qtot(&m, &x, &d);
    for perm in [[1, 0, 2, 3], [3, 2, 1, 0], [2, 3, 0, 1]] {
        let y = qtot(&m, &permuted(&x, &perm), &d);
        for (a, b) in base.iter().zip(&y) {
            assert!(
                (a - b).abs() <= 1e-4 * (1.0 + a.abs()),
                "{perm:?}: {a} vs {b}"
            );
        }
    }
}

#[test]
fn qmix_binds_weights_to_agent_slots() {
    // QMIX's hypernetwork gives each agent slot its own W1 row, so swapping agents' Q
    // values changes Q_tot (documented behaviour, unlike the transformer mixer).
    let d = dev();
    let m = mixer(MixerKind::Qmix, 31, &d);
    let x = inputs(32);
    let base = qtot(&m, &x, &d);
    let y = qtot(&m, &permuted(&x, &[3, 2, 1, 0]), &d);
    let max = base
        .iter()
        .zip(&y)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(
        max > 1e-3,
        "QMIX unexpectedly permutation invariant ({max})"
    );
}

#[test]
fn named_tensors_round_trip_and_bad_sets_are_errors() {
    let d = dev();
    for kind in [MixerKind::Qmix, MixerKind::Transformer] {
        let c = cfg(kind);
        let m = mixer(kind, 41, &d);
        let t = m.to_tensors();
        assert_eq!(
            t.iter()
                .map(|x| (x.name.clone(), x.shape.clone()))
                .collect::<Vec<_>>(),
            mixer_names(&c),
            "{kind:?}: names/shapes in order"
        );
        let m2 = Mixer::from_tensors(&c, &t, 1000, &d).expect("round trip");
        assert_eq!(m2.to_tensors(), t);
        let x = inputs(42);
        assert_eq!(qtot(&m, &x, &d), qtot(&m2, &x, &d));

        let missing = &t[1..];
        assert!(matches!(
            Mixer::from_tensors(&c, missing, 0, &d),
            Err(BuildError::Missing(_))
        ));
        let mut extra = t.clone();
        let mut e = t[0].clone();
        e.name = "mixer.bogus.weight".into();
        extra.push(e);
        assert_eq!(
            Mixer::from_tensors(&c, &extra, 0, &d).err(),
            Some(BuildError::Extra("mixer.bogus.weight".into()))
        );
        let mut bad = t.clone();
        bad[0].data[0] = f32::NAN;
        assert!(matches!(
            Mixer::from_tensors(&c, &bad, 0, &d),
            Err(BuildError::NonFinite(_))
        ));
        let mut wrong = t.clone();
        wrong[0].shape = vec![1, wrong[0].data.len()];
        assert!(matches!(
            Mixer::from_tensors(&c, &wrong, 0, &d),
            Err(BuildError::Shape { .. })
        ));
    }
    let mut c = cfg(MixerKind::Transformer);
    c.heads = 5;
    assert!(matches!(
        Mixer::from_tensors(&c, &[], 0, &d),
        Err(BuildError::Config(_))
    ));
}

#[test]
fn mixer_kind_parse() {
    assert_eq!(MixerKind::parse("qmix"), Ok(MixerKind::Qmix));
    assert_eq!(MixerKind::parse("transformer"), Ok(MixerKind::Transformer));
    assert_eq!(MixerKind::parse("vdn"), Ok(MixerKind::Vdn));
    assert_eq!(MixerKind::parse("qplex"), Ok(MixerKind::Qplex));
    assert_eq!(MixerKind::parse("transfqmix"), Ok(MixerKind::Transfqmix));
    let e = MixerKind::parse("qtran").unwrap_err();
    assert!(
        e.contains("qmix") && e.contains("transformer") && e.contains("vdn") && e.contains("qplex"),
        "{e}"
    );
}
