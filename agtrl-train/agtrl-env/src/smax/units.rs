//! The unit types and their stats: SMAX's six (JaxMARL `SMAX.__init__` defaults) and
//! agtrl's medivac, the healer of the `MMM2` extension.

/// Number of SMAX's unit types (and of one-hot type bits in the observations of every
/// map without a medivac).
pub const N_UNIT_TYPES: usize = 6;
/// Number of unit types including agtrl's medivac (the type-bit width of a world with a
/// medivac, see [`crate::smax::Smax::type_bits`]).
pub const MAX_UNIT_TYPES: usize = N_UNIT_TYPES + 1;

/// A unit type, in SMAX's index order, then agtrl's medivac.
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
    /// Type 6, agtrl's extension (not in SMAX): a flying healer, see [`SMAX_UNITS`].
    Medivac = 6,
}

impl UnitType {
    /// SMAX's six types, in index order (what the SMACv2 generators draw from).
    pub const ALL: [UnitType; N_UNIT_TYPES] = [
        UnitType::Marine,
        UnitType::Marauder,
        UnitType::Stalker,
        UnitType::Zealot,
        UnitType::Zergling,
        UnitType::Hydralisk,
    ];

    /// The index of the type (0..6 SMAX's, 6 the medivac).
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The type with index `i`, if there is one (0..7).
    pub fn from_index(i: usize) -> Option<UnitType> {
        if i == UnitType::Medivac.index() {
            Some(UnitType::Medivac)
        } else {
            Self::ALL.get(i).copied()
        }
    }

    /// SMAX's name (`marine`, `marauder`, ...; `medivac`).
    pub const fn name(self) -> &'static str {
        match self {
            UnitType::Marine => "marine",
            UnitType::Marauder => "marauder",
            UnitType::Stalker => "stalker",
            UnitType::Zealot => "zealot",
            UnitType::Zergling => "zergling",
            UnitType::Hydralisk => "hydralisk",
            UnitType::Medivac => "medivac",
        }
    }

    /// SMAX's one-letter shorthand (`m`, `M`, `s`, `Z`, `z`, `h`; `V` for the medivac),
    /// as in map names.
    pub const fn shorthand(self) -> char {
        match self {
            UnitType::Marine => 'm',
            UnitType::Marauder => 'M',
            UnitType::Stalker => 's',
            UnitType::Zealot => 'Z',
            UnitType::Zergling => 'z',
            UnitType::Hydralisk => 'h',
            UnitType::Medivac => 'V',
        }
    }
}

/// Per-type stats, each array indexed by [`UnitType::index`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UnitTable {
    /// Speed, map units per second.
    pub velocity: [f32; MAX_UNIT_TYPES],
    /// Damage per shot.
    pub attack: [f32; MAX_UNIT_TYPES],
    /// A shot (or a heal) needs the distance to the target to be below this.
    pub attack_range: [f32; MAX_UNIT_TYPES],
    /// Other units closer than this are observed.
    pub sight_range: [f32; MAX_UNIT_TYPES],
    /// Collision radius (push-apart, walls).
    pub radius: [f32; MAX_UNIT_TYPES],
    /// Health at the start (and the normaliser of every health feature).
    pub health: [f32; MAX_UNIT_TYPES],
    /// Base weapon cooldown in seconds (each shot adds a jitter in [−1/16, 2/16); a heal
    /// adds none).
    pub weapon_cooldown: [f32; MAX_UNIT_TYPES],
    /// Health restored per heal; a type with `heal > 0` is a healer: its target actions
    /// name teammates, and it never damages anyone.
    pub heal: [f32; MAX_UNIT_TYPES],
    /// Flies: takes no part in the push-apart and ignores walls.
    pub air: [bool; MAX_UNIT_TYPES],
    /// Its weapon can hit flying units.
    pub hits_air: [bool; MAX_UNIT_TYPES],
}

impl UnitTable {
    /// Whether units of type `t` heal (their target actions name teammates).
    pub fn is_healer(&self, t: UnitType) -> bool {
        self.heal[t.index()] > 0.0
    }

    /// Whether a unit of type `shooter` can hit one of type `target` (every ground
    /// target; air targets only with an anti-air weapon).
    pub fn can_hit(&self, shooter: UnitType, target: UnitType) -> bool {
        !self.air[target.index()] || self.hits_air[shooter.index()]
    }
}

/// JaxMARL 0.2.0's defaults (`unit_type_velocities`, `unit_type_attacks`, ...) for
/// SMAX's six types, and agtrl's medivac.
///
/// The medivac's stats are StarCraft II's (Liquipedia's medivac page; the radius from
/// SC2's unit data): 150 health, speed 3.5, heal range 4, sight 11, radius 0.75, flying,
/// no weapon; it heals 12.6 health per second. Not modelled: its armour (1), its energy
/// (SC2 spends 1 per 3 health healed; here it is unlimited) and its abilities. On SMAX's shot model that rate is one heal of 6.3 every 8 ticks: a heal
/// sets the cooldown to exactly 7/16 s (no jitter), which after 7 more ticks of −1/16
/// reaches 0, so the next heal lands on the 8th tick, i.e. 6.3 per half-second step.
///
/// Anti-air follows SC2 for the six SMAX types: marines, stalkers and hydralisks can hit
/// flying units; marauders, zealots and zerglings cannot. Only `MMM2` has a flying unit,
/// so this changes no JaxMARL map.
pub const SMAX_UNITS: UnitTable = UnitTable {
    velocity: [3.15, 2.25, 4.13, 3.15, 4.13, 3.15, 3.5],
    attack: [9.0, 10.0, 13.0, 8.0, 5.0, 12.0, 0.0],
    attack_range: [5.0, 6.0, 6.0, 2.0, 2.0, 5.0, 4.0],
    sight_range: [9.0, 10.0, 10.0, 9.0, 8.0, 9.0, 11.0],
    radius: [0.375, 0.5625, 0.625, 0.5, 0.375, 0.625, 0.75],
    health: [45.0, 125.0, 160.0, 150.0, 35.0, 80.0, 150.0],
    weapon_cooldown: [0.61, 1.07, 1.87, 0.86, 0.5, 0.59, MEDIVAC_HEAL_COOLDOWN],
    heal: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, MEDIVAC_HEAL],
    air: [false, false, false, false, false, false, true],
    hits_air: [true, false, true, false, false, true, false],
};

/// SC2's medivac heal rate, health per second.
pub const MEDIVAC_HEAL_RATE: f32 = 12.6;
/// The medivac's cooldown after a heal: 7 ticks of 1/16 s, so heals land every 8 ticks.
pub const MEDIVAC_HEAL_COOLDOWN: f32 = 7.0 / 16.0;
/// Health per heal: [`MEDIVAC_HEAL_RATE`] × 8 ticks × 1/16 s = 6.3.
pub const MEDIVAC_HEAL: f32 = 6.3;
