//! The int8 network through the shared step API: pinned Q-value bits for the pinned tiny int8
//! file (so any change to the int8 arithmetic shows up here, and firmware can compare against
//! the same numbers), determinism, independence from buffer alignment, and agreement with the
//! f32 model of the same weights.

use agtrl_core::error::{ScratchDim, StepError};
use agtrl_core::model::Model;
use agtrl_core::policy::step;
use agtrl_core::scratch::Scratch;

const F32: &[u8] = include_bytes!("../../agtrl-export/tests/fixtures/tiny.f32.agtrl");
const INT8: &[u8] = include_bytes!("../../agtrl-export/tests/fixtures/tiny.int8.agtrl");
const IO: &str = include_str!("../../agtrl-export/tests/fixtures/tiny_io.json");

fn samples() -> Vec<(Vec<f32>, Vec<u64>)> {
    let v: serde_json::Value = serde_json::from_str(IO).unwrap();
    v["samples"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| {
            let obs: Vec<Vec<f32>> = serde_json::from_value(s["obs"].clone()).unwrap();
            let allow: Vec<Vec<bool>> = serde_json::from_value(s["allow"].clone()).unwrap();
            let bits = allow
                .iter()
                .map(|r| {
                    r.iter()
                        .enumerate()
                        .fold(0u64, |m, (k, a)| m | (u64::from(*a) << k))
                })
                .collect();
            (obs.concat(), bits)
        })
        .collect()
}

fn q_of(model: &Model<'_>, obs: &[f32], allow: &[u64]) -> Vec<f32> {
    let mut s = Box::new(Scratch::<16, 8, 16, 4>::new());
    step(model, obs, allow, None, &mut s).unwrap().q.to_vec()
}

#[test]
fn int8_q_values_are_pinned_bit_for_bit() {
    let m = Model::from_bytes(INT8).unwrap();
    let got: Vec<Vec<u32>> = samples()
        .iter()
        .take(3)
        .map(|(o, a)| q_of(&m, o, a).iter().map(|q| q.to_bits()).collect())
        .collect();
    let printable: Vec<Vec<f32>> = got
        .iter()
        .map(|r| r.iter().map(|b| f32::from_bits(*b)).collect())
        .collect();
    assert_eq!(got, PINNED, "int8 Q values changed: {printable:?}");
}

/// Q values of the first three tiny_io.json observations (as f32 bits), format v2 defaults
/// (16-bit activations, GPTQ int8 weights, int16 embedding): ≈
/// [1.0966104, -0.0035656, -0.2726119, -0.2102669], [0.9656616, -0.4687258, -0.4948932,
/// -0.3265561], [0.9674678, -0.0561972, -0.4873822, 0.0759699] (torch f32: see tiny_io.json).
const PINNED: &[&[u32]] = &[
    &[0x3f8c5dbb, 0xbb69ac13, 0xbe8b93c9, 0xbe575036],
    &[0x3f773599, 0xbeeffcd4, 0xbefd62a5, 0xbea7325d],
    &[0x3f77abf8, 0xbd662f00, 0xbef98a2a, 0x3d9b961d],
];

#[test]
fn int8_is_deterministic_and_alignment_free() {
    let m = Model::from_bytes(INT8).unwrap();
    // The same file at an odd address.
    let mut shifted = vec![0u8; INT8.len() + 1];
    shifted[1..].copy_from_slice(INT8);
    let m2 = Model::from_bytes(&shifted[1..]).unwrap();
    for (o, a) in samples() {
        let q1 = q_of(&m, &o, &a);
        let q2 = q_of(&m, &o, &a);
        let q3 = q_of(&m2, &o, &a);
        assert_eq!(
            q1.iter().map(|q| q.to_bits()).collect::<Vec<_>>(),
            q2.iter().map(|q| q.to_bits()).collect::<Vec<_>>()
        );
        assert_eq!(
            q1.iter().map(|q| q.to_bits()).collect::<Vec<_>>(),
            q3.iter().map(|q| q.to_bits()).collect::<Vec<_>>()
        );
    }
}

#[test]
fn int8_agrees_with_f32_on_the_fixture() {
    let (f, q) = (
        Model::from_bytes(F32).unwrap(),
        Model::from_bytes(INT8).unwrap(),
    );
    let mut max_err = 0f32;
    let mut agree = 0;
    let all = samples();
    for (o, a) in &all {
        let (x, y) = (q_of(&f, o, a), q_of(&q, o, a));
        for (u, v) in x.iter().zip(&y) {
            max_err = max_err.max((u - v).abs());
        }
        let am = |v: &[f32]| (0..v.len()).max_by(|&i, &j| v[i].total_cmp(&v[j])).unwrap();
        agree += usize::from(am(&x) == am(&y));
    }
    // Tolerance: the file is calibrated on these observations; measured max 0.03.
    assert!(max_err < 0.06, "max |dQ| {max_err}");
    assert_eq!(agree, all.len());
}

