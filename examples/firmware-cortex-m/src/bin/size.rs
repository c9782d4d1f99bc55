//! Size-only image: agtrl-core, one int8 model and nothing else — no self-test, no second
//! model, no profile, no f32 path. The int-norm model (integer LayerNorm and softmax, so no f32
//! residual buffers) runs through `QModel::forward_int_norm` with an `Int8Scratch` of
//! R = 32 rows in `.bss`; one recorded R = 16 step is printed as the main image prints it
//! (`AGTRL step prec=int8n ...`), so the host checks it bit for bit, and the painted-stack
//! depth of the whole run is reported. Its flash and RAM (`llvm-size`) are recorded in
//! EXPECTED.md under the keys `thumbv7em-size` / `thumbv6m-size`.
//!
//! Built for size (`--profile size --no-default-features --features small`, see README.md):
//! agtrl-core's `small` kernels, a `QModel` with two layer slots, output without `core::fmt`,
//! and frames kept apart (loading, then each step in its own call) so the peak stack is the
//! deepest of them, not their sum.
#![no_std]
#![no_main]

use agtrl_core::format::{Container, Precision};
use agtrl_core::kernels::masked_argmax;
use agtrl_core::le::LeF32;
use agtrl_core::quant::{Int8Scratch, QModel};
use core::cell::RefCell;
use cortex_m::interrupt::Mutex;
use cortex_m_rt::entry;
use cortex_m_semihosting::{debug, hio};

/// Scratch rows (the capacity the size budget is stated for), hidden size, FFN width (also
/// `>= feat_dim`), Q-value capacity.
const R: usize = 32;
const H: usize = 32;
const FFN: usize = 64;
const A: usize = 8;
/// Layer slots of the loaded model: the paper's two blocks (a model with more does not load).
const LAYERS: usize = 2;
/// Largest rows of the recorded observations.
const MAX_ROWS: usize = 16;

#[repr(C)]
struct AlignedAs<Align, Bytes: ?Sized> {
    _align: [Align; 0],
    bytes: Bytes,
}

#[cfg(agtrl_intnorm)]
static MODEL: &[u8] = {
    static ALIGNED: &AlignedAs<u128, [u8]> = &AlignedAs {
        _align: [],
        bytes: *include_bytes!(concat!(env!("AGTRL_FW_DATA_DIR"), "/model_intnorm.agtrl")),
    };
    &ALIGNED.bytes
};
#[cfg(not(agtrl_intnorm))]
static MODEL: &[u8] = &[];
/// One recorded R = 16 step (`agtrl-fw-host gen` writes it beside the full set), 16-byte
/// aligned so that its f32 rows are read in place (no copy on the stack).
static OBS: &[u8] = {
    static ALIGNED: &AlignedAs<u128, [u8]> = &AlignedAs {
        _align: [],
        bytes: *include_bytes!(concat!(env!("AGTRL_FW_DATA_DIR"), "/obs_r16_first.bin")),
    };
    &ALIGNED.bytes
};

/// The scratch, const-initialised in `.bss` (a `singleton!` would build its 11 KiB on the
/// stack first and move it).
static SCRATCH: Mutex<RefCell<Int8Scratch<R, H, FFN>>> =
    Mutex::new(RefCell::new(Int8Scratch::new()));

/// One output line, built in place and written with a single semihosting call: decimal and
/// hex digits by hand, so that no `core::fmt` machinery is linked into the image.
struct Line {
    buf: [u8; 160],
    len: usize,
}

impl Line {
    const fn new() -> Self {
        Self {
            buf: [0; 160],
            len: 0,
        }
    }

    /// Appends `bytes` (dropped past the buffer's end, which no line here reaches).
    fn put(&mut self, bytes: &[u8]) -> &mut Self {
        for &b in bytes {
            if let Some(slot) = self.buf.get_mut(self.len) {
                *slot = b;
                self.len += 1;
            }
        }
        self
    }

    /// `v` in decimal.
    fn dec(&mut self, v: usize) -> &mut Self {
        let mut digits = [0u8; 20];
        let (mut n, mut i) = (v, digits.len());
        loop {
            i -= 1;
            digits[i] = b'0' + (n % 10) as u8;
            n /= 10;
            if n == 0 {
                break;
            }
        }
        self.put(&digits[i..])
    }

    /// `v` as eight lower-case hex digits (what `{:08x}` prints).
    fn hex8(&mut self, v: u32) -> &mut Self {
        let mut digits = [0u8; 8];
        for (i, d) in digits.iter_mut().enumerate() {
            let nib = (v >> (28 - 4 * i)) & 0xf;
            *d = b"0123456789abcdef"[nib as usize];
        }
        self.put(&digits)
    }

    /// Q values as comma-separated f32 bit patterns (what the host compares).
    fn bits(&mut self, q: &[f32]) -> &mut Self {
        for (i, v) in q.iter().enumerate() {
            if i > 0 {
                self.put(b",");
            }
            self.hex8(v.to_bits());
        }
        self
    }

    /// Writes the line and a newline to the host's stdout.
    fn send(&mut self) {
        self.put(b"\n");
        if let Ok(mut out) = hio::hstdout() {
            let _ = out.write_all(self.buf.get(..self.len).unwrap_or(&[]));
        }
        self.len = 0;
    }
}

/// Writes `s` and a newline.
fn say(s: &str) {
    Line::new().put(s.as_bytes()).send();
}

fn le_u32(b: &[u8], at: usize) -> u32 {
    b.get(at..at + 4)
        .and_then(|s| s.try_into().ok())
        .map_or(0, u32::from_le_bytes)
}

