//! Armv7E-M DSP-extension primitives for the int8 kernels: `SXTB16` (split four int8 lanes
//! into two int16 pairs), `SMLAD` (two 16 × 16 multiply-accumulates in one instruction),
//! `SMLALD` (the same with a 64-bit accumulator, for the attention scores) and the halfword
//! packs `PKHBT` / `PKHTB`.
//!
//! On a target with the DSP extension (`cfg(agtrl_dsp)`, set by agtrl-core's `build.rs` for
//! `thumbv7em-*`: stable Rust does not expose `target_feature = "dsp"`) each function is one
//! instruction of inline assembly; everywhere else it is the portable Rust below, which
//! computes the same bits (host tests compare the two on random inputs; the firmware's
//! bit-for-bit check runs the assembly end to end). LLVM does not form `SMLAD` from plain
//! Rust over int8 data (it emits `SMLABB` per MAC), hence the assembly.
//!
//! It also holds the `asm!` kernels that load memory (CMSIS-NN style: word loads of int8
//! weights and int16 activations, `SXTB16`, `SMLAD`), each running a whole layer's channel loop
//! for one tile of rows, requantization and store included: [`dot_rows8_layer`] (8 rows),
//! [`dot_rows4_layer`] (4 rows), [`dot_row1_layer`] (1 row), and the store loop
//! [`requant_store_i16`]. [`dot_rows_i16_i8_portable`] and [`requant_store_i16_portable`] are
//! the definitions they are tested against.
//!
//! # The rule for `unsafe` here
//! This is the only module of agtrl-core with `unsafe`. Two kinds of block are allowed:
//! * **register-only** `asm!` (no memory, no stack): the single-instruction wrappers;
//! * **memory-reading kernels** (for the dense int8 layers' ≤ 1.5 instructions per MAC),
//!   under four conditions: compiled only for
//!   `cfg(all(target_arch = "arm", agtrl_dsp))` with the portable Rust unchanged for every
//!   other target; every bound proved in safe Rust before the block — by the argument types
//!   (references to fixed-size arrays) and checked lengths and alignment, so no input can make
//!   the block read or write out of bounds, fault or panic (it declines instead and the
//!   portable path runs); results bit for bit equal to the portable
//!   path (the firmware's host comparison and the pinned int8 tests); and the firmware's
//!   start-up self-test runs the block against the portable path.
//!
//! Each block carries its `SAFETY` argument. (`target_feature = "dsp"` is not reported by
//! stable Rust for Arm targets, hence `agtrl_dsp` from `build.rs`.)
//!
//! ```
//! use agtrl_core::quant::dsp::{smlad, sxtb16, sxtb16_ror8};
//!
//! // Bytes [1, -2, 3, -4] (little endian) times [5, 6, 7, 8]:
//! let x = u32::from_le_bytes([1, (-2i8) as u8, 3, (-4i8) as u8]);
//! let w = u32::from_le_bytes([5, 6, 7, 8]);
//! let acc = smlad(sxtb16(x), sxtb16(w), 0); // lanes 0 and 2: 1*5 + 3*7
//! let acc = smlad(sxtb16_ror8(x), sxtb16_ror8(w), acc); // lanes 1 and 3: -2*6 - 4*8
//! assert_eq!(acc, 5 + 21 - 12 - 32);
//! ```
#![allow(unsafe_code)]

/// Sign-extends bytes 0 and 2 of `x` to the low and high halfwords (`SXTB16 x`).
#[inline(always)]
pub fn sxtb16(x: u32) -> u32 {
    #[cfg(agtrl_dsp)]
    {
        let r: u32;
        // SAFETY: `sxtb16` reads one register and writes one; no memory, stack or flags.
        unsafe {
            core::arch::asm!("sxtb16 {r}, {x}", r = lateout(reg) r, x = in(reg) x,
                options(pure, nomem, nostack, preserves_flags));
        }
        r
    }
    #[cfg(not(agtrl_dsp))]
    {
        sxtb16_portable(x)
    }
}

/// Sign-extends bytes 1 and 3 of `x` to the low and high halfwords (`SXTB16 x, ROR #8`).
#[inline(always)]
pub fn sxtb16_ror8(x: u32) -> u32 {
    #[cfg(agtrl_dsp)]
    {
        let r: u32;
        // SAFETY: register-only, as in `sxtb16`.
        unsafe {
            core::arch::asm!("sxtb16 {r}, {x}, ror #8", r = lateout(reg) r, x = in(reg) x,
                options(pure, nomem, nostack, preserves_flags));
        }
        r
    }
    #[cfg(not(agtrl_dsp))]
    {
        sxtb16_portable(x.rotate_right(8))
    }
}

/// `acc + lo(a)·lo(b) + hi(a)·hi(b)` with the halfwords as signed 16-bit values and wrapping
/// 32-bit addition (`SMLAD`; its sticky Q flag is not read by Rust code).
#[inline(always)]
pub fn smlad(a: u32, b: u32, acc: i32) -> i32 {
    #[cfg(agtrl_dsp)]
    {
        let r: i32;
        // SAFETY: `smlad` reads three registers and writes one; it may set the APSR Q flag,
        // so the block does not claim `preserves_flags`. No memory or stack.
        unsafe {
            core::arch::asm!("smlad {r}, {a}, {b}, {acc}", r = lateout(reg) r, a = in(reg) a,
                b = in(reg) b, acc = in(reg) acc, options(pure, nomem, nostack));
        }
        r
    }
    #[cfg(not(agtrl_dsp))]
    {
        smlad_portable(a, b, acc)
    }
}

