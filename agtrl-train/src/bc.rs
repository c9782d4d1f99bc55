//! Warm start: behaviour cloning of a teacher on the agent's own observation, before PPO
//! fine-tunes the policy. Predator-Prey's teacher is the scripted chase-nearest predators
//! (`chase`); SMAC's is SMAX's heuristic playing our side (`heuristic`,
//! [`agtrl_env::smac::HeuristicPolicy`]: attack the closest enemy in range, else walk
//! towards a visible one).
//!
//! 1. [`chase_demos`] runs the run's own tag environment (same view, same prey) under
//!    [`ScriptedKind::ChaseNearest`] and records every predator's entity rows and allow mask
//!    (exactly what [`crate::data::EnvBatch`] feeds the policy) with chase-nearest's action
//!    as the label. With probability `noise` the *executed* action is uniformly random
//!    (the label stays chase's), so the demonstrations also cover states off the
//!    heuristic's own path (DART-style noise injection).
//! 2. [`clone_policy`] fits the actor to the labels with cross-entropy over the softmax of
//!    its Q head (the same distribution PPO samples from), Adam, shuffled minibatches.
//! 3. [`warm_start`] does both for a fresh [`Ppo`] learner, keeps 10 % of the episodes as a
//!    held-out set and reports the losses and the agreement with the heuristic.
//!
//! Everything random (episode seeds, noise, shuffles) derives from the run seed, so the same
//! seed gives the same warm start.

use agtrl_env::mpe::{MpeEnv, TagConfig};
use agtrl_env::policy::{ScriptedKind, ScriptedPolicy};
use agtrl_env::smac::{HeuristicPolicy, SmacEnv, SmacPolicy};
use agtrl_env::{EnvError, MultiAgentEnv};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use crate::config::{Ablation, TrainConfig};
pub use crate::config::{BcConfig, TEACHERS};
use crate::data::{Dims, obs_tensors, to_vec};
use crate::inference::{EvalOverrides, env_options, view_for};
use crate::model::{Policy, PolicyConfig, SplitMix};
use crate::training::{Learner, Ppo, TrainError, reset_seed};

/// The warm start's report in the run folder.
pub const REPORT_FILE: &str = "warm_start.json";

/// Recorded observations with the teacher's actions.
#[derive(Clone, Debug, Default)]
pub struct Demos {
    /// `[N, R, D]` entity rows.
    pub rows: Vec<f32>,
    /// `[N, R, R]` allow masks.
    pub allow: Vec<bool>,
    /// `[N]` teacher actions.
    pub labels: Vec<usize>,
    /// Rows per sample.
    pub r: usize,
    /// Features per row.
    pub d: usize,
}

impl Demos {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.labels.len()
    }

    /// Whether there are no samples.
    pub fn is_empty(&self) -> bool {
        self.labels.is_empty()
    }

    fn dims(&self, actions: usize) -> Dims {
        Dims {
            rows: self.r,
            feat: self.d,
            actions,
            critic: 0,
            agents: 0,
        }
    }

    /// The samples at `idx`, as `(rows, allow, labels)`.
    fn gather(&self, idx: &[usize]) -> (Vec<f32>, Vec<bool>, Vec<usize>) {
        let (rd, rr) = (self.r * self.d, self.r * self.r);
        let mut rows = Vec::with_capacity(idx.len() * rd);
        let mut allow = Vec::with_capacity(idx.len() * rr);
        let mut labels = Vec::with_capacity(idx.len());
        for &i in idx {
            rows.extend_from_slice(&self.rows[i * rd..(i + 1) * rd]);
            allow.extend_from_slice(&self.allow[i * rr..(i + 1) * rr]);
            labels.push(self.labels[i]);
        }
        (rows, allow, labels)
    }
}

