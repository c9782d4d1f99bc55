//! The start-up self-test: the Armv7E-M `asm!` kernels of `agtrl_core::quant::dsp` against
//! their portable definitions on seeded random inputs, before any policy step runs. Each check
//! prints one `AGTRL dsp-selftest` line; [`run`] is `true` when every check passed (and, on
//! targets without the memory kernels, every such kernel declined).

use cortex_m_semihosting::hprintln;

/// The DSP wrappers of `agtrl_core::quant::dsp` (inline `SXTB16` / `SMLAD` / `SMLALD` on this target)
/// against their portable definitions on 100 000 pseudo-random inputs; prints one line.
/// Never inlined: its test buffers (several KiB) live in its own frame, popped before the
/// policy steps, so the whole-run stack measurement does not count them.
#[inline(never)]
pub fn run() -> bool {
    use agtrl_core::quant::dsp::{
        smlad, smlad_portable, smlald, smlald_portable, sxtb16, sxtb16_portable, sxtb16_ror8,
    };
    let mut rng = agtrl_core::rng::Rng::new(6);
    let mut bad = 0u32;
    let n = 100_000u32;
    for _ in 0..n {
        let (x, y, acc) = (rng.next_u32(), rng.next_u32(), rng.next_u32() as i32);
        bad += u32::from(sxtb16(x) != sxtb16_portable(x));
        bad += u32::from(sxtb16_ror8(x) != sxtb16_portable(x.rotate_right(8)));
        bad += u32::from(smlad(x, y, acc) != smlad_portable(x, y, acc));
        let acc64 = i64::from(acc) << 16 ^ i64::from(x);
        bad += u32::from(smlald(x, y, acc64) != smlald_portable(x, y, acc64));
    }
    hprintln!("AGTRL dsp-selftest inputs={} mismatches={}", n, bad);
    let (layer_runs, layer_bad) = {
        let (a, b) = layer_selftest::<8>(&mut rng);
        let (c, d) = layer_selftest::<16>(&mut rng);
        (a + c, b + d)
    };
    hprintln!(
        "AGTRL dsp-selftest kernel=dot_rows8_layer,dot_rows4_layer asm-runs={} mismatches={}",
        layer_runs,
        layer_bad
    );
    let (row1_runs, row1_bad) = {
        let (a, b) = row1_selftest::<8>(&mut rng);
        let (c, d) = row1_selftest::<16>(&mut rng);
        (a + c, b + d)
    };
    hprintln!(
        "AGTRL dsp-selftest kernel=dot_row1_layer asm-runs={} mismatches={}",
        row1_runs,
        row1_bad
    );
    let store_bad = requant_store_selftest(&mut rng);
    hprintln!(
        "AGTRL dsp-selftest kernel=requant_store_i16 trials={} mismatches={}",
        STORE_TRIALS,
        store_bad
    );
    // Where the memory kernels are not compiled in (thumbv6m) they must decline every call.
    let on = u32::from(agtrl_core::quant::dsp::MEMORY_KERNELS);
    bad == 0
        && layer_bad == 0
        && row1_bad == 0
        && store_bad == 0
        && layer_runs == on * 2 * LAYER_TRIALS
        && row1_runs == on * 2 * LAYER_TRIALS
}

/// Random calls per shape in [`layer_selftest`].
const LAYER_TRIALS: u32 = 100;
/// Most channels per call in [`layer_selftest`].
const LAYER_CHANNELS: usize = 12;

/// Weight rows, biases and `(multiplier, shift)` pairs with the alignment the layer kernel
/// needs.
#[repr(C, align(8))]
struct LayerParams<const K4: usize> {
    w: [[[u8; 4]; K4]; LAYER_CHANNELS],
    bias: [i32; LAYER_CHANNELS],
    rq: [[i32; 2]; LAYER_CHANNELS],
}

/// Two aligned octets of rows (a multi-octet call of `dot_rows8_layer`).
#[repr(C, align(8))]
struct Octets<const K4: usize>([[[[i16; 4]; K4]; 8]; 2]);

