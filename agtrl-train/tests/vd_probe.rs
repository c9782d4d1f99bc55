//! A learning probe (ignored by default; minutes of CPU): trains the value-decomposition
//! learner on Spread N = 3 with settings read from the environment and prints a greedy
//! evaluation every few updates, so faster-than-Table-3 schedules can be compared without
//! a CLI flag for every field.
//!
//! ```text
//! VD_PROBE_SECS=360 VD_TARGET_EVERY=40 VD_EPS_ANNEAL=20000 VD_MIXER=qmix \
//!   cargo test --release -p agtrl-train --test vd_probe -- --ignored --nocapture
//! ```

use std::time::Instant;

use agtrl_train::config::TrainConfig;
use agtrl_train::inference::{EvalOverrides, build_envs, evaluate};
use agtrl_train::training::Learner;
use agtrl_train::vd::{MixerKind, Vd, VdConfig};

fn var<T: std::str::FromStr>(name: &str, default: T) -> T {
    std::env::var(name)
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

#[test]
#[ignore = "a learning measurement, minutes of CPU"]
fn probe_spread() {
    let mixer = MixerKind::parse(&var("VD_MIXER", "transformer".to_string())).unwrap();
    let vd = VdConfig {
        mixer,
        target_every_episodes: var("VD_TARGET_EVERY", 200),
        eps_anneal_steps: var("VD_EPS_ANNEAL", 100_000),
        train_steps_per_update: var("VD_TRAIN_STEPS", 2),
        td_lambda: var("VD_LAMBDA", 0.0),
        lr: var("VD_LR", 1e-3),
        gamma: var("VD_GAMMA", 0.99),
        ..VdConfig::default()
    };
    let secs: f64 = var("VD_PROBE_SECS", 300.0);
    let seed: u64 = var("VD_SEED", 42);
    let cfg = TrainConfig::new("spread", 0, seed);
    let envs = build_envs(&cfg, &EvalOverrides::default(), vd.n_envs).unwrap();
    let d = envs.dims;
    let mut l = Vd::new(
        vd.clone(),
        cfg.policy(d.feat, d.rows, d.actions),
        envs,
        seed,
    )
    .unwrap();
    let dev = agtrl_train::backend::device();
    let t0 = Instant::now();
    let mut k = 0u64;
    println!("vd probe: {vd:?}");
    while t0.elapsed().as_secs_f64() < secs {
        let s = l.update().unwrap();
        k += 1;
        if k.is_multiple_of(25) {
            let mut ev = build_envs(&cfg, &EvalOverrides::default(), 25).unwrap();
            let r = evaluate(&l.policy().expect("AGTRL agent"), &mut ev, 50, 1, &dev).unwrap();
            println!(
                "wall {:7.1}s steps {:7} eps {:.3} td {:.4} qtot {:.3} explore-return {:8.3} | greedy(50) return {:8.3} POL {:.3}",
                t0.elapsed().as_secs_f64(),
                s.env_steps,
                s.entropy,
                s.policy_loss,
                s.value_loss,
                s.mean_return,
                r.mean_return,
                r.success
            );
            assert!(r.mean_return.is_finite());
        }
    }
}
