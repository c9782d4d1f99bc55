//! The observation matrix of one agent (paper Eq. 6–10) and its attention allow-mask.
//!
//! One observation is `max_rows` rows of `feat_dim` `f32` features, row-major, plus one
//! `u64` allow-mask per row (bit `k` of `allow[j]` set ⇔ row `j` may attend to row `k`,
//! so `max_rows ≤ 64`). The rows are, in order:
//!
//! 1. row 0: the observing agent itself;
//! 2. its teammates (normally its communication-graph neighbours), nearest first;
//! 3. the other sensed entities (landmarks, enemies, obstacles), nearest first;
//! 4. padding: all-zero rows.
//!
//! **Columns.** Each row is the caller's `feat_dim − 2` features followed by the two role
//! flags: column `feat_dim − 2` is **AG_IN** (1 on row 0, "this row is me", Eq. 9) and
//! column `feat_dim − 1` is **IS_AG** (1 on row 0 and on teammate rows, "this row is an
//! agent of my team", Eq. 10). Switching a flag off ([`RoleFlags`], the "w/o AG_IN" /
//! "w/o IS_AG" ablations) writes 0 in its column but keeps the column, so models of every
//! ablation have the same input shape. Padding rows are all zero.
//!
//! **Truncation.** If more than `max_rows − 1` teammates and entities are pushed, the
//! nearest are kept (by squared distance to the observer; ties: teammates before entities,
//! then push order), whatever the push order; [`ObsInfo`] reports how many of each kind
//! were cut.
//!
//! **Allow-mask.** With `n` valid rows:
//! - every row allows itself;
//! - row 0 allows every valid row (`0..n`);
//! - a teammate row of agent `a` allows row 0 iff the graph has the edge `a → me`, and the
//!   row of teammate `b` iff it has `a → b` (messages flow along graph edges only);
//! - an entity row allows itself and row 0 (an entity is sensed by the observer, it is
//!   not a communicating node);
//! - a padding row allows only itself.
//!
//! So `allow[0].count_ones()` is the number of valid rows.
//!
//! Use the slice-level [`ObsBuilder`] over your own buffers, or the owning
//! [`Observation<R, F>`]:
//!
//! ```
//! use agtrl_core::graph::{CommGraph, GraphConfig};
//! use agtrl_core::obs::{Observation, RoleFlags};
//!
//! let pos = [[0.0, 0.0], [0.5, 0.0], [0.0, 0.5]];
//! let mut g: CommGraph<4, 4> = CommGraph::new(GraphConfig::new(1.0).with_fov(360.0))?;
//! g.build(&pos, &[0.0; 3])?;
//!
//! // 8 rows of 3 caller features + AG_IN + IS_AG.
//! let mut obs: Observation<8, 5> = Observation::new();
//! let me = 0;
//! let mut b = obs.builder(RoleFlags::ALL, me, pos[me], &[1.0, 2.0, 3.0])?;
//! for &j in g.neighbours(me) {
//!     let j = usize::from(j);
//!     b.push_teammate(j, pos[j], &[4.0, 5.0, 6.0])?;
//! }
//! b.push_entity([3.0, 3.0], &[7.0, 8.0, 9.0])?; // a landmark
//! let info = b.finish(&g);
//!
//! assert_eq!(info.n_rows, 4);
//! assert_eq!(obs.n_rows(), 4);
//! assert_eq!(&obs.rows()[..5], &[1.0, 2.0, 3.0, 1.0, 1.0]); // self: AG_IN = IS_AG = 1
//! assert_eq!(obs.allow()[0], 0b1111); // self attends to all valid rows
//! assert_eq!(obs.allow()[3], 0b1001); // the landmark: itself and self
//! assert_eq!(obs.allow()[7], 1 << 7); // padding: only itself
//! # Ok::<(), Box<dyn core::error::Error>>(())
//! ```

use core::fmt;

use crate::graph::CommGraph;

/// The largest `max_rows` an observation can have (one `u64` mask bit per row).
pub const MAX_ROWS: usize = 64;

/// Number of role-flag columns at the end of each row (AG_IN, IS_AG).
pub const FLAG_COLUMNS: usize = 2;

/// Which role flags are written (a flag that is off leaves its column 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct RoleFlags {
    /// Write AG_IN (column `feat_dim − 2`): 1 on row 0.
    pub ag_in: bool,
    /// Write IS_AG (column `feat_dim − 1`): 1 on row 0 and teammate rows.
    pub is_ag: bool,
}