/// `acc + lo(a)·lo(b) + hi(a)·hi(b)` with the halfwords as signed 16-bit values and a 64-bit
/// accumulator (`SMLALD`): exact, no wrap for any inputs.
#[inline(always)]
pub fn smlald(a: u32, b: u32, acc: i64) -> i64 {
    #[cfg(agtrl_dsp)]
    {
        let mut lo = acc as u32;
        let mut hi = (acc >> 32) as u32;
        // SAFETY: `smlald` reads two registers and the 64-bit accumulator pair and writes the
        // pair; no memory, stack or flags.
        unsafe {
            core::arch::asm!("smlald {lo}, {hi}, {a}, {b}", lo = inout(reg) lo, hi = inout(reg) hi,
                a = in(reg) a, b = in(reg) b, options(pure, nomem, nostack, preserves_flags));
        }
        (u64::from(hi) << 32 | u64::from(lo)) as i64
    }
    #[cfg(not(agtrl_dsp))]
    {
        smlald_portable(a, b, acc)
    }
}

/// `true` where the memory-reading `asm!` kernels are compiled in (Armv7E-M): there
/// [`dot_rows8_layer`], [`dot_rows4_layer`] and [`dot_row1_layer`] run (on aligned inputs),
/// elsewhere they always decline.
pub const MEMORY_KERNELS: bool = cfg!(all(target_arch = "arm", agtrl_dsp));

/// The int8 weight word `w` of channel `c` split into natural-order int16 pairs
/// `(w0, w1)`, `(w2, w3)` as the memory kernels below do it (`SXTB16` ×2, `PKHBT`, `PKHTB`).
#[inline(always)]
fn split_natural_portable(w: &[u8; 4]) -> (u32, u32) {
    let w = u32::from_le_bytes(*w);
    let (e, o) = (sxtb16_portable(w), sxtb16_portable(w.rotate_right(8)));
    (pack_lo(e, o), pack_hi(e, o))
}

/// `bias + Σ_k x[r][k]·w[k]` for each of `N` rows of `4·K4` int16 activations against one
/// int8 weight row, wrapping: the definition the `asm!` kernels' MACs are tested against, in
/// the same pairs (the order does not matter: the sum wraps exactly).
#[inline(always)]
pub fn dot_rows_i16_i8_portable<const N: usize, const K4: usize>(
    x: &[[[i16; 4]; K4]; N],
    w: &[[u8; 4]; K4],
    bias: i32,
) -> [i32; N] {
    let mut acc = [bias; N];
    for (a, row) in acc.iter_mut().zip(x) {
        for (c, wc) in row.iter().zip(w) {
            let (lo, hi) = split_natural_portable(wc);
            let xlo = u32::from(c[0] as u16) | u32::from(c[1] as u16) << 16;
            let xhi = u32::from(c[2] as u16) | u32::from(c[3] as u16) << 16;
            *a = smlad_portable(xhi, hi, smlad_portable(xlo, lo, *a));
        }
    }
    acc
}

/// How [`requant_store_i16`] clamps: the two 16-bit code ranges with zero point 0.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Clamp16 {
    /// `[-32768, 32767]` (`SSAT #16`).
    Full,
    /// `[0, 32767]`, a fused ReLU (`USAT #15`).
    Relu,
}

/// Portable [`requant_store_i16`]: for each `i`, `out[i·stride] = clamp(y)` with
/// `p = acc[i]·m + 2^30`, `c = half + [p < 0]·(−1)`, `y = ((p + c·2^31) >> 32) >> sh` — the
/// folded TFLite requantization for a right shift of `sh + 1` (`half = 2^sh`), see
/// `kernels::Requant`. Slots past the end of `out` are skipped.
#[inline(always)]
pub fn requant_store_i16_portable(
    acc: &[i32],
    (m, half, sh): (i32, i32, u32),
    clamp: Clamp16,
    out: &mut [i16],
    stride: usize,
) {
    for (i, a) in acc.iter().enumerate() {
        let p = i64::from(*a) * i64::from(m) + (1i64 << 30);
        let c = half.wrapping_add((p >> 63) as i32);
        let p = p.wrapping_add(i64::from(c) << 31);
        let y = ((p >> 32) as i32) >> (sh & 31);
        let y = match clamp {
            Clamp16::Full => y.clamp(-32768, 32767),
            Clamp16::Relu => y.clamp(0, 32767),
        };
        if let Some(slot) = i.checked_mul(stride).and_then(|j| out.get_mut(j)) {
            *slot = y as i16;
        }
    }
}

/// Requantizes `acc` (one output channel's accumulators of consecutive rows) and stores
/// them `stride` codes apart in `out`, exactly as [`requant_store_i16_portable`]. On
/// Armv7E-M, when every slot is inside `out` (checked here), one `asm!` loop of 13
/// instructions per output (`LDR`, `SMLAL` and the carry fold, `ASR`, `SSAT` / `USAT`,
/// `STRH`); else the portable loop.
#[inline(always)]
pub fn requant_store_i16(
    acc: &[i32],
    rq: (i32, i32, u32),
    clamp: Clamp16,
    out: &mut [i16],
    stride: usize,
) {
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    {
        // Bounds: the last slot written is (n - 1)·stride.
        let n = acc.len();
        let fits = n == 0
            || (n - 1)
                .checked_mul(stride)
                .is_some_and(|last| last < out.len());
        if fits && sh_ok(rq.2) && stride <= usize::MAX / 4 {
            if n > 0 {
                asm_rows::requant_store(acc, rq, clamp, out, stride);
            }
            return;
        }
    }
    requant_store_i16_portable(acc, rq, clamp, out, stride);
}

