//! SMAX's scenarios (JaxMARL `MAP_NAME_TO_SCENARIO`) and their start placement, plus the
//! maps agtrl adds on the same rules.
//!
//! Placement ([`SmaxMap::place`]) follows SMAX's `reset` with agtrl's RNG (the
//! distributions are SMAX's, the draws are not JAX's):
//! * the fixed maps: allies at (W/4, H/2), enemies at (3W/4, H/2), each unit offset by
//!   uniform(−2, 2) in x and y;
//! * the `smacv2_*` generators: SMAX's `SurroundAndReflectPositionDistribution` (with
//!   probability ½ one team in the centre and the other in four groups on the diagonals
//!   towards the corners, otherwise allies uniform in the left half and enemies mirrored)
//!   and `UniformUnitTypeDistribution` (every ally type uniform over the six types, the
//!   enemies copy them).
//!
//! The agtrl extensions are marked [`SmaxMap::extension`], all on SMAX's rules and
//! placement:
//! * `8m_vs_9m` and `5s10z`: unit mixes of SMAC maps that JaxMARL does not list;
//! * `MMM2`: SMAC's 2 marauders, 7 marines, 1 medivac against 3 marauders, 8 marines,
//!   1 medivac, in SMAC's unit order (the medivac is the last agent), with agtrl's medivac ([`super::units`]: a flying healer whose target
//!   actions heal its own team) and SC2's rule that marauders cannot hit flying units;
//! * `corridor`: SMAC's 6 zealots against 24 zerglings on a map with terrain
//!   ([`super::terrain`]): a wall across the map at x ∈ [12, 20] with one gap, the
//!   corridor, at y ∈ [6, 9] ([`CORRIDOR_WALLS`]), so the allies' side (x < 12) and the
//!   enemies' side (x > 20) connect only through a passage 3 wide and 8 long, well off
//!   the straight line between the spawns:
//!
//! ```text
//!  y 32 +------------+--------+------------+
//!       |            |########|            |
//!       |  allies    |########|  enemies   |
//!    16 |   (8,16)   |########|  (24,16)   |
//!       |            |########|            |
//!     9 |        W * ========== * E        |   corridor, y 6..9
//!     6 |            |########|            |
//!     0 +------------+--------+------------+
//!       0           12       20           32 x
//! ```
//!
//!   `W` (11, 7.5) and `E` (21, 7.5) are the waypoints the heuristic routes through.

use agtrl_core::rng::Rng;

use super::SmaxConfig;
use super::terrain::{Terrain, Wall};
use super::units::UnitType::{
    self, Hydralisk, Marauder, Marine, Medivac, Stalker, Zealot, Zergling,
};
use crate::EnvError;

/// The `corridor` map's walls: everything in x ∈ [12, 20] except y ∈ [6, 9].
pub const CORRIDOR_WALLS: [Wall; 2] = [
    Wall {
        x0: 12.0,
        y0: 0.0,
        x1: 20.0,
        y1: 6.0,
    },
    Wall {
        x0: 12.0,
        y0: 9.0,
        x1: 20.0,
        y1: 32.0,
    },
];

/// The `corridor` map's waypoints: the corridor's west and east mouths, on its axis.
pub const CORRIDOR_WAYPOINTS: [[f32; 2]; 2] = [[11.0, 7.5], [21.0, 7.5]];

/// One army: unit types with counts, in unit order.
pub type Army = &'static [(UnitType, usize)];

/// A scenario.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SmaxMap {
    /// The map name (SMAC's spelling).
    pub name: &'static str,
    /// Ally units in order (for the generators: the count; the types are drawn).
    pub allies: Army,
    /// Enemy units in order.
    pub enemies: Army,
    /// SMACv2-style generated positions and unit types.
    pub smacv2: bool,
    /// Not in JaxMARL's map list: an agtrl addition on SMAX rules.
    pub extension: bool,
    /// Walls and waypoints ([`Terrain::NONE`] on every map but `corridor`).
    pub terrain: Terrain,
}

const fn map(name: &'static str, allies: Army, enemies: Army) -> SmaxMap {
    SmaxMap {
        name,
        allies,
        enemies,
        smacv2: false,
        extension: false,
        terrain: Terrain::NONE,
    }
}

const fn generator(name: &'static str, n: &'static [(UnitType, usize)]) -> SmaxMap {
    SmaxMap {
        name,
        allies: n,
        enemies: n,
        smacv2: true,
        extension: false,
        terrain: Terrain::NONE,
    }
}

const fn extension(name: &'static str, allies: Army, enemies: Army) -> SmaxMap {
    SmaxMap {
        name,
        allies,
        enemies,
        smacv2: false,
        extension: true,
        terrain: Terrain::NONE,
    }
}

