//! Which burn backend runs the model: a cargo feature, picked at build time, with an
//! `AGTRL_BACKEND` override (`flex`, `ndarray`, `wgpu`, `cuda`) when several are compiled in.
//!
//! Default: `flex` (pure-Rust CPU; measured faster than the deprecated `ndarray` on this
//! model, see the crate docs). `wgpu` / `cuda` are for users with a GPU.

use burn::tensor::Device;

/// Names of the backends compiled into this build, in preference order.
pub fn compiled() -> Vec<&'static str> {
    let mut v = Vec::new();
    if cfg!(feature = "cuda") {
        v.push("cuda");
    }
    if cfg!(feature = "wgpu") {
        v.push("wgpu");
    }
    if cfg!(feature = "flex") {
        v.push("flex");
    }
    if cfg!(feature = "ndarray") {
        v.push("ndarray");
    }
    v
}

/// The backend name [`device`] uses.
pub fn selected() -> &'static str {
    let list = compiled();
    if let Ok(want) = std::env::var("AGTRL_BACKEND")
        && let Some(name) = list.iter().find(|n| **n == want)
    {
        return name;
    }
    list.first().copied().unwrap_or("none")
}

/// The device of the selected backend (no autodiff).
pub fn device() -> Device {
    match selected() {
        #[cfg(feature = "cuda")]
        "cuda" => Device::cuda(0),
        #[cfg(feature = "wgpu")]
        "wgpu" => Device::wgpu(Default::default()),
        #[cfg(feature = "ndarray")]
        "ndarray" => Device::ndarray(),
        #[cfg(feature = "flex")]
        "flex" => Device::flex(),
        _ => Device::default(),
    }
}

/// `agtrl bench-backend`: times the selected backend on a Spread-sized policy (R = 6 rows,
/// D = 7 features, paper sizes): forward at batch 1 and 48 (no autodiff), and a full PPO-style
/// training step (forward + backward + Adam) on a minibatch of `mb` samples. Prints one
/// JSON line.
pub fn bench(iters: usize, mb: usize) -> anyhow::Result<()> {
    // CPU time of this thread (ns, Linux schedstat): robust to other load on shared cores.
    fn cpu_ns() -> f64 {
        std::fs::read_to_string("/proc/thread-self/schedstat")
            .ok()
            .and_then(|s| {
                s.split_whitespace()
                    .next()
                    .and_then(|x| x.parse::<f64>().ok())
            })
            .unwrap_or(f64::NAN)
    }
    use crate::data::{mat_tensor, to_vec};
    use crate::model::{ActorCritic, Critic, SplitMix, critic_names, init_tensors, param_names};
    use burn::module::Module;
    use burn::optim::{AdamConfig, GradientsParams};
    use burn::tensor::{Bool, Tensor, TensorData};
    use std::time::Instant;
    let (r, d, a, c) = (6usize, 7usize, 5usize, 22usize);
    let pcfg = crate::model::PolicyConfig::paper(d, r, a);
    let mut rng = SplitMix::new(1);
    let mut tensors = init_tensors(&param_names(&pcfg), &mut rng, 1.0);
    tensors.extend(init_tensors(&critic_names(c, 64, 2), &mut rng, 1.0));
    let inputs = |b: usize, rng: &mut SplitMix, dev: &burn::tensor::Device| {
        let obs: Vec<f32> = (0..b * r * d).map(|_| rng.next_f32() * 2.0 - 1.0).collect();
        let allow: Vec<bool> = (0..b * r * r)
            .map(|i| (i % (r + 1) == 0) || rng.next_f32() < 0.6)
            .collect();
        (
            Tensor::<3>::from_data(TensorData::new(obs, [b, r, d]), dev),
            Tensor::<3, Bool>::from_data(TensorData::new(allow, [b, r, r]), dev),
        )
    };
    let dev = device();
    let policy = crate::model::Policy::from_tensors(&pcfg, &tensors, &dev)?;
    let mut fwd = |b: usize| -> (f64, f64) {
        let (o, al) = inputs(b, &mut rng, &dev);
        let _ = to_vec(policy.forward(o.clone(), al.clone()));
        let (t, c) = (Instant::now(), cpu_ns());
        for _ in 0..iters {
            let _ = to_vec(policy.forward(o.clone(), al.clone()));
        }
        (
            t.elapsed().as_secs_f64() / iters as f64,
            (cpu_ns() - c) * 1e-9 / iters as f64,
        )
    };
    let f1 = fwd(1);
    let f48 = fwd(48);
    let adev = dev.clone().autodiff();
    let mut model = ActorCritic {
        policy: crate::model::Policy::from_tensors(&pcfg, &tensors, &adev)?,
        critic: Critic::from_tensors(c, 64, 2, &tensors, 1000, &adev)?,
    };
    let mut optim = AdamConfig::new().init();
    let steps = (iters / 50).max(5);
    let mut rng = SplitMix::new(2);
    let mut step = |model: ActorCritic, optim: &mut burn::optim::ModuleOptimizer| -> ActorCritic {
        let (o, al) = inputs(mb, &mut rng, &adev);
        let crit = mat_tensor((0..mb * c).map(|_| rng.next_f32()).collect(), mb, c, &adev);
        let q = model.policy.forward(o, al);
        let loss = burn::tensor::activation::log_softmax(q, 1).mean()
            + model.critic.forward(crit).powi_scalar(2).mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        optim.step(1e-4, model, grads)
    };
    model = step(model, &mut optim);
    let (t, c) = (Instant::now(), cpu_ns());
    for _ in 0..steps {
        model = step(model, &mut optim);
    }
    let train = t.elapsed().as_secs_f64() / steps as f64;
    let train_cpu = (cpu_ns() - c) * 1e-9 / steps as f64;
    let _ = model.num_params();
    println!(
        "{{\"backend\": \"{}\", \"simd\": {}, \"attn_gemm\": {}, \"forward_b1_us\": {:.1}, \"forward_b1_cpu_us\": {:.1}, \"forward_b48_us\": {:.1}, \"forward_b48_cpu_us\": {:.1}, \"train_step_mb{}_ms\": {:.2}, \"train_step_cpu_ms\": {:.2}, \"train_cpu_us_per_sample\": {:.1}}}",
        selected(),
        cfg!(feature = "simd"),
        std::env::var("AGTRL_ATTN_MATMUL").is_ok_and(|v| v == "1"),
        f1.0 * 1e6,
        f1.1 * 1e6,
        f48.0 * 1e6,
        f48.1 * 1e6,
        mb,
        train * 1e3,
        train_cpu * 1e3,
        train_cpu * 1e6 / mb as f64
    );
    Ok(())
}
