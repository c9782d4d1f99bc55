//! The SMAX reference rows: SMAX's heuristic and a uniformly random policy playing our side
//! against the heuristic enemy, 1000 battles per map (battle k reset with seed 1000 + k).
//!
//! ```text
//! cargo run --release -p agtrl-env --example smax_reference
//! ```

use agtrl_env::smac::{HeuristicPolicy, RandomPolicy, SmacEnv, SmacPolicy, evaluate};

fn main() -> Result<(), agtrl_env::EnvError> {
    let battles = 1000;
    println!("| map | ally policy | wins | win rate | step-limit | mean return | mean steps |");
    println!("|---|---|---|---|---|---|---|");
    for map in ["5m_vs_6m", "3s5z_vs_3s6z", "6h_vs_8z"] {
        let policies: [(&str, Box<dyn SmacPolicy>); 2] = [
            ("heuristic", Box::new(HeuristicPolicy::new(1))),
            ("random", Box::new(RandomPolicy::new(1))),
        ];
        for (name, mut policy) in policies {
            let mut env = SmacEnv::new(map)?;
            let s = evaluate(&mut env, policy.as_mut(), battles, 1000)?;
            println!(
                "| {map} | {name} | {}/{} | {:.3} | {} | {:.3} | {:.1} |",
                s.wins,
                s.episodes,
                s.win_rate(),
                s.timeouts,
                s.mean_return,
                s.mean_steps
            );
        }
    }
    Ok(())
}
