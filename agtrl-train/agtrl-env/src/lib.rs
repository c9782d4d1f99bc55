//! Deterministic multi-agent environments for agtrl, behind one interface
//! ([`MultiAgentEnv`]) that the trainer, the evaluator and the benches use.
//!
//! ```
//! use agtrl_env::{make_env, EnvOptions, MultiAgentEnv};
//!
//! let mut env = make_env("spread", &EnvOptions::default())?;
//! env.reset(42);
//! let spec = env.spec().clone();
//! let mut obs = vec![0.0f32; spec.n_agents * spec.obs_dim];
//! env.flat_obs(&mut obs)?;
//! let out = env.step(&[0, 1, 2])?;
//! assert_eq!(out.rewards.len(), 3);
//! // Bad input is an error, never a panic or a clamp.
//! assert!(env.step(&[0, 1, 7]).is_err());
//! assert!(env.step(&[0, 1]).is_err());
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```
//!
//! * [`mpe`]: Spread and Predator-Prey, f64, matching mpe2 to ≤ 1e-9 on its traces;
//! * [`smax`]: JaxMARL's SMAX (StarCraft-like micromanagement), bit-exact on its traces;
//! * [`smac`]: `smac:<map>`, SMAX with its heuristic enemy and AGTRL's entity view;
//! * [`trace`]: replay of mpe2 and SMAX traces; [`policy`]: scripted MPE policies;
//! * [`vec_env`]: many copies stepped in parallel with rayon;
//! * [`eval`]: the evaluation protocol (episode seeds, [`eval::EvalMetrics`]) every
//!   evaluator shares.

#![forbid(unsafe_code)]
#![deny(missing_docs)]

pub mod deploy;
pub mod env;
pub mod error;
pub mod eval;
pub mod mpe;
pub mod policy;
pub mod registry;
pub mod smac;
pub mod smax;
pub mod trace;
pub mod vec_env;
mod view_graph;

pub use env::{
    EntityStats, EnvSpec, EpisodeMetrics, Layout, MultiAgentEnv, ObsView, StepInfo, StepOutcome,
    StepStatus,
};
pub use error::EnvError;
pub use registry::{EnvOptions, make_env, make_mpe_env, make_smac_env};