/// `ASR` by register reads the shift's low byte: shifts up to 31 mean the same as Rust's.
#[cfg(all(target_arch = "arm", agtrl_dsp))]
#[inline(always)]
fn sh_ok(sh: u32) -> bool {
    sh <= 31
}

/// Octets of rows (`4·K4` int16 activations each; octet `o` is rows `8o..8o + 8`) through
/// `n = w.len()` output channels, one `asm!` block per octet: for each channel `c`, the eight
/// accumulators [`dot_rows_i16_i8_portable`]`(x[o], w[c], bias[c])`, requantized with
/// `rq[c] = (multiplier, shift)` (a right shift: `shift` in `-31..=-1`, multiplier not
/// `i32::MIN`) and clamped as [`requant_store_i16_portable`] does, row `r` stored at
/// `out[c + r·stride]`. `false` (nothing written) when it does not apply: not Armv7E-M, `K4`
/// not 8 or 16 (in_features 32 / 64), no octet or no channel, a short or misaligned buffer, or
/// a channel whose requantization is not such a right shift. Everything is checked once per
/// call, before the first block.
///
/// Per four inputs of a channel: one `LDR` of the weight word, `SXTB16` ×2 + `PKHBT` + `PKHTB`
/// to natural int16 pairs, then per row one `LDRD` of four activations and two `SMLAD` — 29
/// instructions per 32 MACs; the bias is the first `SMLAD`'s addend. Then per output 10
/// instructions (`SMULL` in the accumulator's own register, the carry fold, `ASR`,
/// `SSAT`/`USAT`, `STRH`), and about 40 per channel and octet for its parameters and pointers.
// Not inlined: one copy of each unrolled block per shape, shared by every caller.
#[inline(never)]
pub fn dot_rows8_layer<const K4: usize>(
    x: &[[[[i16; 4]; K4]; 8]],
    w: &[[[u8; 4]; K4]],
    bias: &[i32],
    rq: &[[i32; 2]],
    clamp: Clamp16,
    out: &mut [i16],
    stride: usize,
) -> bool {
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    {
        let (n, rows) = (w.len(), 8 * x.len());
        let aligned = (x.as_ptr() as usize
            | w.as_ptr() as usize
            | bias.as_ptr() as usize
            | rq.as_ptr() as usize)
            .is_multiple_of(4);
        // The last slot written: channel n − 1 of row 8·octets − 1.
        let fits = n >= 1
            && rows >= 8
            && bias.len() >= n
            && rq.len() >= n
            && stride <= usize::MAX / 16 / rows
            && (n - 1) + (rows - 1) * stride < out.len();
        let shifts_ok = rq
            .iter()
            .take(n)
            .all(|[m, s]| *m != i32::MIN && (-31..=-1).contains(s));
        if !(aligned && fits && shifts_ok) {
            return false;
        }
        let base = out.as_mut_ptr();
        for (o, xo) in x.iter().enumerate() {
            // In bounds: 8·o·stride <= (rows − 8)·stride < out.len() (checked above).
            let out_o = base.wrapping_add(8 * o * stride);
            let mut state = [
                xo.as_ptr() as u32,
                w.as_ptr() as u32,
                bias.as_ptr() as u32,
                rq.as_ptr() as u32,
                out_o as u32,
                (2 * stride) as u32,
                n as u32,
            ];
            if !asm_rows::dot_rows8_layer::<K4>(&mut state, clamp) {
                return false;
            }
        }
        true
    }
    #[cfg(not(all(target_arch = "arm", agtrl_dsp)))]
    {
        let _ = (x, w, bias, rq, clamp, out, stride);
        false
    }
}

/// [`dot_rows8_layer`] for a quad of rows (row `r < 4` of channel `c` at `out[c + r·stride]`):
/// the FFN's four-row calls.
// Not inlined: one copy of each unrolled block per shape, shared by every caller.
#[inline(never)]
pub fn dot_rows4_layer<const K4: usize>(
    x: &[[[i16; 4]; K4]; 4],
    w: &[[[u8; 4]; K4]],
    bias: &[i32],
    rq: &[[i32; 2]],
    clamp: Clamp16,
    out: &mut [i16],
    stride: usize,
) -> bool {
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    {
        let n = w.len();
        let aligned = (x.as_ptr() as usize
            | w.as_ptr() as usize
            | bias.as_ptr() as usize
            | rq.as_ptr() as usize)
            .is_multiple_of(4);
        let fits = n >= 1
            && bias.len() >= n
            && rq.len() >= n
            && stride <= usize::MAX / 16
            && (n - 1) + 3 * stride < out.len();
        let shifts_ok = rq
            .iter()
            .take(n)
            .all(|[m, s]| *m != i32::MIN && (-31..=-1).contains(s));
        if !(aligned && fits && shifts_ok) {
            return false;
        }
        let mut state = [
            x.as_ptr() as u32,
            w.as_ptr() as u32,
            bias.as_ptr() as u32,
            rq.as_ptr() as u32,
            out.as_mut_ptr() as u32,
            (2 * stride) as u32,
            n as u32,
        ];
        asm_rows::dot_rows4_layer::<K4>(&mut state, clamp)
    }
    #[cfg(not(all(target_arch = "arm", agtrl_dsp)))]
    {
        let _ = (x, w, bias, rq, clamp, out, stride);
        false
    }
}

