//! Round trip with pinned bytes: exporting the tiny PyTorch fixture gives exactly the committed
//! `tiny.f32.agtrl` / `tiny.int8.agtrl`, whose length and stored CRC-32 are pinned here too — so
//! neither the format, the quantizer nor the calibration can drift silently. A deliberate change
//! regenerates the files (`agtrl-export import-safetensors tests/fixtures/tiny.safetensors
//! --format int8 --calib tests/fixtures/tiny_io.json -o tests/fixtures/tiny.int8.agtrl`, and
//! `--format f32` likewise) and updates the constants below in the same commit.

use agtrl_core::format::{Container, FORMAT_VERSION, Precision};
use agtrl_export::calib::parse_samples;
use agtrl_export::state_dict::StateDict;
use agtrl_export::{Format, export};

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
    assert_eq!(FORMAT_VERSION, 2);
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
