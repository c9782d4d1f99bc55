//! PPO's formulas against hand-worked cases and an independent numpy computation
//! (`tests/fixtures/ppo/gen_ppo_math.py` → `ppo_math.json`): GAE with and without
//! truncation bootstrapping, advantage and value normalisation, the clipped surrogate, value
//! loss, entropy, approximate KL, clip fraction and gradient clipping.

use agtrl_train::config::PpoConfig;
use agtrl_train::data::to_vec;
use agtrl_train::training::{
    GaeInput, PpoBatch, RunningStats, gae, grad_clipping, normalize_advantages, ppo_loss,
    ratio_stats,
};
use burn::grad_clipping::GradientClippingConfig;
use burn::tensor::{Bool, Int, Tensor, TensorData};
use serde_json::Value;

fn fixture() -> Value {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ppo/ppo_math.json"
    );
    serde_json::from_str(&std::fs::read_to_string(path).expect("fixture")).expect("json")
}

fn f32s(v: &Value) -> Vec<f32> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number") as f32)
        .collect()
}

fn f64s(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

fn mat_f32(v: &Value) -> Vec<Vec<f32>> {
    v.as_array().expect("rows").iter().map(f32s).collect()
}

fn mat_bool(v: &Value) -> Vec<Vec<bool>> {
    v.as_array()
        .expect("rows")
        .iter()
        .map(|r| {
            r.as_array()
                .expect("row")
                .iter()
                .map(|x| x.as_bool().expect("bool"))
                .collect()
        })
        .collect()
}

fn assert_close(what: &str, got: &[f32], want: &[f64], tol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (k, (&g, &w)) in got.iter().zip(want).enumerate() {
        assert!(
            (g as f64 - w).abs() <= tol * (1.0 + w.abs()),
            "{what}[{k}]: {g} vs numpy {w}"
        );
    }
}

/// γ = λ = 0.5, one sample, three steps; the episode ends after step 1.
/// rewards 1, 0, 2; values 0.5, 1, 0; the critic's value of the observation after step 1
/// is 3; the value after the rollout is 4.
/// Truncated at step 1: δ2 = 2 + 0.5·4 − 0 = 4; δ1 = 0 + 0.5·3 − 1 = 0.5 (cut);
/// δ0 = 1 + 0.5·1 − 0.5 = 1, A0 = 1 + 0.25·0.5 = 1.125. Returns A + V = 1.625, 1.5, 4.
/// Terminated at step 1: δ1 = −1, A0 = 1 − 0.25 = 0.75; returns 1.25, 0, 4.
#[test]
fn gae_hand_worked_truncation_and_termination() {
    let rewards = vec![vec![1.0], vec![0.0], vec![2.0]];
    let values = vec![vec![0.5], vec![1.0], vec![0.0]];
    let dones = vec![vec![false], vec![true], vec![false]];
    let final_values = vec![vec![0.0], vec![3.0], vec![0.0]];
    let not_terminated = vec![vec![false]; 3];
    let input = GaeInput {
        rewards: &rewards,
        values: &values,
        dones: &dones,
        terminated: &not_terminated,
        final_values: &final_values,
        last: &[4.0],
    };
    let (adv, ret) = gae(input, 0.5, 0.5);
    assert_eq!(adv, vec![1.125, 0.5, 4.0]);
    assert_eq!(ret, vec![1.625, 1.5, 4.0]);
    let (adv, ret) = gae(
        GaeInput {
            terminated: &dones,
            ..input
        },
        0.5,
        0.5,
    );
    assert_eq!(adv, vec![0.75, -1.0, 4.0]);
    assert_eq!(ret, vec![1.25, 0.0, 4.0]);
}

#[test]
fn gae_matches_numpy_with_and_without_bootstrapping() {
    let fx = fixture();
    for (k, case) in fx["gae"].as_array().expect("cases").iter().enumerate() {
        let rewards = mat_f32(&case["rewards"]);
        let values = mat_f32(&case["values"]);
        let dones = mat_bool(&case["dones"]);
        let terminated = mat_bool(&case["terminated"]);
        let final_values = mat_f32(&case["final_values"]);
        let last = f32s(&case["last"]);
        let (gamma, lambda) = (
            case["gamma"].as_f64().expect("gamma"),
            case["lambda"].as_f64().expect("lambda"),
        );
        let input = GaeInput {
            rewards: &rewards,
            values: &values,
            dones: &dones,
            terminated: &terminated,
            final_values: &final_values,
            last: &last,
        };
        let (adv, ret) = gae(input, gamma, lambda);
        assert_close(
            &format!("case {k} adv"),
            &adv,
            &f64s(&case["adv_bootstrap"]),
            1e-6,
        );
        assert_close(
            &format!("case {k} ret"),
            &ret,
            &f64s(&case["ret_bootstrap"]),
            1e-6,
        );
        let (adv, ret) = gae(
            GaeInput {
                terminated: &dones,
                ..input
            },
            gamma,
            lambda,
        );
        assert_close(
            &format!("case {k} adv terminal"),
            &adv,
            &f64s(&case["adv_terminal"]),
            1e-6,
        );
        assert_close(
            &format!("case {k} ret terminal"),
            &ret,
            &f64s(&case["ret_terminal"]),
            1e-6,
        );
    }
}

#[test]
fn advantage_normalisation_matches_numpy() {
    let fx = fixture();
    for case in fx["normalize"].as_array().expect("cases") {
        let mut x = f32s(&case["x"]);
        normalize_advantages(&mut x);
        assert_close("normalized", &x, &f64s(&case["normalized"]), 1e-6);
    }
    let mut empty: Vec<f32> = Vec::new();
    normalize_advantages(&mut empty);
    // A constant vector has zero spread: it maps to zeros (std floored at 1e-8), not NaN.
    let mut flat = vec![2.5f32; 4];
    normalize_advantages(&mut flat);
    assert_eq!(flat, vec![0.0; 4]);
}

#[test]
fn value_normalisation_statistics_match_numpy() {
    let fx = fixture();
    for case in fx["running"].as_array().expect("cases") {
        let mut stats = RunningStats::default();
        for b in case["batches"].as_array().expect("batches") {
            stats.update(&f32s(b));
        }
        assert_eq!(stats.count, case["count"].as_f64().expect("count"));
        let (mean, std) = (
            case["mean"].as_f64().expect("mean"),
            case["std"].as_f64().expect("std"),
        );
        assert!((stats.mean - mean).abs() < 1e-9, "{} vs {mean}", stats.mean);
        assert!((stats.std() - std).abs() < 1e-9, "{} vs {std}", stats.std());
        let probe = stats.normalize(&f32s(&case["probe"]));
        assert_close("probe", &probe, &f64s(&case["probe_normalized"]), 1e-6);
    }
    // Before two samples the scale is 1 (targets pass through shifted by the mean).
    let mut one = RunningStats::default();
    one.update(&[3.0]);
    assert_eq!((one.mean, one.std()), (3.0, 1.0));
}

#[test]
fn ppo_losses_match_numpy() {
    let fx = fixture();
    let dev = agtrl_train::backend::device();
    for (k, case) in fx["loss"].as_array().expect("cases").iter().enumerate() {
        let logits = mat_f32(&case["logits"]);
        let (m, a) = (logits.len(), logits[0].len());
        let unavail = mat_bool(&case["unavail"]);
        let actions: Vec<i64> = case["actions"]
            .as_array()
            .expect("actions")
            .iter()
            .map(|x| x.as_i64().expect("int"))
            .collect();
        let t1 = |key: &str| {
            let v = f32s(&case[key]);
            Tensor::<1>::from_data(TensorData::new(v, [m]), &dev)
        };
        let batch = PpoBatch {
            logits: Tensor::<2>::from_data(TensorData::new(logits.concat(), [m, a]), &dev),
            unavail: Tensor::<2, Bool>::from_data(TensorData::new(unavail.concat(), [m, a]), &dev),
            actions: Tensor::<2, Int>::from_data(TensorData::new(actions, [m, 1]), &dev),
            old_logp: t1("old_logp"),
            advantages: t1("advantages"),
            values: t1("values"),
            targets: t1("targets"),
        };
        let num = |key: &str| case[key].as_f64().expect("number");
        let loss = ppo_loss(batch, num("clip"), num("vf_coef"), num("ent_coef"));
        let scalar = |t: Tensor<1>| to_vec(t)[0];
        for (what, got) in [
            ("policy", scalar(loss.policy)),
            ("value", scalar(loss.value)),
            ("entropy", scalar(loss.entropy)),
            ("total", scalar(loss.total)),
        ] {
            assert_close(&format!("case {k} {what}"), &[got], &[num(what)], 1e-5);
        }
        let log_ratio = to_vec(loss.log_ratio);
        assert_close(
            &format!("case {k} log_ratio"),
            &log_ratio,
            &f64s(&case["log_ratio"]),
            1e-5,
        );
        let (kl, clip_frac) = ratio_stats(&f32s(&case["log_ratio"]), num("clip"));
        assert!((kl - num("approx_kl")).abs() < 1e-6, "case {k}: kl {kl}");
        assert_eq!(clip_frac, num("clip_frac"), "case {k}");
    }
}

/// Hand-worked: a gradient (12, 16) has norm 20; clipped to norm 10 it is (6, 8). A short
/// one passes unchanged.
#[test]
fn gradient_clipping_scales_each_parameter_to_max_norm() {
    let dev = agtrl_train::backend::device();
    let cfg = PpoConfig::default();
    assert!(matches!(grad_clipping(&cfg), Some(GradientClippingConfig::Norm(n)) if n == 10.0));
    let clip = grad_clipping(&cfg).expect("on").init();
    let g = Tensor::<1>::from_data(TensorData::new(vec![12.0f32, 16.0], [2]), &dev);
    let c = to_vec(clip.clip_gradient(g));
    assert!(
        (c[0] - 6.0).abs() < 1e-5 && (c[1] - 8.0).abs() < 1e-5,
        "{c:?}"
    );
    let short = Tensor::<1>::from_data(TensorData::new(vec![3.0f32, 4.0], [2]), &dev);
    assert_eq!(to_vec(clip.clip_gradient(short)), vec![3.0, 4.0]);
    let off = PpoConfig {
        max_grad_norm: 0.0,
        ..PpoConfig::default()
    };
    assert!(grad_clipping(&off).is_none());
}
