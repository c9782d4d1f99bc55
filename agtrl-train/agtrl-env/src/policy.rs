//! Scripted reference policies for MPE, and the scripted prey.
//!
//! All controllers are one-step model-predictive: for each of the 5 actions they predict
//! the agent's next velocity exactly as the physics will (`v' = 0.75·v + accel·u·dt`,
//! clamped to `max_speed`) and score where that takes the agent, ignoring contact forces.
//!
//! * [`ScriptedKind::Random`]: uniform over the available actions.
//! * [`ScriptedKind::Noop`]: always action 0.
//! * [`ScriptedKind::GreedyAssign`] (Spread): at the first step of an episode, the
//!   assignment of agents to landmarks with the smallest total distance (exhaustive for
//!   N ≤ 8, greedy nearest pairs beyond); then each agent picks the action that brings its
//!   predicted position two steps ahead, `p + v·dt + 2·v'·dt`, closest to its landmark
//!   (the look-ahead makes it brake in time instead of orbiting the landmark).
//! * [`ScriptedKind::ChaseNearest`] (tag): each predator steers at the predicted next
//!   position of the nearest prey.
//! * [`flee_action`]: the default prey — the action whose predicted position is farthest
//!   from the nearest predator, minus half of mpe2's bound penalty there.

use agtrl_core::rng::Rng;

use crate::eval::EvalMetrics;
use crate::mpe::world::{Body, World, action_dir, dist};
use crate::mpe::{MpeEnv, N_ACTIONS, Scenario};
use crate::{EnvError, MultiAgentEnv};

/// Which scripted policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ScriptedKind {
    /// Uniformly random available actions.
    Random,
    /// Always no-op.
    Noop,
    /// Spread: optimal assignment to landmarks, then steer there.
    GreedyAssign,
    /// Tag: every predator chases the nearest prey.
    ChaseNearest,
}

impl ScriptedKind {
    /// All kinds, for tables.
    pub const ALL: [ScriptedKind; 4] = [
        ScriptedKind::Random,
        ScriptedKind::Noop,
        ScriptedKind::GreedyAssign,
        ScriptedKind::ChaseNearest,
    ];

    /// Short name (`random`, `noop`, `greedy`, `chase`).
    pub const fn name(self) -> &'static str {
        match self {
            ScriptedKind::Random => "random",
            ScriptedKind::Noop => "noop",
            ScriptedKind::GreedyAssign => "greedy",
            ScriptedKind::ChaseNearest => "chase",
        }
    }

    /// The references a trained policy on the MPE environment `env` is compared with:
    /// random, no-op and the scenario's own heuristic (Spread: greedy assignment; tag:
    /// chase the nearest prey). Empty for environments without scripted references.
    pub fn references(env: &str) -> Vec<ScriptedKind> {
        let own = match env {
            "spread" => ScriptedKind::GreedyAssign,
            "tag" => ScriptedKind::ChaseNearest,
            _ => return Vec::new(),
        };
        vec![ScriptedKind::Random, ScriptedKind::Noop, own]
    }
}

/// A scripted policy with its own state (RNG, landmark assignment).
#[derive(Debug, Clone)]
pub struct ScriptedPolicy {
    kind: ScriptedKind,
    rng: Rng,
    assignment: Vec<usize>,
    avail: Vec<bool>,
}

/// Velocity after one step with action `a`, as the physics computes it (no contact).
fn next_vel(b: &Body, a: usize, dt: f64, keep: f64) -> [f64; 2] {
    let d = action_dir(a);
    let mut v = [
        b.vel[0] * keep + d[0] * b.accel * dt,
        b.vel[1] * keep + d[1] * b.accel * dt,
    ];
    if let Some(max) = b.max_speed {
        let s = (v[0] * v[0] + v[1] * v[1]).sqrt();
        if s > max {
            v = [v[0] / s * max, v[1] / s * max];
        }
    }
    v
}

/// The action minimising `score` (first minimum wins, so ties are deterministic).
fn argmin(mut score: impl FnMut(usize) -> f64) -> usize {
    let mut best = 0;
    let mut best_s = f64::INFINITY;
    for a in 0..N_ACTIONS {
        let s = score(a);
        if s < best_s {
            best_s = s;
            best = a;
        }
    }
    best
}

