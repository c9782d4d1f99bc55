//! The budget table: time per decision against the paper's 10 ms real-time budget, MACs per
//! step, and achieved GFLOP/s against this CPU's single-core f32 peak.
//!
//! A plain bench binary (no criterion): medians of many timed runs with `std::time::Instant`.
//! The peak is given two ways: *measured* — independent 4-lane multiply and add chains in the
//! same code generation as agtrl-core here (baseline x86-64: SSE2, 4 lanes, no FMA) — and
//! *theoretical* for the hardware, from the clock in `/proc/cpuinfo` and the documented
//! FLOPs per cycle of its widest FMA units (`lscpu` flags: avx512f + fma ⇒ 2 × 16-lane FMA =
//! 64 FLOP/cycle; avx2 + fma ⇒ 32; otherwise SSE 16).
//!
//! ```text
//! cargo bench -p agtrl-suite --bench budget
//! ```

mod common;

use std::hint::black_box;

use agtrl_core::model::Model;
use agtrl_core::obs::Observation;
use agtrl_core::scratch::Scratch;
use common::{
    A, F, FFN, Graphs, H, Scene, TEAM_ROWS, macs, macs_computed, median_time, team_step_par,
    team_step_seq,
};

/// The paper's real-time budget per decision step.
const BUDGET_MS: f64 = 10.0;

/// (clock in GHz, FLOP per cycle, which units) from /proc/cpuinfo.
fn hardware_peak() -> Option<(f64, f64, &'static str)> {
    let info = std::fs::read_to_string("/proc/cpuinfo").ok()?;
    let mhz: f64 = info
        .lines()
        .find(|l| l.starts_with("cpu MHz"))?
        .split(':')
        .nth(1)?
        .trim()
        .parse()
        .ok()?;
    let flags = info.lines().find(|l| l.starts_with("flags"))?;
    let has = |f: &str| flags.split_whitespace().any(|x| x == f);
    let (fpc, units) = if has("avx512f") && has("fma") {
        (64.0, "2 × AVX-512 FMA (16 f32 lanes)")
    } else if has("avx2") && has("fma") {
        (32.0, "2 × AVX2 FMA (8 f32 lanes)")
    } else {
        (16.0, "2 × SSE mul/add (4 f32 lanes)")
    };
    Some((mhz / 1e3, fpc, units))
}

fn main() {
    // Criterion-style flags (e.g. `--bench`) are accepted and ignored.
    let peak = common::measured_peak_gflops();
    let hw = hardware_peak();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "single-core f32 peak, measured (SSE2 mulps/addps chains, this build): {peak:.1} GFLOP/s"
    );
    if let Some((ghz, fpc, units)) = hw {
        println!(
            "single-core f32 peak, hardware: {ghz:.2} GHz × {fpc} FLOP/cycle ({units}) = {:.1} GFLOP/s",
            ghz * fpc
        );
    }
    println!(
        "agtrl-core kernels: {} (AVX2 + FMA when the CPU has them: agtrl-core's `std` feature)",
        agtrl_core::simd::active()
    );
    println!();
    println!(
        "| decision | rows R | time/step | vs 10 ms budget | MACs/step dense | MACs computed | \
         GFLOP/s (computed) | % of measured peak | % of hardware peak |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    let hw_peak = hw.map(|(g, f, _)| g * f);
    let row = |what: &str, rows: usize, secs: f64, (dense, mac): (usize, usize)| {
        let gflops = 2.0 * mac as f64 / secs / 1e9;
        println!(
            "| {what} | {rows} | {} | {:.2} % | {dense} | {mac} | {gflops:.2} | {:.1} % | {} |",
            fmt_time(secs),
            secs * 1e3 / BUDGET_MS * 100.0,
            gflops / peak * 100.0,
            hw_peak.map_or("-".into(), |p| format!("{:.1} %", gflops / p * 100.0)),
        );
    };

    // One agent: observation build + forward + greedy action (all rows valid).
    let (f32_file, int8_file) = common::model_files(TEAM_ROWS);
    let scene = Scene::new(64, 3);
    let mut graphs = Graphs::new();
    graphs.build(&scene);
    // The agent with the most rows in this scene.
    let int_norm_file = common::int_norm_file(TEAM_ROWS);
    let (f32_model, int8_model, int_norm_model) = (
        Model::from_bytes(&f32_file).expect("f32"),
        Model::from_bytes(&int8_file).expect("int8"),
        Model::from_bytes(&int_norm_file).expect("int-norm int8"),
    );
    let mut obs: Box<Observation<TEAM_ROWS, F>> = Box::default();
    let mut scratch: Box<Scratch<TEAM_ROWS, H, FFN, A>> = Box::default();
    let me = (0..scene.n())
        .max_by_key(|&i| {
            common::agent_step(&f32_model, &scene, &graphs, i, &mut obs, &mut scratch);
            obs.n_rows()
        })
        .expect("agents");
    common::agent_step(&f32_model, &scene, &graphs, me, &mut obs, &mut scratch);
    let rows = obs.n_rows();
    let cfg = *f32_model.config();
    for (name, model) in [
        ("one agent, f32", &f32_model),
        ("one agent, int8", &int8_model),
        ("one agent, int8 int-norm", &int_norm_model),
    ] {
        let t = median_time(50, 2000, || {
            black_box(common::agent_step(
                model,
                &scene,
                &graphs,
                me,
                &mut obs,
                &mut scratch,
            ));
        });
        row(
            name,
            rows,
            t.as_secs_f64(),
            (macs(&cfg, rows), macs_computed(&cfg, rows)),
        );
    }

    // Teams: graphs + every agent's step (MACs summed over the agents' actual rows).
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool");
    let all = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    for n in [5, 20, 27] {
        let scene = Scene::new(n, 3);
        let mut graphs = Graphs::new();
        graphs.build(&scene);
        let team_macs = (0..n)
            .map(|i| {
                common::agent_step(&f32_model, &scene, &graphs, i, &mut obs, &mut scratch);
                let r = obs.n_rows();
                (macs(&cfg, r), macs_computed(&cfg, r))
            })
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let mut actions = vec![0; n];
        let t1 = median_time(20, 500, || {
            one.install(|| team_step_seq(&f32_model, &scene, &mut graphs, &mut actions))
        });
        row(
            &format!("team of {n}, f32, 1 thread"),
            TEAM_ROWS,
            t1.as_secs_f64(),
            team_macs,
        );
        let tn = median_time(20, 500, || {
            all.install(|| team_step_par(&f32_model, &scene, &mut graphs, &mut actions))
        });
        row(
            &format!("team of {n}, f32, {threads} threads"),
            TEAM_ROWS,
            tn.as_secs_f64(),
            team_macs,
        );
        if n == 27 {
            let t8 = median_time(20, 500, || {
                one.install(|| team_step_seq(&int8_model, &scene, &mut graphs, &mut actions))
            });
            row(
                &format!("team of {n}, int8, 1 thread"),
                TEAM_ROWS,
                t8.as_secs_f64(),
                team_macs,
            );
        }
    }
    println!();
    println!(
        "(team rows: at most R = {TEAM_ROWS} per agent, fewer where fewer entities are in range; MACs counted per agent's actual rows)"
    );
}

fn fmt_time(secs: f64) -> String {
    if secs >= 1e-3 {
        format!("{:.3} ms", secs * 1e3)
    } else {
        format!("{:.1} µs", secs * 1e6)
    }
}
