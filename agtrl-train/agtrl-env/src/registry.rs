//! Pick an environment by name at run time.

use crate::mpe::{MpeEnv, PreyPolicy, SpreadConfig, TagConfig};
use crate::{EnvError, MultiAgentEnv};

/// The registered names (`smac:<scenario>` stands for every SMAX map).
pub const ENV_NAMES: [&str; 3] = ["spread", "tag", "smac:<scenario>"];

/// Options for [`make_env`]; `None` keeps the scenario default.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct EnvOptions {
    /// Spread: agents (= landmarks), default 3. Tag: predators, default 3.
    pub n_agents: Option<usize>,
    /// Tag: prey, default 1.
    pub n_prey: Option<usize>,
    /// Tag: obstacles, default 2.
    pub n_obstacles: Option<usize>,
    /// Tag: how the prey move, default fleeing.
    pub prey: Option<PreyPolicy>,
    /// Episode limit override (MPE default 25).
    pub episode_limit: Option<usize>,
    /// Tag: distance-shaping coefficient (see [`MpeEnv::set_tag_shaping`]); default 0, off.
    pub tag_shaping: Option<f64>,
    /// SMAC: enemy-id columns in the entity view (see
    /// [`SmacEnv::set_enemy_ids`](crate::smac::SmacEnv::set_enemy_ids)); default off.
    pub smac_enemy_ids: Option<bool>,
}

/// Build the environment called `name`: `spread`, `tag` or `smac:<scenario>`.
///
/// ```
/// use agtrl_env::{make_env, EnvOptions, MultiAgentEnv};
/// let env = make_env("spread", &EnvOptions { n_agents: Some(4), ..Default::default() })?;
/// assert_eq!(env.spec().n_agents, 4);
/// assert!(make_env("sprad", &EnvOptions::default()).is_err());
/// # Ok::<(), agtrl_env::EnvError>(())
/// ```
pub fn make_env(name: &str, opts: &EnvOptions) -> Result<Box<dyn MultiAgentEnv + Send>, EnvError> {
    if opts.smac_enemy_ids.is_some() && !name.starts_with("smac:") {
        return Err(EnvError::InvalidParam {
            name: "smac_enemy_ids",
            reason: format!("only the smac:<scenario> environments have enemy ids, not {name}"),
        });
    }
    match name {
        "spread" => {
            if opts.tag_shaping.is_some() {
                return Err(EnvError::InvalidParam {
                    name: "tag_shaping",
                    reason: "only the tag scenario has shaping".into(),
                });
            }
            let d = SpreadConfig::default();
            Ok(Box::new(MpeEnv::spread(SpreadConfig {
                n_agents: opts.n_agents.unwrap_or(d.n_agents),
                max_cycles: opts.episode_limit.unwrap_or(d.max_cycles),
                ..d
            })?))
        }
        "tag" => {
            let d = TagConfig::default();
            let mut env = MpeEnv::tag(TagConfig {
                n_predators: opts.n_agents.unwrap_or(d.n_predators),
                n_prey: opts.n_prey.unwrap_or(d.n_prey),
                n_obstacles: opts.n_obstacles.unwrap_or(d.n_obstacles),
                max_cycles: opts.episode_limit.unwrap_or(d.max_cycles),
                prey: opts.prey.unwrap_or(d.prey),
            })?;
            if let Some(c) = opts.tag_shaping {
                env.set_tag_shaping(c)?;
            }
            Ok(Box::new(env))
        }
        _ => match name.strip_prefix("smac:") {
            Some(scenario) => make_smac(scenario, opts),
            None => Err(EnvError::UnknownEnv {
                name: name.to_string(),
                valid: ENV_NAMES.join(", "),
            }),
        },
    }
}

fn make_smac(scenario: &str, opts: &EnvOptions) -> Result<Box<dyn MultiAgentEnv + Send>, EnvError> {
    Ok(Box::new(make_smac_env(scenario, opts)?))
}

/// The SMAC map `scenario` (without the `smac:` prefix) as the concrete [`SmacEnv`](crate::smac::SmacEnv),
/// for callers that need its world (reference policies); [`make_env`]`("smac:<scenario>")`
/// boxes exactly this. Options a SMAC map fixes are refused, as there.
pub fn make_smac_env(scenario: &str, opts: &EnvOptions) -> Result<crate::smac::SmacEnv, EnvError> {
    // The SMAC maps fix their teams and limits; refuse options that would be ignored.
    let ignored = [
        ("n_agents", opts.n_agents.is_some()),
        ("n_prey", opts.n_prey.is_some()),
        ("n_obstacles", opts.n_obstacles.is_some()),
        ("prey", opts.prey.is_some()),
        ("episode_limit", opts.episode_limit.is_some()),
        ("tag_shaping", opts.tag_shaping.is_some()),
    ];
    if let Some((name, _)) = ignored.iter().find(|(_, set)| *set) {
        return Err(EnvError::InvalidParam {
            name,
            reason: format!("not configurable for smac:{scenario} (the map fixes it)"),
        });
    }
    let mut env = crate::smac::SmacEnv::new(scenario)?;
    if let Some(on) = opts.smac_enemy_ids {
        env.set_enemy_ids(on)?;
    }
    Ok(env)
}