/// The action that brings `p + v·dt + v_next·coast` (the predicted position) closest to `target`.
fn steer(w: &World, b: &Body, target: [f64; 2], coast: f64) -> usize {
    let keep = 1.0 - w.damping;
    let p1 = [b.pos[0] + b.vel[0] * w.dt, b.pos[1] + b.vel[1] * w.dt];
    argmin(|a| {
        let v = next_vel(b, a, w.dt, keep);
        dist([p1[0] + v[0] * coast, p1[1] + v[1] * coast], target)
    })
}

/// mpe2's bound penalty for one coordinate.
fn bound(x: f64) -> f64 {
    if x < 0.9 {
        0.0
    } else if x < 1.0 {
        (x - 0.9) * 10.0
    } else {
        (2.0 * x - 2.0).exp().min(10.0)
    }
}

/// The scripted fleeing prey: action for world agent `i` (a prey) given that agents
/// `0..n_predators` are the predators.
pub fn flee_action(w: &World, n_predators: usize, i: usize) -> usize {
    let Some(me) = w.entities.get(i) else {
        return 0;
    };
    let keep = 1.0 - w.damping;
    let dt = w.dt;
    let p1 = [me.pos[0] + me.vel[0] * dt, me.pos[1] + me.vel[1] * dt];
    let preds = &w.entities[..n_predators.min(w.n_agents)];
    argmin(|a| {
        let v = next_vel(me, a, dt, keep);
        let p2 = [p1[0] + v[0] * dt * 2.0, p1[1] + v[1] * dt * 2.0];
        let mut nearest = f64::INFINITY;
        for q in preds {
            let q2 = [
                q.pos[0] + q.vel[0] * dt * 3.0,
                q.pos[1] + q.vel[1] * dt * 3.0,
            ];
            nearest = nearest.min(dist(p2, q2));
        }
        -(nearest - 0.5 * (bound(p2[0].abs()) + bound(p2[1].abs())))
    })
}

/// Minimum-total-distance assignment of agents to landmarks: `out[i]` = landmark of agent
/// i. Exhaustive for n ≤ 8 (first minimum in Heap's permutation order), greedy nearest
/// pairs beyond.
fn assign(agents: &[Body], landmarks: &[Body], out: &mut Vec<usize>) {
    let n = agents.len().min(landmarks.len());
    out.clear();
    out.extend(0..n);
    let cost = |perm: &[usize]| -> f64 {
        perm.iter()
            .enumerate()
            .map(|(i, &l)| dist(agents[i].pos, landmarks[l].pos))
            .sum()
    };
    if n <= 8 {
        let mut perm: Vec<usize> = (0..n).collect();
        let mut best = cost(&perm);
        let mut c = vec![0usize; n];
        let mut i = 1;
        while i < n {
            if c[i] < i {
                if i % 2 == 0 {
                    perm.swap(0, i);
                } else {
                    perm.swap(c[i], i);
                }
                let s = cost(&perm);
                if s < best {
                    best = s;
                    out.copy_from_slice(&perm);
                }
                c[i] += 1;
                i = 1;
            } else {
                c[i] = 0;
                i += 1;
            }
        }
    } else {
        let mut pairs: Vec<(f64, usize, usize)> = Vec::with_capacity(n * n);
        for (i, a) in agents.iter().enumerate().take(n) {
            for (l, lm) in landmarks.iter().enumerate().take(n) {
                pairs.push((dist(a.pos, lm.pos), i, l));
            }
        }
        pairs.sort_by(|x, y| x.0.total_cmp(&y.0).then(x.1.cmp(&y.1)).then(x.2.cmp(&y.2)));
        let mut agent_done = vec![false; n];
        let mut lm_done = vec![false; n];
        for (_, i, l) in pairs {
            if !agent_done[i] && !lm_done[l] {
                agent_done[i] = true;
                lm_done[l] = true;
                out[i] = l;
            }
        }
    }
}

impl ScriptedPolicy {
    /// A policy of kind `kind`; `seed` drives the random policy.
    pub fn new(kind: ScriptedKind, seed: u64) -> Self {
        Self {
            kind,
            rng: Rng::new(seed),
            assignment: Vec::new(),
            avail: Vec::new(),
        }
    }

    /// The kind.
    pub fn kind(&self) -> ScriptedKind {
        self.kind
    }

