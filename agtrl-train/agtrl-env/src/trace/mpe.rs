//! Replay of mpe2 reference traces (the JSON format of `tests/fixtures/mpe/`).
//!
//! A trace holds the initial state of one episode and, per step, the actions of every
//! agent and what mpe2 returned. [`replay_file`] rebuilds the scenario from the trace's
//! parameters, starts it from `init` (positions; velocities zero), applies the recorded
//! actions and measures the max abs error of positions, velocities, the f64 observations
//! (vs `obs_f64`), the f32 observations (vs `obs`) and rewards. It also samples the initial
//! state from the trace's seed with our reproduction of numpy's PCG64 and reports its
//! distance to `init`.
//!
//! ```no_run
//! use agtrl_env::trace::mpe::{replay_file, TOLERANCE};
//! let report = replay_file("tests/fixtures/mpe/simple_spread_N3_seed1.json".as_ref())?;
//! assert!(report.max_error() <= TOLERANCE);
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```

use std::fmt;
use std::path::{Path, PathBuf};

use serde::Deserialize;

use crate::mpe::{MpeEnv, PreyPolicy, SpreadConfig, TagConfig};
use crate::{EnvError, MultiAgentEnv};

/// Max abs error allowed on positions, velocities, f64 observations and rewards.
pub const TOLERANCE: f64 = 1e-9;
/// Max abs error allowed on the float32 observations (`obs`), which we compare after
/// casting our f64 observation to f32 — identical casts give 0.
pub const TOLERANCE_F32: f64 = 1e-6;

#[derive(Debug, Deserialize)]
struct TraceJson {
    scenario: String,
    params: ParamsJson,
    seed: u64,
    agents: Vec<String>,
    landmarks: usize,
    world: WorldJson,
    agent_props: Vec<PropsJson>,
    init: InitJson,
    steps: Vec<StepJson>,
}

#[derive(Debug, Deserialize)]
#[allow(non_snake_case)]
struct ParamsJson {
    N: Option<usize>,
    local_ratio: Option<f64>,
    num_good: Option<usize>,
    num_adversaries: Option<usize>,
    num_obstacles: Option<usize>,
    max_cycles: usize,
}

#[derive(Debug, Deserialize)]
struct WorldJson {
    dt: f64,
    damping: f64,
    contact_force: f64,
    contact_margin: f64,
}

#[derive(Debug, Deserialize)]
struct PropsJson {
    size: f64,
    mass: f64,
    accel: Option<f64>,
    max_speed: Option<f64>,
}

#[derive(Debug, Deserialize)]
struct InitJson {
    agent_pos: Vec<[f64; 2]>,
    landmark_pos: Vec<[f64; 2]>,
    obs: Vec<Vec<f64>>,
    obs_f64: Vec<Vec<f64>>,
}

#[derive(Debug, Deserialize)]
struct StepJson {
    actions: Vec<usize>,
    obs: Vec<Vec<f64>>,
    obs_f64: Vec<Vec<f64>>,
    rewards: Vec<f64>,
    agent_pos: Vec<[f64; 2]>,
    agent_vel: Vec<[f64; 2]>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

/// The result of replaying one trace.
#[derive(Debug, Clone, PartialEq)]
pub struct TraceReport {
    /// The file.
    pub path: PathBuf,
    /// `simple_spread` or `simple_tag`.
    pub scenario: String,
    /// Agents in the world (Tag: predators + prey).
    pub n_agents: usize,
    /// Steps replayed.
    pub steps: usize,
    /// Max abs error of agent positions over all steps.
    pub pos_err: f64,
    /// Max abs error of agent velocities.
    pub vel_err: f64,
    /// Max abs error of the f64 observations (vs `obs_f64`, including `init`).
    pub obs_err: f64,
    /// Max abs error of f32(our observation) vs the recorded float32 `obs`.
    pub obs_f32_err: f64,
    /// Max abs error of the rewards.
    pub reward_err: f64,
    /// Steps whose terminated/truncated flags differ from the trace.
    pub flag_mismatches: usize,
    /// Max abs difference between `init` and our `reset(seed)` (numpy PCG64 reproduction).
    pub reset_err: f64,
}

impl TraceReport {
    /// The largest of the position, velocity, observation and reward errors.
    pub fn max_error(&self) -> f64 {
        self.pos_err
            .max(self.vel_err)
            .max(self.obs_err)
            .max(self.reward_err)
    }

    /// `Ok` when every error is within [`TOLERANCE`] (f32 obs within [`TOLERANCE_F32`])
    /// and the flags agree; otherwise the first quantity that deviates.
    pub fn check(&self) -> Result<(), EnvError> {
        let checks = [
            ("positions", self.pos_err, TOLERANCE),
            ("velocities", self.vel_err, TOLERANCE),
            ("observations (obs_f64)", self.obs_err, TOLERANCE),
            (
                "observations (obs, float32)",
                self.obs_f32_err,
                TOLERANCE_F32,
            ),
            ("rewards", self.reward_err, TOLERANCE),
            (
                "terminated/truncated flags",
                self.flag_mismatches as f64,
                0.0,
            ),
        ];
        for (what, error, tolerance) in checks {
            // NaN counts as a deviation.
            if error.is_nan() || error > tolerance {
                return Err(EnvError::TraceMismatch {
                    path: self.path.clone(),
                    what,
                    error,
                    tolerance,
                });
            }
        }
        Ok(())
    }
}

impl fmt::Display for TraceReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {} agents={} steps={} pos={:.1e} vel={:.1e} obs_f64={:.1e} obs_f32={:.1e} reward={:.1e} flags={} reset(seed)={:.1e} {}",
            self.path.display(),
            self.scenario,
            self.n_agents,
            self.steps,
            self.pos_err,
            self.vel_err,
            self.obs_err,
            self.obs_f32_err,
            self.reward_err,
            if self.flag_mismatches == 0 {
                "ok"
            } else {
                "MISMATCH"
            },
            self.reset_err,
            if self.check().is_ok() { "OK" } else { "FAIL" },
        )
    }
}

pub(crate) fn malformed(path: &Path, reason: impl Into<String>) -> EnvError {
    EnvError::MalformedTrace {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
}

fn max_abs(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, |m, e| if e > m || e.is_nan() { e } else { m })
}

fn bodies_err(env: &MpeEnv, recorded: &[[f64; 2]], vel: bool) -> f64 {
    let mut m: f64 = 0.0;
    for (b, r) in env.world().agents().iter().zip(recorded) {
        let v = if vel { b.vel } else { b.pos };
        m = m.max(max_abs(&v, r));
    }
    m
}

/// Observation errors of every agent: (f64 vs `obs_f64`, f32 cast vs `obs`).
fn obs_err(
    env: &MpeEnv,
    path: &Path,
    obs64: &[Vec<f64>],
    obs32: &[Vec<f64>],
) -> Result<(f64, f64), EnvError> {
    let n = env.n_world_agents();
    if obs64.len() != n || obs32.len() != n {
        return Err(malformed(
            path,
            format!(
                "observations for {}/{} agents, expected {n}",
                obs64.len(),
                obs32.len()
            ),
        ));
    }
    let (mut e64, mut e32) = (0.0f64, 0.0f64);
    for i in 0..n {
        let ours = env.world_obs(i);
        if obs64[i].len() != ours.len() || obs32[i].len() != ours.len() {
            return Err(malformed(
                path,
                format!(
                    "observation of agent {i} has length {}/{}, the scenario's layout has {}",
                    obs64[i].len(),
                    obs32[i].len(),
                    ours.len()
                ),
            ));
        }
        e64 = e64.max(max_abs(&ours, &obs64[i]));
        let ours32: Vec<f64> = ours.iter().map(|&x| f64::from(x as f32)).collect();
        e32 = e32.max(max_abs(&ours32, &obs32[i]));
    }
    Ok((e64, e32))
}

fn build_env(tr: &TraceJson, path: &Path) -> Result<MpeEnv, EnvError> {
    let p = &tr.params;
    let need = |v: Option<usize>, name: &str| {
        v.ok_or_else(|| malformed(path, format!("params.{name} missing for {}", tr.scenario)))
    };
    let env = match tr.scenario.as_str() {
        "simple_spread" => MpeEnv::spread(SpreadConfig {
            n_agents: need(p.N, "N")?,
            local_ratio: p
                .local_ratio
                .ok_or_else(|| malformed(path, "params.local_ratio missing"))?,
            max_cycles: p.max_cycles,
        }),
        "simple_tag" => MpeEnv::tag(TagConfig {
            n_predators: need(p.num_adversaries, "num_adversaries")?,
            n_prey: need(p.num_good, "num_good")?,
            n_obstacles: need(p.num_obstacles, "num_obstacles")?,
            max_cycles: p.max_cycles,
            prey: PreyPolicy::Still,
        }),
        other => {
            return Err(malformed(
                path,
                format!("unknown scenario `{other}` (expected simple_spread or simple_tag)"),
            ));
        }
    }
    .map_err(|e| malformed(path, format!("bad params: {e}")))?;
    // The trace must describe the physics we implement.
    let w = env.world();
    let consts = [
        ("world.dt", tr.world.dt, w.dt),
        ("world.damping", tr.world.damping, w.damping),
        (
            "world.contact_force",
            tr.world.contact_force,
            w.contact_force,
        ),
        (
            "world.contact_margin",
            tr.world.contact_margin,
            w.contact_margin,
        ),
    ];
    for (name, theirs, ours) in consts {
        if theirs != ours {
            return Err(malformed(
                path,
                format!("{name} = {theirs}, this simulator uses {ours}"),
            ));
        }
    }
    let n = w.n_agents;
    if tr.agents.len() != n || tr.agent_props.len() != n {
        return Err(malformed(
            path,
            format!(
                "{} agent names / {} agent_props, the params give {n} agents",
                tr.agents.len(),
                tr.agent_props.len()
            ),
        ));
    }
    if tr.landmarks != w.landmarks().len() {
        return Err(malformed(
            path,
            format!(
                "{} landmarks, the params give {}",
                tr.landmarks,
                w.landmarks().len()
            ),
        ));
    }
    for (i, (props, body)) in tr.agent_props.iter().zip(w.agents()).enumerate() {
        let accel = props.accel.unwrap_or(5.0);
        if props.size != body.size
            || props.mass != body.mass
            || accel != body.accel
            || props.max_speed != body.max_speed
        {
            return Err(malformed(
                path,
                format!("agent_props[{i}] = {props:?} differ from the scenario's agent {body:?}"),
            ));
        }
    }
    Ok(env)
}

/// Replay one trace file and measure the errors. `Err` only for an unreadable or
/// malformed file; deviations are in the report (see [`TraceReport::check`]).
pub fn replay_file(path: &Path) -> Result<TraceReport, EnvError> {
    let text = std::fs::read_to_string(path).map_err(|source| EnvError::TraceIo {
        path: path.to_path_buf(),
        source,
    })?;
    replay_text(path, &text)
}

/// [`replay_file`] on the file's text, already read.
pub(crate) fn replay_text(path: &Path, text: &str) -> Result<TraceReport, EnvError> {
    let tr: TraceJson =
        serde_json::from_str(text).map_err(|e| malformed(path, format!("JSON: {e}")))?;
    let mut env = build_env(&tr, path)?;
    let n = env.n_world_agents();

    // Our reproduction of mpe2's reset(seed) against the recorded init.
    env.reset(tr.seed);
    let mut reset_err = bodies_err(&env, &tr.init.agent_pos, false);
    for (b, r) in env.world().landmarks().iter().zip(&tr.init.landmark_pos) {
        reset_err = reset_err.max(max_abs(&b.pos, r));
    }

    env.reset_to(&tr.init.agent_pos, &tr.init.landmark_pos)
        .map_err(|e| malformed(path, format!("init: {e}")))?;
    let (mut obs_e, mut obs32_e) = obs_err(&env, path, &tr.init.obs_f64, &tr.init.obs)?;
    let (mut pos_e, mut vel_e, mut rew_e) = (0.0f64, 0.0f64, 0.0f64);
    let mut flag_mismatches = 0;
    if tr.steps.len() != tr.params.max_cycles {
        return Err(malformed(
            path,
            format!(
                "{} steps, params.max_cycles = {}",
                tr.steps.len(),
                tr.params.max_cycles
            ),
        ));
    }
    for (t, st) in tr.steps.iter().enumerate() {
        let at = |what: &str| format!("steps[{t}].{what}");
        for (what, len) in [
            ("rewards", st.rewards.len()),
            ("agent_pos", st.agent_pos.len()),
            ("agent_vel", st.agent_vel.len()),
            ("terminated", st.terminated.len()),
            ("truncated", st.truncated.len()),
        ] {
            if len != n {
                return Err(malformed(
                    path,
                    format!("{} has {len} entries, expected {n}", at(what)),
                ));
            }
        }
        let status = env
            .step_world(&st.actions)
            .map_err(|e| malformed(path, format!("{}: {e}", at("actions"))))?;
        pos_e = pos_e.max(bodies_err(&env, &st.agent_pos, false));
        vel_e = vel_e.max(bodies_err(&env, &st.agent_vel, true));
        rew_e = rew_e.max(max_abs(env.world_rewards(), &st.rewards));
        let (o, o32) = obs_err(&env, path, &st.obs_f64, &st.obs)?;
        obs_e = obs_e.max(o);
        obs32_e = obs32_e.max(o32);
        if st.terminated.iter().any(|&x| x != status.terminated)
            || st.truncated.iter().any(|&x| x != status.truncated)
        {
            flag_mismatches += 1;
        }
    }
    Ok(TraceReport {
        path: path.to_path_buf(),
        scenario: tr.scenario,
        n_agents: n,
        steps: tr.steps.len(),
        pos_err: pos_e,
        vel_err: vel_e,
        obs_err: obs_e,
        obs_f32_err: obs32_e,
        reward_err: rew_e,
        flag_mismatches,
        reset_err,
    })
}
