//! The same weights through agtrl-core and through burn (agtrl-train's `Policy`, the backend
//! agtrl-train selects), batch 1 and batched, so the core/burn ratio is measured, not assumed.
//!
//! Inputs: the R = 16 entity views of a synthetic team (padding rows included, as burn's
//! batched forward computes them), so both sides do the same work. Before timing, the Q values
//! of both are compared (max abs difference printed; must be ≤ 1e-4).
//!
//! ```text
//! cargo bench -p agtrl-suite --bench burn
//! ```

#[path = "common/burn_side.rs"]
mod burn_side;
mod common;

use std::time::Duration;

use agtrl_core::model::Model;
use agtrl_core::scratch::Scratch;
use agtrl_export::{Format, export};
use burn_side::{Inputs, R, burn_batch, burn_policy, core_batch, inputs};
use common::{A, FFN, H, N_ACTIONS, median_time};
use criterion::{BenchmarkId, Criterion, Throughput};

const BATCHES: [usize; 3] = [1, 64, 1024];

fn main() {
    let cfg = common::config(R);
    let sd = common::seeded_state_dict(&cfg, 42);
    let file = export(&sd, Format::F32, &[]).expect("f32 export").bytes;
    let model = Model::from_bytes(&file).expect("model");
    let device = agtrl_train::backend::device();
    let policy = burn_policy(&sd, &device);
    println!("burn backend: {}", agtrl_train::backend::selected());

    let mut scratch: Box<Scratch<R, H, FFN, A>> = Box::default();
    let data: Vec<(usize, Inputs)> = BATCHES.iter().map(|&b| (b, inputs(&model, b))).collect();
    for (b, x) in &data {
        let mut q = vec![0.0; b * N_ACTIONS];
        core_batch(&model, x, *b, &mut scratch, &mut q);
        let qb = burn_batch(&policy, x, *b, &device);
        let diff = q
            .iter()
            .zip(&qb)
            .map(|(a, c)| (a - c).abs())
            .fold(0.0f32, f32::max);
        println!("batch {b}: max |Q_core − Q_burn| = {diff:.2e}");
        assert!(diff <= 1e-4, "core and burn disagree by {diff}");
    }

    let mut c = Criterion::default()
        .warm_up_time(Duration::from_millis(300))
        .measurement_time(Duration::from_secs(1))
        .sample_size(20)
        .configure_from_args();
    {
        let mut group = c.benchmark_group("burn_vs_core");
        for (b, x) in &data {
            group.throughput(Throughput::Elements(*b as u64));
            let mut q = vec![0.0; b * N_ACTIONS];
            group.bench_with_input(BenchmarkId::new("agtrl_core", b), b, |bn, _| {
                bn.iter(|| core_batch(&model, x, *b, &mut scratch, &mut q));
            });
            group.bench_with_input(BenchmarkId::new("burn", b), b, |bn, _| {
                bn.iter(|| burn_batch(&policy, x, *b, &device));
            });
        }
        group.finish();
    }
    c.final_summary();

    println!();
    println!("| batch | agtrl-core (1 thread, sequential) | burn forward | burn / core |");
    println!("|---|---|---|---|");
    for (b, x) in &data {
        let runs = if *b >= 1024 { 20 } else { 200 };
        let mut q = vec![0.0; b * N_ACTIONS];
        let tc = median_time(3, runs, || core_batch(&model, x, *b, &mut scratch, &mut q));
        let tb = median_time(3, runs, || {
            std::hint::black_box(burn_batch(&policy, x, *b, &device));
        });
        println!(
            "| {b} | {:.1} µs ({:.2} µs/agent) | {:.1} µs ({:.2} µs/agent) | {:.1}× |",
            tc.as_secs_f64() * 1e6,
            tc.as_secs_f64() * 1e6 / *b as f64,
            tb.as_secs_f64() * 1e6,
            tb.as_secs_f64() * 1e6 / *b as f64,
            tb.as_secs_f64() / tc.as_secs_f64()
        );
    }
}
