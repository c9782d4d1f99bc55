//! PPO must solve a tiny cooperative game with a known optimum in seconds, so a broken
//! learner (a sign flip in the surrogate, advantages that ignore rewards, a detached
//! gradient) fails CI.
//!
//! The game: two agents, three actions, episodes of 4 steps that end by the time limit
//! (truncated, so GAE's bootstrap path runs). Each step every agent sees a private signal
//! in {0, 1, 2} (one-hot in its own entity row) and the team earns 1 only when *both* agents
//! play their own signal, else 0. The optimum is the greedy policy "play your signal"
//! (return 4 per episode); a uniformly random team earns 1/9 per step.

use agtrl_env::env::check_len;
use agtrl_env::{
    EntityStats, EnvError, EnvSpec, EpisodeMetrics, MultiAgentEnv, ObsView, StepInfo, StepStatus,
};
use agtrl_train::config::{PpoConfig, Truncation};
use agtrl_train::data::{EnvBatch, to_vec};
use agtrl_train::model::{PolicyConfig, SplitMix};
use agtrl_train::training::{Learner, Ppo};
use burn::tensor::{Bool, Tensor, TensorData};

const LIMIT: usize = 4;
const SIGNALS: usize = 3;

struct Signals {
    spec: EnvSpec,
    view: ObsView,
    rng: SplitMix,
    signal: [usize; 2],
    t: usize,
    returns: Vec<f64>,
}

impl Signals {
    fn new() -> Self {
        Signals {
            spec: EnvSpec {
                name: "signals".into(),
                agent_names: vec!["a0".into(), "a1".into()],
                n_agents: 2,
                n_actions: SIGNALS,
                obs_dim: SIGNALS,
                state_dim: 2 * SIGNALS,
                base_feat_dim: SIGNALS,
                feature_names: (0..SIGNALS).map(|s| format!("signal{s}")).collect(),
                feat_dim: SIGNALS + 2,
                max_rows: 1,
                n_entities: 1,
                episode_limit: LIMIT,
            },
            view: ObsView::with_radius(1.0),
            rng: SplitMix::new(0),
            signal: [0; 2],
            t: 0,
            returns: vec![0.0; 2],
        }
    }

    fn draw(&mut self) {
        for s in &mut self.signal {
            *s = (self.rng.next_u64() % SIGNALS as u64) as usize;
        }
    }
}

impl MultiAgentEnv for Signals {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset(&mut self, seed: u64) {
        self.rng = SplitMix::new(seed);
        self.t = 0;
        self.returns = vec![0.0; 2];
        self.draw();
    }

    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        check_len("actions", actions.len(), 2)?;
        check_len("rewards", rewards.len(), 2)?;
        assert!(self.t < LIMIT, "stepped after the episode ended");
        let r = if actions[0] == self.signal[0] && actions[1] == self.signal[1] {
            1.0
        } else {
            0.0
        };
        rewards.fill(r);
        for g in &mut self.returns {
            *g += r as f64;
        }
        self.t += 1;
        self.draw();
        Ok(StepStatus {
            terminated: false,
            truncated: self.t == LIMIT,
            info: StepInfo::default(),
        })
    }

    fn t(&self) -> usize {
        self.t
    }

    fn is_done(&self) -> bool {
        self.t == LIMIT
    }

    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        check_len("avail", out.len(), 2 * SIGNALS)?;
        out.fill(true);
        Ok(())
    }

    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        check_len("flat obs", out.len(), 2 * SIGNALS)?;
        out.fill(0.0);
        for (a, &s) in self.signal.iter().enumerate() {
            out[a * SIGNALS + s] = 1.0;
        }
        Ok(())
    }

    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        self.flat_obs(out)
    }

    fn view(&self) -> ObsView {
        self.view
    }

    fn set_view(&mut self, view: ObsView) -> Result<(), EnvError> {
        self.view = view;
        Ok(())
    }

    fn entity_obs(&mut self, rows: &mut [f32], allow: &mut [u64]) -> Result<EntityStats, EnvError> {
        let f = SIGNALS + 2;
        check_len("rows", rows.len(), 2 * f)?;
        check_len("allow", allow.len(), 2)?;
        for (a, &s) in self.signal.iter().enumerate() {
            rows[a * f..(a + 1) * f].copy_from_slice(&own_row(s));
            allow[a] = 1;
        }
        Ok(EntityStats::default())
    }

    fn episode_metrics(&self) -> EpisodeMetrics {
        let mut m = EpisodeMetrics::default();
        m.steps = self.t;
        m.agent_returns = self.returns.clone();
        m
    }
}

/// The agent's single row: the one-hot signal, then AG_IN = 1 and IS_AG = 1 (its own row).
fn own_row(signal: usize) -> [f32; SIGNALS + 2] {
    let mut row = [0.0; SIGNALS + 2];
    row[signal] = 1.0;
    row[SIGNALS] = 1.0;
    row[SIGNALS + 1] = 1.0;
    row
}

#[test]
fn ppo_learns_the_signal_game_to_its_optimum() {
    let envs: Vec<Box<dyn MultiAgentEnv + Send>> =
        (0..8).map(|_| Box::new(Signals::new()) as _).collect();
    let envs = EnvBatch::new(envs, true).expect("batch");
    let d = envs.dims;
    let cfg = PpoConfig {
        n_envs: 8,
        rollout_len: 8,
        lr: 3e-3,
        lr_decay: false,
        truncation: Truncation::Bootstrap,
        ..PpoConfig::default()
    };
    let updates = 60u64;
    let total = updates * (cfg.n_envs * cfg.rollout_len) as u64;
    let policy_cfg = PolicyConfig::paper(d.feat, d.rows, d.actions);
    let mut ppo = Ppo::new(cfg, policy_cfg, envs, 7, total).expect("ppo");
    let mut first = f64::NAN;
    let mut last = f64::NAN;
    for u in 0..updates {
        let s = ppo.update().expect("update");
        if u == 0 {
            first = s.mean_return;
        }
        last = s.mean_return;
    }
    // A random team earns 4/9 ≈ 0.44 per episode; the optimum is 4.
    assert!(
        first < 1.5,
        "the first rollout is already good ({first}): the test is too easy"
    );
    assert!(
        last > 3.0,
        "sampled return after {updates} updates: {last} (first {first})"
    );
    // The greedy policy is the optimum: every signal maps to its own action.
    let policy = ppo.policy();
    let dev = agtrl_train::backend::device();
    for s in 0..SIGNALS {
        let obs = Tensor::<3>::from_data(
            TensorData::new(own_row(s).to_vec(), [1, 1, SIGNALS + 2]),
            &dev,
        );
        let allow = Tensor::<3, Bool>::from_data(TensorData::new(vec![true], [1, 1, 1]), &dev);
        let q = to_vec(policy.forward(obs, allow));
        let best = (0..SIGNALS)
            .max_by(|&a, &b| q[a].total_cmp(&q[b]))
            .expect("actions");
        assert_eq!(best, s, "signal {s}: action values {q:?}");
    }
}
