//! Choosing the built-in opponent by name (`EnvOptions::smac_opponent`, `agtrl train
//! --smac-opponent`): names, serde, refusal outside SMAC, and that the option reaches the
//! battle (the episode equals one built with that `SmacConfig::opponent`, and the two
//! opponents play differently).

use agtrl_env::smac::{OpponentAi, SmacConfig, SmacEnv};
use agtrl_env::{EnvError, EnvOptions, MultiAgentEnv, make_env};

#[test]
fn names_parse_print_and_serialise() {
    for o in OpponentAi::ALL {
        assert_eq!(o.name().parse::<OpponentAi>().unwrap(), o);
        let json = serde_json::to_string(&o).unwrap();
        assert_eq!(json, format!("\"{}\"", o.name()));
        assert_eq!(serde_json::from_str::<OpponentAi>(&json).unwrap(), o);
    }
    assert_eq!(OpponentAi::default(), OpponentAi::FocusFire);
    match "sticky".parse::<OpponentAi>() {
        Err(EnvError::InvalidParam { name, reason }) => {
            assert_eq!(name, "smac_opponent");
            assert!(
                reason.contains("focus-fire") && reason.contains("nearest"),
                "{reason}"
            );
        }
        other => panic!("expected InvalidParam, got {other:?}"),
    }
}

#[test]
fn only_smac_takes_an_opponent() {
    let opts = EnvOptions {
        smac_opponent: Some(OpponentAi::Nearest),
        ..EnvOptions::default()
    };
    for name in ["spread", "tag"] {
        match make_env(name, &opts) {
            Err(EnvError::InvalidParam { name, .. }) => assert_eq!(name, "smac_opponent"),
            Err(e) => panic!("{name}: wrong error {e}"),
            Ok(_) => panic!("{name} accepted an opponent"),
        }
    }
    assert!(make_env("smac:5m_vs_6m", &opts).is_ok());
}

/// The global states of one episode with a fixed rule: every agent attacks the first enemy
/// it may attack, else walks east, else stops (dead agents: no-op).
fn states(env: &mut dyn MultiAgentEnv, seed: u64) -> Vec<Vec<f32>> {
    let spec = env.spec().clone();
    env.reset(seed);
    let (na, nact) = (spec.n_agents, spec.n_actions);
    let mut avail = vec![false; na * nact];
    let mut state = vec![0.0; spec.state_dim];
    let mut out = Vec::new();
    while !env.is_done() {
        env.avail_actions(&mut avail).unwrap();
        let actions: Vec<usize> = avail
            .chunks(nact)
            .map(|a| {
                (6..nact)
                    .find(|&k| a[k])
                    .or_else(|| [4, 1, 0].into_iter().find(|&k| a[k]))
                    .unwrap()
            })
            .collect();
        env.step(&actions).unwrap();
        env.state(&mut state).unwrap();
        out.push(state.clone());
    }
    out
}

#[test]
fn the_option_reaches_the_battle() {
    let mut by_opponent = Vec::new();
    for o in OpponentAi::ALL {
        let opts = EnvOptions {
            smac_opponent: Some(o),
            ..EnvOptions::default()
        };
        let mut env = make_env("smac:5m_vs_6m", &opts).unwrap();
        let mut direct = SmacEnv::new(
            "5m_vs_6m",
            SmacConfig {
                opponent: o,
                ..SmacConfig::default()
            },
        )
        .unwrap();
        let (a, b) = (states(env.as_mut(), 7), states(&mut direct, 7));
        assert_eq!(
            a, b,
            "{o:?}: make_env and SmacEnv::new play different episodes"
        );
        by_opponent.push(a);
    }
    let mut default_env = make_env("smac:5m_vs_6m", &EnvOptions::default()).unwrap();
    assert_eq!(
        states(default_env.as_mut(), 7),
        by_opponent[0],
        "default = focus fire"
    );
    assert_ne!(
        by_opponent[0], by_opponent[1],
        "the two opponents play alike"
    );
}
