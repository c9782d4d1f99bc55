//! Caller-owned activation buffers of one int8-weight step.

/// Rows of the FFN buffer: the FFN runs this many rows per kernel call, the kernel's row tile.
pub const FFN_ROWS: usize = 4;

/// Caller-owned buffers of one int8-weight step, sized by const generics: `R` rows, `H` hidden,
/// `F` FFN width (also `>= feat_dim`: the quantized input row is staged in the FFN buffer, which
/// holds [`FFN_ROWS`] rows so the FFN runs that many rows per kernel call). Activation codes are
/// `i16` (16-bit points, and 8-bit points widened); the int-norm scheme's integer softmax keeps
/// one query row's int64 scores in `scores`. `size_of` is `8·R + 2·(5·R·H + 4·F) + 4·H` bytes
/// ([`Int8Scratch::SIZE_BYTES`]; R = 16, H = 32, F = 64: 5 888 bytes).
#[derive(Clone, Debug)]
pub struct Int8Scratch<const R: usize, const H: usize, const F: usize> {
    pub(super) scores: [i64; R],
    pub(super) x: [[i16; H]; R],
    pub(super) q: [[i16; H]; R],
    pub(super) k: [[i16; H]; R],
    pub(super) v: [[i16; H]; R],
    pub(super) ctx: [[i16; H]; R],
    pub(super) ffn: [[i16; F]; FFN_ROWS],
    pub(super) row_f32: [f32; H],
}

impl<const R: usize, const H: usize, const F: usize> Int8Scratch<R, H, F> {
    /// `size_of::<Self>()`: `8·R + ⌈2·(5·R·H + 4·F)⌉₄ + 4·H` bytes (the i16 buffers rounded up
    /// to the f32 row's alignment), rounded up to a multiple of 8 (the scores' alignment).
    pub const SIZE_BYTES: usize =
        (8 * R + (2 * (5 * R * H + FFN_ROWS * F)).div_ceil(4) * 4 + 4 * H).div_ceil(8) * 8;

    /// Zeroed buffers.
    pub const fn new() -> Self {
        Self {
            scores: [0; R],
            x: [[0; H]; R],
            q: [[0; H]; R],
            k: [[0; H]; R],
            v: [[0; H]; R],
            ctx: [[0; H]; R],
            ffn: [[0; F]; FFN_ROWS],
            row_f32: [0.0; H],
        }
    }
}

impl<const R: usize, const H: usize, const F: usize> Default for Int8Scratch<R, H, F> {
    fn default() -> Self {
        Self::new()
    }
}