impl RoleFlags {
    /// Both flags on (the full AGTRL observation).
    pub const ALL: Self = Self {
        ag_in: true,
        is_ag: true,
    };
    /// Both flags off (columns present, always 0).
    pub const NONE: Self = Self {
        ag_in: false,
        is_ag: false,
    };
}

impl Default for RoleFlags {
    fn default() -> Self {
        Self::ALL
    }
}

/// What [`ObsBuilder::finish`] built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct ObsInfo {
    /// Valid rows (self + kept teammates + kept entities); the rest are padding.
    pub n_rows: usize,
    /// Teammate rows kept (rows `1 .. 1 + n_teammates`).
    pub n_teammates: usize,
    /// Entity rows kept (they follow the teammates).
    pub n_entities: usize,
    /// Teammates pushed but cut by the row limit.
    pub cut_teammates: usize,
    /// Entities pushed but cut by the row limit.
    pub cut_entities: usize,
}

impl ObsInfo {
    /// All rows cut by the row limit.
    #[must_use]
    pub fn cut(&self) -> usize {
        self.cut_teammates + self.cut_entities
    }
}

/// Why an observation could not be built. A refused push leaves the builder unchanged.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[non_exhaustive]
pub enum ObsError {
    /// The allow buffer is empty: an observation needs at least row 0.
    NoRows,
    /// More rows than one `u64` mask can address ([`MAX_ROWS`]).
    TooManyRows {
        /// Rows requested (`allow.len()`).
        max_rows: usize,
    },
    /// `feat_dim` leaves no room for the two role-flag columns.
    FeatDimTooSmall {
        /// The `feat_dim` given.
        feat_dim: usize,
    },
    /// The rows buffer is not `max_rows × feat_dim` long.
    RowsLength {
        /// `max_rows × feat_dim`.
        expected: usize,
        /// `rows.len()`.
        got: usize,
    },
    /// A feature slice is not `feat_dim − 2` long.
    FeatureLength {
        /// `feat_dim − 2`.
        expected: usize,
        /// The slice's length.
        got: usize,
    },
    /// A feature is NaN or infinite.
    NonFiniteFeature {
        /// Its index in the feature slice.
        index: usize,
    },
    /// A position has a NaN or infinite coordinate.
    NonFinitePosition,
    /// The observing agent was pushed as its own teammate.
    SelfAsTeammate,
}

impl fmt::Display for ObsError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::NoRows => f.write_str("an observation needs at least one row (allow is empty)"),
            Self::TooManyRows { max_rows } => {
                write!(f, "{max_rows} rows exceed the limit of {MAX_ROWS}")
            }
            Self::FeatDimTooSmall { feat_dim } => write!(
                f,
                "feat_dim {feat_dim} leaves no room for the {FLAG_COLUMNS} role-flag columns"
            ),
            Self::RowsLength { expected, got } => write!(
                f,
                "rows buffer holds {got} values, expected max_rows x feat_dim = {expected}"
            ),
            Self::FeatureLength { expected, got } => {
                write!(f, "feature slice has {got} values, expected {expected}")
            }
            Self::NonFiniteFeature { index } => write!(f, "feature {index} is NaN or infinite"),
            Self::NonFinitePosition => f.write_str("entity position is NaN or infinite"),
            Self::SelfAsTeammate => f.write_str("the observing agent cannot be its own teammate"),
        }
    }
}

impl core::error::Error for ObsError {}

/// Kind of a non-self row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// A teammate (agent index).
    Teammate(usize),
    /// Another entity.
    Entity,
}

/// Low bits of a slot key holding the push counter.
const SEQ_BITS: u32 = 31;
/// Mask of the push counter in a slot key.
const SEQ_MASK: u64 = (1 << SEQ_BITS) - 1;

/// Bookkeeping of one candidate row (its features live in row `1 + slot index`).
///
/// The truncation order (nearer first, then teammates first, then push order) is packed
/// into one `u64` so comparisons are single integer compares: the squared distance's
/// IEEE bits (monotone for non-negative floats, and `x² + y²` is never `-0` or NaN for
/// finite inputs), then one bit (0 teammate, 1 entity), then a 31-bit push counter.
#[derive(Debug, Clone, Copy)]
struct Slot {
    /// Truncation key, see above.
    key: u64,
    /// Agent index (meaningful for teammates only).
    agent: usize,
}

impl Slot {
    const EMPTY: Self = Self { key: 0, agent: 0 };

