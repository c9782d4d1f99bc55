//! The entity rows of the SMAC entity view (what AGTRL's policy reads).
//!
//! One row per entity (self, a teammate, an enemy), [`ENTITY_FEAT_DIM`] columns named in
//! [`ENTITY_FEATURES`], all from the SMAX state:
//!
//! | columns | meaning |
//! | --- | --- |
//! | `dx`, `dy` | position of the entity relative to the observer, over the observer's sight range (self row: position relative to the map centre, over the sight range) |
//! | `dist` | distance over the sight range (self row: 0) |
//! | `health` | health / the type's maximum |
//! | `cooldown` | weapon cooldown / the type's base cooldown, clipped to [0, 1] |
//! | `enemy` | 1 on enemy rows |
//! | `attackable` | 1 when the observer's target action on the entity is available now: an attack on an enemy, or, for a medivac observer, a heal of a teammate |
//! | `marine` … `hydralisk` | one-hot unit type (SMAX's six types; on a map with a medivac a seventh column `medivac` follows) |
//! | `move_x`, `move_y` | the entity's last movement vector (unit length, or 0) |
//! | `attacking` | 1 when the entity's last action was a target action (an attack, or a medivac's heal) |
//!
//! A map with a medivac has [`MAX_ENTITY_FEAT_DIM`] columns, the others
//! [`ENTITY_FEAT_DIM`] ([`entity_feat_dim`]). After these the environment may append
//! enemy-id columns (see
//! [`SmacEnv::set_enemy_ids`](super::SmacEnv::set_enemy_ids)), and agtrl-core's builder
//! appends the role flags AG_IN (self row) and IS_AG (self and teammate rows).

use crate::smax::{MAX_UNIT_TYPES, N_MOVE_ACTIONS, N_UNIT_TYPES, Smax};

/// Columns of one entity row, without enemy ids and role flags, on a map without a
/// medivac.
pub const ENTITY_FEAT_DIM: usize = 7 + N_UNIT_TYPES + 3;
/// Columns of one entity row on a map with a medivac (one more type bit).
pub const MAX_ENTITY_FEAT_DIM: usize = 7 + MAX_UNIT_TYPES + 3;

/// Columns of one entity row in a world with `type_bits` type bits
/// ([`Smax::type_bits`]).
pub fn entity_feat_dim(type_bits: usize) -> usize {
    7 + type_bits + 3
}

/// Names of the columns in a world with `type_bits` type bits: [`ENTITY_FEATURES`],
/// with `medivac` after `hydralisk` when there are 7.
pub fn entity_feature_names(type_bits: usize) -> Vec<String> {
    let mut names: Vec<String> = ENTITY_FEATURES.iter().map(|s| s.to_string()).collect();
    if type_bits > N_UNIT_TYPES {
        names.insert(7 + N_UNIT_TYPES, "medivac".into());
    }
    names
}

/// Names of the [`ENTITY_FEAT_DIM`] columns of a map without a medivac.
pub const ENTITY_FEATURES: [&str; ENTITY_FEAT_DIM] = [
    "dx",
    "dy",
    "dist",
    "health",
    "cooldown",
    "enemy",
    "attackable",
    "marine",
    "marauder",
    "stalker",
    "zealot",
    "zergling",
    "hydralisk",
    "move_x",
    "move_y",
    "attacking",
];

/// Write the columns of `unit`'s row that do not depend on the observer into `out`
/// ([`entity_feat_dim`] floats): `health`, `cooldown`, `enemy`, the type one-hot,
/// `move_x`, `move_y`, `attacking`; the others (`dx`, `dy`, `dist`, `attackable`) are 0
/// and [`relative_columns`] fills them.
pub(crate) fn unit_columns_into(world: &Smax, unit: usize, out: &mut [f32]) {
    out.iter_mut().for_each(|v| *v = 0.0);
    let s = world.state();
    let u = &world.config().units;
    let tu = s.types[unit].index();
    out[3] = s.health[unit] / u.health[tu];
    out[4] = (s.cooldown[unit] / u.weapon_cooldown[tu]).clamp(0.0, 1.0);
    let enemy = unit >= world.n_allies();
    out[5] = f32::from(u8::from(enemy));
    out[7 + tu] = 1.0;
    let k = 7 + world.type_bits();
    out[k] = s.prev_move[unit][0];
    out[k + 1] = s.prev_move[unit][1];
    out[k + 2] = f32::from(u8::from(s.prev_attack[unit] >= N_MOVE_ACTIONS));
}

/// Where unit `unit` is from ally `observer`: `(dx, dy, |(dx, dy)|)` with `(dx, dy)` =
/// the unit's position minus the observer's. The distance is the one SMAX's sight and
/// attack-range checks compare (SMAX sees a unit closer than the sight range;
/// [`Smax::in_attack_range`]).
pub(crate) fn offset(world: &Smax, observer: usize, unit: usize) -> [f32; 3] {
    let s = world.state();
    let (p, q) = (s.pos[observer], s.pos[unit]);
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    [dx, dy, (dx * dx + dy * dy).sqrt()]
}

/// Write the observer-relative columns of a row (`dx`, `dy`, `dist` over the observer's
/// sight range `sight`, and `attackable`) for a unit at `offset` ([`offset`]).
pub(crate) fn relative_columns(out: &mut [f32], sight: f32, offset: [f32; 3], attackable: bool) {
    out[0] = offset[0] / sight;
    out[1] = offset[1] / sight;
    out[2] = offset[2] / sight;
    out[6] = f32::from(u8::from(attackable));
}
