//! The communication graph of one step under an [`ObsView`], as the MPE and SMAC entity
//! views build it: radius, field of view and static/dynamic mode from the view, then
//! independent edge dropout with probability `dropout`, then exactly `drop_edges` more,
//! both drawn from the step's own random stream ([`dropout_rng`]), so the graph is a
//! function of the reset seed and the step alone.

use agtrl_core::graph::{CommGraph, GraphConfig, GraphMode};
use agtrl_core::rng::Rng;

use crate::{EnvError, ObsView};

pub(crate) fn view_error(e: impl std::fmt::Display) -> EnvError {
    EnvError::EntityView(e.to_string())
}

/// The dropout stream of step `t` of the episode with reset seed `seed`; `salt` keeps
/// each environment's streams apart.
pub(crate) fn dropout_rng(salt: u64, seed: u64, t: u64) -> Rng {
    let mut h = Rng::new(seed ^ salt);
    let base = h.next_u64();
    let mut r = Rng::new(base ^ t.wrapping_mul(0x9E37_79B9_7F4A_7C15));
    r.next_u64();
    r
}

/// Builds `graph` over the agents at `pos` facing `headings` under `view`, with the
/// dropout of `view` drawn from `rng`.
pub(crate) fn build_graph<const N: usize, const K: usize>(
    graph: &mut CommGraph<N, K>,
    view: &ObsView,
    pos: &[[f32; 2]],
    headings: &[f32],
    mut rng: Rng,
) -> Result<(), EnvError> {
    let cfg = GraphConfig::new(view.radius)
        .with_fov(view.fov_deg)
        .with_mode(if view.static_graph {
            GraphMode::Static
        } else {
            GraphMode::Dynamic
        });
    graph.set_config(cfg).map_err(view_error)?;
    graph.build(pos, headings).map_err(view_error)?;
    if view.dropout > 0.0 {
        graph
            .drop_with_probability(view.dropout, &mut rng)
            .map_err(view_error)?;
    }
    if let Some(k) = view.drop_edges {
        graph.drop_exactly(k, &mut rng);
    }
    Ok(())
}
