//! agtrl-core policy steps on a Cortex-M4F (QEMU `mps2-an386`), reported over semihosting.
//!
//! For each embedded model (f32, and int8 when generated) and each row count R (8, 16), the
//! firmware runs one decision step per recorded observation and prints, per step,
//!
//! ```text
//! AGTRL step prec=f32 rows=16 k=0 region=3 greedy=2 q=3e1c0a2b,...
//! ```
//!
//! with the Q values as raw f32 bits, so the host can compare bit for bit. Each step runs
//! between the marker functions [`agtrl_region_begin`] / [`agtrl_region_end`]; the
//! `insn_count` QEMU plugin counts the instructions of region `region`. Region 0 is empty and
//! measures the marker overhead. The first step of each set also runs on a painted stack to
//! measure the stack a step needs. The image exits through semihosting with status 0 only if
//! every step succeeded.
#![no_std]
#![no_main]

use core::fmt;

use agtrl_core::model::Model;
use agtrl_core::policy::step;
use agtrl_core::scratch::Scratch;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hprintln};

/// Hidden size, FFN width and action capacity of the scratch (the paper's network).
const H: usize = 32;
const FFN: usize = 64;
const A: usize = 8;
/// Largest feature count per row and row count the observation buffers hold.
const MAX_F: usize = 16;
const MAX_ROWS: usize = 16;

/// Bytes with the alignment of `Align` (the `include_bytes!` recipe for weights in flash).
#[repr(C)]
struct AlignedAs<Align, Bytes: ?Sized> {
    _align: [Align; 0],
    bytes: Bytes,
}

macro_rules! include_aligned {
    ($file:expr) => {{
        static ALIGNED: &AlignedAs<u128, [u8]> = &AlignedAs {
            _align: [],
            bytes: *include_bytes!(concat!(env!("AGTRL_FW_DATA_DIR"), "/", $file)),
        };
        &ALIGNED.bytes
    }};
}

#[cfg(feature = "f32")]
static MODEL_F32: &[u8] = include_aligned!("model_f32.agtrl");
#[cfg(agtrl_int8)]
static MODEL_INT8: &[u8] = include_aligned!("model_int8.agtrl");
static OBS_R8: &[u8] = include_aligned!("obs_r8.bin");
static OBS_R16: &[u8] = include_aligned!("obs_r16.bin");

/// Instruction-count marker: the plugin snapshots its counter at this function's first
/// instruction.
#[inline(never)]
#[unsafe(no_mangle)]
pub extern "C" fn agtrl_region_begin() {
    // SAFETY: a `nop` touches no memory or registers; the asm block only keeps the call.
    unsafe { core::arch::asm!("nop", options(nomem, nostack, preserves_flags)) };
}

/// Instruction-count marker: closes the region opened by [`agtrl_region_begin`].
#[inline(never)]
#[unsafe(no_mangle)]
pub extern "C" fn agtrl_region_end() {
    // SAFETY: as above; two nops make the body differ from `agtrl_region_begin`, so the two
    // functions can never be merged into one address.
    unsafe { core::arch::asm!("nop", "nop", options(nomem, nostack, preserves_flags)) };
}

/// Recorded observations: `b"AGOB"`, version 1, K, R, F, then K × (R·F f32, R u64), LE.
struct Recorded<'a> {
    bytes: &'a [u8],
    steps: usize,
    rows: usize,
    feat_dim: usize,
}

fn le_u32(b: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(b.get(at..at + 4)?.try_into().ok()?))
}

impl<'a> Recorded<'a> {
    fn parse(bytes: &'a [u8]) -> Option<Self> {
        if bytes.get(..4)? != b"AGOB" || le_u32(bytes, 4)? != 1 {
            return None;
        }
        let (steps, rows, feat_dim) = (
            le_u32(bytes, 8)? as usize,
            le_u32(bytes, 12)? as usize,
            le_u32(bytes, 16)? as usize,
        );
        let record = rows * feat_dim * 4 + rows * 8;
        let fits = feat_dim <= MAX_F && rows <= MAX_ROWS;
        (bytes.len() == 20 + steps * record && fits).then_some(Self {
            bytes,
            steps,
            rows,
            feat_dim,
        })
    }