/// One row of `4·K4` int16 activations through `n = w.len()` output channels, each
/// requantized (`rq[c]` a right shift, as in [`dot_rows8_layer`]), clamped and stored at
/// `out[c]`: the last layer's single rows. The row is first repacked as `(x0, x2), (x1, x3)`
/// pairs so that each weight word needs only `SXTB16` ×2 (no `PKH`): 6 instructions per 4
/// MACs. `false` (nothing written) when the `asm!` block does not apply (as for
/// [`dot_rows8_layer`]).
// Not inlined: one copy of each unrolled block per shape, shared by every caller.
#[inline(never)]
pub fn dot_row1_layer<const K4: usize>(
    x: &[[i16; 4]; K4],
    w: &[[[u8; 4]; K4]],
    bias: &[i32],
    rq: &[[i32; 2]],
    clamp: Clamp16,
    out: &mut [i16],
) -> bool {
    #[cfg(all(target_arch = "arm", agtrl_dsp))]
    {
        let n = w.len();
        let fits = n >= 1 && bias.len() >= n && rq.len() >= n && out.len() >= n;
        let aligned = (rq.as_ptr() as usize).is_multiple_of(4);
        let shifts_ok = rq
            .iter()
            .take(n)
            .all(|[m, s]| *m != i32::MIN && (-31..=-1).contains(s));
        if !(fits && aligned && shifts_ok && (K4 == 8 || K4 == 16)) {
            return false;
        }
        let mut pairs = [[0u32; 2]; K4];
        for (p, c) in pairs.iter_mut().zip(x) {
            let [a, b, d, e] = c.map(|v| u32::from(v as u16));
            *p = [a | d << 16, b | e << 16];
        }
        let state = [
            pairs.as_ptr() as u32,
            w.as_ptr() as u32,
            bias.as_ptr() as u32,
            rq.as_ptr() as u32,
            out.as_mut_ptr() as u32,
            n as u32,
        ];
        asm_rows::dot_row1_layer::<K4>(&state, clamp)
    }
    #[cfg(not(all(target_arch = "arm", agtrl_dsp)))]
    {
        let _ = (x, w, bias, rq, clamp, out);
        false
    }
}

