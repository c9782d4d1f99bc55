//! Host SIMD kernels: the f32 forward pass's dense layers, attention and LayerNorm, and the
//! int8 path's matrix kernel, for x86-64 with AVX2 + FMA.
//!
//! # Selection
//! * With the `std` feature (off by default; firmware never enables it) the CPU is asked once,
//!   at the first step, with `is_x86_feature_detected!` (the answer is cached in an atomic);
//!   setting the environment variable `AGTRL_SIMD=off` before that first step keeps the
//!   portable kernels (for comparisons).
//! * Without `std`, a build with `-C target-feature=+avx2,+fma` (or a `target-cpu` that has
//!   them) uses the AVX2 kernels unconditionally: the compiler has been promised the CPU.
//! * Everywhere else — Cortex-M, other architectures, a default x86-64 build without `std` —
//!   only the portable kernels exist, and [`active`] says `"portable"`.
//!
//! # Numerics
//! The portable kernels stay the reference and the test oracle.
//! * int8: the AVX2 matrix kernel is bit-for-bit the portable one (integer sums are exact in
//!   any order; requantization is the same scalar code).
//! * f32: the AVX2 kernels use FMA and 8-lane partial sums, so their sums are rounded in a
//!   different order from the portable 4-lane ones. A dot product of length `k` differs from
//!   the portable one by at most `2·γ_k·Σ|w_i·x_i|` (`γ_k = k·ε/(1 − k·ε)`, `ε = 2⁻²⁴`), the
//!   sum of both algorithms' worst-case rounding errors; the attention `exp` is a degree-6
//!   polynomial within 2 ulp of `libm::expf` on `[-87, 0]` (flushed to 0 below `-87`, where
//!   `exp < 1.7·10⁻³⁸`). The end-to-end Q values still meet the PyTorch fixtures' `1e-5`.
//!
//! # Unsafe
//! The only `unsafe` code of this module is in `simd/x86.rs` (the crate otherwise denies it, and
//! `quant::dsp` holds the Arm `asm!`): calls of `#[target_feature]` functions, made only
//! through a token that proves the CPU has the features, and unaligned loads and stores
//! through pointers taken from slices whose length covers every lane read or written.

#[cfg(agtrl_avx2)]
pub(crate) mod x86;

/// The kernel set the f32 and int8 forward passes use on this CPU: `"avx2+fma"` or
/// `"portable"`. (Detects the CPU on first use, like a step does.)
pub fn active() -> &'static str {
    #[cfg(agtrl_avx2)]
    if x86::Avx2Fma::detect().is_some() {
        return "avx2+fma";
    }
    "portable"
}
