//! A SMAC step (SMAX rules, heuristic enemy), the observations, state, masks and entity
//! view allocate nothing, on JaxMARL maps and on the extensions with a medivac (MMM2) and
//! walls (corridor).
use agtrl_env::smac::SmacEnv;
use agtrl_env::{MultiAgentEnv, ObsView};

#[test]
fn smac_step_and_views_do_not_allocate() {
    for name in [
        "5m_vs_6m",
        "27m_vs_30m",
        "3s5z_vs_3s6z",
        "smacv2_10_units",
        "MMM2",
        "corridor",
    ] {
        let mut env = SmacEnv::new(name).unwrap();
        env.set_view(ObsView {
            dropout: 0.3,
            drop_edges: Some(2),
            ..ObsView::with_radius(15.0)
        })
        .unwrap();
        let s = env.spec().clone();
        let mut rewards = vec![0.0; s.n_agents];
        let mut obs = vec![0.0; s.n_agents * s.obs_dim];
        let mut state = vec![0.0; s.state_dim];
        let mut avail = vec![false; s.n_agents * s.n_actions];
        let mut rows = vec![0.0; s.n_agents * s.max_rows * s.feat_dim];
        let mut allow = vec![0u64; s.n_agents * s.max_rows];
        let mut acts = vec![0usize; s.n_agents];
        env.reset(3);
        let mut steps = 0;
        let info = allocation_counter::measure(|| {
            while !env.is_done() {
                env.avail_actions(&mut avail).unwrap();
                // The first available attack, else walk east (stop when dead).
                for (i, a) in acts.iter_mut().enumerate() {
                    let row = &avail[i * s.n_actions..(i + 1) * s.n_actions];
                    *a = (5..s.n_actions)
                        .find(|&k| row[k])
                        .unwrap_or(if row[1] { 1 } else { 4 });
                }
                env.step_into(&acts, &mut rewards).unwrap();
                env.flat_obs(&mut obs).unwrap();
                env.state(&mut state).unwrap();
                env.entity_obs(&mut rows, &mut allow).unwrap();
                steps += 1;
            }
        });
        println!("{name}: {steps} steps, {} allocations", info.count_total);
        assert!(steps > 5);
        assert_eq!(info.count_total, 0, "{name}");
    }
}
