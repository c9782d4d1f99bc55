//! A SMAC-style micromanagement simulator — **not StarCraft II**.
//!
//! A small, deterministic 2D combat simulator in the spirit of SMAClite
//! (`uoe-agents/smaclite`) and SMAX (JaxMARL): units with health, shields (regenerating),
//! armour, damage with a bonus vs armoured, weapon cooldowns, attack ranges, speeds and
//! collision radii ([`units`]); SMAC's scenarios with SMAC's episode limits
//! ([`scenario`]); SMAC's discrete actions, availability masks and reward, and SMAC-like
//! observation and state vectors ([`features`]); a built-in opponent that attack-moves to
//! the nearest of our units and focuses fire; scripted reference policies ([`scripted`]); a look-ahead planner as a training teacher
//! ([`planner`]).
//! It does not run, link or imitate the StarCraft II engine: no pathfinding beyond
//! sliding along walls, no RVO collision avoidance, no abilities or upgrades, and its
//! numbers (win rates, returns) are not comparable with results on real SMAC.
//!
//! ```
//! use agtrl_env::smac::{Battle, ScriptedPolicy, SmacConfig, SmacPolicy};
//!
//! let mut battle = Battle::by_name("5m_vs_6m", SmacConfig::default(), 42).unwrap();
//! let mut policy = ScriptedPolicy;
//! let mut actions = vec![0; battle.n_allies()];
//! let mut ret = 0.0;
//! while !battle.is_done() {
//!     policy.act(&battle, &mut actions);
//!     ret += battle.step(&actions).unwrap().reward;
//! }
//! assert!(ret >= 0.0 && ret <= 20.0 + 1e-3);
//!
//! // Unknown scenarios are an error that lists the valid names.
//! let err = Battle::by_name("3m", SmacConfig::default(), 0).unwrap_err();
//! assert!(err.to_string().contains("5m_vs_6m"));
//! ```

pub mod env;
pub mod features;
pub mod planner;
pub mod scenario;
pub mod scripted;
pub mod sim;
pub mod units;

pub use env::{SMAC_RADIUS, SmacEnv};
pub use features::{ENTITY_FEAT_DIM, ENTITY_FEATURES, Layout};
pub use planner::Planner;
pub use scenario::{SCENARIOS, Scenario, Terrain, scenario_names};
pub use scripted::{
    RandomPolicy, RetreatPolicy, ScriptedPolicy, SmacPolicy, StopPolicy, WinStats, evaluate,
    evaluate_battle,
};
pub use sim::{Battle, Command, OpponentAi, SmacConfig, SmacStep, Unit};
pub use units::{UnitStats, UnitType};