/// `dot_rows8_layer` (the whole channel loop of one octet of rows in one `asm!` block) and
/// `dot_rows4_layer` (the same for its first four rows) against the portable tile and store
/// per channel, on 1..=12 random channels with shifts
/// -31..=-1, both clamps and strides `n..=n+40`; then the same call with one channel's shift
/// made non-negative, which the kernel must decline. Returns (asm runs, mismatches).
fn layer_selftest<const K4: usize>(rng: &mut agtrl_core::rng::Rng) -> (u32, u32) {
    use agtrl_core::quant::dsp::{
        Clamp16, dot_rows_i16_i8_portable, dot_rows4_layer, dot_rows8_layer,
        requant_store_i16_portable,
    };
    let mut t = Tile::<8, K4> {
        x: [[[0; 4]; K4]; 8],
        spare: [0; 4],
        w: [[0; 4]; K4],
    };
    let mut p = LayerParams::<K4> {
        w: [[[0; 4]; K4]; LAYER_CHANNELS],
        bias: [0; LAYER_CHANNELS],
        rq: [[0; 2]; LAYER_CHANNELS],
    };
    let (mut runs, mut runs4, mut bad) = (0u32, 0u32, 0u32);
    let mut got = [0i16; 8 * (LAYER_CHANNELS + 40)];
    let mut want = [0i16; 8 * (LAYER_CHANNELS + 40)];
    for trial in 0..LAYER_TRIALS {
        for v in t.x.iter_mut().flatten().flatten() {
            *v = rng.next_u32() as i16;
        }
        for v in p.w.iter_mut().flatten().flatten() {
            *v = rng.next_u32() as u8;
        }
        for (b, rq) in p.bias.iter_mut().zip(p.rq.iter_mut()) {
            *b = rng.next_u32() as i32 >> (rng.next_u32() % 8);
            *rq = [
                (1 << 30) | (rng.next_u32() as i32 & 0x3FFF_FFFF),
                -1 - (rng.next_u32() % 31) as i32,
            ];
        }
        let n = 1 + (rng.next_u32() as usize % LAYER_CHANNELS);
        let stride = n + (rng.next_u32() % 41) as usize;
        let len = (n - 1) + 7 * stride + 1;
        let clamp = if trial % 2 == 0 {
            Clamp16::Full
        } else {
            Clamp16::Relu
        };
        got.fill(0x2468);
        want.fill(0x2468);
        let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
        let ran = dot_rows8_layer(
            core::slice::from_ref(&t.x),
            w,
            b,
            rq,
            clamp,
            &mut got[..len],
            stride,
        );
        runs += u32::from(ran);
        for c in 0..n {
            let acc = dot_rows_i16_i8_portable(&t.x, &p.w[c], p.bias[c]);
            let right = p.rq[c][1].unsigned_abs();
            let q = (p.rq[c][0], 1i32 << (right - 1), right - 1);
            requant_store_i16_portable(&acc, q, clamp, &mut want[c..len], stride);
        }
        bad += u32::from(ran && got != want);
        // The quad kernel on the first four rows, same channels.
        if let Some(x4) = t.x.first_chunk::<4>() {
            let len4 = (n - 1) + 3 * stride + 1;
            got.fill(0x2468);
            want.fill(0x2468);
            let ran4 = dot_rows4_layer(x4, w, b, rq, clamp, &mut got[..len4], stride);
            runs4 += u32::from(ran4);
            for c in 0..n {
                let acc = dot_rows_i16_i8_portable(x4, &p.w[c], p.bias[c]);
                let right = p.rq[c][1].unsigned_abs();
                let q = (p.rq[c][0], 1i32 << (right - 1), right - 1);
                requant_store_i16_portable(&acc, q, clamp, &mut want[c..len4], stride);
            }
            bad += u32::from(ran4 != ran || (ran4 && got != want));
        }
        // A channel with a left shift: the kernel must not run (and write nothing).
        p.rq[n - 1][1] = 0;
        let before = got;
        let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
        bad += u32::from(dot_rows8_layer(
            core::slice::from_ref(&t.x),
            w,
            b,
            rq,
            clamp,
            &mut got[..len],
            stride,
        ));
        bad += u32::from(got != before);
    }
    // Two octets in one call (the second the first's rows reversed): row r of octet o at
    // out[c + (8o + r)·stride].
    let mut two = Octets::<K4>([t.x; 2]);
    two.0[1].reverse();
    let n = 5;
    let stride = n + 3;
    let len = (n - 1) + 15 * stride + 1;
    let mut got2 = [0x1111i16; 16 * (LAYER_CHANNELS + 3)];
    let mut want2 = got2;
    for rq in p.rq.iter_mut() {
        rq[1] = -1 - (rng.next_u32() % 31) as i32;
    }
    let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
    let ran = dot_rows8_layer(&two.0, w, b, rq, Clamp16::Full, &mut got2[..len], stride);
    for (o, xo) in two.0.iter().enumerate() {
        for c in 0..n {
            let acc = dot_rows_i16_i8_portable(xo, &p.w[c], p.bias[c]);
            let right = p.rq[c][1].unsigned_abs();
            let q = (p.rq[c][0], 1i32 << (right - 1), right - 1);
            let at = c + 8 * o * stride;
            requant_store_i16_portable(&acc, q, Clamp16::Full, &mut want2[at..len], stride);
        }
    }
    bad += u32::from(ran != agtrl_core::quant::dsp::MEMORY_KERNELS || (ran && got2 != want2));
    // A view one i16 into the activations is misaligned: the block must decline.
    let flat = t.x.as_flattened().as_flattened();
    if let Some(x) = flat.get(1..).and_then(|v| {
        v.as_chunks::<4>()
            .0
            .as_chunks::<K4>()
            .0
            .as_chunks::<8>()
            .0
            .first()
    }) {
        let n = 3;
        let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
        let x = core::slice::from_ref(x);
        bad += u32::from(dot_rows8_layer(x, w, b, rq, Clamp16::Full, &mut got, n));
    }
    let _ = (t.w, t.spare);
    (runs.min(runs4), bad + runs.abs_diff(runs4))
}

