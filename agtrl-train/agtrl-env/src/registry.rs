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
    match name.strip_prefix("smac:") {
        Some(scenario) => make_smac(scenario, opts),
        None => Ok(Box::new(make_mpe_env(name, opts)?)),
    }
}

/// Options only the SMAC maps have are refused for the MPE environments.
fn check_smac_only(name: &str, opts: &EnvOptions) -> Result<(), EnvError> {
    if opts.smac_enemy_ids.is_some() {
        return Err(EnvError::InvalidParam {
            name: "smac_enemy_ids",
            reason: format!("only the smac:<scenario> environments have enemy ids, not {name}"),
        });
    }
    Ok(())
}

/// The MPE environment `name` (`spread` or `tag`) as the concrete [`MpeEnv`], for callers
/// that need it (the scripted references); [`make_env`] boxes exactly this.
pub fn make_mpe_env(name: &str, opts: &EnvOptions) -> Result<MpeEnv, EnvError> {
    check_smac_only(name, opts)?;
    match name {
        "spread" => {
            if opts.tag_shaping.is_some() {
                return Err(EnvError::InvalidParam {
                    name: "tag_shaping",
                    reason: "only the tag scenario has shaping".into(),
                });
            }
            let d = SpreadConfig::default();
            MpeEnv::spread(SpreadConfig {
                n_agents: opts.n_agents.unwrap_or(d.n_agents),
                max_cycles: opts.episode_limit.unwrap_or(d.max_cycles),
                ..d
            })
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
            Ok(env)
        }
        _ if name.starts_with("smac:") => Err(EnvError::InvalidParam {
            name: "env",
            reason: format!("{name} is not an MPE environment (spread, tag)"),
        }),
        _ => Err(EnvError::UnknownEnv {
            name: name.to_string(),
            valid: ENV_NAMES.join(", "),
        }),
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

/// The family an environment name belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EnvFamily {
    /// MPE Spread (`spread`).
    Spread,
    /// MPE Predator-Prey (`tag`).
    Tag,
    /// SMAC on SMAX rules (`smac:<scenario>`).
    Smac,
}

/// What a trainer needs to know about an environment to train and report it the paper's
/// way; [`training_defaults`] gives it by registry name. Keeping it here means a trainer
/// holds no per-environment `if` and adding an environment touches this crate alone.
#[derive(Debug, Clone, Copy, PartialEq)]
#[non_exhaustive]
pub struct TrainingDefaults {
    /// The paper's communication radius: Spread 1.0, Predator-Prey 2.0, SMAC 15 map units.
    pub radius: f32,
    /// The field of view the policy trains with, degrees. The paper's 120° except for
    /// Spread, which trains with 360°: MPE particles have no orientation (the heading is the
    /// velocity's direction, +x while standing, so at reset every agent "looks" along +x),
    /// mpe2's own Spread observation shows every teammate, and with 120° the policy learns
    /// measurably slower (agtrl-train's README). Robustness evaluations cover 120° too.
    pub fov_deg: f32,
    /// The headline success metric: `POL` (Spread), `capture rate` (Predator-Prey: share of
    /// episodes with at least one capture), `win rate` (SMAC).
    pub success_name: &'static str,
    /// Training length in environment steps when none is asked for: Spread 2 500 000
    /// (about 17 minutes of one core with the default PPO settings), 1 000 000 elsewhere.
    pub steps: u64,
    /// The training reward's distance shaping: 0.1 (mpe2's `shape = True`) for
    /// Predator-Prey, whose sparse +10 capture reward alone leaves PPO at the random
    /// capture rate; none elsewhere. The environment's own default stays unshaped (mpe2's).
    pub tag_shaping: Option<f64>,
    /// What the non-agent rows of the entity view are, for labels: `landmark` (Spread),
    /// `entity` (Predator-Prey: prey and obstacles), `enemy` (SMAC).
    pub entity_name: &'static str,
    /// Which family the name belongs to.
    pub family: EnvFamily,
    /// The scripted teacher a warm start (behaviour cloning) can imitate here: `chase`
    /// (Predator-Prey's chase-nearest), `heuristic` (SMAX's heuristic on SMAC); none for
    /// Spread.
    pub teacher: Option<&'static str>,
}

/// The [`TrainingDefaults`] of the environment called `name` (`spread`, `tag`,
/// `smac:<scenario>`); an unknown family is [`EnvError::UnknownEnv`].
///
/// ```
/// let d = agtrl_env::registry::training_defaults("tag")?;
/// assert_eq!((d.radius, d.success_name, d.tag_shaping), (2.0, "capture rate", Some(0.1)));
/// assert!(agtrl_env::registry::training_defaults("sprad").is_err());
/// # Ok::<(), agtrl_env::EnvError>(())
/// ```
pub fn training_defaults(name: &str) -> Result<TrainingDefaults, EnvError> {
    let base = TrainingDefaults {
        radius: 1.0,
        fov_deg: 120.0,
        success_name: "POL",
        steps: 1_000_000,
        tag_shaping: None,
        entity_name: "entity",
        family: EnvFamily::Spread,
        teacher: None,
    };
    match name {
        "spread" => Ok(TrainingDefaults {
            fov_deg: 360.0,
            steps: 2_500_000,
            entity_name: "landmark",
            ..base
        }),
        "tag" => Ok(TrainingDefaults {
            radius: 2.0,
            success_name: "capture rate",
            tag_shaping: Some(0.1),
            family: EnvFamily::Tag,
            teacher: Some("chase"),
            ..base
        }),
        _ if name.starts_with("smac:") => Ok(TrainingDefaults {
            radius: 15.0,
            success_name: "win rate",
            entity_name: "enemy",
            family: EnvFamily::Smac,
            teacher: Some("heuristic"),
            ..base
        }),
        _ => Err(EnvError::UnknownEnv {
            name: name.to_string(),
            valid: ENV_NAMES.join(", "),
        }),
    }
}
