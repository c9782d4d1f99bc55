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

mod selftest;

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
#[cfg(agtrl_intnorm)]
static MODEL_INTNORM: &[u8] = include_aligned!("model_intnorm.agtrl");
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
fn profile_int8(prec: &str, model: &Model<'_>, rec: &Recorded<'_>, region: &mut u32) -> bool {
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
    // The kernels are the same weights in both int8 files: measured once, for "int8".
    let cases = if prec == "int8" { &cases[..] } else { &[] };
    for &(name, lin, point, relu) in cases {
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
        "AGTRL phases prec={} rows={} k=0 first={} regions={} q={} seq={}",
        prec,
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
    let mut ok = selftest::run();
    let models: &[(&str, &[u8])] = &[
        #[cfg(feature = "f32")]
        ("f32", MODEL_F32),
        #[cfg(agtrl_int8)]
        ("int8", MODEL_INT8),
        #[cfg(agtrl_intnorm)]
        ("int8n", MODEL_INTNORM),
    ];
    if models.is_empty() {
        hprintln!("AGTRL error no model embedded (feature f32 off and no int8 model)");
        ok = false;
    }
    // The kernel-only measurement and the phase profile first (see `profile_int8`).
    for &(prec, bytes) in models {
        if prec == "f32" {
            continue;
        }
        match Model::from_bytes(bytes) {
            Ok(model) => ok &= profile_int8(prec, &model, &r16, &mut region),
            Err(e) => {
                hprintln!("AGTRL error prec={} load: {}", prec, e);
                ok = false;
            }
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
