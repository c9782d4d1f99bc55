//! The int8 accuracy target on real observations, pinned: the int8-weight export (format v2
//! defaults: 16-bit activations, GPTQ-rounded int8 weights, int16 embedding) of a trained
//! Spread policy agrees with its f32 export on ≥ 99 % of greedy actions over 400 observations
//! recorded from the f32 policy's own rollouts (calibrated on 128 other recorded
//! observations), both run through agtrl-core's step. 8-bit activations (the `--act-bits 8`
//! mode) are measured on the same data, to keep the reason for the default visible.
//!
//! `cargo test -p agtrl-export --release --test spread_agreement -- --nocapture` prints the
//! numbers. Provenance of the data: `tests/fixtures/spread_d1/README.md`.

use agtrl_core::model::Model;
use agtrl_export::calib::parse_samples;
use agtrl_export::quantize::{ActBits, QuantOptions, Rounding};
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Accuracy, Format, compare, export, export_with};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures/spread_d1");

fn measure(opts: &QuantOptions) -> (Accuracy, usize, usize) {
    let sd = StateDict::from_file(format!("{DIR}/model.safetensors").as_ref()).unwrap();
    let read = |f: &str| {
        let text = std::fs::read_to_string(format!("{DIR}/{f}")).unwrap();
        parse_samples(&text, &sd.config).unwrap()
    };
    let (calib, eval) = (read("calib.json"), read("eval.json"));
    assert_eq!((calib.len(), eval.len()), (128, 400));
    let f = export(&sd, Format::F32, &[]).unwrap();
    let q = export_with(&sd, Format::Int8, &calib, opts).unwrap();
    let fm = Model::from_bytes(&f.bytes).unwrap();
    let qm = Model::from_bytes(&q.bytes).unwrap();
    let acc = compare(&fm, &qm, &eval).unwrap();
    println!(
        "{opts:?}: agreement {:.2}% over {}, max |dQ| {:.4}, mean |dQ| {:.4} (mean Q spread {:.3}); f32 {} B, int8 {} B",
        100.0 * acc.greedy_agreement,
        acc.samples,
        acc.max_logit_error,
        acc.mean_logit_error,
        acc.mean_q_spread,
        f.bytes.len(),
        q.bytes.len()
    );
    (acc, f.bytes.len(), q.bytes.len())
}

#[test]
fn int8_weights_agree_with_f32_on_recorded_spread_observations() {
    let (acc, f32_bytes, int8_bytes) = measure(&QuantOptions::default());
    assert_eq!(acc.samples, 400);
    assert!(
        acc.greedy_agreement >= 0.99,
        "agreement {}",
        acc.greedy_agreement
    );
    assert!(acc.mean_logit_error < 0.01, "{}", acc.mean_logit_error);
    assert!(acc.max_logit_error < 0.1, "{}", acc.max_logit_error);
    // Where they disagree, the f32 policy was close to a tie.
    assert!(
        acc.disagreement_gaps
            .iter()
            .all(|g| *g < 2.0 * acc.max_logit_error)
    );
    assert!(
        int8_bytes * 5 < f32_bytes * 2,
        "{int8_bytes} vs {f32_bytes}"
    );

    // The same export with 8-bit activations: what format v1 did, and why 16 bits is the
    // default.
    let opts8 = QuantOptions {
        act_bits: ActBits::All(8),
        rounding: Rounding::Gptq,
        int_norm: false,
    };
    let (acc8, _, bytes8) = measure(&opts8);
    assert_eq!(
        bytes8, int8_bytes,
        "the activation width does not change the file size"
    );
    assert!(acc8.greedy_agreement < acc.greedy_agreement);
    assert!(acc8.mean_logit_error > 5.0 * acc.mean_logit_error);
}

/// The int-norm scheme (integer LayerNorm and softmax, `--int-norm`) on the same recorded
/// observations: the same ≥ 99 % greedy agreement with f32, and Q errors of the same order as
/// the float-norm int8 export's.
#[test]
fn int_norm_agrees_with_f32_on_recorded_spread_observations() {
    let (plain, _, plain_bytes) = measure(&QuantOptions::default());
    let opts = QuantOptions {
        int_norm: true,
        ..QuantOptions::default()
    };
    let (acc, _, bytes) = measure(&opts);
    assert_eq!(acc.samples, 400);
    assert!(
        acc.greedy_agreement >= 0.99,
        "agreement {}",
        acc.greedy_agreement
    );
    assert!(acc.mean_logit_error < 0.01, "{}", acc.mean_logit_error);
    assert!(acc.max_logit_error < 0.1, "{}", acc.max_logit_error);
    assert!(
        acc.mean_logit_error < 2.0 * plain.mean_logit_error,
        "{} vs {}",
        acc.mean_logit_error,
        plain.mean_logit_error
    );
    // One 16-byte-aligned tensor more (the shifts); the LayerNorm tensors stay 4 bytes each.
    assert!(
        bytes > plain_bytes && bytes <= plain_bytes + 48,
        "{bytes} vs {plain_bytes}"
    );
}
