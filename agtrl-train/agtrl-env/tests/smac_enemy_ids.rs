//! The entity view's optional enemy-id columns (`SmacEnv::set_enemy_ids`): which attack
//! action (`5 + j`) hits which enemy row.

use agtrl_env::smac::{ENTITY_FEAT_DIM, HeuristicPolicy, SmacEnv, SmacPolicy};
use agtrl_env::{EnvError, EnvOptions, MultiAgentEnv, make_env};

const SIGHT: f32 = 9.0;

/// A 5m_vs_6m battle played with the heuristic until every agent sees an enemy.
fn engaged(ids: bool) -> SmacEnv {
    let mut env = SmacEnv::new("5m_vs_6m").unwrap();
    env.set_enemy_ids(ids).unwrap();
    env.reset(1003);
    let n = env.spec().n_agents;
    let mut actions = vec![0; n];
    let mut rewards = vec![0.0; n];
    let mut policy = HeuristicPolicy::new(5);
    for _ in 0..4 {
        policy.act(&env, &mut actions);
        env.step_into(&actions, &mut rewards).unwrap();
    }
    env
}

fn view(env: &mut SmacEnv) -> (Vec<f32>, Vec<u64>) {
    let s = env.spec().clone();
    let mut rows = vec![0.0; s.n_agents * s.max_rows * s.feat_dim];
    let mut allow = vec![0; s.n_agents * s.max_rows];
    env.entity_obs(&mut rows, &mut allow).unwrap();
    (rows, allow)
}

#[test]
fn off_by_default_and_the_spec_grows_by_one_column_per_enemy() {
    let mut env = SmacEnv::new("5m_vs_6m").unwrap();
    assert!(!env.enemy_ids());
    assert_eq!(env.spec().base_feat_dim, ENTITY_FEAT_DIM);
    env.set_enemy_ids(true).unwrap();
    let s = env.spec();
    assert_eq!(s.base_feat_dim, ENTITY_FEAT_DIM + 6);
    assert_eq!(s.feat_dim, ENTITY_FEAT_DIM + 6 + 2);
    assert_eq!(s.feature_names.len(), s.base_feat_dim);
    assert_eq!(s.feature_names[ENTITY_FEAT_DIM], "enemy_0");
    assert_eq!(s.feature_names[ENTITY_FEAT_DIM + 5], "enemy_5");
    env.set_enemy_ids(false).unwrap();
    assert_eq!(env.spec().feat_dim, ENTITY_FEAT_DIM + 2);
    // The largest map fits (30 enemies).
    let mut big = SmacEnv::new("27m_vs_30m").unwrap();
    big.set_enemy_ids(true).unwrap();
    assert_eq!(big.spec().base_feat_dim, ENTITY_FEAT_DIM + 30);
}

#[test]
fn each_enemy_row_names_the_enemy_it_shows_and_nothing_else_changes() {
    let mut plain = engaged(false);
    let mut with = engaged(true);
    let (a, _) = view(&mut plain);
    let (b, allow_b) = view(&mut with);
    let (_, allow_a) = view(&mut plain);
    assert_eq!(
        allow_a, allow_b,
        "the masks do not depend on the extra columns"
    );
    let (fa, fb) = (plain.spec().feat_dim, with.spec().feat_dim);
    let (n, r) = (with.spec().n_agents, with.spec().max_rows);
    let na = with.world().n_allies();
    let st = with.world().state().clone();
    let mut avail = vec![false; n * with.spec().n_actions];
    with.avail_actions(&mut avail).unwrap();
    let a_n = with.spec().n_actions;
    let mut enemy_rows = 0;
    for i in 0..n {
        for k in 0..r {
            let ra = &a[(i * r + k) * fa..(i * r + k + 1) * fa];
            let rb = &b[(i * r + k) * fb..(i * r + k + 1) * fb];
            // Same features, same role flags (the flags stay the last two columns).
            assert_eq!(&ra[..ENTITY_FEAT_DIM], &rb[..ENTITY_FEAT_DIM]);
            assert_eq!(&ra[fa - 2..], &rb[fb - 2..]);
            let ids = &rb[ENTITY_FEAT_DIM..fb - 2];
            if rb[5] != 1.0 {
                assert!(ids.iter().all(|&v| v == 0.0), "agent {i} row {k}");
                continue;
            }
            enemy_rows += 1;
            assert_eq!(ids.iter().filter(|&&v| v == 1.0).count(), 1);
            assert_eq!(ids.iter().filter(|&&v| v != 0.0).count(), 1);
            let j = ids.iter().position(|&v| v == 1.0).unwrap();
            // The row's relative position is that of enemy j.
            let (me, e) = (st.pos[i], st.pos[na + j]);
            assert!(st.alive[na + j]);
            assert!(
                (rb[0] - (e[0] - me[0]) / SIGHT).abs() < 1e-6,
                "agent {i} enemy {j}"
            );
            assert!(
                (rb[1] - (e[1] - me[1]) / SIGHT).abs() < 1e-6,
                "agent {i} enemy {j}"
            );
            // ... and its attackable column is the availability of action 5 + j.
            assert_eq!(rb[6] == 1.0, avail[i * a_n + 5 + j], "agent {i} enemy {j}");
        }
    }
    assert!(
        enemy_rows >= n,
        "the battle is engaged: {enemy_rows} enemy rows"
    );
}

#[test]
fn make_env_takes_the_option_for_smac_only() {
    let on = EnvOptions {
        smac_enemy_ids: Some(true),
        ..EnvOptions::default()
    };
    let env = make_env("smac:5m_vs_6m", &on).unwrap();
    assert_eq!(env.spec().feat_dim, ENTITY_FEAT_DIM + 6 + 2);
    let off = EnvOptions {
        smac_enemy_ids: Some(false),
        ..EnvOptions::default()
    };
    assert_eq!(
        make_env("smac:5m_vs_6m", &off).unwrap().spec().feat_dim,
        ENTITY_FEAT_DIM + 2
    );
    for name in ["spread", "tag"] {
        let e = make_env(name, &on).err().expect("refused");
        assert!(matches!(e, EnvError::InvalidParam { .. }), "{e}");
        assert!(e.to_string().contains("enemy ids"), "{e}");
    }
}
