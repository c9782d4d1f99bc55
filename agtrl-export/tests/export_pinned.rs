//! Round trip with pinned bytes: exporting the tiny PyTorch fixture gives exactly the committed
//! `tiny.f32.agtrl` / `tiny.int8.agtrl`, whose length and stored CRC-32 are pinned here too — so
//! neither the format, the quantizer nor the calibration can drift silently. A deliberate change
//! regenerates the files (`agtrl-export import-safetensors tests/fixtures/tiny.safetensors
//! --format int8 --calib tests/fixtures/tiny_io.json -o tests/fixtures/tiny.int8.agtrl`, and
//! `--format f32` likewise; `--int-norm` for `tiny.intnorm.agtrl`) and updates the constants
//! below in the same commit.

use agtrl_core::format::{Container, FORMAT_VERSION, Precision};
use agtrl_export::calib::parse_samples;
use agtrl_export::quantize::QuantOptions;
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Format, export, export_with};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");

fn tiny() -> StateDict {
    StateDict::from_file(format!("{DIR}/tiny.safetensors").as_ref()).unwrap()
}

#[test]
fn f32_export_is_byte_identical_to_the_pinned_file() {
    let out = export(&tiny(), Format::F32, &[]).unwrap();
    let pinned = std::fs::read(format!("{DIR}/tiny.f32.agtrl")).unwrap();
    assert_eq!(out.bytes, pinned);
    assert_eq!(out.bytes.len(), 3280);
    let c = Container::parse(&out.bytes).unwrap();
    // v1 -> v2 changed only the version field (and so the CRC) of f32 files: 0x583b61cb in v1.
    assert_eq!(c.checksum(), 0x5daf_2cf5);
    assert_eq!(c.precision(), Precision::F32);
}

#[test]
fn int8_export_is_byte_identical_to_the_pinned_file() {
    let sd = tiny();
    let calib = std::fs::read_to_string(format!("{DIR}/tiny_io.json")).unwrap();
    let samples = parse_samples(&calib, &sd.config).unwrap();
    let out = export(&sd, Format::Int8, &samples).unwrap();
    let pinned = std::fs::read(format!("{DIR}/tiny.int8.agtrl")).unwrap();
    assert_eq!(out.bytes, pinned);
    assert_eq!(out.bytes.len(), 2944);
    // The preamble, byte for byte: magic, version 2, flags 0, header_len 0x395, file_len 0xb80,
    // CRC-32.
    // Version 3 added only the int-norm precision: int8 files without it stay version 2.
    assert_eq!((FORMAT_VERSION, Precision::Int8.min_version()), (3, 2));
    assert_eq!(
        &out.bytes[..24],
        b"AGTRLNET\x02\x00\x00\x00\x95\x03\x00\x00\x80\x0b\x00\x00\xb7\x0f\xeb\x2d"
    );
    let c = Container::parse(&out.bytes).unwrap();
    assert_eq!(c.precision(), Precision::Int8);
    // Exporting twice gives the same bytes (calibration and quantization are deterministic).
    assert_eq!(
        export(&sd, Format::Int8, &samples).unwrap().bytes,
        out.bytes
    );
}

#[test]
fn int_norm_export_is_byte_identical_to_the_pinned_file() {
    let sd = tiny();
    let calib = std::fs::read_to_string(format!("{DIR}/tiny_io.json")).unwrap();
    let samples = parse_samples(&calib, &sd.config).unwrap();
    let opts = QuantOptions {
        int_norm: true,
        ..QuantOptions::default()
    };
    let out = export_with(&sd, Format::Int8, &samples, &opts).unwrap();
    let pinned = std::fs::read(format!("{DIR}/tiny.intnorm.agtrl")).unwrap();
    assert_eq!(out.bytes, pinned);
    assert_eq!(out.bytes.len(), 2992);
    // Version 3, precision tag 2.
    assert_eq!(&out.bytes[..12], b"AGTRLNET\x03\x00\x00\x00");
    let c = Container::parse(&out.bytes).unwrap();
    assert_eq!(c.precision(), Precision::Int8IntNorm);
    assert_eq!(c.version(), 3);
    assert_eq!(c.checksum(), 0x626e_d861);
    // Same weights and activation points as the float-norm export: only the LayerNorm
    // tensors (I32 instead of F32) and the shifts differ.
    let plain = export(&sd, Format::Int8, &samples).unwrap();
    let p = Container::parse(&plain.bytes).unwrap();
    for t in p.tensors() {
        let n = c.tensor(t.name).unwrap();
        if t.name.contains("norm") {
            assert_eq!(n.dtype, agtrl_core::format::DType::I32, "{}", t.name);
        } else {
            assert_eq!(n.data, t.data, "{}", t.name);
        }
    }
    assert_eq!(c.tensors().count(), p.tensors().count() + 1);
}