    /// Copies record `k` into `obs` (`rows·feat_dim`) and `allow` (`rows`).
    fn load(&self, k: usize, obs: &mut [f32], allow: &mut [u64]) -> Option<()> {
        let n = self.rows * self.feat_dim;
        let mut at = 20 + k * (n * 4 + self.rows * 8);
        for o in obs.iter_mut().take(n) {
            *o = f32::from_bits(le_u32(self.bytes, at)?);
            at += 4;
        }
        for m in allow.iter_mut().take(self.rows) {
            *m = u64::from_le_bytes(self.bytes.get(at..at + 8)?.try_into().ok()?);
            at += 8;
        }
        Some(())
    }
}

/// Q values as comma-separated f32 bit patterns.
struct Bits<'a>(&'a [f32]);

impl fmt::Display for Bits<'_> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, v) in self.0.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            write!(f, "{:08x}", v.to_bits())?;
        }
        Ok(())
    }
}

mod stack {
    //! Stack painting: fill the free stack with a pattern, run, find the deepest overwritten
    //! word. The free stack is `[__sheap, sp)`: cortex-m-rt puts the stack at the top of RAM,
    //! growing down towards the end of the static data (`__sheap`; this image has no heap).
    const PAINT: u32 = 0xA5A5_5A5A;
    /// Bytes left unpainted just below the stack pointer read in [`paint`] (its own frame),
    /// so a reported depth is exact to within this much.
    const MARGIN: usize = 64;

    unsafe extern "C" {
        static __sheap: u32;
        static _stack_start: u32;
    }

    fn bottom() -> usize {
        // SAFETY: only the address of the linker symbol is taken, never its value.
        (&raw const __sheap) as usize
    }

    /// The initial stack pointer (top of RAM).
    pub fn top() -> usize {
        // SAFETY: as above, the address only.
        (&raw const _stack_start) as usize
    }

    /// Paints the free stack below the caller; returns the stack pointer at the call.
    #[inline(never)]
    pub fn paint() -> usize {
        let sp = cortex_m::register::msp::read() as usize;
        let mut a = bottom();
        while a < sp - MARGIN {
            // SAFETY: [__sheap, sp - MARGIN) is RAM that nothing uses (no heap; the stack
            // is above sp); word-aligned since both ends are.
            unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
            a += 4;
        }
        sp
    }

    /// Lowest address written since the last [`paint`].
    pub fn lowest_touched() -> usize {
        let mut a = bottom();
        // SAFETY: reads of the painted RAM region, word-aligned, within RAM.
        while unsafe { core::ptr::read_volatile(a as *const u32) } == PAINT {
            a += 4;
        }
        a
    }
}

/// The measured call: never inlined, so its whole frame lies below the painted stack pointer.
#[inline(never)]
fn measured_step<'s, const R: usize>(
    model: &Model<'_>,
    obs: &[f32],
    allow: &[u64],
    scratch: &'s mut Scratch<R, H, FFN, A>,
) -> Result<agtrl_core::policy::StepOutput<'s>, agtrl_core::error::StepError> {
    step(model, obs, allow, None, scratch)
}

/// Runs every recorded step of `rec` through `model`; prints one line per step.
fn run_set<const R: usize>(
    prec: &str,
    model: &Model<'_>,
    rec: &Recorded<'_>,
    scratch: &mut Scratch<R, H, FFN, A>,
    region: &mut u32,
) -> bool {
    let mut obs = [0f32; MAX_ROWS * MAX_F];
    let mut allow = [0u64; MAX_ROWS];
    let n = rec.rows * rec.feat_dim;
    let mut ok = true;
    for k in 0..rec.steps {
        if rec.load(k, &mut obs, &mut allow).is_none() {
            hprintln!(
                "AGTRL error prec={} rows={} k={} bad record",
                prec,
                rec.rows,
                k
            );
            return false;
        }
        let painted_sp = (k == 0).then(stack::paint);
        agtrl_region_begin();
        let out = measured_step(model, &obs[..n], &allow[..rec.rows], scratch);
        agtrl_region_end();
        let lowest = stack::lowest_touched();
        let this = *region;
        *region += 1;
        match out {
            Ok(out) => hprintln!(
                "AGTRL step prec={} rows={} k={} region={} greedy={} q={}",
                prec,
                rec.rows,
                k,
                this,
                out.greedy,
                Bits(out.q)
            ),
            Err(e) => {
                hprintln!(
                    "AGTRL error prec={} rows={} k={} step: {}",
                    prec,
                    rec.rows,
                    k,
                    e
                );
                ok = false;
            }
        }
        if let Some(sp) = painted_sp {
            hprintln!(
                "AGTRL stack prec={} rows={} bytes={}",
                prec,
                rec.rows,
                sp.saturating_sub(lowest)
            );
        }
    }
    ok
}

