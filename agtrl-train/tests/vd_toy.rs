//! The value-decomposition learner on toy games whose optimal `Q_tot` is known by hand, and
//! its TD(λ) targets checked by hand.
//!
//! These pin that the learner takes "terminated" from the environment's own status, not from
//! `t < limit`: an episode the task ends on its last step must not be bootstrapped as if
//! truncated (a terminal toy would then learn `Q_tot` = 4 instead of 2).

use agtrl_env::{
    EntityStats, EnvError, EnvSpec, EpisodeMetrics, MultiAgentEnv, ObsView, StepInfo, StepStatus,
};
use agtrl_train::config::Truncation;
use agtrl_train::data::EnvBatch;
use agtrl_train::model::PolicyConfig;
use agtrl_train::training::Learner;
use agtrl_train::vd::{Episode, MixerKind, Vd, VdConfig, lambda_returns};
use burn::tensor::{Bool, Tensor, TensorData};

/// Two agents, three actions, one state. Every step pays both agents
/// `U0[a0] + U1[a1]` (best: a0 = 1, a1 = 2, paying 2). The episode ends after `limit`
/// steps: `terminal` = the task ends there (no bootstrap), else a time-limit truncation.
struct Toy {
    spec: EnvSpec,
    view: ObsView,
    t: usize,
    /// Steps of the current episode.
    len: usize,
    terminal: bool,
    /// Episode length 1 + seed % limit instead of limit.
    vary: bool,
    ret: [f64; 2],
}

const U0: [f32; 3] = [0.0, 1.0, 0.5];
const U1: [f32; 3] = [0.2, 0.0, 1.0];

impl Toy {
    fn new(limit: usize, terminal: bool, vary: bool) -> Self {
        Toy {
            spec: EnvSpec {
                name: "toy".into(),
                agent_names: vec!["a0".into(), "a1".into()],
                n_agents: 2,
                n_actions: 3,
                obs_dim: 2,
                state_dim: 1,
                base_feat_dim: 2,
                feature_names: vec!["is_a0".into(), "is_a1".into()],
                feat_dim: 4,
                max_rows: 1,
                n_entities: 1,
                episode_limit: limit,
            },
            view: ObsView::with_radius(1.0),
            t: 0,
            len: limit,
            terminal,
            vary,
            ret: [0.0; 2],
        }
    }
}

impl MultiAgentEnv for Toy {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn reset(&mut self, seed: u64) {
        let limit = self.spec.episode_limit;
        self.len = if self.vary {
            1 + (seed % limit as u64) as usize
        } else {
            limit
        };
        self.t = 0;
        self.ret = [0.0; 2];
    }
    fn step_into(
        &mut self,
        actions: &[usize],
        rewards: &mut [f32],
    ) -> Result<StepStatus, EnvError> {
        if self.t >= self.len {
            return Err(EnvError::EpisodeOver {
                t: self.t,
                limit: self.spec.episode_limit,
            });
        }
        let r = U0[actions[0]] + U1[actions[1]];
        rewards.fill(r);
        self.ret[0] += r as f64;
        self.ret[1] += r as f64;
        self.t += 1;
        let end = self.t == self.len;
        let at_limit = self.t == self.spec.episode_limit;
        Ok(StepStatus {
            terminated: end && (self.terminal || !at_limit),
            truncated: end && !self.terminal && at_limit,
            info: StepInfo::default(),
        })
    }
    fn t(&self) -> usize {
        self.t
    }
    fn is_done(&self) -> bool {
        self.t >= self.len
    }
    fn avail_actions(&self, out: &mut [bool]) -> Result<(), EnvError> {
        out.fill(true);
        Ok(())
    }
    fn flat_obs(&self, out: &mut [f32]) -> Result<(), EnvError> {
        out.copy_from_slice(&[1.0, 0.0, 0.0, 1.0]);
        Ok(())
    }
    fn state(&self, out: &mut [f32]) -> Result<(), EnvError> {
        out[0] = 1.0;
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
        rows.copy_from_slice(&[1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0]);
        allow.fill(1);
        Ok(EntityStats::default())
    }
    fn episode_metrics(&self) -> EpisodeMetrics {
        let mut m = EpisodeMetrics::default();
        m.steps = self.t;
        m.agent_returns = self.ret.to_vec();
        m
    }
}

fn toy_learner(vd: VdConfig, limit: usize, terminal: bool, vary: bool, seed: u64) -> Vd {
    let envs: Vec<Box<dyn MultiAgentEnv + Send>> = (0..vd.n_envs)
        .map(|_| Box::new(Toy::new(limit, terminal, vary)) as Box<dyn MultiAgentEnv + Send>)
        .collect();
    let batch = EnvBatch::new(envs, true).expect("env batch");
    let pcfg = PolicyConfig::paper(4, 1, 3);
    Vd::new(vd, pcfg, batch, seed).expect("learner")
}