/// `dot_row1_layer` (one row through every channel in one `asm!` block) against the
/// portable dot product and store per channel, on 1..=12 random channels, shifts -31..=-1 and
/// both clamps; then with one left shift, which it must decline. Returns (asm runs,
/// mismatches).
fn row1_selftest<const K4: usize>(rng: &mut agtrl_core::rng::Rng) -> (u32, u32) {
    use agtrl_core::quant::dsp::{
        Clamp16, dot_row1_layer, dot_rows_i16_i8_portable, requant_store_i16_portable,
    };
    let mut x = [[[0i16; 4]; K4]; 1];
    let mut p = LayerParams::<K4> {
        w: [[[0; 4]; K4]; LAYER_CHANNELS],
        bias: [0; LAYER_CHANNELS],
        rq: [[0; 2]; LAYER_CHANNELS],
    };
    let (mut runs, mut bad) = (0u32, 0u32);
    for trial in 0..LAYER_TRIALS {
        for v in x.iter_mut().flatten().flatten() {
            *v = if trial % 5 == 0 {
                i16::MIN
            } else {
                rng.next_u32() as i16
            };
        }
        for v in p.w.iter_mut().flatten().flatten() {
            *v = rng.next_u32() as u8;
        }
        for (b, rq) in p.bias.iter_mut().zip(p.rq.iter_mut()) {
            *b = rng.next_u32() as i32 >> (rng.next_u32() % 8);
            *rq = [
                (1 << 30) | (rng.next_u32() as i32 & 0x3FFF_FFFF),
                -1 - (rng.next_u32() % 31) as i32,
            ];
        }
        let n = 1 + (rng.next_u32() as usize % LAYER_CHANNELS);
        let clamp = if trial % 2 == 0 {
            Clamp16::Full
        } else {
            Clamp16::Relu
        };
        let mut got = [0x1357i16; LAYER_CHANNELS + 1];
        let mut want = got;
        let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
        let ran = dot_row1_layer(&x[0], w, b, rq, clamp, &mut got[..n]);
        runs += u32::from(ran);
        for c in 0..n {
            let acc = dot_rows_i16_i8_portable(&x, &p.w[c], p.bias[c]);
            let right = p.rq[c][1].unsigned_abs();
            let q = (p.rq[c][0], 1i32 << (right - 1), right - 1);
            requant_store_i16_portable(&acc, q, clamp, &mut want[c..=c], 1);
        }
        bad += u32::from(ran && got != want);
        p.rq[n - 1][1] = 0;
        let before = got;
        let (w, b, rq) = (&p.w[..n], &p.bias[..n], &p.rq[..n]);
        bad += u32::from(dot_row1_layer(&x[0], w, b, rq, clamp, &mut got[..n]));
        bad += u32::from(got != before);
    }
    (runs, bad)
}

/// Random store calls in [`requant_store_selftest`].
const STORE_TRIALS: u32 = 2000;

/// `requant_store_i16` (an `asm!` loop on this target) against its portable definition on
/// random accumulators (a quarter of them extremes), multipliers, shifts 1..=31, both clamps,
/// row counts 1..=16 and strides 1..=80, into a buffer with guard slots that must stay
/// untouched; also a call whose last slot would fall outside the buffer (the portable
/// fallback, which skips it). Returns the number of mismatches.
fn requant_store_selftest(rng: &mut agtrl_core::rng::Rng) -> u32 {
    use agtrl_core::quant::dsp::{Clamp16, requant_store_i16, requant_store_i16_portable};
    let mut bad = 0u32;
    let mut acc = [0i32; 16];
    let mut got = [0i16; 16 * 80 + 8];
    let mut want = [0i16; 16 * 80 + 8];
    for trial in 0..STORE_TRIALS {
        let n = 1 + (rng.next_u32() % 16) as usize;
        let stride = 1 + (rng.next_u32() % 80) as usize;
        for a in acc.iter_mut().take(n) {
            *a = match rng.next_u32() % 8 {
                0 => i32::MIN,
                1 => i32::MAX,
                _ => rng.next_u32() as i32,
            };
        }
        let m = (1 << 30) | (rng.next_u32() as i32 & 0x3FFF_FFFF);
        let right = 1 + rng.next_u32() % 31;
        let rq = (m, 1i32 << (right - 1), right - 1);
        let clamp = if trial % 2 == 0 {
            Clamp16::Full
        } else {
            Clamp16::Relu
        };
        got.fill(0x5a5a);
        want.fill(0x5a5a);
        // Every slot in bounds, and (every 8th trial) the last one just outside.
        let len = if trial % 8 == 0 {
            (n - 1) * stride
        } else {
            (n - 1) * stride + 1
        };
        requant_store_i16(&acc[..n], rq, clamp, &mut got[..len], stride);
        requant_store_i16_portable(&acc[..n], rq, clamp, &mut want[..len], stride);
        bad += u32::from(got != want);
    }
    bad
}

/// Activations with the 4-byte alignment the `asm!` kernels need (and one misaligned view).
#[repr(C, align(8))]
struct Tile<const N: usize, const K4: usize> {
    x: [[[i16; 4]; K4]; N],
    spare: [i16; 4],
    w: [[u8; 4]; K4],
}