    /// A candidate at squared distance `d2`, pushed as the `seq`-th candidate.
    fn new(d2: f32, kind: Kind, seq: u32) -> Self {
        let (rank, agent) = match kind {
            Kind::Teammate(a) => (0_u64, a),
            Kind::Entity => (1, 0),
        };
        let key =
            (u64::from(d2.to_bits()) << 32) | (rank << SEQ_BITS) | (u64::from(seq) & SEQ_MASK);
        Self { key, agent }
    }

    /// Teammate or entity.
    fn kind(&self) -> Kind {
        if (self.key >> SEQ_BITS) & 1 == 0 {
            Kind::Teammate(self.agent)
        } else {
            Kind::Entity
        }
    }

    /// Row order key: teammates first, then nearer, then push order.
    fn row_key(&self) -> u64 {
        let rank = (self.key >> SEQ_BITS) & 1;
        (rank << 63) | ((self.key >> 32) << SEQ_BITS) | (self.key & SEQ_MASK)
    }
}

/// Checks a feature slice against the expected length and for finiteness.
fn check_features(feat: &[f32], expected: usize) -> Result<(), ObsError> {
    if feat.len() != expected {
        return Err(ObsError::FeatureLength {
            expected,
            got: feat.len(),
        });
    }
    // Fast path without early exit (vectorises); locate the culprit only on failure.
    if feat.iter().fold(true, |ok, x| ok & x.is_finite()) {
        return Ok(());
    }
    let index = feat.iter().position(|x| !x.is_finite()).unwrap_or(0);
    Err(ObsError::NonFiniteFeature { index })
}

/// Bit `k` of a mask (0 for `k ≥ 64`, which the builder never asks for).
fn bit(k: usize) -> u64 {
    u32::try_from(k)
        .ok()
        .and_then(|k| 1_u64.checked_shl(k))
        .unwrap_or(0)
}

/// Builds one agent's observation into caller-owned buffers: create it with the
/// observer's row, push teammates and entities in any order, then [`finish`](Self::finish).
///
/// `rows` is `max_rows × feat_dim` floats (row-major), `allow` is `max_rows` masks;
/// `max_rows = allow.len()` (1 to [`MAX_ROWS`]). Dropping the builder without `finish`
/// leaves the buffers partly written.
#[derive(Debug)]
pub struct ObsBuilder<'a> {
    /// Row-major `max_rows × feat_dim`.
    rows: &'a mut [f32],
    /// One mask per row.
    allow: &'a mut [u64],
    /// Columns per row (caller features + 2 flags).
    feat_dim: usize,
    /// Which flags to write.
    flags: RoleFlags,
    /// The observer's agent index.
    me: usize,
    /// The observer's position.
    my_pos: [f32; 2],
    /// Candidate rows; slot `s` is row `1 + s`.
    slots: [Slot; MAX_ROWS - 1],
    /// Slots in use.
    n_slots: usize,
    /// Once all slots are in use: the slot with the largest key, if known.
    worst: Option<usize>,
    /// Next push counter.
    seq: u32,
    /// Teammates cut so far.
    cut_teammates: usize,
    /// Entities cut so far.
    cut_entities: usize,
    /// Where an owning [`Observation`] wants the result.
    sink: Option<&'a mut ObsInfo>,
}

impl<'a> ObsBuilder<'a> {
    /// Starts an observation for agent `me` at `pos` with caller features `feat`
    /// (`feat_dim − 2` values), written as row 0.
    ///
    /// # Errors
    /// [`ObsError::NoRows`], [`ObsError::TooManyRows`], [`ObsError::FeatDimTooSmall`],
    /// [`ObsError::RowsLength`], [`ObsError::FeatureLength`],
    /// [`ObsError::NonFiniteFeature`], [`ObsError::NonFinitePosition`].
    pub fn new(
        rows: &'a mut [f32],
        allow: &'a mut [u64],
        feat_dim: usize,
        flags: RoleFlags,
        me: usize,
        pos: [f32; 2],
        feat: &[f32],
    ) -> Result<Self, ObsError> {
        let max_rows = allow.len();
        if max_rows == 0 {
            return Err(ObsError::NoRows);
        }
        if max_rows > MAX_ROWS {
            return Err(ObsError::TooManyRows { max_rows });
        }
        let Some(caller_dim) = feat_dim.checked_sub(FLAG_COLUMNS) else {
            return Err(ObsError::FeatDimTooSmall { feat_dim });
        };
        let expected = max_rows.saturating_mul(feat_dim);
        if rows.len() != expected {
            return Err(ObsError::RowsLength {
                expected,
                got: rows.len(),
            });
        }
        if !(pos[0].is_finite() && pos[1].is_finite()) {
            return Err(ObsError::NonFinitePosition);
        }
        check_features(feat, caller_dim)?;
        let mut b = Self {
            rows,
            allow,
            feat_dim,
            flags,
            me,
            my_pos: pos,
            slots: [Slot::EMPTY; MAX_ROWS - 1],
            n_slots: 0,
            worst: None,
            seq: 0,
            cut_teammates: 0,
            cut_entities: 0,
            sink: None,
        };
        b.write_row(0, feat, flags.ag_in, flags.is_ag);
        Ok(b)
    }