/// The run's tag environment as an [`MpeEnv`] (the scripted teacher needs the world).
pub fn tag_env(cfg: &TrainConfig) -> Result<MpeEnv, EnvError> {
    let family = agtrl_env::registry::training_defaults(&cfg.env).map(|d| d.family);
    if family.ok() != Some(agtrl_env::registry::EnvFamily::Tag) {
        return Err(EnvError::InvalidParam {
            name: "warm_start",
            reason: format!(
                "the chase-nearest warm start needs --env tag, not {}",
                cfg.env
            ),
        });
    }
    let d = TagConfig::default();
    let mut env = MpeEnv::tag(TagConfig {
        n_predators: cfg.agents.unwrap_or(d.n_predators),
        ..d
    })?;
    env.set_view(view_for(cfg, &EvalOverrides::default()))?;
    Ok(env)
}

/// `episodes` chase-nearest episodes of the run's tag environment, reset with seeds derived
/// from `seed`; see the module docs for `noise`.
pub fn chase_demos(
    cfg: &TrainConfig,
    episodes: usize,
    noise: f64,
    seed: u64,
) -> Result<Demos, EnvError> {
    let mut env = tag_env(cfg)?;
    let spec = env.spec().clone();
    let graph = !cfg.has(Ablation::NoGraph);
    let (r, d) = if graph {
        (spec.max_rows, spec.feat_dim)
    } else {
        (1, spec.obs_dim)
    };
    let n = spec.n_agents;
    let mut teacher = ScriptedPolicy::new(ScriptedKind::ChaseNearest, seed);
    let mut rng = SplitMix::new(seed ^ 0xBC_0000_0001);
    let mut rows = vec![0.0f32; n * r * d];
    let mut bits = vec![0u64; n * r];
    let (mut labels, mut acts, mut rew) = (vec![0usize; n], vec![0usize; n], vec![0.0f32; n]);
    let mut out = Demos {
        r,
        d,
        ..Demos::default()
    };
    for ep in 0..episodes {
        env.reset(reset_seed(seed ^ 0xBC, 0, ep as u64));
        while !env.is_done() {
            if graph {
                env.entity_obs(&mut rows, &mut bits)?;
                for mask in &bits {
                    out.allow.extend((0..r).map(|k| (mask >> k) & 1 == 1));
                }
            } else {
                env.flat_obs(&mut rows)?;
                out.allow.extend(std::iter::repeat_n(true, n));
            }
            out.rows.extend_from_slice(&rows);
            teacher.act(&env, &mut labels)?;
            out.labels.extend_from_slice(&labels);
            for (a, &l) in acts.iter_mut().zip(&labels) {
                *a = if rng.next_f64() < noise {
                    (rng.next_u64() % spec.n_actions as u64) as usize
                } else {
                    l
                };
            }
            env.step_into(&acts, &mut rew)?;
        }
    }
    Ok(out)
}

/// The run's SMAC environment as a [`SmacEnv`] (the teacher reads the SMAX world): its
/// map, enemy-id columns and view.
pub fn smac_env(cfg: &TrainConfig) -> Result<SmacEnv, EnvError> {
    let scenario = cfg
        .env
        .strip_prefix("smac:")
        .ok_or(EnvError::InvalidParam {
            name: "warm_start",
            reason: format!(
                "the SMAC teachers need --env smac:<scenario>, not {}",
                cfg.env
            ),
        })?;
    let ov = EvalOverrides::default();
    let mut env = agtrl_env::make_smac_env(scenario, &env_options(cfg, &ov))?;
    env.set_view(view_for(cfg, &ov))?;
    Ok(env)
}

