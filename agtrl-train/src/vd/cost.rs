//! Model size and compute of every learner, counted from the layer shapes (`agtrl train
//! --dry-run`): parameters, and FLOPs per forward = 2 × the multiply-adds of the matrix
//! products (linear layers, attention scores and context); element-wise work
//! (activations, norms, softmax, gates) is not counted.

use serde::Serialize;

use super::mixer::{MixerConfig, MixerKind, mixer_names};
use super::rnn::RnnConfig;
use super::{AgentKind, VdConfig};
use crate::config::{Algo, TrainConfig};
use crate::model::{Attention, PolicyConfig, critic_names, param_names};

/// One learner's cost on one environment.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Cost {
    /// The learner.
    pub algo: Algo,
    /// Parameters of the decentralised agent network (what runs on a robot).
    pub agent_params: usize,
    /// FLOPs of one agent's forward (one observation → its Q values / logits).
    pub agent_flops: usize,
    /// Parameters of the centralised training-only part (mixer or PPO critic).
    pub central_params: usize,
    /// FLOPs of one centralised forward (one `Q_tot`, or one critic value per agent).
    pub central_flops: usize,
}

fn count(names: &[(String, Vec<usize>)]) -> usize {
    names.iter().map(|(_, s)| s.iter().product::<usize>()).sum()
}

/// Multiply-adds of one AGTRL forward (`rows` entity rows; the last layer computes row 0
/// only, as [`crate::model::Policy::forward`] does).
pub fn policy_macs(cfg: &PolicyConfig, rows: usize) -> usize {
    let (d, h, f, a) = (cfg.feat_dim, cfg.hidden, cfg.ffn, cfg.n_actions);
    let r = if cfg.graph { rows } else { 1 };
    let mut macs = r * d * h;
    for l in 0..cfg.layers {
        let out_rows = if cfg.graph && l + 1 == cfg.layers {
            1
        } else {
            r
        };
        if cfg.graph {
            macs += match cfg.attention {
                // neighbour mean + message projection
                Attention::Mean => out_rows * r * h + out_rows * h * h,
                // K, V for every row, Q for the output rows; scores; context; out_proj
                _ => r * h * 2 * h + out_rows * h * h + 2 * out_rows * r * h + out_rows * h * h,
            };
            macs += out_rows * 2 * h * f;
        } else {
            macs += h * h;
        }
    }
    macs + h * a
}

/// Multiply-adds of one mixer forward (one `Q_tot`); `entities` = the state entity tokens
/// TransfQMix's mixer reads (`N·R`).
pub fn mixer_macs(cfg: &MixerConfig, entities: usize) -> usize {
    let (n, s, h, e, he, f) = (
        cfg.agents,
        cfg.state_dim,
        cfg.agent_hidden,
        cfg.embed,
        cfg.hypernet_embed,
        cfg.ffn,
    );
    match cfg.kind {
        MixerKind::Vdn => 0,
        MixerKind::Qplex => super::qplex::macs(n, cfg.actions, s, he),
        MixerKind::Transfqmix => {
            super::transf::mixer_macs(cfg.entity_feat, e, cfg.layers, f, entities, n)
        }
        MixerKind::Qmix => s * he + he * n * e + s * e + s * he + he * e + s * e + e + n * e + e,
        MixerKind::Transformer => {
            let t = n + 1;
            n * h * e
                + s * e
                + t * e * 3 * e
                + 2 * t * t * e
                + t * e * e
                + 2 * t * e * f
                + n * e * e
                + 3 * e * e
                + e
                + n * e
                + e
        }
    }
}

/// The cost of `algo` on the environment and sizes of `cfg`, with the environment's
/// dimensions: entity rows `rows` of `feat` features (the AGTRL view), flat observation size
/// `flat`, `actions`, `agents`, global state size `state`.
pub fn cost(
    algo: Algo,
    cfg: &TrainConfig,
    (rows, feat, flat): (usize, usize, usize),
    (actions, agents, state): (usize, usize, usize),
) -> Result<Cost, String> {
    let pcfg = cfg.policy(feat, rows, actions);
    if algo == Algo::Ppo {
        let p = &cfg.ppo;
        let critic = critic_names(state + agents + 1, p.critic_hidden, p.critic_layers);
        let c_in = state + agents + 1;
        let mut c_macs = 0;
        let mut d_in = c_in;
        for _ in 0..p.critic_layers {
            c_macs += d_in * p.critic_hidden;
            d_in = p.critic_hidden;
        }
        c_macs += d_in;
        return Ok(Cost {
            algo,
            agent_params: count(&param_names(&pcfg)),
            agent_flops: 2 * policy_macs(&pcfg, rows),
            central_params: count(&critic),
            central_flops: 2 * c_macs,
        });
    }
    let vd = VdConfig::for_algo(algo)?;
    let mcfg = MixerConfig {
        kind: vd.mixer,
        agents,
        state_dim: state,
        agent_hidden: match vd.agent {
            AgentKind::Agtrl => pcfg.hidden,
            AgentKind::Rnn => vd.rnn_hidden,
            AgentKind::Entity => vd.entity_hidden,
        },
        embed: vd.mixer_embed,
        hypernet_embed: vd.hypernet_embed,
        heads: vd.mixer_heads,
        ffn: vd.mixer_ffn,
        actions,
        entity_feat: feat,
        layers: vd.mixer_layers,
    };
    let (agent_params, agent_macs) = match vd.agent {
        AgentKind::Agtrl => (count(&param_names(&pcfg)), policy_macs(&pcfg, rows)),
        AgentKind::Rnn => {
            let r = RnnConfig {
                obs_dim: flat,
                agents,
                hidden: vd.rnn_hidden,
                n_actions: actions,
            };
            (r.params(), r.macs())
        }
        AgentKind::Entity => {
            let e = super::transf::EntityConfig {
                feat,
                hidden: vd.entity_hidden,
                heads: vd.entity_heads,
                layers: vd.entity_layers,
                ffn: vd.entity_ffn,
                n_actions: actions,
                q_from: vd.entity_q,
            };
            (e.params(), e.macs(rows))
        }
    };
    Ok(Cost {
        algo,
        agent_params,
        agent_flops: 2 * agent_macs,
        central_params: count(&mixer_names(&mcfg)),
        central_flops: 2 * mixer_macs(&mcfg, agents * rows),
    })
}
