//! `SmacEnv` (SMAX rules, heuristic enemy) behind the common `MultiAgentEnv` interface:
//! sizes, maps, placement, determinism, episode end, errors, entity view, handicap, and
//! the heuristic-vs-heuristic win rates against JaxMARL's.

use agtrl_env::smac::{
    ENTITY_FEAT_DIM, HeuristicPolicy, RandomPolicy, SmacEnv, SmacPolicy, evaluate,
};
use agtrl_env::smax::maps::MAPS;
use agtrl_env::smax::{SmaxConfig, UnitType};
use agtrl_env::vec_env::VecEnv;
use agtrl_env::{EnvError, EnvOptions, MultiAgentEnv, ObsView, make_env};

fn env(name: &str) -> SmacEnv {
    SmacEnv::new(name).unwrap()
}

#[test]
fn sizes_are_smax_sizes() {
    // (map, agents, actions, obs_dim, state_dim). 5m_vs_6m's obs and state sizes are the
    // `derived` header of the recorded JaxMARL trace; the others follow SMAX's formulas
    // 13·(n − 1) + 10 and 12·n.
    let table = [
        ("5m_vs_6m", 5, 11, 140, 132),
        ("3s5z_vs_3s6z", 8, 14, 218, 204),
        ("6h_vs_8z", 6, 13, 179, 168),
        ("27m_vs_30m", 27, 35, 738, 684),
        ("3m", 3, 8, 75, 72),
        // agtrl's extensions: corridor on SMAX's formulas; MMM2 has a medivac, so 7 type
        // bits (14·21 + 11, 13·22) and 5 + 12 actions.
        ("corridor", 6, 29, 387, 360),
        ("MMM2", 10, 17, 305, 286),
    ];
    for (name, n, a, obs, state) in table {
        let s = env(name).spec().clone();
        assert_eq!(
            (s.n_agents, s.n_actions, s.obs_dim, s.state_dim),
            (n, a, obs, state),
            "{name}"
        );
        assert_eq!(s.episode_limit, 101, "SMAX ends on step max_steps + 1");
    }
    let s = env("3s5z_vs_3s6z").spec().clone();
    assert_eq!(s.name, "smac:3s5z_vs_3s6z");
    assert_eq!(s.agent_names[0], "stalker_0");
    assert_eq!(s.agent_names[3], "zealot_0");
    assert_eq!(s.n_entities, 17);
    assert_eq!(s.feature_names.len(), ENTITY_FEAT_DIM);
    assert_eq!(s.feat_dim, ENTITY_FEAT_DIM + 2);
}

#[test]
fn every_map_builds_and_plays() {
    let names: Vec<&str> = MAPS.iter().map(|m| m.name).collect();
    for want in [
        "2s3z",
        "3s5z",
        "5m_vs_6m",
        "10m_vs_11m",
        "27m_vs_30m",
        "3s5z_vs_3s6z",
        "3s_vs_5z",
        "6h_vs_8z",
        "3m",
        "8m",
        "25m",
        "smacv2_5_units",
        "smacv2_10_units",
        "smacv2_20_units",
        "8m_vs_9m",
        "5s10z",
        "MMM2",
        "corridor",
    ] {
        assert!(names.contains(&want), "{want} missing");
    }
    for m in &MAPS {
        assert_eq!(
            m.extension,
            ["8m_vs_9m", "5s10z", "MMM2", "corridor"].contains(&m.name)
        );
        let mut e = env(m.name);
        let s = evaluate(&mut e, &mut RandomPolicy::new(3), 2, 5).unwrap();
        assert_eq!(s.episodes, 2, "{}", m.name);
        assert!(s.mean_steps >= 1.0 && s.mean_steps <= 101.0, "{}", m.name);
    }
    // SMAC's MMM (without the 2) is not a map here.
    let e = SmacEnv::new("MMM").unwrap_err();
    assert!(matches!(e, EnvError::UnknownScenario { .. }));
    assert!(e.to_string().contains("3s5z_vs_3s6z"), "{e}");
}