/// Stack painting, as in the main image: `[__sheap, sp)` is free (no heap).
mod stack {
    const PAINT: u32 = 0xA5A5_5A5A;
    unsafe extern "C" {
        static __sheap: u32;
        static _stack_start: u32;
    }
    fn bottom() -> usize {
        // SAFETY: only the address of the linker symbol is taken.
        (&raw const __sheap) as usize
    }
    pub fn top() -> usize {
        // SAFETY: as above.
        (&raw const _stack_start) as usize
    }
    #[inline(never)]
    pub fn paint() {
        let sp = cortex_m::register::msp::read() as usize;
        let mut a = bottom();
        while a < sp - 64 {
            // SAFETY: [__sheap, sp - 64) is unused RAM (no heap, the stack is above sp),
            // word-aligned.
            unsafe { core::ptr::write_volatile(a as *mut u32, PAINT) };
            a += 4;
        }
    }
    pub fn lowest_touched() -> usize {
        let mut a = bottom();
        // SAFETY: reads of the painted region, word-aligned, within RAM.
        while unsafe { core::ptr::read_volatile(a as *const u32) } == PAINT {
            a += 4;
        }
        a
    }
}

#[entry]
fn main() -> ! {
    stack::paint();
    let ok = run();
    Line::new()
        .put(b"AGTRL stack-total bytes=")
        .dec(stack::top().saturating_sub(stack::lowest_touched()))
        .send();
    if ok {
        say("AGTRL done ok");
        debug::exit(debug::EXIT_SUCCESS);
    } else {
        say("AGTRL done FAILED");
        debug::exit(debug::EXIT_FAILURE);
    }
    loop {
        cortex_m::asm::wfi();
    }
}

#[inline(never)]
fn run() -> bool {
    // The image has no interrupts; the critical section only hands out the scratch.
    // `try_borrow_mut`: the one borrow cannot fail, and no panic path is linked for it.
    cortex_m::interrupt::free(|cs| {
        SCRATCH
            .borrow(cs)
            .try_borrow_mut()
            .is_ok_and(|mut s| run_with(&mut s))
    })
}

fn run_with(scratch: &mut Int8Scratch<R, H, FFN>) -> bool {
    // The container and the int8 loader directly (what `Model::from_bytes` does for an int8
    // file), so that the f32 loader is not linked in.
    let Ok(container) = Container::parse(MODEL) else {
        say("AGTRL error prec=int8n: bad container");
        return false;
    };
    if container.precision() != Precision::Int8IntNorm || container.config().validate().is_err() {
        say("AGTRL error prec=int8n: not a valid int-norm model");
        return false;
    }
    // Borrowed out of the result, not moved: no second copy of the model on the stack.
    let loaded = QModel::<'_, LAYERS>::from_container_with_capacity(&container);
    let Ok(q) = &loaded else {
        say("AGTRL error prec=int8n: int8 tensors do not validate");
        return false;
    };
    let (steps, rows, f) = (
        le_u32(OBS, 8) as usize,
        le_u32(OBS, 12) as usize,
        le_u32(OBS, 16) as usize,
    );
    if OBS.get(..4) != Some(b"AGOB") || rows > MAX_ROWS {
        say("AGTRL error bad observation file");
        return false;
    }
    let mut ok = true;
    for k in 0..steps {
        ok &= step(q, scratch, k, (rows, f));
    }
    ok
}

/// Step `k` of the recorded observations (`rows` rows of `f` features) through the model, its
/// line printed. Not inlined: the forward pass's locals are not on the stack while the model
/// loads, nor the loader's while it runs.
#[inline(never)]
fn step(
    q: &QModel<'_, LAYERS>,
    scratch: &mut Int8Scratch<R, H, FFN>,
    k: usize,
    (rows, f): (usize, usize),
) -> bool {
    // The step's `rows × f` f32 features, in place (4-aligned: the file is, and every record
    // starts at a multiple of 4), then its `rows` u64 masks, copied (8-aligned only by chance).
    let mut at = 20 + k * (rows * f * 4 + rows * 8);
    let obs = OBS
        .get(at..at + rows * f * 4)
        .and_then(LeF32::new)
        .and_then(|v| v.as_f32s());
    let Some(obs) = obs else {
        say("AGTRL error bad observation file");
        return false;
    };
    at += rows * f * 4;
    let mut allow = [0u64; MAX_ROWS];
    for m in allow.iter_mut().take(rows) {
        *m = u64::from(le_u32(OBS, at)) | u64::from(le_u32(OBS, at + 4)) << 32;
        at += 8;
    }
    let n_act = q.config().n_actions.min(A);
    let mut qv = [0f32; A];
    let r = q.forward_int_norm(
        obs,
        allow.get(..rows).unwrap_or(&[]),
        scratch,
        &mut qv[..n_act],
        &mut |_| {},
    );
    let mut line = Line::new();
    match (r, masked_argmax(&qv[..n_act], None)) {
        (Ok(()), Some(greedy)) => {
            line.put(b"AGTRL step prec=int8n rows=")
                .dec(rows)
                .put(b" k=")
                .dec(k)
                .put(b" region=0 greedy=")
                .dec(greedy)
                .put(b" q=")
                .bits(&qv[..n_act])
                .send();
            true
        }
        _ => {
            line.put(b"AGTRL error prec=int8n rows=")
                .dec(rows)
                .put(b" k=")
                .dec(k)
                .put(b" step failed")
                .send();
            false
        }
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo<'_>) -> ! {
    debug::exit(debug::EXIT_FAILURE);
    loop {
        cortex_m::asm::wfi();
    }
}