/// Every scenario: JaxMARL's, then agtrl's extensions.
pub const MAPS: [SmaxMap; 18] = [
    map("3m", &[(Marine, 3)], &[(Marine, 3)]),
    map(
        "2s3z",
        &[(Stalker, 2), (Zealot, 3)],
        &[(Stalker, 2), (Zealot, 3)],
    ),
    map("25m", &[(Marine, 25)], &[(Marine, 25)]),
    map(
        "3s5z",
        &[(Stalker, 3), (Zealot, 5)],
        &[(Stalker, 3), (Zealot, 5)],
    ),
    map("8m", &[(Marine, 8)], &[(Marine, 8)]),
    map("5m_vs_6m", &[(Marine, 5)], &[(Marine, 6)]),
    map("10m_vs_11m", &[(Marine, 10)], &[(Marine, 11)]),
    map("27m_vs_30m", &[(Marine, 27)], &[(Marine, 30)]),
    map(
        "3s5z_vs_3s6z",
        &[(Stalker, 3), (Zealot, 5)],
        &[(Stalker, 3), (Zealot, 6)],
    ),
    map("3s_vs_5z", &[(Stalker, 3)], &[(Zealot, 5)]),
    map("6h_vs_8z", &[(Hydralisk, 6)], &[(Zealot, 8)]),
    generator("smacv2_5_units", &[(Marine, 5)]),
    generator("smacv2_10_units", &[(Marine, 10)]),
    generator("smacv2_20_units", &[(Marine, 20)]),
    extension("8m_vs_9m", &[(Marine, 8)], &[(Marine, 9)]),
    extension(
        "5s10z",
        &[(Stalker, 5), (Zealot, 10)],
        &[(Stalker, 5), (Zealot, 10)],
    ),
    extension(
        "MMM2",
        &[(Marauder, 2), (Marine, 7), (Medivac, 1)],
        &[(Marauder, 3), (Marine, 8), (Medivac, 1)],
    ),
    SmaxMap {
        terrain: Terrain {
            walls: &CORRIDOR_WALLS,
            waypoints: &CORRIDOR_WAYPOINTS,
        },
        ..extension("corridor", &[(Zealot, 6)], &[(Zergling, 24)])
    },
];

/// Comma-separated list of the map names.
pub fn map_names() -> String {
    MAPS.iter().map(|m| m.name).collect::<Vec<_>>().join(", ")
}

fn expand(army: Army) -> Vec<UnitType> {
    army.iter()
        .flat_map(|&(t, n)| std::iter::repeat_n(t, n))
        .collect()
}

/// uniform(lo, hi) in f32, as `jax.random.uniform` maps a unit draw.
fn uniform(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.next_f32()
}

impl SmaxMap {
    /// The map called `name`, or [`EnvError::UnknownScenario`] listing the valid names.
    pub fn by_name(name: &str) -> Result<&'static SmaxMap, EnvError> {
        MAPS.iter()
            .find(|m| m.name == name)
            .ok_or_else(|| EnvError::UnknownScenario {
                name: name.to_string(),
                valid: map_names(),
            })
    }

    /// The ally unit types in order (generators: marines until a reset draws them).
    pub fn allies(&self) -> Vec<UnitType> {
        expand(self.allies)
    }

    /// The enemy unit types in order.
    pub fn enemies(&self) -> Vec<UnitType> {
        expand(self.enemies)
    }

    /// Number of allies.
    pub fn n_allies(&self) -> usize {
        self.allies.iter().map(|&(_, n)| n).sum()
    }

    /// Number of enemies.
    pub fn n_enemies(&self) -> usize {
        self.enemies.iter().map(|&(_, n)| n).sum()
    }

    /// Draw the start positions (and, for the generators, the unit types) of `na`
    /// allies and `ne` enemies into `pos` and `types` (module docs).
    pub fn place(
        &self,
        cfg: &SmaxConfig,
        na: usize,
        ne: usize,
        rng: &mut Rng,
        pos: &mut [[f32; 2]],
        types: &mut [UnitType],
    ) {
        let (w, h) = (cfg.map_width, cfg.map_height);
        if !self.smacv2 {
            for (i, p) in pos.iter_mut().enumerate() {
                let cx = if i < na { w / 4.0 } else { w / 4.0 * 3.0 };
                *p = [
                    cx + uniform(rng, -2.0, 2.0),
                    h / 2.0 + uniform(rng, -2.0, 2.0),
                ];
            }
            return;
        }
        // UniformUnitTypeDistribution (its extra enemies stay marines, as in SMAX).
        for t in types[..na].iter_mut() {
            *t = UnitType::ALL[rng.below(super::N_UNIT_TYPES as u32) as usize];
        }
        for j in 0..ne {
            types[na + j] = if j < na { types[j] } else { Marine };
        }
        if rng.next_f32() < 0.5 {
            // SurroundPositionDistribution.
            let allies_inside = rng.below(2) == 1;
            let (inside, outside) = if allies_inside {
                (0..na, na..na + ne)
            } else {
                (na..na + ne, 0..na)
            };
            let c = [w / 2.0, h / 2.0];
            for p in &mut pos[inside] {
                *p = [
                    c[0] + uniform(rng, -2.0, 2.0),
                    c[1] + uniform(rng, -2.0, 2.0),
                ];
            }
            let corners = [[0.0, 0.0], [0.0, h], [w, 0.0], [w, h]];
            let mut groups = [[0.0f32; 2]; 4];
            for (g, corner) in groups.iter_mut().zip(corners) {
                let t = rng.next_f32();
                *g = [
                    t * c[0] + (1.0 - t) * corner[0],
                    t * c[1] + (1.0 - t) * corner[1],
                ];
            }
            for p in &mut pos[outside] {
                let g = groups[rng.below(4) as usize];
                *p = [
                    g[0] + uniform(rng, -2.0, 2.0),
                    g[1] + uniform(rng, -2.0, 2.0),
                ];
            }
        } else {
            // ReflectPositionDistribution.
            for p in &mut pos[..na] {
                *p = [uniform(rng, 0.0, w / 2.0), uniform(rng, 0.0, h)];
            }
            for j in 0..ne {
                pos[na + j] = if j < na {
                    [w - pos[j][0], pos[j][1]]
                } else {
                    [uniform(rng, w / 2.0, w), uniform(rng, 0.0, h)]
                };
            }
        }
    }
}
