//! Shared pieces of the benches: seeded models exported through agtrl-export, synthetic
//! scenes at constant density, the team step, MAC counting and this CPU's peak.
#![allow(dead_code)] // each bench uses a subset

use std::collections::BTreeMap;
use std::hint::black_box;
use std::time::{Duration, Instant};

use agtrl_core::config::ModelConfig;
use agtrl_core::format::expected_tensors;
use agtrl_core::graph::{CommGraph, GraphConfig};
use agtrl_core::model::Model;
use agtrl_core::obs::{Observation, RoleFlags};
use agtrl_core::policy::step_observation;
use agtrl_core::rng::Rng;
use agtrl_core::scratch::Scratch;
use agtrl_export::state_dict::{StateDict, Tensor};
use agtrl_export::{Format, calib, export};
use rayon::prelude::*;

/// Columns per entity row: MPE Spread's 5 features + AG_IN + IS_AG.
pub const F: usize = 7;
/// Caller features per row (F without the role flags).
pub const FEATS: usize = F - 2;
/// Actions (MPE: no-op, ±x, ±y).
pub const N_ACTIONS: usize = 5;
/// Scratch capacities: hidden, FFN, actions.
pub const H: usize = 32;
pub const FFN: usize = 64;
pub const A: usize = 8;
/// Communication and sensing radius of the synthetic scenes.
pub const RADIUS: f32 = 1.0;
/// Expected number of other agents within the radius (the scene density).
pub const MEAN_IN_RANGE: f32 = 6.0;
/// Out-neighbours kept per agent.
pub const K: usize = 16;
/// Largest team the team benches build.
pub const MAX_AGENTS: usize = 1024;
/// Rows per agent in the team step.
pub const TEAM_ROWS: usize = 16;

/// The paper's network (hidden 32, 4 heads, 2 layers, FFN 64) on Spread rows, up to
/// `max_rows` rows.
pub fn config(max_rows: usize) -> ModelConfig {
    let mut c = ModelConfig::new(F, N_ACTIONS);
    c.max_rows = max_rows;
    c
}

/// Seeded weights (PyTorch's default Linear init range) for every tensor of `config`.
pub fn seeded_state_dict(config: &ModelConfig, seed: u64) -> StateDict {
    let mut rng = Rng::new(seed);
    let mut tensors = BTreeMap::new();
    for key in expected_tensors(config) {
        let shape = key.expected_shape(config).expect("shape");
        let dims: Vec<usize> = shape.dims().iter().map(|&d| d as usize).collect();
        let name = key.to_string();
        let fan_in = if dims.len() == 2 { dims[1] } else { 0 };
        let bound = if fan_in > 0 {
            1.0 / (fan_in as f32).sqrt()
        } else {
            0.1
        };
        let gain = name.contains("norm") && name.ends_with(".weight");
        let data = (0..shape.numel().expect("numel"))
            .map(|_| {
                let u = rng.next_f32() * 2.0 - 1.0;
                if gain { 1.0 + 0.1 * u } else { bound * u }
            })
            .collect();
        tensors.insert(name, Tensor { shape: dims, data });
    }
    StateDict {
        config: *config,
        tensors,
    }
}

/// The f32 and int8 weight files (int8 calibrated on agtrl-export's synthetic samples).
pub fn model_files(max_rows: usize) -> (Vec<u8>, Vec<u8>) {
    let sd = seeded_state_dict(&config(max_rows), 42);
    let samples = calib::synthetic(&sd.config, 256, 7);
    let f32_file = export(&sd, Format::F32, &samples)
        .expect("f32 export")
        .bytes;
    let int8_file = export(&sd, Format::Int8, &samples)
        .expect("int8 export")
        .bytes;
    (f32_file, int8_file)
}

/// [`model_files`]' int8 export with the int-norm scheme (integer LayerNorm and softmax,
/// `QuantOptions::int_norm`): the same weights and calibration samples.
pub fn int_norm_file(max_rows: usize) -> Vec<u8> {
    let sd = seeded_state_dict(&config(max_rows), 42);
    let samples = calib::synthetic(&sd.config, 256, 7);
    let opts = agtrl_export::quantize::QuantOptions {
        int_norm: true,
        ..Default::default()
    };
    agtrl_export::export_with(&sd, Format::Int8, &samples, &opts)
        .expect("int-norm export")
        .bytes
}

