//! Reference ally policies for [`SmacEnv`] and the win-rate protocol ([`evaluate`]).
//!
//! * [`HeuristicPolicy`]: SMAX's heuristic playing our side, the same code as the
//!   enemy (`create_heuristic_policy(env, team=0, shoot=True, attack_mode="closest")`),
//!   with its random pick from its own seeded RNG;
//! * [`RandomPolicy`]: a uniformly random available action per agent (the traces'
//!   `random` allies, with agtrl's RNG).

use agtrl_core::rng::Rng;

use super::SmacEnv;
use crate::smax::heuristic::{Heuristic, HeuristicState, nth_set_bit};
use crate::{EnvError, MultiAgentEnv};

/// An ally policy that reads the environment directly (not a learned policy).
pub trait SmacPolicy {
    /// One action per agent for the current state into `actions` (length `n_agents`).
    /// Every action is available ([`MultiAgentEnv::avail_actions`]).
    fn act(&mut self, env: &SmacEnv, actions: &mut [usize]);
}

/// SMAX's heuristic as the ally policy (module docs). Its per-unit states restart when
/// the environment is at step 0.
#[derive(Debug, Clone)]
pub struct HeuristicPolicy {
    rng: Rng,
    states: Vec<HeuristicState>,
    obs: Vec<f32>,
}

impl HeuristicPolicy {
    /// A heuristic whose random picks come from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed ^ 0x4845_5552_4953_5443),
            states: Vec::new(),
            obs: Vec::new(),
        }
    }
}

impl SmacPolicy for HeuristicPolicy {
    fn act(&mut self, env: &SmacEnv, actions: &mut [usize]) {
        let world = env.world();
        let h = match Heuristic::new(world, 0, true) {
            Ok(h) => h,
            // Teams beyond the heuristic's mask width: stand still.
            Err(_) => {
                actions.iter_mut().for_each(|a| *a = crate::smax::STOP);
                return;
            }
        };
        if env.t() == 0 || self.states.len() != world.n_allies() {
            self.states.clear();
            self.states
                .resize(world.n_allies(), HeuristicState::default());
        }
        self.obs.resize(world.obs_size(), 0.0);
        let rng = &mut self.rng;
        for (i, (a, st)) in actions.iter_mut().zip(&mut self.states).enumerate() {
            world.obs_into(i, &mut self.obs);
            let d = h.act(i, &self.obs, st, |vis, count| {
                nth_set_bit(vis, rng.below(count))
            });
            // A dead unit's heuristic may pick a move; SMAX allows only stop then.
            *a = if world.state().alive[i] {
                d.action
            } else {
                crate::smax::STOP
            };
        }
    }
}

/// A uniformly random available action per agent.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: Rng,
    avail: Vec<bool>,
}

impl RandomPolicy {
    /// Random actions drawn from `seed`.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: Rng::new(seed),
            avail: Vec::new(),
        }
    }
}

impl SmacPolicy for RandomPolicy {
    fn act(&mut self, env: &SmacEnv, actions: &mut [usize]) {
        let spec = env.spec();
        self.avail.resize(spec.n_agents * spec.n_actions, false);
        if env.avail_actions(&mut self.avail).is_err() {
            return;
        }
        for (a, row) in actions
            .iter_mut()
            .zip(self.avail.chunks_exact(spec.n_actions))
        {
            let count = row.iter().filter(|&&x| x).count() as u32;
            let r = self.rng.below(count.max(1));
            *a = row
                .iter()
                .enumerate()
                .filter(|(_, x)| **x)
                .nth(r as usize)
                .map_or(crate::smax::STOP, |(k, _)| k);
        }
    }
}

/// Results of [`evaluate`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WinStats {
    /// Episodes played.
    pub episodes: usize,
    /// Episodes won.
    pub wins: usize,
    /// Episodes that hit the step limit.
    pub timeouts: usize,
    /// Mean episode return (shared by the team).
    pub mean_return: f64,
    /// Mean episode length in steps.
    pub mean_steps: f64,
}

impl WinStats {
    /// `wins / episodes`.
    pub fn win_rate(&self) -> f64 {
        if self.episodes == 0 {
            0.0
        } else {
            self.wins as f64 / self.episodes as f64
        }
    }
}

/// Play `episodes` episodes of `env` with `policy`; episode k is reset with seed
/// `seed + k`. Deterministic for a given policy state and seed. Errors only when the
/// policy picks an unavailable action.
pub fn evaluate(
    env: &mut SmacEnv,
    policy: &mut dyn SmacPolicy,
    episodes: usize,
    seed: u64,
) -> Result<WinStats, EnvError> {
    let n = env.spec().n_agents;
    let mut actions = vec![0; n];
    let mut rewards = vec![0.0; n];
    let (mut wins, mut timeouts, mut ret, mut steps) = (0, 0, 0.0_f64, 0_usize);
    for k in 0..episodes {
        env.reset(seed.wrapping_add(k as u64));
        loop {
            policy.act(env, &mut actions);
            let s = env.step_into(&actions, &mut rewards)?;
            ret += f64::from(rewards[0]);
            if s.done() {
                wins += usize::from(s.info.won == Some(true));
                timeouts += usize::from(s.truncated);
                break;
            }
        }
        steps += env.t();
    }
    let n = episodes.max(1) as f64;
    Ok(WinStats {
        episodes,
        wins,
        timeouts,
        mean_return: ret / n,
        mean_steps: steps as f64 / n,
    })
}