    /// Rows this observation can hold (`allow.len()`).
    #[must_use]
    pub fn max_rows(&self) -> usize {
        self.allow.len()
    }

    /// Columns per row, flags included.
    #[must_use]
    pub fn feat_dim(&self) -> usize {
        self.feat_dim
    }

    /// Writes caller features and flags into physical row `row`.
    fn write_row(&mut self, row: usize, feat: &[f32], ag_in: bool, is_ag: bool) {
        let fd = self.feat_dim;
        let Some(dst) = self
            .rows
            .get_mut(row.saturating_mul(fd)..row.saturating_add(1).saturating_mul(fd))
        else {
            return;
        };
        let (body, flags) = dst.split_at_mut(fd.saturating_sub(FLAG_COLUMNS));
        body.copy_from_slice(feat);
        if let [a, t] = flags {
            *a = if ag_in { 1.0 } else { 0.0 };
            *t = if is_ag { 1.0 } else { 0.0 };
        }
    }

    /// Pushes teammate `agent` at `pos` with caller features `feat`.
    ///
    /// # Errors
    /// [`ObsError::SelfAsTeammate`], [`ObsError::NonFinitePosition`],
    /// [`ObsError::FeatureLength`], [`ObsError::NonFiniteFeature`].
    pub fn push_teammate(
        &mut self,
        agent: usize,
        pos: [f32; 2],
        feat: &[f32],
    ) -> Result<(), ObsError> {
        if agent == self.me {
            return Err(ObsError::SelfAsTeammate);
        }
        self.push(Kind::Teammate(agent), pos, feat)
    }

    /// Pushes another sensed entity (landmark, enemy, obstacle) at `pos` with caller
    /// features `feat`.
    ///
    /// # Errors
    /// [`ObsError::NonFinitePosition`], [`ObsError::FeatureLength`],
    /// [`ObsError::NonFiniteFeature`].
    pub fn push_entity(&mut self, pos: [f32; 2], feat: &[f32]) -> Result<(), ObsError> {
        self.push(Kind::Entity, pos, feat)
    }

    /// Shared push: validate, then place (or cut).
    fn push(&mut self, kind: Kind, pos: [f32; 2], feat: &[f32]) -> Result<(), ObsError> {
        if !(pos[0].is_finite() && pos[1].is_finite()) {
            return Err(ObsError::NonFinitePosition);
        }
        check_features(feat, self.feat_dim.saturating_sub(FLAG_COLUMNS))?;
        let (ex, ey) = (pos[0] - self.my_pos[0], pos[1] - self.my_pos[1]);
        let cand = Slot::new(ex * ex + ey * ey, kind, self.seq);
        // Saturates far beyond any real row count (2^31 pushes); still deterministic.
        self.seq = self.seq.saturating_add(1).min(SEQ_MASK as u32);
        let capacity = self.allow.len().saturating_sub(1);
        let slot = if self.n_slots < capacity {
            self.n_slots += 1;
            self.n_slots - 1
        } else {
            // Full (or no room at all): replace the slot kept last, if the newcomer beats it.
            // The slot kept last (cached until it is replaced).
            let worst = match self.worst {
                Some(w) => self.slots.get(w).map(|s| (w, *s)),
                None => self
                    .slots
                    .iter()
                    .take(self.n_slots)
                    .copied()
                    .enumerate()
                    .max_by_key(|(_, s)| s.key),
            };
            self.worst = worst.map(|(w, _)| w);
            match worst {
                Some((w, ws)) if cand.key < ws.key => {
                    self.count_cut(ws.kind());
                    self.worst = None;
                    w
                }
                _ => {
                    self.count_cut(kind);
                    return Ok(());
                }
            }
        };
        if let Some(s) = self.slots.get_mut(slot) {
            *s = cand;
        }
        let is_ag = self.flags.is_ag && matches!(kind, Kind::Teammate(_));
        self.write_row(slot + 1, feat, false, is_ag);
        Ok(())
    }

