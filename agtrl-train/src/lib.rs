//! The agtrl trainer: AGTRL policies in burn, trained with PPO/GAE or value decomposition
//! on agtrl-env.
//!
//! Layout as in burn's examples: [`model`] (the policy and critic), [`data`] (observations
//! into tensors), [`training`] (the [`training::Learner`] seam and PPO), [`inference`]
//! (environments for a run, greedy evaluation), [`run`] (run folders, checkpoints, the
//! training driver), [`store`] (safetensors in the PyTorch reference's naming), [`cli`]
//! (flags and dispatch) behind the thin `agtrl` binary.
//!
//! # How the modules depend on each other
//!
//! A module imports only modules to its right on its line or on the lines below
//! (`tests/module_graph.rs` checks it, and that there is no cycle):
//!
//! ```text
//! cli                                                    flags, dispatch
//! compare · summary · study · explain · cost · run       commands: baselines, tables, studies, figures, costs, run folders
//! bc · vd · plot · metrics                               warm start, value decomposition, curves, metrics.csv
//! training · inference · backend                         learner seam + PPO, actors + evaluation, device
//! transf · config · rnn · replay · store · data · model  plain data and networks
//! ```
//!
//! ```
//! use agtrl_train::config::TrainConfig;
//! use agtrl_train::inference::{EvalOverrides, build_envs};
//! use agtrl_train::training::{Learner, Ppo};
//!
//! // A tiny PPO run on Spread N = 3: 2 environment copies, one update of 50 env steps.
//! let mut cfg = TrainConfig::new("spread", 50, 42);
//! cfg.ppo.n_envs = 2;
//! let envs = build_envs(&cfg, &EvalOverrides::default(), cfg.ppo.n_envs)?;
//! let d = envs.dims;
//! let policy_cfg = cfg.policy(d.feat, d.rows, d.actions);
//! let mut ppo = Ppo::new(cfg.ppo.clone(), policy_cfg, envs, cfg.seed, cfg.steps)?;
//! let stats = ppo.update()?;
//! assert_eq!(stats.env_steps, 50);
//! assert!(stats.policy_loss.is_finite() && stats.entropy > 0.0);
//! // The weights in PyTorch state_dict naming, as `model.safetensors` stores them.
//! assert!(ppo.policy_tensors().iter().any(|t| t.name == "layers.0.self_attn.in_proj_weight"));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
// `deny`, not `forbid`: `cost` alone allows it, to reap its child with `wait4`.
#![deny(unsafe_code)]
#![deny(missing_docs)]

pub mod backend;
pub mod bc;
pub mod cli;
pub mod compare;
pub mod config;
pub mod cost;
pub mod data;
pub mod explain;
pub mod inference;
pub mod metrics;
pub mod model;
pub mod plot;
pub mod replay;
pub mod rnn;
pub mod run;
pub mod store;
pub mod study;
pub mod summary;
pub mod training;
pub mod transf;
pub mod vd;