    /// Random available actions for any environment (used by [`ScriptedKind::Random`]).
    pub fn random_actions(
        &mut self,
        env: &dyn MultiAgentEnv,
        out: &mut [usize],
    ) -> Result<(), EnvError> {
        let spec = env.spec();
        crate::env::check_len("actions", out.len(), spec.n_agents)?;
        self.avail.resize(spec.n_agents * spec.n_actions, false);
        env.avail_actions(&mut self.avail)?;
        for (i, o) in out.iter_mut().enumerate() {
            let row = &self.avail[i * spec.n_actions..(i + 1) * spec.n_actions];
            let n_ok = row.iter().filter(|&&b| b).count() as u32;
            let k = self.rng.below(n_ok) as usize;
            *o = row
                .iter()
                .enumerate()
                .filter(|(_, ok)| **ok)
                .nth(k)
                .map_or(0, |(a, _)| a);
        }
        Ok(())
    }

    /// Actions for every controlled agent of `env` into `out` (length `n_agents`).
    /// Errors: wrong `out` length; greedy assignment on a non-Spread env or chase on a
    /// non-tag env.
    pub fn act(&mut self, env: &MpeEnv, out: &mut [usize]) -> Result<(), EnvError> {
        crate::env::check_len("actions", out.len(), env.spec().n_agents)?;
        let w = env.world();
        match (self.kind, env.scenario()) {
            (ScriptedKind::Random, _) => self.random_actions(env, out)?,
            (ScriptedKind::Noop, _) => out.fill(0),
            (ScriptedKind::GreedyAssign, Scenario::Spread(_)) => {
                if env.t() == 0 || self.assignment.len() != out.len() {
                    assign(w.agents(), w.landmarks(), &mut self.assignment);
                }
                // Look-ahead of 2·dt at the new velocity: swept over {0.1 .. 0.8} on
                // 1000 episodes, 0.2 scored best (-7.73; the "rest point" 0.4 gave -8.92).
                let coast = 2.0 * w.dt;
                for (i, o) in out.iter_mut().enumerate() {
                    let target = w.landmarks()[self.assignment[i]].pos;
                    *o = steer(w, &w.agents()[i], target, coast);
                }
            }
            (ScriptedKind::ChaseNearest, Scenario::Tag(cfg)) => {
                let n = w.n_agents;
                let prey = &w.entities[cfg.n_predators..n];
                for (i, o) in out.iter_mut().enumerate() {
                    let me = &w.entities[i];
                    let target = prey
                        .iter()
                        .min_by(|a, b| dist(a.pos, me.pos).total_cmp(&dist(b.pos, me.pos)))
                        .map(|q| {
                            [
                                q.pos[0] + q.vel[0] * w.dt * 2.0,
                                q.pos[1] + q.vel[1] * w.dt * 2.0,
                            ]
                        });
                    *o = match target {
                        Some(t) => steer(w, me, t, w.dt),
                        None => 0,
                    };
                }
            }
            (kind, scenario) => {
                return Err(EnvError::InvalidParam {
                    name: "policy",
                    reason: format!(
                        "scripted policy `{}` does not apply to {}",
                        kind.name(),
                        match scenario {
                            Scenario::Spread(_) => "spread",
                            Scenario::Tag(_) => "tag",
                        }
                    ),
                });
            }
        }
        Ok(())
    }
}

/// Run `episodes` episodes of `env` with seeds `seed0, seed0 + 1, ...` under `policy`
/// and aggregate their metrics (the scripted-policy tables' protocol: consecutive seeds).
pub fn evaluate(
    env: &mut MpeEnv,
    policy: &mut ScriptedPolicy,
    episodes: usize,
    seed0: u64,
) -> Result<EvalMetrics, EnvError> {
    let n = env.spec().n_agents;
    let mut actions = vec![0usize; n];
    let mut rewards = vec![0.0f32; n];
    let mut finished = Vec::with_capacity(episodes);
    for e in 0..episodes {
        env.reset(seed0.wrapping_add(e as u64));
        while !env.is_done() {
            policy.act(env, &mut actions)?;
            env.step_into(&actions, &mut rewards)?;
        }
        finished.push(env.episode_metrics());
    }
    Ok(EvalMetrics::from_episodes(env.spec(), &finished))
}
