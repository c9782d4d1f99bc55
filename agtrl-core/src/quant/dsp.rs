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
//! This is the only module of agtrl-core with `unsafe`: register-only `asm!` blocks (no memory,
//! no stack), each with its `SAFETY` note.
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
