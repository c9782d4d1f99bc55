//! One value-decomposition update (collect a batch of episodes, one gradient step) on Spread
//! N = 3, per `--algo` with its defaults: the throughput the agtrl-train README reports, as
//! env steps per second of one core.
//!
//! ```text
//! cargo bench -p agtrl-suite --bench vd
//! ```

use std::time::Duration;

use agtrl_train::config::{Algo, TrainConfig};
use agtrl_train::inference::{EvalOverrides, build_envs};
use agtrl_train::training::Learner;
use agtrl_train::vd::{Vd, VdConfig};
use criterion::{Criterion, Throughput};

fn learner(algo: Algo) -> (Vd, u64) {
    let mut cfg = TrainConfig::new("spread", 1_000_000, 42);
    cfg.algo = algo;
    cfg.vd = VdConfig::for_algo(algo).expect("a VD algo");
    let envs = build_envs(&cfg, &EvalOverrides::default(), cfg.vd.n_envs).expect("spread");
    let d = envs.dims;
    let steps_per_update = (cfg.vd.episodes_per_update * 25) as u64;
    let mut l = Vd::new(
        cfg.vd.clone(),
        cfg.policy(d.feat, d.rows, d.actions),
        envs,
        42,
    )
    .expect("learner");
    // Fill the buffer past one batch so every timed update trains.
    while l.buffer_len() < cfg.vd.batch_episodes {
        l.update().expect("update");
    }
    (l, steps_per_update)
}

fn main() {
    let mut c = Criterion::default()
        .sample_size(10)
        .warm_up_time(Duration::from_secs(2))
        .measurement_time(Duration::from_secs(10))
        .configure_from_args();
    let mut group = c.benchmark_group("vd_update_spread3");
    for algo in [Algo::Qmix, Algo::Vdn, Algo::AgtrlVd, Algo::AgtrlQmix] {
        let (mut l, steps) = learner(algo);
        group.throughput(Throughput::Elements(steps));
        group.bench_function(algo.name(), |b| b.iter(|| l.update().expect("update")));
    }
    group.finish();
    c.final_summary();
}