/// The loader re-checks the integer LayerNorm's overflow bound: a `G_i` pushed past it (CRC
/// re-stamped) is `NormOverflow`, not a wrapped product at run time.
#[test]
fn int_norm_overflow_is_rejected_at_load() {
    use agtrl_core::error::LoadError;
    use agtrl_core::quant::QuantLoadError;
    let mut f = std::fs::read(format!("{DIR}/tiny.intnorm.agtrl")).unwrap();
    let c = Container::parse(&f).unwrap();
    let g = c.tensor("layers.0.norm2.weight").unwrap();
    let at = g.data.as_ptr() as usize - f.as_ptr() as usize + 4;
    f[at..at + 4].copy_from_slice(&(1i32 << 20).to_le_bytes());
    let mut covered = f[..20].to_vec();
    covered.extend_from_slice(&f[24..]);
    let crc = agtrl_core::format::crc32(&covered);
    f[20..24].copy_from_slice(&crc.to_le_bytes());
    match agtrl_core::model::Model::from_bytes(&f) {
        Err(LoadError::Int8(QuantLoadError::NormOverflow { tensor, channel })) => {
            assert_eq!(tensor.to_string(), "layers.0.norm2.weight");
            assert_eq!(channel, 1);
        }
        other => panic!("{other:?}"),
    }
}

/// `QModel::forward_int_norm` (no f32 residual buffers) gives the step's Q values bit for bit
/// on the tiny fixture's observations, and refuses a float-norm model.
#[test]
fn int_norm_forward_without_residual_equals_the_step() {
    use agtrl_core::quant::{Int8Scratch, ScratchShortfall};
    let sd = tiny();
    let calib = std::fs::read_to_string(format!("{DIR}/tiny_io.json")).unwrap();
    let samples = parse_samples(&calib, &sd.config).unwrap();
    let bytes = std::fs::read(format!("{DIR}/tiny.intnorm.agtrl")).unwrap();
    let m = agtrl_core::model::Model::from_bytes(&bytes).unwrap();
    let q = m.int8().unwrap();
    assert!(q.int_norm());
    let mut scratch: Box<TinyScratch> = Box::default();
    let mut s8: Box<Int8Scratch<16, 8, 16>> = Box::new(Int8Scratch::new());
    for s in &samples {
        let obs: Vec<f32> = s.obs.iter().flatten().copied().collect();
        let allow: Vec<u64> = s
            .allow
            .iter()
            .map(|r| {
                r.iter()
                    .enumerate()
                    .fold(0u64, |m, (k, b)| m | (u64::from(*b) << k))
            })
            .collect();
        let want = agtrl_core::policy::step(&m, &obs, &allow, None, &mut scratch)
            .unwrap()
            .q
            .to_vec();
        let mut got = vec![0f32; want.len()];
        q.forward_int_norm(&obs, &allow, &mut s8, &mut got, &mut |_| {})
            .unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&got), bits(&want));
    }
    let plain = std::fs::read(format!("{DIR}/tiny.int8.agtrl")).unwrap();
    let pm = agtrl_core::model::Model::from_bytes(&plain).unwrap();
    let mut got = [0f32; 4];
    let r = pm
        .int8()
        .unwrap()
        .forward_int_norm(&[0.0; 6], &[1], &mut s8, &mut got, &mut |_| {});
    assert_eq!(r, Err(ScratchShortfall::Residual));
}

/// The host scratch for the tiny model (16 rows, hidden 8, FFN 16, 4 actions).
type TinyScratch = agtrl_core::scratch::Scratch<16, 8, 16, 4>;