    /// Counts one cut row of `kind`.
    fn count_cut(&mut self, kind: Kind) {
        match kind {
            Kind::Teammate(_) => self.cut_teammates += 1,
            Kind::Entity => self.cut_entities += 1,
        }
    }

    /// Orders the rows, zeroes the padding and writes the allow-masks, taking the
    /// teammate edges from `graph` (see the module docs).
    ///
    /// The same result as [`finish_with`](Self::finish_with) with `graph.has_edge`, in
    /// time linear in the edges: each teammate row reads its agent's neighbour list once
    /// and looks the neighbours' rows up in a table indexed by agent (`N` masks on the
    /// stack).
    pub fn finish<const N: usize, const K: usize>(mut self, graph: &CommGraph<N, K>) -> ObsInfo {
        let n_teammates = self.order_rows();
        let me = self.me;
        let slots = self.slots.get(..self.n_slots).unwrap_or(&[]);
        // Rows of each agent (an agent pushed twice has two); agents ≥ N have no edges.
        let mut rows_of = [0_u64; N];
        for (q, slot) in slots.iter().take(n_teammates).enumerate() {
            if let Some(r) = rows_of.get_mut(slot.agent) {
                *r |= bit(q + 1);
            }
        }
        write_masks(self.allow, slots, |a, _| {
            graph.neighbours(a).iter().fold(0, |m, &b| {
                let b = usize::from(b);
                // A teammate row's own bit is set anyway, so OR-ing it changes nothing.
                m | rows_of.get(b).copied().unwrap_or(0) | if b == me { bit(0) } else { 0 }
            })
        });
        self.info(n_teammates)
    }

    /// Like [`finish`](Self::finish) with the edge relation given as a function
    /// (`has_edge(a, b)`: agent `a` receives from / attends to agent `b`).
    pub fn finish_with(mut self, has_edge: impl Fn(usize, usize) -> bool) -> ObsInfo {
        let n_teammates = self.order_rows();
        let me = self.me;
        let slots = self.slots.get(..self.n_slots).unwrap_or(&[]);
        let teammates = slots.get(..n_teammates).unwrap_or(&[]);
        write_masks(self.allow, slots, |a, k| {
            let mut m = if has_edge(a, me) { bit(0) } else { 0 };
            for (q, other) in teammates.iter().enumerate() {
                if q != k && has_edge(a, other.agent) {
                    m |= bit(q + 1);
                }
            }
            m
        });
        self.info(n_teammates)
    }

    /// Sorts the slots and their rows into row order and zeroes the padding rows;
    /// returns the number of teammate slots, which the order puts first (slots
    /// `0..n_teammates`, rows `1..=n_teammates`).
    fn order_rows(&mut self) -> usize {
        let n = self.n_slots;
        let fd = self.feat_dim;
        // Selection sort of the slots into row order (at most n swaps of feature rows).
        let mut keys = [u64::MAX; MAX_ROWS - 1];
        for (k, s) in keys.iter_mut().zip(&self.slots).take(n) {
            *k = s.row_key();
        }
        for t in 0..n {
            let Some((best, _)) = keys
                .iter()
                .enumerate()
                .take(n)
                .skip(t)
                .min_by_key(|(_, k)| **k)
            else {
                break;
            };
            if best != t {
                self.slots.swap(t, best);
                keys.swap(t, best);
                // Rows 1+t < 1+best: split so both can be borrowed mutably.
                let (lo, hi) = self.rows.split_at_mut((best + 1).saturating_mul(fd));
                if let (Some(a), Some(b)) = (
                    lo.get_mut((t + 1).saturating_mul(fd)..(t + 2).saturating_mul(fd)),
                    hi.get_mut(..fd),
                ) {
                    a.swap_with_slice(b);
                }
            }
        }
        // Padding rows: zero features (a plain store loop, which compiles to a memset).
        if let Some(pad) = self.rows.get_mut((n + 1).saturating_mul(fd)..) {
            pad.iter_mut().for_each(|x| *x = 0.0);
        }
        self.slots
            .iter()
            .take(n)
            .filter(|s| matches!(s.kind(), Kind::Teammate(_)))
            .count()
    }

    /// What the build produced (also handed to an owning [`Observation`]).
    fn info(&mut self, n_teammates: usize) -> ObsInfo {
        let n = self.n_slots;
        let info = ObsInfo {
            n_rows: n + 1,
            n_teammates,
            n_entities: n - n_teammates,
            cut_teammates: self.cut_teammates,
            cut_entities: self.cut_entities,
        };
        if let Some(sink) = self.sink.take() {
            *sink = info;
        }
        info
    }
}