/// `episodes` episodes of the run's SMAC map (the real map: no handicap) led by `teacher`,
/// reset with seeds derived from `seed`: every *living* agent's entity rows and allow mask
/// with the teacher's action as the label. With probability `noise` an agent executes a
/// uniformly random available action instead (the label stays the teacher's).
pub fn smac_demos(
    cfg: &TrainConfig,
    episodes: usize,
    noise: f64,
    seed: u64,
    teacher: &mut dyn SmacPolicy,
) -> Result<Demos, EnvError> {
    if cfg.has(Ablation::NoGraph) {
        return Err(EnvError::InvalidParam {
            name: "warm_start",
            reason: "the SMAC teachers record entity rows; w/o Graph is not supported".into(),
        });
    }
    let mut env = smac_env(cfg)?;
    let spec = env.spec().clone();
    let (r, d, n) = (spec.max_rows, spec.feat_dim, spec.n_agents);
    let mut rng = SplitMix::new(seed ^ 0xBC_0000_0003);
    let mut rows = vec![0.0f32; n * r * d];
    let mut bits = vec![0u64; n * r];
    let (mut labels, mut acts, mut rew) = (vec![0usize; n], vec![0usize; n], vec![0.0f32; n]);
    let mut avail = vec![false; n * spec.n_actions];
    let mut out = Demos {
        r,
        d,
        ..Demos::default()
    };
    for ep in 0..episodes {
        env.reset(reset_seed(seed ^ 0xBC, 0, ep as u64));
        while !env.is_done() {
            env.entity_obs(&mut rows, &mut bits)?;
            teacher.act(&env, &mut labels);
            env.avail_actions(&mut avail)?;
            for i in 0..n {
                acts[i] = labels[i];
                if !env.world().state().alive[i] {
                    continue;
                }
                out.rows
                    .extend_from_slice(&rows[i * r * d..(i + 1) * r * d]);
                for mask in &bits[i * r..(i + 1) * r] {
                    out.allow.extend((0..r).map(|q| (mask >> q) & 1 == 1));
                }
                out.labels.push(labels[i]);
                if rng.next_f64() < noise {
                    let row = &avail[i * spec.n_actions..(i + 1) * spec.n_actions];
                    let ok: Vec<usize> = (0..spec.n_actions).filter(|&a| row[a]).collect();
                    if !ok.is_empty() {
                        acts[i] = ok[(rng.next_u64() % ok.len() as u64) as usize];
                    }
                }
            }
            env.step_into(&acts, &mut rew)?;
        }
    }
    Ok(out)
}

/// The demonstrations `bc` asks for, for the run's environment.
fn demos(
    cfg: &TrainConfig,
    bc: &BcConfig,
    episodes: usize,
    noise: f64,
    seed: u64,
) -> Result<Demos, EnvError> {
    match bc.teacher.as_str() {
        "chase" => chase_demos(cfg, episodes, noise, seed),
        _ => smac_demos(
            cfg,
            episodes,
            noise,
            seed,
            &mut HeuristicPolicy::new(seed ^ 0x9E37_79B9),
        ),
    }
}

/// What a behaviour-cloning pass did.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct BcReport {
    /// The settings.
    pub config: Option<BcConfig>,
    /// Training samples (agent-steps).
    pub train_samples: usize,
    /// Held-out samples.
    pub heldout_samples: usize,
    /// Mean training cross-entropy before any step, then after each epoch.
    pub train_loss: Vec<f64>,
    /// Share of held-out samples whose greedy action equals the teacher's, before and after.
    pub heldout_agreement_before: f64,
    /// See `heldout_agreement_before`.
    pub heldout_agreement_after: f64,
    /// Same on the training samples, after.
    pub train_agreement_after: f64,
    /// Wall seconds (demonstrations + cloning).
    pub wall_s: f64,
}

/// Mean cross-entropy of `policy` on `demos` and the share of greedy actions that equal
/// the labels (evaluated in chunks, no autodiff).
pub fn score(policy: &Policy, demos: &Demos, n_actions: usize, device: &Device) -> (f64, f64) {
    let dims = demos.dims(n_actions);
    let (mut ce, mut agree) = (0.0f64, 0usize);
    let idx: Vec<usize> = (0..demos.len()).collect();
    for chunk in idx.chunks(1024) {
        let (rows, allow, labels) = demos.gather(chunk);
        let (o, a) = obs_tensors(rows, allow, chunk.len(), &dims, device);
        let q = to_vec(policy.forward(o, a));
        for (i, &l) in labels.iter().enumerate() {
            let qs = &q[i * n_actions..(i + 1) * n_actions];
            let m = qs.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let lse = qs.iter().map(|&x| ((x - m) as f64).exp()).sum::<f64>().ln() + m as f64;
            ce += lse - qs[l] as f64;
            let best = (0..n_actions).fold(0, |b, k| if qs[k] > qs[b] { k } else { b });
            agree += usize::from(best == l);
        }
    }
    let n = demos.len().max(1) as f64;
    (ce / n, agree as f64 / n)
}

