//! Pins, bit for bit, everything a SMAC environment hands out over whole episodes: the
//! world state after every step (positions from the push-apart, health, cooldowns), the
//! rewards, the available-action masks, the flat observations, the world state vector and
//! the entity view (rows and allow-masks, with and without enemy ids, under the default
//! view and under one with dropout and a row limit). Each case folds all of it into one
//! FNV-1a digest; a change in any output bit changes the digest.
//!
//! The digests were recorded from the straightforward implementation (one pass per agent
//! and row, no shared per-step tables); the faster code must reproduce them exactly.
use agtrl_core::rng::Rng;
use agtrl_env::smac::SmacEnv;
use agtrl_env::{MultiAgentEnv, ObsView};

/// FNV-1a over 32-bit words.
struct Digest(u64);

impl Digest {
    fn word(&mut self, w: u32) {
        for b in w.to_le_bytes() {
            self.0 ^= u64::from(b);
            self.0 = self.0.wrapping_mul(0x0100_0000_01b3);
        }
    }
    fn floats(&mut self, xs: &[f32]) {
        xs.iter().for_each(|x| self.word(x.to_bits()));
    }
}

/// Plays `episodes` episodes of `map` with random available actions (biased towards
/// attacks, so battles happen) and digests every output of every step.
fn digest(map: &str, view: ObsView, enemy_ids: bool, episodes: u64) -> u64 {
    let mut env = SmacEnv::new(map).unwrap();
    env.set_enemy_ids(enemy_ids).unwrap();
    env.set_view(view).unwrap();
    let s = env.spec().clone();
    let mut d = Digest(0xcbf2_9ce4_8422_2325);
    let mut rng = Rng::new(11);
    let mut rewards = vec![0.0; s.n_agents];
    let mut obs = vec![0.0; s.n_agents * s.obs_dim];
    let mut state = vec![0.0; s.state_dim];
    let mut avail = vec![false; s.n_agents * s.n_actions];
    let mut rows = vec![0.0; s.n_agents * s.max_rows * s.feat_dim];
    let mut allow = vec![0u64; s.n_agents * s.max_rows];
    let mut acts = vec![0usize; s.n_agents];
    for ep in 0..episodes {
        env.reset(100 + ep);
        while !env.is_done() {
            env.avail_actions(&mut avail).unwrap();
            avail.iter().for_each(|&b| d.word(u32::from(b)));
            env.flat_obs(&mut obs).unwrap();
            d.floats(&obs);
            env.state(&mut state).unwrap();
            d.floats(&state);
            let st = env.entity_obs(&mut rows, &mut allow).unwrap();
            d.floats(&rows);
            allow.iter().for_each(|&m| {
                d.word(m as u32);
                d.word((m >> 32) as u32);
            });
            d.word(st.edges as u32);
            d.word(st.rows_cut as u32);
            for (i, a) in acts.iter_mut().enumerate() {
                let row = &avail[i * s.n_actions..(i + 1) * s.n_actions];
                let ok: Vec<usize> = (0..s.n_actions).filter(|&k| row[k]).collect();
                let attacks: Vec<usize> = ok.iter().copied().filter(|&k| k >= 5).collect();
                *a = if !attacks.is_empty() && rng.below(3) > 0 {
                    attacks[rng.below(attacks.len() as u32) as usize]
                } else {
                    ok[rng.below(ok.len() as u32) as usize]
                };
            }
            let r = env.step_into(&acts, &mut rewards).unwrap();
            d.floats(&rewards);
            d.word(u32::from(r.terminated) | u32::from(r.truncated) << 1);
            let w = env.world().state();
            w.pos.iter().for_each(|p| d.floats(p));
            d.floats(&w.health);
            d.floats(&w.cooldown);
        }
    }
    d.0
}

fn views() -> [ObsView; 2] {
    [
        ObsView::with_radius(15.0),
        ObsView {
            dropout: 0.3,
            drop_edges: Some(2),
            max_rows: 9,
            fov_deg: 360.0,
            ..ObsView::with_radius(12.0)
        },
    ]
}

#[test]
fn smac_outputs_are_pinned() {
    let mut got = Vec::new();
    for map in ["5m_vs_6m", "27m_vs_30m", "MMM2", "corridor", "3s5z_vs_3s6z"] {
        for (v, view) in views().into_iter().enumerate() {
            for ids in [false, true] {
                got.push(format!(
                    "{map} view {v} ids {ids}: {:016x}",
                    digest(map, view, ids, 3)
                ));
            }
        }
    }
    let got = got.join("\n");
    println!("{got}");
    assert_eq!(got, PINNED.trim());
}

const PINNED: &str = "
5m_vs_6m view 0 ids false: 6bdff2151e0284ea
5m_vs_6m view 0 ids true: 5664adc27b6c93cb
5m_vs_6m view 1 ids false: 01703d4b07b1660c
5m_vs_6m view 1 ids true: 5abb3fcd837b63c0
27m_vs_30m view 0 ids false: 3b5f916bdb95e3ad
27m_vs_30m view 0 ids true: acbeda23c5fccd31
27m_vs_30m view 1 ids false: 17319cc40e1a7a4d
27m_vs_30m view 1 ids true: 85e1c9dd8bcedf9c
MMM2 view 0 ids false: 22d63a59022b2dc8
MMM2 view 0 ids true: 9c21e121bc4a5048
MMM2 view 1 ids false: fe879589eda778ad
MMM2 view 1 ids true: 0ee197c939962fe0
corridor view 0 ids false: f1c2e69e8251d5bb
corridor view 0 ids true: 32324c943acbfd5f
corridor view 1 ids false: 20523a98437fdef7
corridor view 1 ids true: 4f934a39ee30a5df
3s5z_vs_3s6z view 0 ids false: 55d0f31ebba9bfe3
3s5z_vs_3s6z view 0 ids true: 68c04aa12b7cb51a
3s5z_vs_3s6z view 1 ids false: 394b7be0aebc427b
3s5z_vs_3s6z view 1 ids true: a012b0b4c084d1d6
";
