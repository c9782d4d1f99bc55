//! The two-step cooperative matrix game of the QMIX paper (Rashid et al. 2018, §6.1, Fig. 3,
//! Table 2): a published result that separates QMIX from VDN, as a probe of the `qmix` and
//! `vdn` learners (pymarl2's GRU agent, their mixers, the replay and the TD targets).
//!
//! In the first state agent 0's action chooses the second state: A leads to 2A, where every
//! joint action pays 7; B leads to 2B, which pays `[[0, 1], [1, 8]]` (8 when both play B).
//! Agent 1's first action does nothing. Both agents see the state. Trained with uniform
//! exploration throughout (ε = 1, as the paper does), QMIX's monotonic mixer represents
//! enough of `Q*` to choose B in the first state and (B, B) in 2B, return 8; VDN's sum cannot
//! (in 2B it learns the row and column means, which make B worth less than A's sure 7) and
//! its greedy policy takes A for 7 — the paper's Table 2.

use agtrl_env::{
    EntityStats, EnvError, EnvSpec, EpisodeMetrics, MultiAgentEnv, ObsView, StepInfo, StepStatus,
};
use agtrl_train::config::{Algo, VdConfig};
use agtrl_train::data::EnvBatch;
use agtrl_train::model::PolicyConfig;
use agtrl_train::training::Learner;
use agtrl_train::vd::{Episode, Vd};

/// The game's states: 0 = first, 1 = 2A, 2 = 2B.
struct TwoStep {
    spec: EnvSpec,
    view: ObsView,
    t: usize,
    state: usize,
    ret: f64,
}

/// Payoff of the joint action in 2B.
const PAYOFF_2B: [[f32; 2]; 2] = [[0.0, 1.0], [1.0, 8.0]];

fn reward(state: usize, a: [usize; 2]) -> f32 {
    match state {
        1 => 7.0,
        2 => PAYOFF_2B[a[0]][a[1]],
        _ => 0.0,
    }
}

/// One agent's flat observation (what the GRU agent reads, as `agtrl train --algo qmix`
/// builds it): the state one-hot.
fn obs(state: usize) -> [f32; 3] {
    let mut o = [0.0; 3];
    o[state] = 1.0;
    o
}

impl TwoStep {
    fn new() -> Self {
        TwoStep {
            spec: EnvSpec {
                name: "two-step".into(),
                agent_names: vec!["a0".into(), "a1".into()],
                n_agents: 2,
                n_actions: 2,
                obs_dim: 3,
                state_dim: 3,
                base_feat_dim: 3,
                feature_names: vec!["s1".into(), "s2a".into(), "s2b".into()],
                feat_dim: 5,
                max_rows: 1,
                n_entities: 1,
                episode_limit: 2,
            },
            view: ObsView::with_radius(1.0),
            t: 0,
            state: 0,
            ret: 0.0,
        }
    }
}

impl MultiAgentEnv for TwoStep {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, _seed: u64) {
        (self.t, self.state, self.ret) = (0, 0, 0.0);
    }
    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        if self.t >= 2 {
            return Err(EnvError::EpisodeOver {
                t: self.t,
                limit: 2,
            });
        }
        let r = reward(self.state, [actions[0], actions[1]]);
        rewards.fill(r);
        self.ret += r as f64;
        self.state = if self.t == 0 { 1 + actions[0] } else { 0 };
        self.t += 1;
        Ok(StepStatus {
            terminated: self.t == 2,
            truncated: false,
            info: StepInfo::default(),
        })
    }
    fn t(&self) -> usize {
        self.t
    }
    fn is_done(&self) -> bool {
        self.t >= 2
    }
    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        out.fill(true);
        Ok(())
    }
    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        out.fill(0.0);
        out[self.state] = 1.0;
        out[3 + self.state] = 1.0;
        Ok(())
    }
    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        out.fill(0.0);
        out[self.state] = 1.0;
        Ok(())
    }
    fn view(&self) -> ObsView {
        self.view
    }
    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError> {
        self.view = view;
        Ok(())
    }
    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError> {
        // The one entity row: the state one-hot, then the AG_IN / IS_AG flags.
        let mut r = [0.0, 0.0, 0.0, 1.0, 1.0];
        r[self.state] = 1.0;
        rows[..5].copy_from_slice(&r);
        rows[5..].copy_from_slice(&r);
        allow.fill(1);
        Ok(EntityStats::default())
    }
    fn episode_metrics(&self) -> EpisodeMetrics {
        let mut m = EpisodeMetrics::default();
        m.steps = self.t;
        m.agent_returns = vec![self.ret; 2];
        m
    }
}

