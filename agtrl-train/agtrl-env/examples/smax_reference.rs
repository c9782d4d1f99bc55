//! The SMAX reference rows: SMAX's heuristic and a uniformly random policy playing our side
//! against the heuristic enemy, 1000 battles per map (battle k reset with seed 1000 + k),
//! on five JaxMARL maps and agtrl's extensions MMM2 and corridor, beside JaxMARL's own
//! heuristic-vs-heuristic numbers on its maps when a Python that imports jaxmarl is found (`$JAXMARL_PYTHON`, default `python3`): the fixtures' `gen.py
//! winrate`, 1000 jitted battles with keys `split(PRNGKey(0), 1000)`.
//!
//! ```text
//! cargo run --release -p agtrl-env --example smax_reference
//! JAXMARL_PYTHON=/path/to/venv/bin/python cargo run --release -p agtrl-env --example smax_reference
//! ```

use std::path::Path;
use std::process::Command;

use agtrl_env::smac::{HeuristicPolicy, RandomPolicy, SmacEnv, SmacPolicy, evaluate};

const BATTLES: usize = 1000;

/// JaxMARL's heuristic-vs-heuristic result on one map: (wins, draws, mean length), or why
/// it could not be measured.
fn jaxmarl_winrate(map: &str) -> Result<(u64, u64, f64), String> {
    let python = std::env::var("JAXMARL_PYTHON").unwrap_or_else(|_| "python3".into());
    let probe = Command::new(&python)
        .args(["-c", "import jaxmarl"])
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !probe.status.success() {
        return Err(format!("{python} cannot import jaxmarl"));
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/smax/gen.py");
    let out = Command::new(&python)
        .arg(&script)
        .args(["winrate", map, "--episodes", &BATTLES.to_string()])
        .env("JAX_PLATFORMS", "cpu")
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    let text = String::from_utf8_lossy(&out.stdout);
    // jaxmarl may print notices before the result line.
    let line = text
        .lines()
        .rev()
        .find(|l| l.starts_with('{'))
        .unwrap_or("");
    let v: serde_json::Value = serde_json::from_str(line).map_err(|e| {
        format!(
            "unexpected output ({e}): {text} {}",
            String::from_utf8_lossy(&out.stderr)
        )
    })?;
    let field = |k: &str| v.get(k).and_then(serde_json::Value::as_f64);
    match (field("win"), field("draw"), field("mean_len")) {
        (Some(w), Some(t), Some(l)) => Ok((w as u64, t as u64, l)),
        _ => Err(format!("missing fields in {text}")),
    }
}

fn main() -> Result<(), agtrl_env::EnvError> {
    println!("| map | ally policy | wins | win rate | step-limit | mean return | mean steps |");
    println!("|---|---|---|---|---|---|---|");
    let mut anchors = Vec::new();
    let maps = [
        "5m_vs_6m",
        "3s5z_vs_3s6z",
        "6h_vs_8z",
        "3m",
        "8m",
        "MMM2",
        "corridor",
    ];
    for map in maps {
        // agtrl's extensions (MMM2, corridor) have no JaxMARL counterpart to anchor on.
        let extension = agtrl_env::smax::maps::SmaxMap::by_name(map)?.extension;
        let asymmetric = map.contains("_vs_") || extension;
        let mut policies: Vec<(&str, Box<dyn SmacPolicy>)> =
            vec![("heuristic", Box::new(HeuristicPolicy::new(1)))];
        if asymmetric {
            policies.push(("random", Box::new(RandomPolicy::new(1))));
        }
        for (name, mut policy) in policies {
            let mut env = SmacEnv::new(map)?;
            let s = evaluate(&mut env, policy.as_mut(), BATTLES, 1000)?;
            println!(
                "| {map} | {name} | {}/{} | {:.3} | {} | {:.3} | {:.1} |",
                s.wins,
                s.episodes,
                s.win_rate(),
                s.timeouts,
                s.mean_return,
                s.mean_steps
            );
            if name == "heuristic" && !extension {
                anchors.push((map, s.wins, s.mean_steps));
            }
        }
    }
    println!();
    println!("Heuristic vs heuristic, agtrl beside JaxMARL ({BATTLES} battles each):");
    println!();
    println!(
        "| map | agtrl wins | agtrl mean steps | JaxMARL wins | JaxMARL draws | JaxMARL mean steps |"
    );
    println!("|---|---|---|---|---|---|");
    for (map, wins, steps) in anchors {
        let jax = match jaxmarl_winrate(map) {
            Ok((w, d, l)) => format!("{w}/{BATTLES} | {d} | {l:.1}"),
            Err(why) => format!("skipped ({why}) | | "),
        };
        println!("| {map} | {wins}/{BATTLES} | {steps:.1} | {jax} |");
    }
    Ok(())
}
