//! Scores of the scripted reference policies over 1000 episodes (seeds 0..999).
//!
//! `cargo run --release -p agtrl-env --example scripted_scores [-- EPISODES]`

use agtrl_env::mpe::{MpeEnv, PreyPolicy, SpreadConfig, TagConfig};
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy, evaluate};

fn opt(x: Option<f64>, prec: usize) -> String {
    x.map_or("-".into(), |v| format!("{v:.prec$}"))
}

fn main() -> Result<(), agtrl_env::EnvError> {
    let episodes: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(1000);
    println!(
        "{episodes} episodes per row, seeds 0..{}, policy seed 1\n",
        episodes - 1
    );
    println!(
        "| env | policy | per-agent return | POL | collisions/ep | capture rate | captures/ep |"
    );
    println!("|---|---|---|---|---|---|---|");
    let mut rows: Vec<(String, MpeEnv, ScriptedKind)> = Vec::new();
    for n in [3, 6] {
        for k in [
            ScriptedKind::Random,
            ScriptedKind::Noop,
            ScriptedKind::GreedyAssign,
        ] {
            let env = MpeEnv::spread(SpreadConfig {
                n_agents: n,
                ..Default::default()
            })?;
            rows.push((format!("spread N={n}"), env, k));
        }
    }
    for (prey, pname) in [(PreyPolicy::Flee, "flee"), (PreyPolicy::Random, "random")] {
        for k in [
            ScriptedKind::Random,
            ScriptedKind::Noop,
            ScriptedKind::ChaseNearest,
        ] {
            let env = MpeEnv::tag(TagConfig {
                prey,
                ..Default::default()
            })?;
            rows.push((format!("tag 3v1 o2, prey {pname}"), env, k));
        }
    }
    for (name, mut env, kind) in rows {
        let mut pol = ScriptedPolicy::new(kind, 1);
        let s = evaluate(&mut env, &mut pol, episodes, 0)?;
        println!(
            "| {name} | {} | {:.2} | {} | {} | {} | {} |",
            kind.name(),
            s.mean_return,
            opt((s.success_name == "POL").then_some(s.success), 3),
            opt(s.collisions_per_episode, 2),
            opt((s.success_name == "capture rate").then_some(s.success), 3),
            opt(s.captures_per_episode, 2),
        );
    }
    Ok(())
}
