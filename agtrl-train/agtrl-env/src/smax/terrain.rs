//! Static terrain, agtrl's extension of SMAX (which has none): axis-aligned walls that
//! block ground movement, and waypoints the heuristic routes through.
//!
//! * A ground unit's body may not overlap a wall: its centre stays out of the wall grown
//!   by the unit's radius (a rectangle; the grown corners are square, not rounded).
//!   [`Terrain::blocked`] is that test, strict, so a centre on the grown edge is free.
//! * A move or push that would end blocked slides: the unit keeps the new x and its old
//!   y if that is free, else its old x and the new y, else it stays ([`Terrain::slide`]).
//!   Only the end point is tested, so walls must be thicker than a unit moves or is
//!   pushed in one tick (a quarter of a map unit moving; every map's walls are several
//!   units thick).
//! * Flying units ignore walls. Walls block neither sight nor shots (SC2's high ground
//!   and line of sight are not modelled).
//! * [`Terrain::route`] is the heuristic's path finding: straight to the target if the
//!   segment is clear of every grown wall, else to the first waypoint of the shortest
//!   clear path through the waypoints (Dijkstra on at most [`MAX_WAYPOINTS`] + 1 nodes,
//!   on the stack).
//!
//! Maps without terrain ([`Terrain::NONE`], every JaxMARL map) never call any of this.

use crate::EnvError;

/// Most waypoints a terrain may have.
pub const MAX_WAYPOINTS: usize = 8;

/// An axis-aligned wall: the rectangle `[x0, x1] × [y0, y1]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Wall {
    /// Left edge.
    pub x0: f32,
    /// Bottom edge.
    pub y0: f32,
    /// Right edge.
    pub x1: f32,
    /// Top edge.
    pub y1: f32,
}

impl Wall {
    /// Whether `p` lies strictly inside the wall grown by `r` on every side.
    pub fn contains(&self, p: [f32; 2], r: f32) -> bool {
        p[0] > self.x0 - r && p[0] < self.x1 + r && p[1] > self.y0 - r && p[1] < self.y1 + r
    }

    /// Whether the segment `a`–`b` passes through the inside of the wall grown by `r`
    /// (slab clipping; touching the grown edge is not passing).
    pub fn cuts(&self, a: [f32; 2], b: [f32; 2], r: f32) -> bool {
        let lo = [self.x0 - r, self.y0 - r];
        let hi = [self.x1 + r, self.y1 + r];
        let (mut t0, mut t1) = (0.0f32, 1.0f32);
        for k in 0..2 {
            let d = b[k] - a[k];
            if d == 0.0 {
                if !(a[k] > lo[k] && a[k] < hi[k]) {
                    return false;
                }
            } else {
                let (u, v) = ((lo[k] - a[k]) / d, (hi[k] - a[k]) / d);
                t0 = t0.max(u.min(v));
                t1 = t1.min(u.max(v));
            }
        }
        t0 < t1
    }
}

/// A map's terrain: walls and the heuristic's waypoints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Terrain {
    /// The walls.
    pub walls: &'static [Wall],
    /// Waypoints for [`Terrain::route`] (corridor mouths), at most [`MAX_WAYPOINTS`].
    pub waypoints: &'static [[f32; 2]],
}

fn dist(a: [f32; 2], b: [f32; 2]) -> f32 {
    let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
    (dx * dx + dy * dy).sqrt()
}

impl Terrain {
    /// No walls, no waypoints.
    pub const NONE: Terrain = Terrain {
        walls: &[],
        waypoints: &[],
    };

    /// Whether there are no walls.
    pub fn is_empty(&self) -> bool {
        self.walls.is_empty()
    }

    /// Finite walls with positive extent and at most [`MAX_WAYPOINTS`] finite waypoints,
    /// else [`EnvError::InvalidParam`].
    pub fn validate(&self) -> Result<(), EnvError> {
        let bad_wall = self.walls.iter().find(|w| {
            !([w.x0, w.y0, w.x1, w.y1].iter().all(|v| v.is_finite()) && w.x0 < w.x1 && w.y0 < w.y1)
        });
        if let Some(w) = bad_wall {
            return Err(EnvError::InvalidParam {
                name: "terrain",
                reason: format!("wall {w:?} is not a finite rectangle with x0 < x1, y0 < y1"),
            });
        }
        if self.waypoints.len() > MAX_WAYPOINTS
            || !self.waypoints.iter().flatten().all(|v| v.is_finite())
        {
            return Err(EnvError::InvalidParam {
                name: "terrain",
                reason: format!(
                    "{} waypoints (at most {MAX_WAYPOINTS}, all finite)",
                    self.waypoints.len()
                ),
            });
        }
        Ok(())
    }

    /// Whether a ground unit of radius `r` centred at `p` overlaps a wall.
    pub fn blocked(&self, p: [f32; 2], r: f32) -> bool {
        self.walls.iter().any(|w| w.contains(p, r))
    }

    /// Where a ground unit of radius `r` at the free position `from` ends up when it
    /// would go to `to` (module docs: slide along the free axis, else stay).
    pub fn slide(&self, from: [f32; 2], to: [f32; 2], r: f32) -> [f32; 2] {
        if !self.blocked(to, r) {
            return to;
        }
        let keep_y = [to[0], from[1]];
        if !self.blocked(keep_y, r) {
            return keep_y;
        }
        let keep_x = [from[0], to[1]];
        if !self.blocked(keep_x, r) {
            return keep_x;
        }
        from
    }

    /// Whether the straight segment `a`–`b` keeps a unit of radius `r` off every wall.
    pub fn clear(&self, a: [f32; 2], b: [f32; 2], r: f32) -> bool {
        !self.walls.iter().any(|w| w.cuts(a, b, r))
    }

    /// The point a unit of radius `r` at `from` should head for to reach `to` (module
    /// docs): `to` itself if the way is clear or no path through the waypoints exists,
    /// else the first waypoint of the shortest clear path.
    pub fn route(&self, from: [f32; 2], to: [f32; 2], r: f32) -> [f32; 2] {
        if self.clear(from, to, r) {
            return to;
        }
        let nw = self.waypoints.len().min(MAX_WAYPOINTS);
        let node = |k: usize| if k < nw { self.waypoints[k] } else { to };
        let mut d = [f32::INFINITY; MAX_WAYPOINTS + 1];
        let mut first = [0usize; MAX_WAYPOINTS + 1];
        let mut done = [false; MAX_WAYPOINTS + 1];
        for k in 0..=nw {
            if self.clear(from, node(k), r) {
                d[k] = dist(from, node(k));
                first[k] = k;
            }
        }
        loop {
            let next = (0..=nw)
                .filter(|&k| !done[k] && d[k].is_finite())
                .min_by(|&a, &b| d[a].total_cmp(&d[b]));
            let Some(k) = next else { break };
            if k == nw {
                break;
            }
            done[k] = true;
            for m in 0..=nw {
                if done[m] || !self.clear(node(k), node(m), r) {
                    continue;
                }
                let nd = d[k] + dist(node(k), node(m));
                if nd < d[m] {
                    d[m] = nd;
                    first[m] = first[k];
                }
            }
        }
        if d[nw].is_finite() {
            node(first[nw])
        } else {
            to
        }
    }
}
