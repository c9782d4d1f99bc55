//! Small PPO building blocks: explained variance and the row-0 fast path of the last layer.

use agtrl_train::data::to_vec;
use agtrl_train::model::{Policy, PolicyConfig, SplitMix, init_tensors, param_names};
use agtrl_train::training::explained_variance;
use burn::tensor::{Bool, Tensor, TensorData};

#[test]
fn explained_variance_is_one_for_exact_values_and_zero_for_the_mean() {
    let g = [1.0f32, 2.0, 4.0, 7.0];
    let exact = vec![g[..2].to_vec(), g[2..].to_vec()];
    assert!((explained_variance(&g, &exact) - 1.0).abs() < 1e-12);
    let mean = 3.5f32;
    let flat = vec![vec![mean; 2], vec![mean; 2]];
    assert!(explained_variance(&g, &flat).abs() < 1e-12);
    // Values off by a constant explain all the variance too.
    let shifted = vec![vec![0.0, 1.0], vec![3.0, 6.0]];
    assert!((explained_variance(&g, &shifted) - 1.0).abs() < 1e-12);
    assert!(explained_variance(&[2.0, 2.0], &[vec![1.0, 3.0]]).is_nan());
}

#[test]
fn last_layer_row0_path_equals_the_full_layer() {
    let dev = agtrl_train::backend::device();
    let (r, d, a) = (6usize, 7usize, 5usize);
    let pcfg = PolicyConfig::paper(d, r, a);
    let mut rng = SplitMix::new(7);
    let tensors = init_tensors(&param_names(&pcfg), &mut rng, 1.0);
    let policy = Policy::from_tensors(&pcfg, &tensors, &dev).expect("weights");
    let b = 9;
    let obs: Vec<f32> = (0..b * r * d).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
    let allow: Vec<bool> = (0..b * r * r)
        .map(|i| i % (r + 1) == 0 || rng.next_f32() < 0.5)
        .collect();
    let o = Tensor::<3>::from_data(TensorData::new(obs, [b, r, d]), &dev);
    let al = Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, r, r]), &dev);
    let masks = agtrl_train::model::Masks::new(al, pcfg.heads, pcfg.attention.code());
    let x = burn::tensor::activation::relu(policy.embed.forward(o));
    let x = policy.layers[0].forward(x, &masks, pcfg.heads);
    let full = to_vec(
        policy.layers[1]
            .forward(x.clone(), &masks, pcfg.heads)
            .narrow(1, 0, 1),
    );
    let row0 = to_vec(policy.layers[1].forward_row0(x, &masks, pcfg.heads));
    assert_eq!(full.len(), row0.len());
    let err = full
        .iter()
        .zip(&row0)
        .map(|(p, q)| (p - q).abs())
        .fold(0.0f32, f32::max);
    assert!(err < 1e-5, "row-0 path differs by {err}");
}