fn toy_cfg(mixer: MixerKind) -> VdConfig {
    VdConfig {
        mixer,
        gamma: 0.5,
        buffer_episodes: 200,
        batch_episodes: 16,
        target_every_episodes: 16,
        eps_anneal_steps: 1000,
        n_envs: 4,
        episodes_per_update: 4,
        train_steps_per_update: 1,
        ..VdConfig::default()
    }
}

/// One step of the toy with the joint action (a0, a1), as the learner records it.
fn toy_episode(l: &Vd, a0: u32, a1: u32) -> Episode {
    let mut ep = Episode::new(l.episode_shape());
    let rows = [1.0, 0.0, 1.0, 1.0, 0.0, 1.0, 1.0, 1.0];
    ep.record_obs(&rows, &[true, true], &[true; 6], &[1.0])
        .unwrap();
    ep.record_step(
        &[a0 as usize, a1 as usize],
        U0[a0 as usize] + U1[a1 as usize],
        false,
    )
    .unwrap();
    ep
}

/// Trains the one-step toy and returns (Q_tot of the best joint action, of (0, 1), the
/// greedy joint action of the agent network).
fn train_one_step(mixer: MixerKind, terminal: bool) -> (f32, f32, Vec<usize>) {
    train_one_step_with(toy_cfg(mixer), terminal)
}

fn train_one_step_with(cfg: VdConfig, terminal: bool) -> (f32, f32, Vec<usize>) {
    let mut l = toy_learner(cfg, 1, terminal, false, 7);
    for _ in 0..300 {
        let s = l.update().expect("update");
        assert!(s.policy_loss.is_finite() || s.policy_loss.is_nan());
    }
    let best = l.q_tot(&toy_episode(&l, 1, 2)).unwrap()[0];
    let worse = l.q_tot(&toy_episode(&l, 0, 1)).unwrap()[0];
    let ep = toy_episode(&l, 0, 0);
    let dev = agtrl_train::backend::device();
    let obs = Tensor::<3>::from_data(TensorData::new(ep.rows[..8].to_vec(), [2, 1, 4]), &dev);
    let allow = Tensor::<3, Bool>::from_data(TensorData::new(vec![true, true], [2, 1, 1]), &dev);
    let q = agtrl_train::data::to_vec(l.policy().expect("AGTRL agent").forward(obs, allow));
    let greedy = (0..2)
        .map(|i| agtrl_train::vd::learner::greedy(&q[i * 3..(i + 1) * 3], &[true; 3]))
        .collect();
    (best, worse, greedy)
}

#[test]
fn one_step_toy_learns_the_known_optimum_terminal_and_truncated() {
    // Reward U0[a0] + U1[a1]; best joint action (1, 2) pays 2, (0, 1) pays 0.
    // Terminal after one step: Q* = r. Truncated after one step (the same state again,
    // γ = 0.5): Q*(a) = r(a) + γ·2/(1 − γ) = r(a) + 2.
    for mixer in [MixerKind::Qmix, MixerKind::Transformer] {
        let (best, worse, greedy) = train_one_step(mixer, true);
        assert_eq!(greedy, vec![1, 2], "{mixer:?} terminal");
        assert!(
            (best - 2.0).abs() < 0.25,
            "{mixer:?} terminal: Q_tot(1,2) = {best}, want 2"
        );
        assert!(
            worse < best - 1.0,
            "{mixer:?} terminal: Q_tot(0,1) = {worse}"
        );
        let (best, worse, greedy) = train_one_step(mixer, false);
        assert_eq!(greedy, vec![1, 2], "{mixer:?} truncated");
        assert!(
            (best - 4.0).abs() < 0.4,
            "{mixer:?} truncated: Q_tot(1,2) = {best}, want 4"
        );
        assert!(
            worse < best - 1.0,
            "{mixer:?} truncated: Q_tot(0,1) = {worse}"
        );
    }
}

#[test]
fn truncation_terminal_cuts_the_targets_at_the_time_limit() {
    // The same truncated one-step toy, with `truncation = terminal` (JaxMARL's convention):
    // the time limit is treated as the task's end, so Q*(a) = r(a), as in the terminal toy
    // (2 for the best joint action, where bootstrapping gives 4).
    let cfg = VdConfig {
        truncation: Truncation::Terminal,
        ..toy_cfg(MixerKind::Qmix)
    };
    let (best, worse, greedy) = train_one_step_with(cfg, false);
    assert_eq!(greedy, vec![1, 2]);
    assert!(
        (best - 2.0).abs() < 0.25,
        "truncated, cut at the limit: Q_tot(1,2) = {best}, want 2"
    );
    assert!(worse < best - 1.0, "Q_tot(0,1) = {worse}");
}