/// The memory-reading kernels (Armv7E-M only). See [`dot_rows8_layer`].
#[cfg(all(target_arch = "arm", agtrl_dsp))]
mod asm_rows {
    /// Weight word `s` of the row at `r1` split into `(w0, w1)` → r4, `(w2, w3)` → r5, with r2
    /// as the temporary.
    #[rustfmt::skip]
    macro_rules! split {
        ($s:literal) => {
            concat!(
                "ldr r2, [r1, #(4*", $s, ")]\n",
                "sxtb16 r5, r2\n",
                "sxtb16 r2, r2, ror #8\n",
                "pkhbt r4, r5, r2, lsl #16\n",
                "pkhtb r5, r2, r5, asr #16\n",
            )
        };
    }
    /// Row `r` (byte stride `rs`) at step `s`: `LDRD` of activations `4s..4s+4` into r2/r3,
    /// two `SMLAD` into `acc`, the first one adding to `init` (the bias register at step 0).
    #[rustfmt::skip]
    macro_rules! row {
        ($s:literal, $rs:literal, $r:literal, $acc:literal, $init:literal) => {
            concat!(
                "ldrd r2, r3, [r0, #(8*", $s, "+", $rs, "*", $r, ")]\n",
                "smlad ", $acc, ", r2, r4, ", $init, "\n",
                "smlad ", $acc, ", r3, r5, ", $acc, "\n",
            )
        };
    }
    /// One step of the 8-row tile (accumulators r6–r12, lr). `first` (step 0) starts every
    /// row from the bias in lr; later steps accumulate into each row's register.
    macro_rules! step8 {
        (first, $rs:literal) => {
            concat!(
                split!(0),
                row!(0, $rs, 0, "r6", "lr"),
                row!(0, $rs, 1, "r7", "lr"),
                row!(0, $rs, 2, "r8", "lr"),
                row!(0, $rs, 3, "r9", "lr"),
                row!(0, $rs, 4, "r10", "lr"),
                row!(0, $rs, 5, "r11", "lr"),
                row!(0, $rs, 6, "r12", "lr"),
                row!(0, $rs, 7, "lr", "lr"),
            )
        };
        ($s:literal, $rs:literal) => {
            concat!(
                split!($s),
                row!($s, $rs, 0, "r6", "r6"),
                row!($s, $rs, 1, "r7", "r7"),
                row!($s, $rs, 2, "r8", "r8"),
                row!($s, $rs, 3, "r9", "r9"),
                row!($s, $rs, 4, "r10", "r10"),
                row!($s, $rs, 5, "r11", "r11"),
                row!($s, $rs, 6, "r12", "r12"),
                row!($s, $rs, 7, "lr", "lr"),
            )
        };
    }
    /// One step of the 4-row tile (accumulators r8, r10, r11, r12; bias in r12).
    macro_rules! step4 {
        (first, $rs:literal) => {
            concat!(
                split!(0),
                row!(0, $rs, 0, "r8", "r12"),
                row!(0, $rs, 1, "r10", "r12"),
                row!(0, $rs, 2, "r11", "r12"),
                row!(0, $rs, 3, "r12", "r12"),
            )
        };
        ($s:literal, $rs:literal) => {
            concat!(
                split!($s),
                row!($s, $rs, 0, "r8", "r8"),
                row!($s, $rs, 1, "r10", "r10"),
                row!($s, $rs, 2, "r11", "r11"),
                row!($s, $rs, 3, "r12", "r12"),
            )
        };
    }
    /// Requantizes the accumulator in register `acc` in place (its low word doubles as the
    /// 64-bit product's low half) and stores it: r0 multiplier, r1 `2^(right-1)`, r2
    /// `right - 1`, r3 output pointer (advanced by r4 bytes), r5 and lr temporaries.
    #[rustfmt::skip]
    macro_rules! requant_one {
        ($acc:literal, $sat:literal) => {
            concat!(
                "smull ", $acc, ", r5, ", $acc, ", r0\n",
                "adds ", $acc, ", ", $acc, ", #0x40000000\n",
                "adc r5, r5, #0\n",
                "add lr, r1, r5, asr #31\n",
                "adds ", $acc, ", ", $acc, ", lr, lsl #31\n",
                "adc r5, r5, lr, asr #1\n",
                "asr r5, r5, r2\n",
                $sat, "\n",
                "strh r5, [r3]\n",
                "add r3, r3, r4\n",
            )
        };
    }
    /// The 8-row layer block (see [`super::dot_rows8_layer`]): accumulators r6–r12 and lr
    /// (r6, r7, r9 pushed and popped: they cannot be named as operands). The loop state lives in a `[u32; 7]` block — `xp, wp, bias, rq, out, 2·stride, n` — whose
    /// address is the first word of the frame; per channel: its bias starts the MACs, its
    /// `(multiplier, shift)` pair becomes `(m, 2^(right-1), right-1)` in registers, the eight
    /// outputs are requantized and stored, and the pointers advance.
    macro_rules! layer8 {
        ($state:ident, $rs:literal, $wstep:literal, [$($s:literal)*], $sat:literal) => {{
            // SAFETY: see `dot_rows8_layer`.
            unsafe {
                core::arch::asm!(
                    "push {{r2, r3, r6, r7, r9}}",
                    "3:",
                    "ldr r5, [sp]",
                    "ldm r5, {{r0, r1, r2}}",
                    "ldr lr, [r2]",
                    step8!(first, $rs),
                    $( step8!($s, $rs), )*
                    "str lr, [sp, #-4]!",
                    "ldr r5, [sp, #4]",
                    "ldr r3, [r5, #12]",
                    "ldrd r0, r2, [r3]",
                    "mvn r2, r2",
                    "mov r1, #1",
                    "lsl r1, r1, r2",
                    "ldr r3, [r5, #16]",
                    "ldr r4, [r5, #20]",
                    requant_one!("r6", $sat),
                    requant_one!("r7", $sat),
                    requant_one!("r8", $sat),
                    requant_one!("r9", $sat),
                    requant_one!("r10", $sat),
                    requant_one!("r11", $sat),
                    requant_one!("r12", $sat),
                    "ldr r6, [sp], #4",
                    requant_one!("r6", $sat),
                    "ldr r5, [sp]",
                    "ldm r5, {{r0, r1, r2, r3, r4}}",
                    concat!("add r1, r1, #", $wstep),
                    "add r2, r2, #4",
                    "add r3, r3, #8",
                    "add r4, r4, #2",
                    "stm r5, {{r0, r1, r2, r3, r4}}",
                    "ldr r0, [r5, #24]",
                    "subs r0, r0, #1",
                    "str r0, [r5, #24]",
                    "bne 3b",
                    "pop {{r2, r3, r6, r7, r9}}",
                    inout("r2") $state.as_mut_ptr() => _,
                    out("r0") _,
                    out("r1") _,
                    out("r3") _,
                    out("r4") _,
                    out("r5") _,
                    out("r8") _,
                    out("r10") _,
                    out("r11") _,
                    out("r12") _,
                    out("lr") _,
                );
            }
        }};
    }
    /// One row through `n` channels (see [`super::dot_row1_layer`]): r0 the row's
    /// activations as `(x0, x2), (x1, x3)` pairs, r1 the weight rows, r10 biases, r11
    /// `(multiplier, shift)` pairs, r12 the outputs (consecutive), lr the channel count.
    #[rustfmt::skip]
    macro_rules! row1_step {
        ($s:literal) => {
            concat!(
                "ldrd r2, r3, [r0, #(8*", $s, ")]\n",
                "ldr r4, [r1, #(4*", $s, ")]\n",
                "sxtb16 r5, r4\n",
                "sxtb16 r4, r4, ror #8\n",
                "smlad r8, r2, r5, r8\n",
                "smlad r8, r3, r4, r8\n",
            )
        };
    }
    macro_rules! row1 {
        ($state:ident, $wstep:literal, [$($s:literal)*], $sat:literal) => {{
            let [xp, wp, bp, rqp, op, n] = *$state;
            // SAFETY: see `dot_row1_layer`.
            unsafe {
                core::arch::asm!(
                    "3:",
                    "ldr r8, [r10], #4",
                    $( row1_step!($s), )*
                    concat!("add r1, r1, #", $wstep),
                    "ldrd r2, r3, [r11], #8",
                    "mvn r3, r3",
                    "mov r4, #1",
                    "lsl r4, r4, r3",
                    "smull r8, r5, r8, r2",
                    "adds r8, r8, #0x40000000",
                    "adc r5, r5, #0",
                    "add r2, r4, r5, asr #31",
                    "adds r8, r8, r2, lsl #31",
                    "adc r5, r5, r2, asr #1",
                    "asr r5, r5, r3",
                    $sat,
                    "strh r5, [r12], #2",
                    "subs lr, lr, #1",
                    "bne 3b",
                    in("r0") xp,
                    inout("r1") wp => _,
                    out("r2") _,
                    out("r3") _,
                    out("r4") _,
                    out("r5") _,
                    out("r8") _,
                    inout("r10") bp => _,
                    inout("r11") rqp => _,
                    inout("r12") op => _,
                    inout("lr") n => _,
                    options(nostack),
                );
            }
        }};
    }
    /// [`layer8!`] for four rows (accumulators r8, r10, r11, r12; no r6 / r7 / r9): the same
    /// state block, the same per-channel steps.
    macro_rules! layer4 {
        ($state:ident, $rs:literal, $wstep:literal, [$($s:literal)*], $sat:literal) => {{
            // SAFETY: see `dot_rows4_layer`.
            unsafe {
                core::arch::asm!(
                    "push {{r2, r3}}",
                    "3:",
                    "ldr r5, [sp]",
                    "ldm r5, {{r0, r1, r2}}",
                    "ldr r12, [r2]",
                    step4!(first, $rs),
                    $( step4!($s, $rs), )*
                    "ldr r5, [sp]",
                    "ldr r3, [r5, #12]",
                    "ldrd r0, r2, [r3]",
                    "mvn r2, r2",
                    "mov r1, #1",
                    "lsl r1, r1, r2",
                    "ldr r3, [r5, #16]",
                    "ldr r4, [r5, #20]",
                    requant_one!("r8", $sat),
                    requant_one!("r10", $sat),
                    requant_one!("r11", $sat),
                    requant_one!("r12", $sat),
                    "ldr r5, [sp]",
                    "ldm r5, {{r0, r1, r2, r3, r4}}",
                    concat!("add r1, r1, #", $wstep),
                    "add r2, r2, #4",
                    "add r3, r3, #8",
                    "add r4, r4, #2",
                    "stm r5, {{r0, r1, r2, r3, r4}}",
                    "ldr r0, [r5, #24]",
                    "subs r0, r0, #1",
                    "str r0, [r5, #24]",
                    "bne 3b",
                    "pop {{r2, r3}}",
                    inout("r2") $state.as_mut_ptr() => _,
                    out("r0") _,
                    out("r1") _,
                    out("r3") _,
                    out("r4") _,
                    out("r5") _,
                    out("r8") _,
                    out("r10") _,
                    out("r11") _,
                    out("r12") _,
                    out("lr") _,
                );
            }
        }};
    }
    /// The store loop of [`super::requant_store_i16`].
    ///
    /// # Safety argument
    /// `acc` is a slice of `n >= 1` words read once each with a post-incremented `LDR`, in
    /// bounds. The caller checked `(n − 1)·stride < out.len()`, so the `n` halfword stores at
    /// `out + 2i·stride` (`i < n`) are inside `out`, which the `&mut` makes exclusive; `2·stride`
    /// does not overflow (`stride <= usize::MAX / 4`). `STRH` needs only 2-byte alignment,
    /// which `&mut [i16]` guarantees. Registers: every one written is an operand; flags are
    /// clobbered (`ADDS`/`SUBS`, no `preserves_flags`); no stack.
    #[inline(always)]
    pub(super) fn requant_store(
        acc: &[i32],
        (m, half, sh): (i32, i32, u32),
        clamp: super::Clamp16,
        out: &mut [i16],
        stride: usize,
    ) {
        macro_rules! store_loop {
            ($sat:literal) => {
                // SAFETY: see above.
                unsafe {
                    core::arch::asm!(
                        "2:",
                        "ldr {a}, [{accp}], #4",
                        "mov {lo}, #0x40000000",
                        "mov {hi}, #0",
                        "smlal {lo}, {hi}, {a}, {m}",
                        "add {a}, {half}, {hi}, asr #31",
                        "adds {lo}, {lo}, {a}, lsl #31",
                        "adc {hi}, {hi}, {a}, asr #1",
                        "asr {hi}, {hi}, {sh}",
                        $sat,
                        "strh {hi}, [{outp}]",
                        "add {outp}, {outp}, {step}",
                        "subs {n}, {n}, #1",
                        "bne 2b",
                        accp = inout(reg) acc.as_ptr() => _,
                        outp = inout(reg) out.as_mut_ptr() => _,
                        n = inout(reg) acc.len() => _,
                        step = in(reg) 2 * stride,
                        m = in(reg) m,
                        half = in(reg) half,
                        sh = in(reg) sh,
                        a = out(reg) _,
                        lo = out(reg) _,
                        hi = out(reg) _,
                        options(nostack),
                    );
                }
            };
        }
        match clamp {
            super::Clamp16::Full => store_loop!("ssat {hi}, #16, {hi}"),
            super::Clamp16::Relu => store_loop!("usat {hi}, #15, {hi}"),
        }
    }

