//! Caller-owned activation buffers of one policy step, sized by const generics and reused
//! every step (llama2.c's `RunState`).
//!
//! `Scratch<R, H, FFN, A>` holds `R` rows of hidden size `H`, one FFN row of `FFN` and `A`
//! actions. A model runs with any scratch at least as large as its config in every dimension
//! (checked at step time, [`crate::error::StepError::ScratchTooSmall`] /
//! [`crate::error::StepError::TooManyRows`]). Its size is exactly
//! `4 · (3·R·H + 3·H + FFN + R + 2·A)` bytes plus the int8 path's buffers
//! ([`crate::quant::Int8Scratch`], `⌈2·(5·R·H + 4·FFN)⌉₄ + 4·H` bytes: 16-bit activation codes),
//! see [`Scratch::SIZE_BYTES`].

/// Activation buffers for up to `R` rows, hidden `H`, FFN width `FFN` and `A` actions.
#[derive(Clone, Debug)]
pub struct Scratch<const R: usize, const H: usize, const FFN: usize, const A: usize> {
    /// Residual stream, one row per observation row: `[R][H]`.
    pub(crate) x: [[f32; H]; R],
    /// Keys of the current layer (Mean: a copy of the layer input): `[R][H]`.
    pub(crate) k: [[f32; H]; R],
    /// Values of the current layer: `[R][H]`.
    pub(crate) v: [[f32; H]; R],
    /// The current query row: `[H]`.
    pub(crate) q_row: [f32; H],
    /// Attention context (or mean message input) of the current row: `[H]`.
    pub(crate) ctx: [f32; H],
    /// Sub-layer output of the current row: `[H]`.
    pub(crate) out: [f32; H],
    /// FFN hidden activations of the current row: `[FFN]`.
    pub(crate) hidden: [f32; FFN],
    /// Attention weights of the current query and head: `[R]`.
    pub(crate) weights: [f32; R],
    /// Q values of the last step: `[A]`.
    pub(crate) q_values: [f32; A],
    /// Action probabilities of the last step: `[A]`.
    pub(crate) probs: [f32; A],
    /// Buffers of the int8 path (unused by f32 models).
    pub(crate) int8: crate::quant::Int8Scratch<R, H, FFN>,
}

impl<const R: usize, const H: usize, const FFN: usize, const A: usize> Default
    for Scratch<R, H, FFN, A>
{
    fn default() -> Self {
        Self::new()
    }
}

impl<const R: usize, const H: usize, const FFN: usize, const A: usize> Scratch<R, H, FFN, A> {
    /// `size_of::<Self>()`: `4 · (3·R·H + 3·H + FFN + R + 2·A)` bytes of f32 buffers plus the
    /// int8 path's [`crate::quant::Int8Scratch::SIZE_BYTES`].
    pub const SIZE_BYTES: usize = 4 * (3 * R * H + 3 * H + FFN + R + 2 * A)
        + crate::quant::Int8Scratch::<R, H, FFN>::SIZE_BYTES;

    /// Zeroed buffers (`const`, so a `static` scratch needs no runtime init).
    pub const fn new() -> Self {
        Self {
            x: [[0.0; H]; R],
            k: [[0.0; H]; R],
            v: [[0.0; H]; R],
            q_row: [0.0; H],
            ctx: [0.0; H],
            out: [0.0; H],
            hidden: [0.0; FFN],
            weights: [0.0; R],
            q_values: [0.0; A],
            probs: [0.0; A],
            int8: crate::quant::Int8Scratch::new(),
        }
    }

    /// Row capacity `R`.
    pub const fn rows(&self) -> usize {
        R
    }

    /// The agent's final hidden state after the last f32 step: row 0 after every layer, the
    /// vector the Q head reads (a critic or mixer may read it too); its first `hidden` values
    /// are meaningful. (Other rows are not kept: the last layer only updates row 0.)
    pub fn embedding(&self) -> &[f32; H] {
        self.x.first().unwrap_or(&self.q_row)
    }
}
