//! SMAX's six unit types and their stats (JaxMARL `SMAX.__init__` defaults).

/// Number of unit types (and of one-hot type bits in observations).
pub const N_UNIT_TYPES: usize = 6;

/// A unit type, in SMAX's index order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum UnitType {
    /// Type 0.
    Marine = 0,
    /// Type 1.
    Marauder = 1,
    /// Type 2.
    Stalker = 2,
    /// Type 3.
    Zealot = 3,
    /// Type 4.
    Zergling = 4,
    /// Type 5.
    Hydralisk = 5,
}

impl UnitType {
    /// Every type, in index order.
    pub const ALL: [UnitType; N_UNIT_TYPES] = [
        UnitType::Marine,
        UnitType::Marauder,
        UnitType::Stalker,
        UnitType::Zealot,
        UnitType::Zergling,
        UnitType::Hydralisk,
    ];

    /// SMAX's index of the type (0..6).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The type with SMAX index `i`, if there is one.
    pub fn from_index(i: usize) -> Option<UnitType> {
        Self::ALL.get(i).copied()
    }

    /// SMAX's name (`marine`, `marauder`, ...).
    pub const fn name(self) -> &'static str {
        match self {
            UnitType::Marine => "marine",
            UnitType::Marauder => "marauder",
            UnitType::Stalker => "stalker",
            UnitType::Zealot => "zealot",
            UnitType::Zergling => "zergling",
            UnitType::Hydralisk => "hydralisk",
        }
    }

    /// SMAX's one-letter shorthand (`m`, `M`, `s`, `Z`, `z`, `h`), as in map names.
    pub const fn shorthand(self) -> char {
        match self {
            UnitType::Marine => 'm',
            UnitType::Marauder => 'M',
            UnitType::Stalker => 's',
            UnitType::Zealot => 'Z',
            UnitType::Zergling => 'z',
            UnitType::Hydralisk => 'h',
        }
    }
}

/// Per-type stats, each array indexed by [`UnitType::index`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitTable {
    /// Speed, map units per second.
    pub velocity: [f32; N_UNIT_TYPES],
    /// Damage per shot.
    pub attack: [f32; N_UNIT_TYPES],
    /// A shot needs the distance to the target to be below this.
    pub attack_range: [f32; N_UNIT_TYPES],
    /// Other units closer than this are observed.
    pub sight_range: [f32; N_UNIT_TYPES],
    /// Collision radius (push-apart).
    pub radius: [f32; N_UNIT_TYPES],
    /// Health at the start (and the normaliser of every health feature).
    pub health: [f32; N_UNIT_TYPES],
    /// Base weapon cooldown in seconds (each shot adds a jitter in [−1/16, 2/16)).
    pub weapon_cooldown: [f32; N_UNIT_TYPES],
}

/// JaxMARL 0.2.0's defaults (`unit_type_velocities`, `unit_type_attacks`, ...).
pub const SMAX_UNITS: UnitTable = UnitTable {
    velocity: [3.15, 2.25, 4.13, 3.15, 4.13, 3.15],
    attack: [9.0, 10.0, 13.0, 8.0, 5.0, 12.0],
    attack_range: [5.0, 6.0, 6.0, 2.0, 2.0, 5.0],
    sight_range: [9.0, 10.0, 10.0, 9.0, 8.0, 9.0],
    radius: [0.375, 0.5625, 0.625, 0.5, 0.375, 0.625],
    health: [45.0, 125.0, 160.0, 150.0, 35.0, 80.0],
    weapon_cooldown: [0.61, 1.07, 1.87, 0.86, 0.5, 0.59],
};
