//! The AGTRL entity view of MPE agents, built with agtrl-core's [`CommGraph`] and
//! [`ObsBuilder`] — the same code the deployed policy uses.
//!
//! **Graph.** Nodes are the controlled team (Spread: every agent; tag: the predators).
//! Positions are cast to f32; the heading of an agent is the direction of its velocity,
//! `atan2(vy, vx)`, and 0 (+x) while it stands (`|v|² < 1e-12`, e.g. right after reset).
//! Edges follow [`crate::ObsView`] (radius, FOV, then independent dropout with probability
//! `dropout`, then exactly `drop_edges` more). The randomness is a stream derived from the
//! episode seed and the step `t`, so the graph of step t does not depend on how often the
//! view was asked for. With `static_graph` the graph built at reset (t = 0) is kept for
//! the whole episode (dropout still applies per step on top, as in the core).
//!
//! **Rows** (core layout: row 0 self, then graph neighbours nearest first, then other
//! entities nearest first, cut to `max_rows` nearest first; the last two columns are
//! AG_IN, IS_AG, zero when switched off). Every non-agent entity is always sensed (as in
//! the flat mpe2 observation); teammates appear only through graph edges.
//!
//! Spread rows, 5 features + 2 flags:
//!
//! | row      | x, y                 | vx, vy   | is_landmark |
//! |----------|----------------------|----------|-------------|
//! | self     | own absolute position | own vel  | 0 |
//! | teammate | position − own       | its vel  | 0 |
//! | landmark | position − own       | 0, 0     | 1 |
//!
//! Tag (predator observers) rows, 6 features + 2 flags:
//!
//! | row      | x, y                 | vx, vy   | is_prey | is_obstacle |
//! |----------|----------------------|----------|---------|-------------|
//! | self     | own absolute position | own vel  | 0 | 0 |
//! | predator | position − own       | its vel  | 0 | 0 |
//! | prey     | position − own       | its vel  | 1 | 0 |
//! | obstacle | position − own       | 0, 0     | 0 | 1 |
//!
//! The self row carries the absolute position (its relative position would always be 0;
//! the flat mpe2 observation carries it too, and tag's prey pay for leaving |x| < 0.9).

use agtrl_core::graph::{CommGraph, GraphConfig, heading_from_velocity};
use agtrl_core::obs::{FLAG_COLUMNS, ObsBuilder, RoleFlags};

use crate::env::check_len;
use crate::view_graph::{build_graph, dropout_rng, view_error};
use crate::{EntityStats, EnvError};

use super::{MpeEnv, Scenario};

/// Base feature columns of a Spread row.
pub const SPREAD_FEATS: usize = 5;
/// Base feature columns of a tag row.
pub const TAG_FEATS: usize = 6;
/// Largest team the entity view supports.
pub const MAX_TEAM: usize = 128;
/// Most graph neighbours kept per agent (rows are at most 64 anyway).
const MAX_NEIGHBOURS: usize = 63;

type Graph = CommGraph<MAX_TEAM, MAX_NEIGHBOURS>;

/// Per-env graph state (the graph of the current step, cached).
#[derive(Debug, Clone)]
pub struct EntityState {
    graph: Box<Graph>,
    pos: Vec<[f32; 2]>,
    headings: Vec<f32>,
    /// Step whose graph `graph` holds, if any.
    built_for: Option<usize>,
}

/// The salt of the MPE environments' dropout streams ([`dropout_rng`]).
const DROPOUT_SALT: u64 = 0x4752_4150_485f_4452;

impl EntityState {
    pub(crate) fn new(_n: usize) -> Result<Self, EnvError> {
        Ok(Self {
            graph: Box::new(Graph::new(GraphConfig::new(1.0)).map_err(view_error)?),
            pos: Vec::new(),
            headings: Vec::new(),
            built_for: None,
        })
    }

    pub(crate) fn on_reset(&mut self) {
        self.graph.unfreeze();
        self.built_for = None;
    }

    pub(crate) fn on_view_change(&mut self) {
        self.built_for = None;
    }
}