#[test]
fn placement_follows_smax_reset() {
    let mut e = env("5m_vs_6m");
    for seed in 0..20 {
        e.reset(seed);
        let s = e.world().state();
        for (i, p) in s.pos.iter().enumerate() {
            // (W/4, H/2) and (3W/4, H/2) ± 2 per coordinate, then one push-apart.
            let cx = if i < 5 { 8.0 } else { 24.0 };
            assert!(
                (p[0] - cx).abs() < 2.5 && (p[1] - 16.0).abs() < 2.5,
                "{p:?}"
            );
        }
        assert!(s.health.iter().all(|&h| h == 45.0));
        assert!(s.cooldown.iter().all(|&c| c == 0.0));
    }
    // The SMACv2 generator draws unit types; the enemies copy the allies'.
    let mut g = env("smacv2_10_units");
    let mut kinds = std::collections::BTreeSet::new();
    for seed in 0..10 {
        g.reset(seed);
        let t = &g.world().state().types;
        assert_eq!(t[..10], t[10..]);
        kinds.extend(t.iter().copied());
    }
    assert_eq!(kinds.len(), UnitType::ALL.len(), "all six types appear");
}

fn play(e: &mut SmacEnv, seed: u64) -> (Vec<f32>, Vec<[f32; 2]>, usize) {
    let mut p = RandomPolicy::new(seed);
    e.reset(seed);
    let n = e.spec().n_agents;
    let (mut a, mut r, mut rs) = (vec![0; n], vec![0.0; n], Vec::new());
    while !e.is_done() {
        p.act(e, &mut a);
        e.step_into(&a, &mut r).unwrap();
        rs.push(r[0]);
    }
    (rs, e.world().state().pos.clone(), e.t())
}

#[test]
fn same_seed_same_episode() {
    let mut a = env("3s5z_vs_3s6z");
    let mut b = env("3s5z_vs_3s6z");
    assert_eq!(play(&mut a, 11), play(&mut b, 11));
    assert_ne!(play(&mut a, 11).1, play(&mut a, 12).1);
}

#[test]
fn step_limit_truncates_on_step_max_plus_one() {
    let cfg = SmaxConfig {
        max_steps: 3,
        ..SmaxConfig::default()
    };
    let mut e = SmacEnv::with_config("3m", cfg).unwrap();
    assert_eq!(e.spec().episode_limit, 4);
    e.reset(1);
    let mut r = vec![0.0; 3];
    for t in 1..=4 {
        // Everyone stops; at 16 apart nobody sees anybody in four steps.
        let s = e.step_into(&[4, 4, 4], &mut r).unwrap();
        assert_eq!(s.truncated, t == 4, "step {t}");
        assert!(!s.terminated);
        assert_eq!(s.info.won, (t == 4).then_some(false));
    }
    assert!(matches!(
        e.step_into(&[4, 4, 4], &mut r),
        Err(EnvError::EpisodeOver { .. })
    ));
}

