//! Sets `cfg(agtrl_dsp)` on targets with the Armv7E-M DSP extension (`SXTB16`, `SMLAD`), for
//! `quant::dsp`, and `cfg(agtrl_soft_float)` on Arm targets without hardware float. Stable Rust
//! does not report `target_feature = "dsp"` (ARM target features are unstable), so the target
//! name decides: every `thumbv7em-*` target has the extension. A nightly compiler that does
//! report the feature (e.g. a Cortex-M33 with `-C target-feature=+dsp`) also enables it. The
//! crate's `small` feature (code size first) leaves it unset: the portable kernels run instead.
//!
//! Sets `cfg(agtrl_avx2)` on x86-64 when the AVX2 + FMA kernels of `simd::x86` can be used:
//! with the `std` feature (run-time detection) or when the build enables both features.
fn main() {
    println!("cargo::rustc-check-cfg=cfg(agtrl_dsp)");
    println!("cargo::rustc-check-cfg=cfg(agtrl_soft_float)");
    println!("cargo::rustc-check-cfg=cfg(agtrl_avx2)");
    println!("cargo::rerun-if-changed=build.rs");
    let target = std::env::var("TARGET").unwrap_or_default();
    let arch = std::env::var("CARGO_CFG_TARGET_ARCH").unwrap_or_default();
    let features = std::env::var("CARGO_CFG_TARGET_FEATURE").unwrap_or_default();
    let dsp_feature = arch == "arm" && features.split(',').any(|f| f == "dsp");
    // The `small` feature (code size first) keeps the portable kernels instead.
    let small = std::env::var_os("CARGO_FEATURE_SMALL").is_some();
    if (target.starts_with("thumbv7em") || dsp_feature) && !small {
        println!("cargo::rustc-cfg=agtrl_dsp");
    }
    // Arm without a hardware-float ABI (thumbv6m-none-eabi, thumbv7em-none-eabi, ...): f32
    // arithmetic is soft-float calls, so `quant::fixed::round_to_i32` keeps `libm::roundf`
    // (integer bit manipulation) instead of its convert-and-compare form (same results).
    if arch == "arm" && !target.ends_with("eabihf") {
        println!("cargo::rustc-cfg=agtrl_soft_float");
    }
    let has = |f: &str| features.split(',').any(|x| x == f);
    let std_feature = std::env::var_os("CARGO_FEATURE_STD").is_some();
    if arch == "x86_64" && (std_feature || (has("avx2") && has("fma"))) {
        println!("cargo::rustc-cfg=agtrl_avx2");
    }
}