/// Build (if not cached) the communication graph of the current step.
pub(crate) fn ensure_graph(env: &mut MpeEnv) -> Result<(), EnvError> {
    let t = env.t;
    if env.entity.built_for == Some(t) {
        return Ok(());
    }
    let view = env.view;
    let st = &mut env.entity;
    let team = &env.world.entities[..env.n_ctrl];
    st.pos.clear();
    st.headings.clear();
    for b in team {
        st.pos.push([b.pos[0] as f32, b.pos[1] as f32]);
        st.headings.push(heading_from_velocity(
            [b.vel[0] as f32, b.vel[1] as f32],
            0.0,
        ));
    }
    let rng = dropout_rng(DROPOUT_SALT, env.seed, t as u64);
    build_graph(&mut st.graph, &view, &st.pos, &st.headings, rng)?;
    st.built_for = Some(t);
    Ok(())
}

pub(crate) fn build(
    env: &mut MpeEnv,
    rows: &mut [f32],
    allow: &mut [u64],
) -> Result<EntityStats, EnvError> {
    let n = env.n_ctrl;
    let r = env.spec.max_rows;
    let f = env.spec.feat_dim;
    check_len("entity rows", rows.len(), n * r * f)?;
    check_len("entity allow", allow.len(), n * r)?;
    ensure_graph(env)?;
    let flags = RoleFlags {
        ag_in: env.view.ag_in,
        is_ag: env.view.is_ag,
    };
    let base = f - FLAG_COLUMNS;
    let w = &env.world;
    let na = w.n_agents;
    let ents = &w.entities;
    let graph = &env.entity.graph;
    let mut stats = EntityStats {
        edges: graph.edge_count(),
        rows_cut: 0,
    };
    let mut feat = [0.0f32; 8];
    let feat = &mut feat[..base];
    for (i, (rows_i, allow_i)) in rows
        .chunks_exact_mut(r * f)
        .zip(allow.chunks_exact_mut(r))
        .enumerate()
    {
        let me = &ents[i];
        let p32 = |p: [f64; 2]| [p[0] as f32, p[1] as f32];
        let rel = |p: [f64; 2]| [(p[0] - me.pos[0]) as f32, (p[1] - me.pos[1]) as f32];
        feat.fill(0.0);
        feat[..2].copy_from_slice(&p32(me.pos));
        feat[2..4].copy_from_slice(&p32(me.vel));
        let mut b =
            ObsBuilder::new(rows_i, allow_i, f, flags, i, p32(me.pos), feat).map_err(view_error)?;
        for &j in graph.neighbours(i) {
            let j = usize::from(j);
            let o = &ents[j];
            feat.fill(0.0);
            feat[..2].copy_from_slice(&rel(o.pos));
            feat[2..4].copy_from_slice(&p32(o.vel));
            b.push_teammate(j, p32(o.pos), feat).map_err(view_error)?;
        }
        match env.scenario {
            Scenario::Spread(_) => {
                for l in &ents[na..] {
                    feat.fill(0.0);
                    feat[..2].copy_from_slice(&rel(l.pos));
                    feat[4] = 1.0;
                    b.push_entity(p32(l.pos), feat).map_err(view_error)?;
                }
            }
            Scenario::Tag(_) => {
                for q in &ents[env.n_ctrl..na] {
                    feat.fill(0.0);
                    feat[..2].copy_from_slice(&rel(q.pos));
                    feat[2..4].copy_from_slice(&p32(q.vel));
                    feat[4] = 1.0;
                    b.push_entity(p32(q.pos), feat).map_err(view_error)?;
                }
                for o in &ents[na..] {
                    feat.fill(0.0);
                    feat[..2].copy_from_slice(&rel(o.pos));
                    feat[5] = 1.0;
                    b.push_entity(p32(o.pos), feat).map_err(view_error)?;
                }
            }
        }
        stats.rows_cut += b.finish(graph).cut();
    }
    Ok(stats)
}

/// Feature columns of the entity view (flags included) for a base width.
pub(crate) const fn feat_dim(base: usize) -> usize {
    base + FLAG_COLUMNS
}
