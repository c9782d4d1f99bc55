//! The scratch size formula documented in `scratch.rs` and the README holds exactly, and the
//! figures quoted in the README are these.

use agtrl_core::model::Model;
use agtrl_core::quant::Int8Scratch;
use agtrl_core::scratch::Scratch;
use core::mem::size_of;

fn f32_part(r: usize, h: usize, f: usize, a: usize) -> usize {
    4 * (3 * r * h + 3 * h + f + r + 2 * a)
}

#[test]
fn scratch_size_formula_holds() {
    macro_rules! check {
        ($r:literal) => {{
            let total = size_of::<Scratch<$r, 32, 64, 5>>();
            let int8 = size_of::<Int8Scratch<$r, 32, 64>>();
            assert_eq!(total, Scratch::<$r, 32, 64, 5>::SIZE_BYTES);
            assert_eq!(total, f32_part($r, 32, 64, 5) + int8);
            println!(
                "Scratch<{}, 32, 64, 5>: {} bytes ({} f32 + {} int8)",
                $r,
                total,
                f32_part($r, 32, 64, 5),
                int8
            );
            total
        }};
    }
    let sizes = [check!(8), check!(16), check!(32), check!(64)];
    // Linear in R: each extra row costs 3·H f32 + 1 f32 weight + 5·H i16 activation codes
    // (format v2: int8-weight models keep 16-bit activation codes) + one i64 score (the
    // int-norm softmax's).
    assert_eq!(sizes[1] - sizes[0], 8 * (4 * (3 * 32 + 1) + 2 * 5 * 32 + 8));
    // The FFN buffer holds FFN_ROWS = 4 rows (the int8 kernel's row tile).
    assert_eq!(
        size_of::<Int8Scratch<16, 32, 64>>(),
        8 * 16 + 2 * (5 * 16 * 32 + 4 * 64) + 4 * 32
    );
    assert_eq!(
        Int8Scratch::<16, 32, 64>::SIZE_BYTES,
        size_of::<Int8Scratch<16, 32, 64>>()
    );
    println!("Model<'_>: {} bytes on this host", size_of::<Model<'_>>());
}

#[test]
fn parameter_count_matches_the_tensor_set() {
    use agtrl_core::config::{AttentionKind, ModelConfig};
    use agtrl_core::format::expected_tensors;
    for attention in [
        AttentionKind::Softmax,
        AttentionKind::Uniform,
        AttentionKind::Mean,
    ] {
        for (d, a, layers) in [(12, 5, 2), (7, 9, 1), (30, 36, 3)] {
            let config = ModelConfig {
                attention,
                layers,
                ..ModelConfig::new(d, a)
            };
            let numel: usize = expected_tensors(&config)
                .map(|k| k.expected_shape(&config).unwrap().numel().unwrap())
                .sum();
            assert_eq!(numel, config.parameter_count(), "{config:?}");
        }
    }
    // The paper's defaults for feat 12 / 5 actions, by hand: embed 32·12 + 32 = 416; per layer
    // in_proj 3·32·32 + 96, out_proj 32·32 + 32, linear1 64·32 + 64, linear2 32·64 + 32,
    // norms 4·32 = 8 544; head 5·32 + 5 = 165 → 416 + 2·8 544 + 165 = 17 669 (69 KiB of f32).
    assert_eq!(ModelConfig::new(12, 5).parameter_count(), 17_669);
}

#[test]
fn mac_count_by_hand() {
    use agtrl_core::config::{AttentionKind, ModelConfig};
    // Paper defaults, 12 features, 5 actions, 16 rows, softmax:
    // embed 16·12·32 = 6 144; layer 0: K,V 16·2·1024 = 32 768 and 16 rows ×
    // (Q 1 024 + scores 512 + values 512 + out 1 024 + FFN 4 096 = 7 168) = 114 688;
    // layer 1: K,V 32 768 + row 0 only 7 168; head 160 → 193 696.
    let c = ModelConfig::new(12, 5);
    assert_eq!(c.f32_macs(16), 193_696);
    // Mean: no K/V/Q; per updated row mean 512 + message 1 024 + FFN 4 096 = 5 632.
    let m = ModelConfig {
        attention: AttentionKind::Mean,
        ..c
    };
    assert_eq!(m.f32_macs(16), 6_144 + 16 * 5_632 + 5_632 + 160);
}