#[test]
fn int8_step_reports_capacity_and_input_errors() {
    let m = Model::from_bytes(INT8).unwrap();
    let (o, a) = &samples()[0];
    // Hidden 8 needs H >= 8.
    let mut small = Box::new(Scratch::<16, 4, 16, 4>::new());
    assert!(matches!(
        step(&m, o, a, None, &mut small),
        Err(StepError::ScratchTooSmall {
            dim: ScratchDim::Hidden,
            ..
        })
    ));
    // feat_dim 6 is staged in the FFN-wide buffer: FFN >= 16 (the model's) is enough here, and
    // an FFN below the model's is refused by the common check.
    let mut narrow = Box::new(Scratch::<16, 8, 8, 4>::new());
    assert!(matches!(
        step(&m, o, a, None, &mut narrow),
        Err(StepError::ScratchTooSmall {
            dim: ScratchDim::Ffn,
            ..
        })
    ));
    // NaN input.
    let mut bad = o.clone();
    bad[1] = f32::NAN;
    let mut s = Box::new(Scratch::<16, 8, 16, 4>::new());
    assert!(matches!(
        step(&m, &bad, a, None, &mut s),
        Err(StepError::NonFiniteInput { row: 0, col: 1 })
    ));
    // Unavailable actions get probability 0 and are never greedy.
    let av = [false, true, false, true];
    let out = step(&m, o, a, Some(&av), &mut s).unwrap();
    assert!(out.greedy == 1 || out.greedy == 3);
    assert_eq!(out.probs[0], 0.0);
    assert_eq!(out.probs[2], 0.0);
}

/// The DSP tile kernel QModel calls and the scalar reference give the same accumulator for
/// every (row, channel), on every int8-weight site of the tiny fixture, for random 16-bit
/// codes (row counts 1..=5 exercise the 2-row tiles and the odd tail).
#[test]
fn tile_kernel_equals_scalar_reference() {
    use agtrl_core::quant::model::for_each_acc_i16_reference;
    use agtrl_core::rng::Rng;
    let c = agtrl_core::format::Container::parse(INT8).unwrap();
    let mut rng = Rng::new(7);
    let mut checked = 0;
    for t in c
        .tensors()
        .filter(|t| t.dtype == agtrl_core::format::DType::I8)
    {
        let (out, inp) = (t.shape.dims()[0] as usize, t.shape.dims()[1] as usize);
        let bias: Vec<u8> = (0..out)
            .flat_map(|i| (i as i32 * 37 - 50).to_le_bytes())
            .collect();
        let lin = agtrl_core::quant::LinearQ {
            in_features: inp,
            out_features: out,
            weights: agtrl_core::quant::I8s(t.data),
            bias: agtrl_core::quant::LeI32s(&bias),
            requant: agtrl_core::quant::LeI32s(&[]),
        };
        for rows in 1..=5 {
            let x: Vec<i16> = (0..rows * inp).map(|_| rng.next_u32() as i16).collect();
            let mut a = vec![None; rows * out];
            let mut b = vec![None; rows * out];
            lin.for_each_acc_i16(&x, rows, 0..out, |r, ch, acc| a[r * out + ch] = Some(acc));
            for_each_acc_i16_reference(&lin, &x, rows, 0..out, |r, ch, acc| {
                b[r * out + ch] = Some(acc)
            });
            assert!(a.iter().all(Option::is_some), "{} rows {rows}", t.name);
            assert_eq!(a, b, "{} rows {rows}", t.name);
            checked += 1;
        }
    }
    assert!(checked >= 5 * 5, "checked {checked}");
}

/// A `QModel` with room for exactly the file's layers (here 1) loads the same network as the
/// default capacity: the int-norm pass gives the step's Q values bit for bit. One slot fewer is
/// `TooManyLayers`, not a truncated network.
#[test]
fn layer_capacity_is_checked_and_changes_no_bit() {
    use agtrl_core::format::Container;
    use agtrl_core::quant::{Int8Scratch, QModel, QuantLoadError};
    const INT_NORM: &[u8] = include_bytes!("../../agtrl-export/tests/fixtures/tiny.intnorm.agtrl");
    let c = Container::parse(INT_NORM).unwrap();
    assert_eq!(c.config().layers, 1);
    let q1 = QModel::<'_, 1>::from_container_with_capacity(&c).unwrap();
    assert_eq!(
        QModel::<'_, 0>::from_container_with_capacity(&c).unwrap_err(),
        QuantLoadError::TooManyLayers {
            layers: 1,
            capacity: 0
        }
    );
    assert!(QModel::from_container(&c).is_ok());
    let m = Model::from_bytes(INT_NORM).unwrap();
    let mut s8: Box<Int8Scratch<16, 8, 16>> = Box::new(Int8Scratch::new());
    for (obs, allow) in samples() {
        let want = q_of(&m, &obs, &allow);
        let mut got = vec![0f32; want.len()];
        q1.forward_int_norm(&obs, &allow, &mut s8, &mut got, &mut |_| {})
            .unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
    }
}