/// Fits `policy` (on an autodiff device) to `demos` by cross-entropy; returns it with the
/// mean training loss before training and after each epoch.
pub fn clone_policy(
    mut policy: Policy,
    pcfg: &PolicyConfig,
    demos: &Demos,
    cfg: &BcConfig,
    seed: u64,
    device: &Device,
) -> Result<(Policy, Vec<f64>), TrainError> {
    let a = pcfg.n_actions;
    let dims = demos.dims(a);
    let valid_dev = crate::backend::device();
    let mut losses = vec![score(&policy.valid(), demos, a, &valid_dev).0];
    let mut optim = AdamConfig::new().with_epsilon(1e-5).init();
    let mut rng = SplitMix::new(seed ^ 0xBC_0000_0002);
    let mut order: Vec<usize> = (0..demos.len()).collect();
    for epoch in 0..cfg.epochs {
        for i in (1..order.len()).rev() {
            let j = (rng.next_u64() % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
        let (mut sum, mut n) = (0.0f64, 0usize);
        for chunk in order.chunks(cfg.minibatch) {
            let m = chunk.len();
            let (rows, allow, labels) = demos.gather(chunk);
            let mut onehot = vec![0.0f32; m * a];
            for (i, &l) in labels.iter().enumerate() {
                onehot[i * a + l] = 1.0;
            }
            let (o, al) = obs_tensors(rows, allow, m, &dims, device);
            let target = Tensor::<2>::from_data(TensorData::new(onehot, [m, a]), device);
            let logp = log_softmax(policy.forward(o, al), 1);
            let loss = (logp * target).sum_dim(1).mean().neg();
            let grads = GradientsParams::from_grads(loss.backward(), &policy);
            policy = optim.step(cfg.lr, policy, grads);
            let l: f32 = loss.into_scalar();
            if !l.is_finite() {
                return Err(TrainError::NonFinite {
                    what: "behaviour-cloning",
                    value: l,
                    update: epoch as u64,
                });
            }
            sum += l as f64 * m as f64;
            n += m;
        }
        losses.push(sum / n.max(1) as f64);
    }
    Ok((policy, losses))
}

/// Behaviour-clones `bc`'s teacher into `ppo`'s actor (the critic stays as initialised).
pub fn warm_start(ppo: &mut Ppo, cfg: &TrainConfig, bc: &BcConfig) -> Result<BcReport, TrainError> {
    bc.validate().map_err(TrainError::Config)?;
    bc.check_env(&cfg.env).map_err(TrainError::Config)?;
    let t0 = std::time::Instant::now();
    let held = (bc.episodes / 10).max(1);
    let train = demos(cfg, bc, bc.episodes - held, bc.noise, cfg.seed)?;
    // Held-out episodes: other seeds, no noise (the teacher's own state distribution).
    let heldout = demos(cfg, bc, held, 0.0, cfg.seed ^ 0xBC_4E1D)?;
    let pcfg = ppo.policy_config().clone();
    let device = ppo.device().clone();
    let policy = Policy::from_tensors(&pcfg, &ppo.policy_tensors(), &device)?;
    let valid_dev = crate::backend::device();
    let before = score(&policy.valid(), &heldout, pcfg.n_actions, &valid_dev).1;
    let (policy, losses) = clone_policy(policy, &pcfg, &train, bc, cfg.seed, &device)?;
    let valid = policy.valid();
    let after = score(&valid, &heldout, pcfg.n_actions, &valid_dev).1;
    let train_after = score(&valid, &train, pcfg.n_actions, &valid_dev).1;
    ppo.set_policy(policy);
    Ok(BcReport {
        config: Some(bc.clone()),
        train_samples: train.len(),
        heldout_samples: heldout.len(),
        train_loss: losses,
        heldout_agreement_before: before,
        heldout_agreement_after: after,
        train_agreement_after: train_after,
        wall_s: t0.elapsed().as_secs_f64(),
    })
}
