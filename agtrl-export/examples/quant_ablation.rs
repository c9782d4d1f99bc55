//! Which activation points cost the int8-weight path its accuracy: fake-quantize one kind of
//! point at a time in the f32 reference (everything else f32, f32 weights), at 8 bits (affine)
//! and at 16 bits (symmetric), and report the Q error on held-out observations — of the
//! paper-sized fixture by default, or of any model and recorded observations:
//!
//! `cargo run -p agtrl-export --release --example quant_ablation [-- MODEL.safetensors CALIB.json EVAL.json]`

use agtrl_core::quant::model::{ActPoint, LayerPoint};
use agtrl_export::calib::parse_samples;
use agtrl_export::quantize::{ActBits, QuantOptions, Rounding, calibrate};
use agtrl_export::reference::forward_fake_quant;
use agtrl_export::state_dict::StateDict;

fn main() {
    let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");
    let args: Vec<String> = std::env::args().skip(1).collect();
    let (sd, calib, eval) = if let [model, calib, eval] = args.as_slice() {
        let sd = StateDict::from_file(model.as_ref()).unwrap();
        let read = |p: &str| parse_samples(&std::fs::read_to_string(p).unwrap(), &sd.config);
        let (c, e) = (read(calib).unwrap(), read(eval).unwrap());
        (sd, c, e)
    } else {
        let sd = StateDict::from_file(format!("{dir}/policy.safetensors").as_ref()).unwrap();
        let json = std::fs::read_to_string(format!("{dir}/policy_io.json")).unwrap();
        let samples = parse_samples(&json, &sd.config).unwrap();
        let (c, e) = samples.split_at(samples.len() / 2);
        (sd, c.to_vec(), e.to_vec())
    };
    for bits in [8u8, 16] {
        println!("--- {bits}-bit activation points (f32 weights)");
        let opts = QuantOptions {
            act_bits: ActBits::All(bits),
            rounding: Rounding::Nearest,
            int_norm: false,
        };
        let (acts, _) = calibrate(&sd, &calib, &opts).unwrap();
        ablate(&sd, &acts, &eval);
    }
}

fn ablate(
    sd: &StateDict,
    acts: &[agtrl_core::quant::ActQuant],
    eval: &[agtrl_export::calib::Sample],
) {
    type Pick = Box<dyn Fn(ActPoint) -> bool>;
    let kinds: Vec<(&str, Pick)> = vec![
        ("input", Box::new(|p| p == ActPoint::Input)),
        ("embed", Box::new(|p| p == ActPoint::Embed)),
        (
            "query+key",
            Box::new(|p| matches!(p, ActPoint::Layer(_, LayerPoint::Query | LayerPoint::Key))),
        ),
        (
            "value",
            Box::new(|p| matches!(p, ActPoint::Layer(_, LayerPoint::Value))),
        ),
        (
            "context",
            Box::new(|p| matches!(p, ActPoint::Layer(_, LayerPoint::Context))),
        ),
        (
            "mix",
            Box::new(|p| matches!(p, ActPoint::Layer(_, LayerPoint::Mix))),
        ),
        (
            "norm1+norm2",
            Box::new(|p| matches!(p, ActPoint::Layer(_, LayerPoint::Norm1 | LayerPoint::Norm2))),
        ),
        (
            "ffn",
            Box::new(|p| {
                matches!(
                    p,
                    ActPoint::Layer(_, LayerPoint::FfnHidden | LayerPoint::FfnOut)
                )
            }),
        ),
        ("all", Box::new(|_| true)),
    ];
    for (name, pick) in &kinds {
        let (mut max, mut sum, mut n, mut agree) = (0f32, 0f64, 0usize, 0usize);
        for s in eval {
            let a = forward_fake_quant(sd, &s.obs, &s.allow, None, None);
            let b = forward_fake_quant(sd, &s.obs, &s.allow, None, Some((acts, pick.as_ref())));
            let am = (0..a.len()).max_by(|&i, &j| a[i].total_cmp(&a[j])).unwrap();
            let bm = (0..b.len()).max_by(|&i, &j| b[i].total_cmp(&b[j])).unwrap();
            agree += usize::from(am == bm);
            for (x, y) in a.iter().zip(&b) {
                max = max.max((x - y).abs());
                sum += f64::from((x - y).abs());
                n += 1;
            }
        }
        println!(
            "{name:<12} max |dQ| {max:.4}  mean |dQ| {:.4}  agreement {:.2}%",
            sum / n as f64,
            100.0 * agree as f64 / eval.len() as f64
        );
    }
}