/// Multiply-accumulates of one step on `rows` rows, counted densely: every row through
/// every layer, scores and weighted sums over all `rows` keys, the head on row 0 (the
/// reference network's work).
pub fn macs(c: &ModelConfig, rows: usize) -> usize {
    let (d, h, f, a) = (c.feat_dim, c.hidden, c.ffn, c.n_actions);
    rows * d * h + c.layers * (4 * rows * h * h + 2 * rows * rows * h + 2 * rows * h * f) + h * a
}

/// The MACs agtrl-core computes: its last layer updates row 0 only (keys and values of every
/// row, then one query, attention row, output projection and FFN row), in the f32 and the
/// int8 path alike.
pub fn macs_computed(c: &ModelConfig, rows: usize) -> usize {
    if c.layers == 0 {
        return macs(c, rows);
    }
    let (h, f) = (c.hidden, c.ffn);
    let full_layer = 4 * rows * h * h + 2 * rows * rows * h + 2 * rows * h * f;
    let last_row0 = 2 * rows * h * h + 2 * h * h + 2 * rows * h + 2 * h * f;
    macs(c, rows) - full_layer + last_row0
}

/// A synthetic team: `n` agents and `n` landmarks spread over a square whose side grows
/// with √n, so every agent has ~[`MEAN_IN_RANGE`] others within [`RADIUS`] at any `n`.
pub struct Scene {
    pub agents: Vec<[f32; 2]>,
    pub headings: Vec<f32>,
    pub velocities: Vec<[f32; 2]>,
    /// Agents first, then landmarks (the sensing graph's positions).
    pub all: Vec<[f32; 2]>,
}

impl Scene {
    pub fn new(n: usize, seed: u64) -> Self {
        let side = (n as f32 * core::f32::consts::PI * RADIUS * RADIUS / MEAN_IN_RANGE).sqrt();
        let mut rng = Rng::new(seed);
        let mut pt = || [rng.next_f32() * side, rng.next_f32() * side];
        let agents: Vec<[f32; 2]> = (0..n).map(|_| pt()).collect();
        let landmarks: Vec<[f32; 2]> = (0..n).map(|_| pt()).collect();
        let mut rng = Rng::new(seed ^ 1);
        let headings = (0..n)
            .map(|_| (rng.next_f32() * 2.0 - 1.0) * core::f32::consts::PI)
            .collect();
        let velocities = (0..n)
            .map(|_| [rng.next_f32() - 0.5, rng.next_f32() - 0.5])
            .collect();
        let all = agents.iter().chain(&landmarks).copied().collect();
        Self {
            agents,
            headings,
            velocities,
            all,
        }
    }

    pub fn n(&self) -> usize {
        self.agents.len()
    }
}

/// Graphs of a team step: communication (120° FOV) and sensing (360°, agents + landmarks).
pub struct Graphs {
    pub comm: Box<CommGraph<MAX_AGENTS, K>>,
    pub sense: Box<CommGraph<{ 2 * MAX_AGENTS }, K>>,
}

impl Graphs {
    pub fn new() -> Self {
        Self {
            comm: Box::new(CommGraph::new(GraphConfig::new(RADIUS)).expect("graph")),
            sense: Box::new(
                CommGraph::new(GraphConfig::new(RADIUS).with_fov(360.0)).expect("graph"),
            ),
        }
    }

    /// Both graph constructions of one team step.
    pub fn build(&mut self, s: &Scene) {
        self.comm.build(&s.agents, &s.headings).expect("comm graph");
        let headings = vec![0.0; s.all.len()];
        self.sense.build(&s.all, &headings).expect("sense graph");
    }
}

/// Caller features of an entity seen from `me`: relative position, velocity, kind.
fn feats(me: [f32; 2], p: [f32; 2], v: [f32; 2], kind: f32) -> [f32; FEATS] {
    [p[0] - me[0], p[1] - me[1], v[0], v[1], kind]
}