#[test]
fn lr_decay_is_linear_in_env_steps_down_to_a_5_percent_floor() {
    let cfg = VdConfig {
        lr: 1e-3,
        lr_decay: true,
        ..toy_cfg(MixerKind::Vdn)
    };
    let mut l = toy_learner(cfg, 1, true, false, 3);
    l.set_total_steps(40);
    // 4 copies of a one-step episode: 4 env steps per update.
    let s = l.update().expect("update");
    assert_eq!(s.env_steps, 4);
    assert!(
        (s.lr - 1e-3 * (1.0 - 4.0 / 40.0)).abs() < 1e-12,
        "lr {}",
        s.lr
    );
    for _ in 0..11 {
        l.update().expect("update");
    }
    assert_eq!(l.env_steps(), 48);
    assert!((l.lr() - 5e-5).abs() < 1e-12, "floor: lr {}", l.lr());
    // Without a step target the rate stays constant.
    let mut c = toy_learner(
        VdConfig {
            lr_decay: true,
            ..toy_cfg(MixerKind::Vdn)
        },
        1,
        true,
        false,
        3,
    );
    c.update().expect("update");
    assert_eq!(c.lr(), 1e-3);
}

#[test]
fn lambda_returns_match_the_hand_computation() {
    let r = [1.0, 2.0, 3.0, 0.0];
    let v = [10.0, 20.0, 30.0, 99.0];
    let filled = [true, true, true, false];
    let open = [false; 4];
    let got = lambda_returns(&r, &open, &filled, &v, 0.5, 0.5);
    // G2 = 3 + .5·30 = 18; G1 = 2 + .5(.5·20 + .5·18) = 11.5; G0 = 1 + .5(.5·10 + .5·11.5)
    assert_eq!(got, vec![6.375, 11.5, 18.0, 0.0]);
    // λ = 0 is one-step TD: r + γ V(next).
    assert_eq!(
        lambda_returns(&r, &open, &filled, &v, 0.5, 0.0),
        vec![6.0, 12.0, 18.0, 0.0]
    );
    // λ = 1: discounted rewards to the end, bootstrapped once at the end.
    assert_eq!(
        lambda_returns(&r, &open, &filled, &v, 0.5, 1.0),
        vec![6.5, 11.0, 18.0, 0.0]
    );
    // Terminated at t = 2: no bootstrap there.
    let term = [false, false, true, false];
    assert_eq!(
        lambda_returns(&r, &term, &filled, &v, 0.5, 0.5),
        vec![5.4375, 7.75, 3.0, 0.0]
    );
}

#[test]
fn checkpoint_resume_continues_exactly_with_episodes_in_progress() {
    // Episode lengths vary with the reset seed, so at an update boundary the copies are in
    // the middle of episodes, and the buffer (capacity 6) has wrapped.
    let cfg = VdConfig {
        buffer_episodes: 6,
        batch_episodes: 3,
        target_every_episodes: 5,
        n_envs: 3,
        episodes_per_update: 2,
        ..toy_cfg(MixerKind::Transformer)
    };
    let mut a = toy_learner(cfg.clone(), 5, false, true, 3);
    for _ in 0..6 {
        a.update().unwrap();
    }
    let ck = a.checkpoint().unwrap();
    assert!(
        ck.state.contains("\"current\""),
        "the checkpoint records episodes in progress"
    );
    let envs: Vec<Box<dyn MultiAgentEnv + Send>> = (0..cfg.n_envs)
        .map(|_| Box::new(Toy::new(5, false, true)) as Box<dyn MultiAgentEnv + Send>)
        .collect();
    let batch = EnvBatch::new(envs, true).unwrap();
    let mut b = Vd::resume(cfg, PolicyConfig::paper(4, 1, 3), batch, 3, &ck).unwrap();
    assert_eq!(b.buffer_len(), a.buffer_len());
    for _ in 0..5 {
        let (mut x, mut y) = (a.update().unwrap(), b.update().unwrap());
        for s in [&mut x, &mut y] {
            (s.t_env, s.t_rollout_fwd, s.t_train_fwd, s.t_backward) = (0.0, 0.0, 0.0, 0.0);
        }
        assert_eq!(format!("{x:?}"), format!("{y:?}"));
    }
    assert_eq!(a.policy_tensors(), b.policy_tensors());
    assert_eq!(a.checkpoint().unwrap().state, b.checkpoint().unwrap().state);
}