    /// The channel loop of [`super::dot_rows8_layer`] over `state` =
    /// `[xp, wp, bias, rq, out, 2·stride, n]`.
    ///
    /// # Safety argument
    /// The caller ([`super::dot_rows8_layer`]) built `state` from live borrows and checked:
    /// `n >= 1`; `w`, `bias` and `rq` hold at least `n` rows / values / pairs and are 4-byte
    /// aligned (`LDRD` of the pair, `LDRD` of activations); `x` is one aligned octet of rows;
    /// the output pointer is `out + 8o·stride` for octet `o`, and `(n − 1) + (8o + 7)·stride <
    /// out.len()` (the whole call's last slot) with no overflow. Channel `c` (`c < n`)
    /// reads weight row `c` (`4·K4` bytes at `wp + c·4K4`: step `s < K4` reads word `s`),
    /// `bias[c]`, `rq[c]`, and the octet (`x` is `&[[[i16; 4]; K4]; 8]`: step `s` of row `r`
    /// reads bytes `8s + 8K4·r .. + 8`, the last ending at the array's size; the offsets are
    /// assembler constants of the arm that matches `K4`, at most `8·15 + 128·7 = 1016`, inside
    /// `LDRD`'s range); it writes `out[c + r·stride]` for `r < 8`, all in bounds. The counter `n` reaches 0 after exactly `n`
    /// channels (`SUBS` … `BNE`). The block writes only `state` (its own loop variables, a
    /// local the `&mut` makes exclusive), `out` and declared registers; r2, r3, r6, r7, r9
    /// are pushed first and popped last, and one spilled word is reloaded, so `sp` ends as it
    /// began. The Q flag and the condition flags are clobbered.
    // Not inlined into the caller's octet loop: loop peeling would copy the unrolled blocks.
    #[inline(never)]
    pub(super) fn dot_rows8_layer<const K4: usize>(
        state: &mut [u32; 7],
        clamp: super::Clamp16,
    ) -> bool {
        use super::Clamp16::{Full, Relu};
        match (K4, clamp) {
            (8, Full) => layer8!(state, 64, 32, [1 2 3 4 5 6 7], "ssat r5, #16, r5"),
            (8, Relu) => layer8!(state, 64, 32, [1 2 3 4 5 6 7], "usat r5, #15, r5"),
            (16, Full) => layer8!(state, 128, 64,
                [1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "ssat r5, #16, r5"),
            (16, Relu) => layer8!(state, 128, 64,
                [1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "usat r5, #15, r5"),
            _ => return false,
        }
        true
    }

    /// [`dot_rows8_layer`] for one quad of rows (see [`super::dot_rows4_layer`]); the same
    /// safety argument with 4 rows (`out` writes `out[c + r·stride]`, `r < 4`, checked by the
    /// caller as `(n − 1) + 3·stride < out.len()`), r2 and r3 pushed and popped.
    #[inline(always)]
    pub(super) fn dot_rows4_layer<const K4: usize>(
        state: &mut [u32; 7],
        clamp: super::Clamp16,
    ) -> bool {
        use super::Clamp16::{Full, Relu};
        match (K4, clamp) {
            (8, Full) => layer4!(state, 64, 32, [1 2 3 4 5 6 7], "ssat r5, #16, r5"),
            (8, Relu) => layer4!(state, 64, 32, [1 2 3 4 5 6 7], "usat r5, #15, r5"),
            (16, Full) => layer4!(state, 128, 64,
                [1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "ssat r5, #16, r5"),
            (16, Relu) => layer4!(state, 128, 64,
                [1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "usat r5, #15, r5"),
            _ => return false,
        }
        true
    }

    /// The channel loop of [`super::dot_row1_layer`] over `state` =
    /// `[x pairs, wp, bias, rq, out, n]`.
    ///
    /// # Safety argument
    /// The caller ([`super::dot_row1_layer`]) built `state` from live borrows and checked:
    /// `n >= 1`; `w`, `bias`, `rq` hold at least `n` rows / values / pairs and `rq` is 4-byte
    /// aligned (`LDRD`); the pair buffer is an aligned local of `K4` pairs; `out` holds at
    /// least `n` codes. Channel `c` reads pair `s < K4` at `8s` (the buffer), weight word `s`
    /// of row `c` (`wp + c·4K4 + 4s`, inside `w`), `bias[c]` and `rq[c]` (post-incremented
    /// loads), and writes `out[c]` (post-incremented `STRH`, 2-byte aligned as `&mut [i16]`
    /// is). The counter reaches 0 after exactly `n` channels. Registers: all declared; no
    /// stack; the flags and the Q flag are clobbered.
    #[inline(always)]
    pub(super) fn dot_row1_layer<const K4: usize>(state: &[u32; 6], clamp: super::Clamp16) -> bool {
        use super::Clamp16::{Full, Relu};
        match (K4, clamp) {
            (8, Full) => row1!(state, 32, [0 1 2 3 4 5 6 7], "ssat r5, #16, r5"),
            (8, Relu) => row1!(state, 32, [0 1 2 3 4 5 6 7], "usat r5, #15, r5"),
            (16, Full) => row1!(state, 64,
                [0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "ssat r5, #16, r5"),
            (16, Relu) => row1!(state, 64,
                [0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15], "usat r5, #15, r5"),
            _ => return false,
        }
        true
    }
}

/// Portable `SMLALD`.
#[inline(always)]
pub fn smlald_portable(a: u32, b: u32, acc: i64) -> i64 {
    let lo = i64::from(a as u16 as i16) * i64::from(b as u16 as i16);
    let hi = i64::from((a >> 16) as u16 as i16) * i64::from((b >> 16) as u16 as i16);
    acc.wrapping_add(lo).wrapping_add(hi)
}

/// `lo(a) | lo(b) << 16` (`PKHBT a, b, LSL #16`; plain Rust, LLVM selects the instruction).
#[inline(always)]
pub fn pack_lo(a: u32, b: u32) -> u32 {
    (a & 0xFFFF) | (b << 16)
}

/// `hi(a) | hi(b) << 16` (`PKHTB b, a, ASR #16`; plain Rust, LLVM selects the instruction).
#[inline(always)]
pub fn pack_hi(a: u32, b: u32) -> u32 {
    (a >> 16) | (b & 0xFFFF_0000)
}

/// Portable `SXTB16`: bytes 0 and 2 sign-extended to 16 bits each.
#[inline(always)]
pub fn sxtb16_portable(x: u32) -> u32 {
    let lo = u32::from(x as u8 as i8 as i16 as u16);
    let hi = u32::from((x >> 16) as u8 as i8 as i16 as u16);
    lo | hi << 16
}

/// Portable `SMLAD`.
#[inline(always)]
pub fn smlad_portable(a: u32, b: u32, acc: i32) -> i32 {
    let lo = i32::from(a as u16 as i16) * i32::from(b as u16 as i16);
    let hi = i32::from((a >> 16) as u16 as i16) * i32::from((b >> 16) as u16 as i16);
    acc.wrapping_add(lo).wrapping_add(hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The low 32 bits of the crate's SplitMix64 stream: enough for test inputs.
    fn next(s: &mut crate::rng::Rng) -> u32 {
        s.next_u64() as u32
    }

    /// The memory kernels' portable definition equals the scalar wrapping sum, extremes
    /// included.
    #[test]
    fn dot_rows_equal_the_scalar_sum() {
        fn check<const N: usize, const K4: usize>(s: &mut crate::rng::Rng) {
            for t in 0..200 {
                let mut x = [[[0i16; 4]; K4]; N];
                let mut w = [[0u8; 4]; K4];
                for v in x.iter_mut().flatten().flatten() {
                    *v = if t % 4 == 0 { i16::MIN } else { next(s) as i16 };
                }
                for v in w.iter_mut().flatten() {
                    *v = if t % 4 == 0 { 0x80 } else { next(s) as u8 };
                }
                let bias = next(s) as i32;
                let want: [i32; N] = core::array::from_fn(|r| {
                    let xs = x[r].as_flattened();
                    xs.iter().zip(w.as_flattened()).fold(bias, |a, (p, q)| {
                        a.wrapping_add(i32::from(*p) * i32::from(*q as i8))
                    })
                });
                assert_eq!(dot_rows_i16_i8_portable(&x, &w, bias), want);
            }
        }
        let mut s = crate::rng::Rng::new(11);
        check::<8, 8>(&mut s);
        check::<8, 16>(&mut s);
        check::<4, 8>(&mut s);
        check::<4, 16>(&mut s);
        check::<3, 5>(&mut s);
    }

    #[test]
    fn wrappers_match_the_lane_definition() {
        let mut s = crate::rng::Rng::new(7);
        for _ in 0..100_000 {
            let (x, y, acc) = (next(&mut s), next(&mut s), next(&mut s) as i32);
            let b = x.to_le_bytes().map(|v| i32::from(v as i8));
            let c = y.to_le_bytes().map(|v| i32::from(v as i8));
            // sxtb16 / ror 8 split into the even and odd lanes.
            let e = sxtb16(x);
            assert_eq!(
                (e as u16 as i16, (e >> 16) as u16 as i16),
                (b[0] as i16, b[2] as i16)
            );
            let o = sxtb16_ror8(x);
            assert_eq!(
                (o as u16 as i16, (o >> 16) as u16 as i16),
                (b[1] as i16, b[3] as i16)
            );
            // Two smlads over the split lanes = the four-term int8 dot product.
            let d = smlad(
                sxtb16_ror8(x),
                sxtb16_ror8(y),
                smlad(sxtb16(x), sxtb16(y), acc),
            );
            let want = b
                .iter()
                .zip(&c)
                .fold(acc, |a, (p, q)| a.wrapping_add(p * q));
            assert_eq!(d, want);
            // smlad on arbitrary int16 pairs, wrapping.
            let lo = i32::from(x as u16 as i16) * i32::from(y as u16 as i16);
            let hi = i32::from((x >> 16) as u16 as i16) * i32::from((y >> 16) as u16 as i16);
            assert_eq!(smlad(x, y, acc), acc.wrapping_add(lo).wrapping_add(hi));
            assert_eq!(smlad(x, y, acc), smlad_portable(x, y, acc));
            // smlald: the same two products, exact in 64 bits.
            let acc64 = (i64::from(acc) << 20) ^ i64::from(x);
            assert_eq!(smlald(x, y, acc64), acc64 + i64::from(lo) + i64::from(hi));
            assert_eq!(smlald(x, y, acc64), smlald_portable(x, y, acc64));
            assert_eq!(sxtb16(x), sxtb16_portable(x));
            assert_eq!(pack_lo(x, y), (x & 0xFFFF) | ((y & 0xFFFF) << 16));
            assert_eq!(pack_hi(x, y), (x >> 16) | ((y >> 16) << 16));
        }
        // The extremes: -128 · -128 twice plus i32::MAX wraps.
        let m = u32::from_le_bytes([0x80; 4]);
        assert_eq!(
            smlad(sxtb16(m), sxtb16(m), i32::MAX),
            i32::MAX.wrapping_add(2 * 16384)
        );
    }
}
