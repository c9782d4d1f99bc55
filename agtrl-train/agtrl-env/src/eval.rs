//! The evaluation protocol every evaluator shares: which episodes a seed means
//! ([`episode_seed`]) and what is reported about them ([`EvalMetrics`]).
//!
//! `agtrl eval` (the burn policy), `agtrl-export eval` (the exported f32/int8 model through
//! agtrl-core) and the scripted reference policies all reset evaluation episode `k` of a
//! run with `--seed S` to `episode_seed(S, k)`, whatever the number of environment copies
//! used, so two evaluators given the same seed play the same episodes and their per-episode
//! returns can be compared one by one.
//!
//! ```
//! use agtrl_env::eval::{EvalMetrics, episode_seed};
//! use agtrl_env::{make_env, EnvOptions, MultiAgentEnv};
//!
//! let mut env = make_env("spread", &EnvOptions::default())?;
//! let mut episodes = Vec::new();
//! for k in 0..3 {
//!     env.reset(episode_seed(7, k));
//!     while !env.is_done() {
//!         env.step(&[0, 0, 0])?; // mpe2's no-op for everyone
//!     }
//!     episodes.push(env.episode_metrics());
//! }
//! let m = EvalMetrics::from_episodes(env.spec(), &episodes);
//! assert_eq!((m.episodes, m.success_name.as_str()), (3, "POL"));
//! assert_eq!(m.episode_returns.len(), 3);
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```

use serde::{Deserialize, Serialize};

use crate::vec_env::derive_seed;
use crate::{EnvSpec, EpisodeMetrics};

/// The reset seed of evaluation episode `k` under evaluation seed `seed`.
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    derive_seed(seed, 0, k)
}

/// Name of an environment's headline success metric
/// ([`TrainingDefaults::success_name`](crate::registry::TrainingDefaults::success_name));
/// `success` for an environment the registry does not know.
pub fn success_name(spec: &EnvSpec) -> &'static str {
    crate::registry::training_defaults(&spec.name).map_or("success", |d| d.success_name)
}

/// Episodes' [`EpisodeMetrics`] aggregated: what every evaluation reports.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EvalMetrics {
    /// Episodes run.
    pub episodes: usize,
    /// Mean over episodes of the mean per-agent return.
    pub mean_return: f64,
    /// Standard deviation (population) over episodes of the mean per-agent return.
    pub std_return: f64,
    /// Name of the headline metric ([`success_name`]).
    pub success_name: String,
    /// Mean of [`EpisodeMetrics::success`] over episodes.
    pub success: f64,
    /// Spread: colliding agent pairs summed over an episode, per episode.
    pub collisions_per_episode: Option<f64>,
    /// Tag: (prey, predator) contacts per episode.
    pub captures_per_episode: Option<f64>,
    /// Mean episode length in steps.
    #[serde(default)]
    pub mean_steps: f64,
    /// Each episode's mean per-agent return, episode `k` at index `k`.
    #[serde(default)]
    pub episode_returns: Vec<f64>,
}

impl EvalMetrics {
    /// Aggregates `episodes` (episode `k` at index `k`) of an environment described by
    /// `spec`. An empty slice gives zero episodes and zero means.
    pub fn from_episodes(spec: &EnvSpec, episodes: &[EpisodeMetrics]) -> Self {
        let returns: Vec<f64> = episodes.iter().map(|m| m.mean_agent_return()).collect();
        let n = returns.len().max(1) as f64;
        let mean = returns.iter().sum::<f64>() / n;
        let std = (returns.iter().map(|r| (r - mean).powi(2)).sum::<f64>() / n).sqrt();
        let sum_opt = |f: &dyn Fn(&EpisodeMetrics) -> Option<u64>| {
            episodes
                .iter()
                .filter_map(f)
                .fold(None, |acc: Option<f64>, c| {
                    Some(acc.unwrap_or(0.0) + c as f64)
                })
                .map(|c| c / n)
        };
        EvalMetrics {
            episodes: returns.len(),
            mean_return: mean,
            std_return: std,
            success_name: success_name(spec).to_string(),
            success: episodes
                .iter()
                .map(|m| m.success().unwrap_or(0.0))
                .sum::<f64>()
                / n,
            collisions_per_episode: sum_opt(&|m| m.collisions),
            captures_per_episode: sum_opt(&|m| m.captures),
            mean_steps: episodes.iter().map(|m| m.steps as f64).sum::<f64>() / n,
            episode_returns: returns,
        }
    }
}