/// The paper's setting: uniform exploration throughout, one-step Q-learning targets
/// (λ = 0), γ = 0.99; the rest is the learner's `algo` default, with a smaller buffer and
/// more frequent target copies for a 2-step game.
fn learner(algo: Algo, seed: u64) -> Vd {
    let cfg = VdConfig {
        eps_start: 1.0,
        eps_end: 1.0,
        td_lambda: 0.0,
        gamma: 0.99,
        buffer_episodes: 500,
        batch_episodes: 32,
        target_every_episodes: 100,
        n_envs: 8,
        episodes_per_update: 8,
        train_steps_per_update: 1,
        ..VdConfig::for_algo(algo).unwrap()
    };
    let envs: Vec<Box<dyn MultiAgentEnv + Send>> = (0..cfg.n_envs)
        .map(|_| Box::new(TwoStep::new()) as Box<dyn MultiAgentEnv + Send>)
        .collect();
    // The GRU agents observe the flat vector (`graph = false`), as the CLI builds them.
    let batch = EnvBatch::new(envs, false).unwrap();
    Vd::new(cfg, PolicyConfig::paper(3, 1, 2), batch, seed).unwrap()
}

/// The episode where agent 0 plays `first` (agent 1 plays A) and then both play `second`
/// in the state it leads to, as the learner records it.
fn episode(l: &Vd, first: usize, second: [usize; 2]) -> Episode {
    let mut ep = Episode::new(l.episode_shape());
    let mut s = 0;
    for t in 0..2 {
        let o = obs(s);
        let rows: Vec<f32> = o.iter().chain(o.iter()).copied().collect();
        let mut state = [0.0; 3];
        state[s] = 1.0;
        ep.record_obs(&rows, &[true, true], &[true; 4], &state)
            .unwrap();
        let a = if t == 0 { [first, 0] } else { second };
        ep.record_step(&a, reward(s, a), t == 1).unwrap();
        s = if t == 0 { 1 + first } else { 0 };
    }
    // The observation after the last step (never bootstrapped: the step is terminal).
    let rows: Vec<f32> = obs(0).iter().chain(obs(0).iter()).copied().collect();
    ep.record_obs(&rows, &[true, true], &[true; 4], &[1.0, 0.0, 0.0])
        .unwrap();
    ep
}

/// Trains `algo` and returns (`Q_tot` of the first state for A and for B, `Q_tot` in 2B of
/// each joint action).
fn train(algo: Algo, seed: u64) -> ([f32; 2], [[f32; 2]; 2]) {
    let mut l = learner(algo, seed);
    let mut trained = 0;
    for _ in 0..800 {
        // The TD loss is NaN while the buffer holds fewer episodes than a batch (no step).
        trained += usize::from(l.update().unwrap().policy_loss.is_finite());
    }
    assert!(trained > 790, "{algo:?}: {trained} gradient steps");
    let first = [0, 1].map(|a| l.q_tot(&episode(&l, a, [0, 0])).unwrap()[0]);
    let b2 = [0, 1].map(|a0| [0, 1].map(|a1| l.q_tot(&episode(&l, 1, [a0, a1])).unwrap()[1]));
    (first, b2)
}

#[test]
fn qmix_solves_the_two_step_game_and_vdn_does_not() {
    for seed in [1, 2] {
        let (first, b2) = train(Algo::Qmix, seed);
        let msg = format!("qmix seed {seed}: first state {first:?}, 2B {b2:?}");
        eprintln!("{msg}");
        // Q*(1, B) = γ·8 = 7.92 > Q*(1, A) = γ·7 = 6.93 (the paper's Table 2: 7.92 / 6.93).
        assert!(first[1] > first[0], "{msg}");
        assert!((first[1] - 7.92).abs() < 0.3, "{msg}");
        assert!((first[0] - 6.93).abs() < 0.3, "{msg}");
        // In 2B, (B, B) is QMIX's greedy joint action, near its payoff 8.
        assert!(
            b2[1][1] > b2[0][0] && b2[1][1] > b2[0][1] && b2[1][1] > b2[1][0],
            "{msg}"
        );
        assert!((b2[1][1] - 8.0).abs() < 0.3, "{msg}");

        let (first, b2) = train(Algo::Vdn, seed);
        let msg = format!("vdn seed {seed}: first state {first:?}, 2B {b2:?}");
        eprintln!("{msg}");
        // VDN's additive fit of 2B under uniform play undervalues (B, B): its greedy policy
        // takes A in the first state, return 7 (the paper's Table 2).
        assert!(first[0] > first[1], "{msg}");
        assert!(b2[1][1] < 7.0, "{msg}");
    }
}
