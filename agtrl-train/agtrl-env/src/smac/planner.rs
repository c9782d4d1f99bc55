//! A look-ahead planner over the simulator: a centralised teacher for offline training, not
//! a policy an agent could run (it needs the whole battle and copies of it).
//!
//! At every step [`Planner`] tries the scripted joint action and `candidates` random
//! perturbations of it (each living agent switches to a uniformly random available action
//! with probability 0.3), plays each one out to the end of the episode on a *copy* of the
//! battle with [`ScriptedPolicy`] for the rest, and keeps the joint action with the best
//! return. With `blind` the copies get a fresh random stream ([`Battle::reseed`]), so the
//! search does not know the real battle's future cooldown jitter; without it the search is
//! clairvoyant (an upper-bound probe). Deterministic for a given seed.
//!
//! ```
//! use agtrl_env::smac::{Battle, Planner, SmacConfig, SmacPolicy};
//! let mut battle = Battle::by_name("5m_vs_6m", SmacConfig::default(), 1).unwrap();
//! let mut planner = Planner::new(8, true, 7);
//! let mut actions = vec![0; battle.n_allies()];
//! planner.act(&battle, &mut actions);
//! battle.step(&actions).unwrap(); // every chosen action is available
//! ```

use super::scripted::{ScriptedPolicy, SmacPolicy};
use super::sim::Battle;

/// The look-ahead planner (see the module docs).
#[derive(Debug, Clone)]
pub struct Planner {
    candidates: usize,
    blind: bool,
    state: u64,
    scratch: Vec<usize>,
    avail: Vec<usize>,
}

impl Planner {
    /// `candidates` perturbed joint actions per step besides the scripted one; `blind`
    /// play-outs do not know the future jitter; `seed` drives the perturbations (and the
    /// blind copies' streams).
    pub fn new(candidates: usize, blind: bool, seed: u64) -> Self {
        Self {
            candidates,
            blind,
            state: seed | 1,
            scratch: Vec::new(),
            avail: Vec::new(),
        }
    }

    fn next(&mut self) -> u64 {
        // xorshift64*
        self.state ^= self.state >> 12;
        self.state ^= self.state << 25;
        self.state ^= self.state >> 27;
        self.state.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    /// The return of playing `first` now and the scripted policy after, on a copy.
    fn playout(&mut self, b: &Battle, first: &[usize]) -> f64 {
        let mut sim = b.clone();
        if self.blind {
            sim.reseed(self.next());
        }
        self.scratch.clear();
        self.scratch.extend_from_slice(first);
        let mut ret = 0.0;
        loop {
            let Ok(s) = sim.step(&self.scratch) else {
                // Unreachable for actions read from the masks; score it as worthless.
                return f64::NEG_INFINITY;
            };
            ret += f64::from(s.reward);
            if s.terminated || s.truncated {
                return ret;
            }
            ScriptedPolicy.act(&sim, &mut self.scratch);
        }
    }
}

impl SmacPolicy for Planner {
    fn act(&mut self, b: &Battle, actions: &mut [usize]) {
        ScriptedPolicy.act(b, actions);
        if b.is_done() {
            return;
        }
        let mut best_ret = self.playout(b, actions);
        let mut best = actions.to_vec();
        let mut cand = actions.to_vec();
        for _ in 0..self.candidates {
            cand.copy_from_slice(actions);
            for (i, a) in cand.iter_mut().enumerate() {
                if b.units()[i].alive && self.next() % 10 < 3 {
                    self.avail.clear();
                    self.avail
                        .extend((1..b.n_actions()).filter(|&x| b.action_available(i, x)));
                    let n = self.avail.len() as u64;
                    if n > 0 {
                        let k = (self.next() % n) as usize;
                        *a = self.avail[k];
                    }
                }
            }
            let r = self.playout(b, &cand);
            if r > best_ret {
                best_ret = r;
                best.copy_from_slice(&cand);
            }
        }
        actions.copy_from_slice(&best);
    }
}