/// Writes the allow-masks of ordered `slots` (module docs): row 0 allows every valid
/// row, a teammate row of agent `a` in slot `k` allows itself and
/// `edges(a, k)` (bit 0: the edge `a → me`; bit `q + 1`: the edge to the teammate in
/// slot `q ≠ k`), an entity row itself and row 0, a padding row itself.
fn write_masks(allow: &mut [u64], slots: &[Slot], edges: impl Fn(usize, usize) -> u64) {
    for (row, mask) in allow.iter_mut().enumerate() {
        *mask = bit(row);
    }
    // `n_rows ≤ 64`; for 64 rows `bit(64) = 0` and the subtraction wraps to all ones.
    if let Some(m) = allow.first_mut() {
        *m = bit(slots.len() + 1).wrapping_sub(1);
    }
    for (k, (slot, mask)) in slots.iter().zip(allow.iter_mut().skip(1)).enumerate() {
        let row = bit(k + 1);
        *mask = match slot.kind() {
            Kind::Teammate(a) => row | edges(a, k),
            Kind::Entity => row | bit(0),
        };
    }
}

/// An owning observation of `R` rows × `F` columns (`1 ≤ R ≤ 64`, `F ≥ 2`, checked at
/// compile time), reused across steps. Build it with [`Observation::builder`].
#[derive(Debug, Clone, PartialEq)]
pub struct Observation<const R: usize, const F: usize> {
    /// The rows.
    rows: [[f32; F]; R],
    /// One mask per row.
    allow: [u64; R],
    /// What the last build produced.
    info: ObsInfo,
}

impl<const R: usize, const F: usize> Default for Observation<R, F> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const R: usize, const F: usize> Observation<R, F> {
    const SHAPE_OK: () = {
        assert!(R >= 1 && R <= MAX_ROWS, "Observation: need 1 <= R <= 64");
        assert!(
            F >= FLAG_COLUMNS,
            "Observation: need F >= 2 (the role flags)"
        );
    };

    /// An empty observation: all padding (every row allows only itself), `n_rows() == 0`.
    #[must_use]
    pub fn new() -> Self {
        let () = Self::SHAPE_OK;
        let mut allow = [0_u64; R];
        for (k, m) in allow.iter_mut().enumerate() {
            *m = bit(k);
        }
        Self {
            rows: [[0.0; F]; R],
            allow,
            info: ObsInfo::default(),
        }
    }

    /// Starts a new observation (see [`ObsBuilder::new`]); the previous content is
    /// replaced when the builder finishes.
    ///
    /// # Errors
    /// As [`ObsBuilder::new`]: [`ObsError::FeatureLength`], [`ObsError::NonFiniteFeature`],
    /// [`ObsError::NonFinitePosition`].
    pub fn builder(
        &mut self,
        flags: RoleFlags,
        me: usize,
        pos: [f32; 2],
        feat: &[f32],
    ) -> Result<ObsBuilder<'_>, ObsError> {
        let () = Self::SHAPE_OK;
        self.info = ObsInfo::default();
        let mut b = ObsBuilder::new(
            self.rows.as_flattened_mut(),
            &mut self.allow,
            F,
            flags,
            me,
            pos,
            feat,
        )?;
        b.sink = Some(&mut self.info);
        Ok(b)
    }

    /// All `R × F` values, row-major (padding rows are zero).
    #[must_use]
    pub fn rows(&self) -> &[f32] {
        self.rows.as_flattened()
    }

    /// Row `i` (`None` for `i ≥ R`).
    #[must_use]
    pub fn row(&self, i: usize) -> Option<&[f32; F]> {
        self.rows.get(i)
    }

    /// Valid rows of the last finished build (0 before the first).
    #[must_use]
    pub fn n_rows(&self) -> usize {
        self.info.n_rows
    }

    /// The `R` allow-masks.
    #[must_use]
    pub fn allow(&self) -> &[u64] {
        &self.allow
    }

    /// Columns per row, `F`.
    #[must_use]
    pub const fn feat_dim(&self) -> usize {
        F
    }

    /// Rows, `R`.
    #[must_use]
    pub const fn max_rows(&self) -> usize {
        R
    }

    /// Everything the last finished build reported.
    #[must_use]
    pub fn info(&self) -> ObsInfo {
        self.info
    }
}