/// The DSP wrappers of `agtrl_core::quant::dsp` (inline `SXTB16` / `SMLAD` / `SMLALD` on this target)
/// against their portable definitions on 100 000 pseudo-random inputs; prints one line.
/// Never inlined: its test buffers (several KiB) live in its own frame, popped before the
/// policy steps, so the whole-run stack measurement does not count them.
#[inline(never)]
fn dsp_selftest() -> bool {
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

/// Seed of the kernel-only measurement's activations (the host draws the same).
const KERNEL_SEED: u64 = 4242;
/// Rows of the kernel-only measurement and of the phase profile.
const PROFILE_ROWS: usize = 16;

/// Activation buffers for the kernel-only measurement, 4-byte aligned like the step's scratch.
#[repr(C, align(8))]
struct KernelBufs {
    x: [i16; PROFILE_ROWS * FFN],
    y: [i16; PROFILE_ROWS * FFN],
}

/// FNV-1a over the codes (a compact fingerprint the host recomputes).
fn fnv(codes: &[i16]) -> u32 {
    codes.iter().fold(0x811c_9dc5u32, |h, c| {
        c.to_le_bytes()
            .iter()
            .fold(h, |h, b| (h ^ u32::from(*b)).wrapping_mul(0x0100_0193))
    })
}

/// The int8 linear kernel alone (`LinearQ::requant_i16`: MACs, requantization, store) on
/// layer 0's linear1 (16 × 32 → 64, fused ReLU) and linear2 (16 × 64 → 32), one marker-
/// bracketed call each on seeded random activations; then one int8 forward pass of the first
/// R = 16 record through `QModel::forward_probed` with every phase between its own markers.
/// Runs before the policy steps (its ~10 KiB of buffers live on the stack of this
/// never-inlined call, which the steps' painted-stack measurement does not see).
#[inline(never)]
fn profile_int8(model: &Model<'_>, rec: &Recorded<'_>, region: &mut u32) -> bool {
    use agtrl_core::quant::{ActPoint, Int8Scratch, LayerPoint, OutCodes, Phase};
    let Some(q) = model.int8() else {
        return true;
    };
    let Some(layer) = q.layer(0) else {
        hprintln!("AGTRL error profile: no layer 0");
        return false;
    };
    let mut rng = agtrl_core::rng::Rng::new(KERNEL_SEED);
    let mut b = KernelBufs {
        x: [0; PROFILE_ROWS * FFN],
        y: [0; PROFILE_ROWS * FFN],
    };
    for v in b.x.iter_mut() {
        *v = rng.next_u32() as i16;
    }
    let cases = [
        (
            "linear1",
            &layer.linear1.linear,
            LayerPoint::FfnHidden,
            true,
        ),
        ("linear2", &layer.linear2.linear, LayerPoint::FfnOut, false),
    ];
    for (name, lin, point, relu) in cases {
        let a = q.activation(ActPoint::Layer(0, point));
        let (k, n) = (lin.in_features, lin.out_features);
        let x = b.x.get(..PROFILE_ROWS * k).unwrap_or(&[]);
        let mut out = OutCodes {
            buf: &mut b.y,
            stride: n,
            zero_point: a.zero_point,
            lo: if relu { a.zero_point } else { a.qmin() },
            hi: a.qmax(),
        };
        agtrl_region_begin();
        lin.requant_i16(x, PROFILE_ROWS, 0..n, &mut out);
        agtrl_region_end();
        hprintln!(
            "AGTRL kernel name={} rows={} in={} out={} region={} macs={} sum={:08x}",
            name,
            PROFILE_ROWS,
            k,
            n,
            *region,
            PROFILE_ROWS * k * n,
            fnv(b.y.get(..PROFILE_ROWS * n).unwrap_or(&[]))
        );
        *region += 1;
    }

    // One forward pass, phase by phase: each probe call closes the running phase's region
    // and opens the next one's; the letters name the regions in order.
    let mut obs = [0f32; MAX_ROWS * MAX_F];
    let mut allow = [0u64; MAX_ROWS];
    if rec.rows != PROFILE_ROWS || rec.load(0, &mut obs, &mut allow).is_none() {
        hprintln!("AGTRL error profile: no R = 16 record");
        return false;
    }
    let mut scratch = Int8Scratch::<PROFILE_ROWS, H, FFN>::new();
    let mut res = ([[0f32; H]; PROFILE_ROWS], [[0f32; H]; PROFILE_ROWS]);
    let mut qv = [0f32; A];
    let n_act = model.config().n_actions.min(A);
    let mut seq = [0u8; 512];
    let mut len = 0usize;
    let mut cur = b'R';
    let first = *region;
    agtrl_region_begin();
    let ok = q
        .forward_probed(
            &obs[..rec.rows * rec.feat_dim],
            &allow[..rec.rows],
            &mut scratch,
            (&mut res.0, &mut res.1),
            &mut qv[..n_act],
            &mut |p| {
                agtrl_region_end();
                if let Some(slot) = seq.get_mut(len) {
                    *slot = cur;
                }
                len += 1;
                cur = match p {
                    Phase::Embed => b'E',
                    Phase::Dense => b'D',
                    Phase::Attention => b'A',
                    Phase::Softmax => b'S',
                    Phase::Norm => b'N',
                    _ => b'R',
                };
                agtrl_region_begin();
            },
        )
        .is_ok();
    agtrl_region_end();
    if let Some(slot) = seq.get_mut(len) {
        *slot = cur;
    }
    len += 1;
    *region += len as u32;
    let letters = core::str::from_utf8(seq.get(..len).unwrap_or(&[])).unwrap_or("?");
    hprintln!(
        "AGTRL phases rows={} k=0 first={} regions={} q={} seq={}",
        PROFILE_ROWS,
        first,
        len,
        Bits(&qv[..n_act]),
        letters
    );
    ok && len <= seq.len()
}

#[entry]
fn main() -> ! {
    let mut region = 0u32;
    // Region 0: nothing between the markers (the overhead the host subtracts).
    agtrl_region_begin();
    agtrl_region_end();
    hprintln!("AGTRL overhead region={}", region);
    region += 1;

    // Scratch in .bss (counted by llvm-size), not on the stack.
    let s8 = cortex_m::singleton!(: Scratch<8, H, FFN, A> = Scratch::new());
    let s16 = cortex_m::singleton!(: Scratch<16, H, FFN, A> = Scratch::new());
    let (Some(s8), Some(s16)) = (s8, s16) else {
        hprintln!("AGTRL error scratch");
        halt(debug::EXIT_FAILURE)
    };
    let (Some(r8), Some(r16)) = (Recorded::parse(OBS_R8), Recorded::parse(OBS_R16)) else {
        hprintln!("AGTRL error bad observation file");
        halt(debug::EXIT_FAILURE)
    };
    let mut ok = dsp_selftest();
    let models: &[(&str, &[u8])] = &[
        #[cfg(feature = "f32")]
        ("f32", MODEL_F32),
        #[cfg(agtrl_int8)]
        ("int8", MODEL_INT8),
    ];
    if models.is_empty() {
        hprintln!("AGTRL error no model embedded (feature f32 off and no int8 model)");
        ok = false;
    }
    // The kernel-only measurement and the phase profile first (see `profile_int8`).
    #[cfg(agtrl_int8)]
    match Model::from_bytes(MODEL_INT8) {
        Ok(model) => ok &= profile_int8(&model, &r16, &mut region),
        Err(e) => {
            hprintln!("AGTRL error prec=int8 load: {}", e);
            ok = false;
        }
    }
    for &(prec, bytes) in models {
        match Model::from_bytes(bytes) {
            Ok(model) => {
                ok &= run_set(prec, &model, &r8, s8, &mut region);
                ok &= run_set(prec, &model, &r16, s16, &mut region);
            }
            Err(e) => {
                hprintln!("AGTRL error prec={} load: {}", prec, e);
                ok = false;
            }
        }
    }
    // Deepest stack use of the whole run since the last paint (main, run_set and the step).
    hprintln!(
        "AGTRL stack-total bytes={}",
        stack::top().saturating_sub(stack::lowest_touched())
    );
    if ok {
        hprintln!("AGTRL done ok");
        halt(debug::EXIT_SUCCESS)
    } else {
        hprintln!("AGTRL done FAILED");
        halt(debug::EXIT_FAILURE)
    }
}

/// Ends the run through semihosting with `status` (QEMU exits with 0 or 1); on hardware
/// without a debugger attached, sleeps forever.
fn halt(status: debug::ExitStatus) -> ! {
    debug::exit(status);
    loop {
        cortex_m::asm::wfi();
    }
}

#[panic_handler]
fn panic(info: &core::panic::PanicInfo<'_>) -> ! {
    hprintln!("AGTRL panic: {}", info);
    halt(debug::EXIT_FAILURE)
}
