//! Points the firmware at the generated inputs (models and recorded observations).
//!
//! `AGTRL_FW_DATA` (default: `generated/` beside this file) must hold what
//! `agtrl-fw-host gen` writes: `model_f32.agtrl`, `obs_r8.bin`, `obs_r16.bin` and optionally
//! `model_int8.agtrl` (then the int8 steps are compiled in, `cfg(agtrl_int8)`) and
//! `model_intnorm.agtrl` (the int-norm steps, `cfg(agtrl_intnorm)`).
//! This script copies nothing and has no memory.x of its own: the crate-root `memory.x` is
//! the only one.
//! It also links the size-only image (`agtrl-firmware-size`) with identical-code folding.
use std::path::PathBuf;

fn main() {
    println!("cargo::rustc-check-cfg=cfg(agtrl_int8)");
    println!("cargo::rustc-check-cfg=cfg(agtrl_intnorm)");
    println!("cargo::rerun-if-env-changed=AGTRL_FW_DATA");
    let manifest = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default());
    let dir = std::env::var_os("AGTRL_FW_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| manifest.join("generated"));
    let dir = std::fs::canonicalize(&dir).unwrap_or(dir);
    for f in ["model_f32.agtrl", "obs_r8.bin", "obs_r16.bin"] {
        let p = dir.join(f);
        println!("cargo::rerun-if-changed={}", p.display());
        if !p.is_file() {
            println!(
                "cargo::error=missing {} — generate the firmware inputs first: \
                 (cd host && cargo run --release -- gen ../generated), or set AGTRL_FW_DATA",
                p.display()
            );
        }
    }
    let int8 = dir.join("model_int8.agtrl");
    println!("cargo::rerun-if-changed={}", int8.display());
    if int8.is_file() {
        println!("cargo::rustc-cfg=agtrl_int8");
    }
    // The int-norm export of the same weights (integer LayerNorm and softmax).
    let int_norm = dir.join("model_intnorm.agtrl");
    println!("cargo::rerun-if-changed={}", int_norm.display());
    if int_norm.is_file() {
        println!("cargo::rustc-cfg=agtrl_intnorm");
    }
    println!("cargo::rustc-env=AGTRL_FW_DATA_DIR={}", dir.display());
    println!("cargo::rerun-if-changed=memory.x");
    // The size-only image: fold identical functions at link time (rust-lld), a few hundred
    // bytes of flash. That binary only; the main image's marker functions stay distinct.
    println!("cargo::rustc-link-arg-bin=agtrl-firmware-size=--icf=all");
}