#[test]
fn errors_change_nothing() {
    let mut e = env("5m_vs_6m");
    let s = e.spec().clone();
    let before = e.world().state().clone();
    let mut r = vec![0.0; 5];
    assert!(matches!(
        e.flat_obs(&mut [0.0; 3]),
        Err(EnvError::BufferSize { .. })
    ));
    assert!(matches!(
        e.step_into(&[4; 4], &mut r),
        Err(EnvError::WrongActionCount { .. })
    ));
    assert!(matches!(
        e.step_into(&[4, 4, 4, 4, 11], &mut r),
        Err(EnvError::ActionOutOfRange { .. })
    ));
    // At the start every enemy is out of range: attacking is unavailable.
    match e.step_into(&[4, 4, 4, 4, 5], &mut r) {
        Err(EnvError::ActionUnavailable {
            agent, available, ..
        }) => {
            assert_eq!(agent, 4);
            assert_eq!(available, [0, 1, 2, 3, 4]);
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(
        e.step_into(&[4; 5], &mut [0.0; 2]),
        Err(EnvError::BufferSize { .. })
    ));
    assert_eq!(e.world().state(), &before);
    assert_eq!(e.t(), 0);
    let mut avail = vec![false; s.n_agents * s.n_actions];
    e.avail_actions(&mut avail).unwrap();
    assert!(avail.chunks(s.n_actions).all(|r| r[..5] == [true; 5]));
}

#[test]
fn entity_view_rows_and_masks() {
    let mut e = env("5m_vs_6m");
    e.set_view(ObsView {
        fov_deg: 360.0,
        ..ObsView::with_radius(15.0)
    })
    .unwrap();
    e.reset(2);
    let s = e.spec().clone();
    assert_eq!(s.max_rows, 11);
    let f = s.feat_dim;
    let mut rows = vec![0.0; s.n_agents * s.max_rows * f];
    let mut allow = vec![0u64; s.n_agents * s.max_rows];
    let st = e.entity_obs(&mut rows, &mut allow).unwrap();
    // Omnidirectional r = 15: every teammate is a neighbour (5 · 4 edges); the enemies
    // are about 16 away, beyond the marines' sight 9: rows = self + 4 teammates.
    assert_eq!(st.edges, 20);
    assert_eq!(st.rows_cut, 0);
    let agent0 = &rows[..s.max_rows * f];
    assert_eq!(
        (agent0[f - 2], agent0[f - 1]),
        (1.0, 1.0),
        "self: AG_IN, IS_AG"
    );
    assert_eq!(agent0[3], 1.0, "full health");
    assert_eq!(agent0[7], 1.0, "marine");
    for r in 1..5 {
        let row = &agent0[r * f..(r + 1) * f];
        assert_eq!((row[f - 2], row[f - 1], row[5]), (0.0, 1.0, 0.0));
        assert!(row[2] > 0.0 && row[2] < 15.0 / 9.0);
    }
    assert!(agent0[5 * f..].iter().all(|&v| v == 0.0));
    assert_eq!(allow[0], 0b11111);
    // Walk east into sight of the (approaching) enemies: enemy rows appear, and their
    // `attackable` column is the attack's availability.
    let mut r = vec![0.0; 5];
    for _ in 0..3 {
        e.step_into(&[1; 5], &mut r).unwrap();
    }
    e.entity_obs(&mut rows, &mut allow).unwrap();
    let mut avail = vec![false; s.n_agents * s.n_actions];
    e.avail_actions(&mut avail).unwrap();
    let mut enemy_rows = 0;
    for i in 0..5 {
        for k in 1..s.max_rows {
            let row = &rows[(i * s.max_rows + k) * f..(i * s.max_rows + k + 1) * f];
            if row[5] == 1.0 {
                enemy_rows += 1;
                assert_eq!(row[f - 1], 0.0);
                assert!(row[2] < 1.0, "within sight");
                if row[6] == 1.0 {
                    assert!(avail[i * s.n_actions + 5..(i + 1) * s.n_actions].contains(&true));
                }
            }
        }
    }
    assert!(enemy_rows > 0);
}

#[test]
fn entity_view_is_deterministic_under_dropout() {
    let view = ObsView {
        dropout: 0.4,
        ..ObsView::with_radius(15.0)
    };
    let collect = |calls: usize| {
        let mut e = env("8m_vs_9m");
        e.set_view(view).unwrap();
        e.reset(9);
        let s = e.spec().clone();
        let mut rows = vec![0.0; s.n_agents * s.max_rows * s.feat_dim];
        let mut allow = vec![0u64; s.n_agents * s.max_rows];
        let mut r = vec![0.0; s.n_agents];
        let mut out = Vec::new();
        for t in 0..5 {
            for _ in 0..calls {
                e.entity_obs(&mut rows, &mut allow).unwrap();
            }
            out.push((rows.clone(), allow.clone()));
            e.step_into(&[if t % 2 == 0 { 4 } else { 1 }; 8], &mut r)
                .unwrap();
        }
        out
    };
    assert_eq!(collect(1), collect(3));
}

#[test]
fn handicap_scales_the_enemies_start_health() {
    let mut e = env("5m_vs_6m");
    e.set_handicap(0.5).unwrap();
    e.reset(4);
    let h = &e.world().state().health;
    assert!(h[..5].iter().all(|&x| x == 45.0));
    assert!(h[5..].iter().all(|&x| x == 22.5));
    assert!(e.set_handicap(0.0).is_err());
    assert!(e.set_handicap(f32::NAN).is_err());
    e.set_handicap(1.0).unwrap();
    e.reset(4);
    assert!(e.world().state().health.iter().all(|&x| x == 45.0));
}

#[test]
fn vec_env_and_make_env_run_smac() {
    let mut v = VecEnv::from_fn(2, |_| SmacEnv::new("5m_vs_6m")).unwrap();
    v.reset(5);
    let s = v.spec().clone();
    let mut rewards = vec![0.0; 2 * s.n_agents];
    let mut status = vec![agtrl_env::StepStatus::default(); 2];
    let mut finished = Vec::new();
    for _ in 0..250 {
        // Stop is always available; the heuristic enemy walks over and wins.
        v.step(&vec![4; 2 * s.n_agents], &mut rewards, &mut status)
            .unwrap();
        finished.extend(v.take_finished());
        if finished.len() >= 2 {
            break;
        }
    }
    assert!(finished.len() >= 2, "standing still ends within the limit");
    assert!(
        finished
            .iter()
            .all(|m| m.won == Some(false) && m.success() == Some(0.0))
    );
    let boxed = make_env("smac:5m_vs_6m", &EnvOptions::default()).unwrap();
    assert_eq!(boxed.spec(), env("5m_vs_6m").spec());
    assert!(
        make_env(
            "smac:5m_vs_6m",
            &EnvOptions {
                n_agents: Some(3),
                ..EnvOptions::default()
            }
        )
        .is_err()
    );
}

/// JaxMARL's heuristic-vs-heuristic win rates (the fixtures' README: 0 of 20 on every
/// asymmetric map, 40 % on 3m and 60 % on 8m over 20 episodes) with our port on both
/// sides and agtrl's RNG: the asymmetric maps are (almost) never won, the symmetric ones
/// about half the time.
#[test]
fn heuristic_allies_match_jaxmarls_win_rates() {
    for name in ["5m_vs_6m", "3s5z_vs_3s6z", "6h_vs_8z"] {
        let s = evaluate(&mut env(name), &mut HeuristicPolicy::new(1), 100, 1000).unwrap();
        println!("{name}: {s:?}");
        assert!(s.win_rate() <= 0.05, "{name}: {s:?}");
    }
    for name in ["3m", "8m"] {
        let s = evaluate(&mut env(name), &mut HeuristicPolicy::new(1), 200, 1000).unwrap();
        println!("{name}: {s:?}");
        assert!((0.25..=0.75).contains(&s.win_rate()), "{name}: {s:?}");
    }
}

#[test]
fn extension_maps_repeat_with_either_policy() {
    for map in ["MMM2", "corridor"] {
        for heuristic in [false, true] {
            let episode = |seed: u64| {
                let mut e = env(map);
                let mut p: Box<dyn SmacPolicy> = if heuristic {
                    Box::new(HeuristicPolicy::new(seed))
                } else {
                    Box::new(RandomPolicy::new(seed))
                };
                e.reset(seed);
                let n = e.spec().n_agents;
                let (mut a, mut r, mut trace) = (vec![0; n], vec![0.0; n], Vec::new());
                while !e.is_done() {
                    p.act(&e, &mut a);
                    e.step_into(&a, &mut r).unwrap();
                    trace.push((a.clone(), r[0], e.world().state().clone()));
                }
                (trace, e.outcome())
            };
            let (a, b) = (episode(21), episode(21));
            assert!(a.1.is_some() && a.0.len() <= 101, "{map}");
            assert_eq!(
                a, b,
                "{map}, heuristic {heuristic}: same seed, same episode"
            );
            assert_ne!(a.0, episode(22).0, "{map}: another seed, another episode");
        }
    }
}