/// One agent's decision: build its observation (self, graph neighbours, sensed landmarks,
/// nearest first, `R` rows), run the policy, return the greedy action.
pub fn agent_step<const R: usize>(
    model: &Model<'_>,
    s: &Scene,
    g: &Graphs,
    me: usize,
    obs: &mut Observation<R, F>,
    scratch: &mut Scratch<R, H, FFN, A>,
) -> usize {
    let n = s.n();
    let p = s.agents[me];
    let mut b = obs
        .builder(RoleFlags::ALL, me, p, &feats(p, p, s.velocities[me], 0.0))
        .expect("self row");
    for &j in g.comm.neighbours(me) {
        let j = usize::from(j);
        let f = feats(p, s.agents[j], s.velocities[j], 0.0);
        b.push_teammate(j, s.agents[j], &f).expect("teammate row");
    }
    for &j in g.sense.neighbours(me) {
        let j = usize::from(j);
        if j >= n {
            let f = feats(p, s.all[j], [0.0, 0.0], 1.0);
            b.push_entity(s.all[j], &f).expect("landmark row");
        }
    }
    b.finish(&*g.comm);
    step_observation(model, obs, None, scratch)
        .expect("step")
        .greedy
}

/// The team step: both graphs, then every agent's own decision, sequentially.
pub fn team_step_seq(model: &Model<'_>, s: &Scene, g: &mut Graphs, actions: &mut [usize]) {
    g.build(s);
    let mut obs: Box<Observation<TEAM_ROWS, F>> = Box::default();
    let mut scratch: Box<Scratch<TEAM_ROWS, H, FFN, A>> = Box::default();
    for (me, a) in actions.iter_mut().enumerate() {
        *a = agent_step(model, s, g, me, &mut obs, &mut scratch);
    }
}

/// The team step with the agents' decisions spread over the current rayon pool.
pub fn team_step_par(model: &Model<'_>, s: &Scene, g: &mut Graphs, actions: &mut [usize]) {
    g.build(s);
    let g = &*g;
    actions.par_iter_mut().enumerate().for_each_init(
        || {
            (
                Box::<Observation<TEAM_ROWS, F>>::default(),
                Box::<Scratch<TEAM_ROWS, H, FFN, A>>::default(),
            )
        },
        |(obs, scratch), (me, a)| *a = agent_step(model, s, g, me, obs, scratch),
    );
}

/// Median wall time of `f` over `runs` runs after `warmup` runs.
pub fn median_time(warmup: usize, runs: usize, mut f: impl FnMut()) -> Duration {
    for _ in 0..warmup {
        f();
    }
    let mut t: Vec<Duration> = (0..runs)
        .map(|_| {
            let t0 = Instant::now();
            f();
            t0.elapsed()
        })
        .collect();
    t.sort();
    t[t.len() / 2]
}

/// Single-core f32 peak of *this binary's* code generation, measured: independent 4-lane
/// multiply chains and add chains (7 of each, so the 16 SSE registers hold every accumulator
/// and both constants: the baseline x86-64 target has SSE2 and no FMA, so LLVM emits `mulps`
/// and `addps`). Returns the fastest of 100 short runs in GFLOP/s (one FLOP per lane per operation).
pub fn measured_peak_gflops() -> f64 {
    const CHAINS: usize = 7;
    const ITERS: usize = 1_000_000;
    let mut prod = [[1.0f32; 4]; CHAINS];
    let mut sum = [[0.0f32; 4]; CHAINS];
    let m = black_box([0.999_999_9f32; 4]);
    let c = black_box([1e-9f32; 4]);
    // Many short runs, keep the fastest: on a shared machine some run gets the core alone.
    let best = (0..100)
        .map(|_| {
            let t0 = Instant::now();
            for _ in 0..ITERS {
                for (p, s) in prod.iter_mut().zip(sum.iter_mut()) {
                    for l in 0..4 {
                        p[l] *= m[l];
                        s[l] += c[l];
                    }
                }
            }
            black_box((&prod, &sum));
            t0.elapsed()
        })
        .min()
        .expect("runs");
    (CHAINS * 4 * 2 * ITERS) as f64 / best.as_secs_f64() / 1e9
}
