//! `smac:<map>`: SMAX's rules (JaxMARL's StarCraft-like simulator, [`crate::smax`]) behind
//! the crate's [`MultiAgentEnv`](crate::MultiAgentEnv), with AGTRL's entity view.
//!
//! The controlled agents are SMAX's allies; the enemies play SMAX's heuristic AI
//! ([`crate::smax::heuristic`], the enemy of JaxMARL's `HeuristicEnemySMAX`). Rules,
//! observations (`flat_obs` = SMAX's `unit_list` observation), world state, available
//! actions, rewards and the step limit are SMAX's, replayed bit for bit against recorded
//! JaxMARL traces ([`crate::trace::smax`]). What agtrl adds is in [`env`] (the entity
//! view, the curriculum handicap, agtrl's RNG for the random draws) and [`policy`]
//! (reference ally policies and the win-rate protocol). The extension maps `MMM2` (a
//! healing medivac) and `corridor` (walls) add rules SMAX has not
//! ([`crate::smax::maps`]). It is not StarCraft II: numbers compare with published SMAX
//! results, not with SMAC on the real game.
//!
//! ```
//! use agtrl_env::smac::{HeuristicPolicy, SmacEnv, evaluate};
//!
//! let mut env = SmacEnv::new("3m")?;
//! let mut policy = HeuristicPolicy::new(1);
//! let stats = evaluate(&mut env, &mut policy, 4, 1000)?;
//! assert_eq!(stats.episodes, 4);
//! assert!(stats.mean_return >= 0.0 && stats.mean_return <= 2.0 + 1e-4);
//!
//! // Unknown maps are an error that lists the valid names.
//! let err = SmacEnv::new("3mm").unwrap_err();
//! assert!(err.to_string().contains("5m_vs_6m"));
//! # Ok::<(), agtrl_env::EnvError>(())
//! ```

pub mod env;
pub mod features;
pub mod policy;

pub use env::{MAX_AGENTS, MAX_ENEMY_IDS, SMAC_RADIUS, SmacEnv};
pub use features::{
    ENTITY_FEAT_DIM, ENTITY_FEATURES, MAX_ENTITY_FEAT_DIM, entity_feat_dim, entity_feature_names,
};
pub use policy::{HeuristicPolicy, RandomPolicy, SmacPolicy, WinStats, evaluate};
