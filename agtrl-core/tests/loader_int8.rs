//! Bad input to the loader, on small valid models (the pinned tiny f32 and int8 exports of
//! agtrl-export's fixtures): every truncation and every single-byte corruption is an `Err`
//! (never a panic), and each semantic defect of an int8 file is its own error.

use agtrl_core::error::LoadError;
use agtrl_core::format::{Container, DType, Precision, TensorData, TensorSpec, write_model};
use agtrl_core::model::Model;
use agtrl_core::quant::model::{QTensor, QuantLoadError, ScaleProblem};

const F32: &[u8] = include_bytes!("../../agtrl-export/tests/fixtures/tiny.f32.agtrl");
const INT8: &[u8] = include_bytes!("../../agtrl-export/tests/fixtures/tiny.int8.agtrl");

#[test]
fn fixtures_load() {
    assert_eq!(Model::from_bytes(F32).unwrap().precision(), Precision::F32);
    assert_eq!(
        Model::from_bytes(INT8).unwrap().precision(),
        Precision::Int8
    );
}

#[test]
fn every_truncation_is_an_error() {
    for file in [F32, INT8] {
        for n in 0..file.len() {
            let r = Model::from_bytes(&file[..n]);
            assert!(
                matches!(r, Err(LoadError::Truncated)),
                "prefix of {n} bytes gave {r:?}"
            );
        }
        // One trailing byte is also rejected.
        let mut long = file.to_vec();
        long.push(0);
        assert!(matches!(
            Model::from_bytes(&long),
            Err(LoadError::TrailingBytes { .. })
        ));
    }
}

#[test]
fn every_single_byte_corruption_is_an_error() {
    for file in [F32, INT8] {
        let mut buf = file.to_vec();
        for i in 0..buf.len() {
            let orig = buf[i];
            // All eight single-bit flips and the full-byte inversion.
            for mask in [1u8, 2, 4, 8, 16, 32, 64, 128, 0xFF] {
                buf[i] = orig ^ mask;
                let r = Model::from_bytes(&buf);
                match i {
                    0..8 => assert_eq!(r.err(), Some(LoadError::BadMagic), "byte {i}"),
                    // 2 ^ 1 = 3 is a supported version: the checksum (which covers it) fails.
                    8..10 => assert!(
                        matches!(
                            r,
                            Err(LoadError::UnsupportedVersion(_)
                                | LoadError::ChecksumMismatch { .. })
                        ),
                        "byte {i}: {r:?}"
                    ),
                    10..12 => assert!(
                        matches!(r, Err(LoadError::UnsupportedFlags(_))),
                        "byte {i}: {r:?}"
                    ),
                    // header_len is covered by the checksum; file_len by the length checks.
                    16..20 => assert!(
                        matches!(
                            r,
                            Err(LoadError::Truncated | LoadError::TrailingBytes { .. })
                        ),
                        "byte {i}: {r:?}"
                    ),
                    // The header, the payload (weights, scales, requantization), the stored
                    // checksum itself: the CRC catches every one.
                    _ => assert!(
                        matches!(r, Err(LoadError::ChecksumMismatch { .. })),
                        "byte {i} mask {mask:#x}: {r:?}"
                    ),
                }
            }
            buf[i] = orig;
        }
    }
}

/// An owned copy of one stored tensor, to rewrite a file with one defect (and a fresh, valid
/// checksum, so the defect itself is what the loader must find).
#[derive(Clone)]
struct Owned {
    name: String,
    shape: Vec<u32>,
    data: Vec<u8>,
    dtype: DType,
}

fn tensors(file: &[u8]) -> Vec<Owned> {
    Container::parse(file)
        .unwrap()
        .tensors()
        .map(|t| Owned {
            name: t.name.to_string(),
            shape: t.shape.dims().to_vec(),
            data: t.data.to_vec(),
            dtype: t.dtype,
        })
        .collect()
}

fn rewrite(file: &[u8], ts: &[Owned]) -> Vec<u8> {
    let c = Container::parse(file).unwrap();
    let f32s: Vec<Vec<f32>> = ts
        .iter()
        .map(|t| {
            t.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i32s: Vec<Vec<i32>> = ts
        .iter()
        .map(|t| {
            t.data
                .chunks_exact(4)
                .map(|b| i32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i8s: Vec<Vec<i8>> = ts
        .iter()
        .map(|t| t.data.iter().map(|b| *b as i8).collect())
        .collect();
    let i16s: Vec<Vec<i16>> = ts
        .iter()
        .map(|t| {
            t.data
                .chunks_exact(2)
                .map(|b| i16::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i64s: Vec<Vec<i64>> = ts
        .iter()
        .map(|t| {
            t.data
                .chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let specs: Vec<TensorSpec<'_>> = ts
        .iter()
        .enumerate()
        .map(|(i, t)| TensorSpec {
            name: &t.name,
            shape: &t.shape,
            data: match t.dtype {
                DType::F32 => TensorData::F32(&f32s[i]),
                DType::I32 => TensorData::I32(&i32s[i]),
                DType::I16 => TensorData::I16(&i16s[i]),
                DType::I64 => TensorData::I64(&i64s[i]),
                _ => TensorData::I8(&i8s[i]),
            },
        })
        .collect();
    let mut out = vec![0u8; file.len() * 2 + 4096];
    let n = write_model(&mut out, c.config(), c.precision(), &specs).unwrap();
    out.truncate(n);
    out
}

fn with(name: &str, f: impl FnOnce(&mut Owned)) -> Result<Model<'static>, LoadError> {
    let mut ts = tensors(INT8);
    let t = ts
        .iter_mut()
        .find(|t| t.name == name)
        .expect("tensor exists");
    f(t);
    let bytes: &'static [u8] = Box::leak(rewrite(INT8, &ts).into_boxed_slice());
    Model::from_bytes(bytes)
}

fn set_f32(t: &mut Owned, i: usize, v: f32) {
    t.data[4 * i..4 * i + 4].copy_from_slice(&v.to_le_bytes());
}

fn set_i32(t: &mut Owned, i: usize, v: i32) {
    t.data[4 * i..4 * i + 4].copy_from_slice(&v.to_le_bytes());
}

fn set_i64(t: &mut Owned, i: usize, v: i64) {
    t.data[8 * i..8 * i + 8].copy_from_slice(&v.to_le_bytes());
}

fn int8_err(r: Result<Model<'static>, LoadError>) -> QuantLoadError {
    match r {
        Err(LoadError::Int8(e)) => e,
        other => panic!("expected an int8 error, got {other:?}"),
    }
}

#[test]
fn rewrite_without_defect_loads_and_matches() {
    let bytes = rewrite(INT8, &tensors(INT8));
    assert_eq!(
        bytes, INT8,
        "rewriting the tensors reproduces the file byte for byte"
    );
}

#[test]
fn scales_zero_negative_nonfinite_are_distinct() {
    let name = "layers.0.linear1.weight.scale";
    let problem = |v: f32| match int8_err(with(name, |t| set_f32(t, 3, v))) {
        QuantLoadError::BadScale {
            tensor: QTensor::Scale(_),
            element: 3,
            problem,
        } => problem,
        e => panic!("{e:?}"),
    };
    assert_eq!(problem(0.0), ScaleProblem::Zero);
    assert_eq!(problem(-0.01), ScaleProblem::Negative);
    assert_eq!(problem(f32::NAN), ScaleProblem::NonFinite);
    assert_eq!(problem(f32::INFINITY), ScaleProblem::NonFinite);
    // Activation scales too: `quant.activations` is `[points, 3]` (scale, zero point, bits).
    let e = int8_err(with("quant.activations", |t| set_f32(t, 3, 0.0)));
    assert!(matches!(
        e,
        QuantLoadError::BadScale {
            tensor: QTensor::Activations,
            element: 3,
            problem: ScaleProblem::Zero,
        }
    ));
    // Point 1 is 16 bits wide in the default export: its zero point must be 0.
    let e = int8_err(with("quant.activations", |t| set_f32(t, 4, 1.0)));
    assert_eq!(e, QuantLoadError::BadZeroPoint { point: 1 });
    // As an 8-bit point, a zero point must be an integer in -128..=127.
    let as8 = |zp: f32| {
        int8_err(with("quant.activations", |t| {
            set_f32(t, 5, 8.0);
            set_f32(t, 4, zp);
        }))
    };
    assert_eq!(as8(200.0), QuantLoadError::BadZeroPoint { point: 1 });
    assert_eq!(as8(0.5), QuantLoadError::BadZeroPoint { point: 1 });
    // Widths other than 8 and 16.
    for bits in [0.0, 12.0, 16.5, f32::NAN] {
        let e = int8_err(with("quant.activations", |t| set_f32(t, 5, bits)));
        assert_eq!(e, QuantLoadError::BadBits { point: 1 }, "bits {bits}");
    }
}

#[test]
fn eight_bit_points_load_and_run() {
    // Re-tagging a 16-bit point as 8 bits (zero point 0 is valid there too) gives a model
    // that loads; its requantization parameters do not depend on the width.
    let m = with("quant.activations", |t| set_f32(t, 5, 8.0)).unwrap();
    let q = m.int8().unwrap();
    let p = q.activation(agtrl_core::quant::model::ActPoint::Embed);
    assert_eq!((p.bits, p.qmin(), p.qmax()), (8, -128, 127));
}

#[test]
fn requantization_defects_are_distinct() {
    let name = "embed.weight.requant";
    // Shift out of range.
    let e = int8_err(with(name, |t| set_i32(t, 1, 31)));
    assert!(
        matches!(e, QuantLoadError::BadRequant { channel: 0, .. }),
        "{e:?}"
    );
    let e = int8_err(with(name, |t| set_i32(t, 1, -32)));
    assert!(
        matches!(e, QuantLoadError::BadRequant { channel: 0, .. }),
        "{e:?}"
    );
    // Multiplier below 2^30 (not canonical).
    let e = int8_err(with(name, |t| set_i32(t, 2, 1 << 29)));
    assert!(
        matches!(e, QuantLoadError::BadRequant { channel: 1, .. }),
        "{e:?}"
    );
    // Canonical but inconsistent with the scales.
    let e = int8_err(with(name, |t| {
        let m = i32::from_le_bytes(t.data[0..4].try_into().unwrap());
        set_i32(t, 0, if m > (1 << 30) { m - 1 } else { m + 1 });
    }));
    assert!(
        matches!(e, QuantLoadError::RequantMismatch { channel: 0, .. }),
        "{e:?}"
    );
    // The embedding's 64-bit requantization takes shifts up to 7 only (TFLite's int64 variant).
    let e = int8_err(with(name, |t| set_i32(t, 1, 8)));
    assert!(
        matches!(e, QuantLoadError::BadRequant { channel: 0, .. }),
        "{e:?}"
    );
    // An int8-weight site whose int32 accumulator could overflow for some 16-bit input.
    let e = int8_err(with("head.bias", |t| set_i32(t, 2, i32::MAX - 1000)));
    assert!(
        matches!(
            e,
            QuantLoadError::AccumulatorOverflow {
                tensor: QTensor::Values(agtrl_core::format::TensorKey::HeadWeight),
                channel: 2
            }
        ),
        "{e:?}"
    );
    // The embedding's 64-bit bias at 2^46.
    let e = int8_err(with("embed.bias", |t| set_i64(t, 2, 1 << 46)));
    assert!(
        matches!(e, QuantLoadError::BiasOutOfRange { channel: 2, .. }),
        "{e:?}"
    );
    let e = int8_err(with("embed.bias", |t| set_i64(t, 2, -(1 << 46))));
    assert!(
        matches!(e, QuantLoadError::BiasOutOfRange { channel: 2, .. }),
        "{e:?}"
    );
    // A non-finite LayerNorm gain.
    let e = int8_err(with("layers.0.norm2.weight", |t| set_f32(t, 5, f32::NAN)));
    assert!(
        matches!(e, QuantLoadError::NonFinite { element: 5, .. }),
        "{e:?}"
    );
}

#[test]
fn tensor_set_defects_are_distinct() {
    // Wrong dtype.
    let e = int8_err(with("embed.bias", |t| {
        t.dtype = DType::F32;
        t.data.truncate(t.data.len() / 2);
    }));
    assert!(
        matches!(
            e,
            QuantLoadError::WrongDtype {
                expected: DType::I64,
                found: DType::F32,
                ..
            }
        ),
        "{e:?}"
    );
    // An int8 embedding (format v1's layout) is refused: v2 embeds with int16 weights.
    let e = int8_err(with("embed.weight", |t| {
        t.dtype = DType::I8;
        t.data = t.data.chunks_exact(2).map(|b| b[1]).collect();
    }));
    assert!(
        matches!(
            e,
            QuantLoadError::WrongDtype {
                expected: DType::I16,
                found: DType::I8,
                ..
            }
        ),
        "{e:?}"
    );
    // Wrong shape (same element count).
    let e = int8_err(with("layers.0.linear1.weight", |t| {
        t.shape = vec![t.shape[1], t.shape[0]]
    }));
    assert!(matches!(e, QuantLoadError::ShapeMismatch { .. }), "{e:?}");
    // Missing.
    let mut ts = tensors(INT8);
    ts.retain(|t| t.name != "head.weight.scale");
    let bytes = rewrite(INT8, &ts);
    let e = int8_err(Model::from_bytes(Box::leak(bytes.into_boxed_slice())));
    assert!(
        matches!(e, QuantLoadError::Missing(QTensor::Scale(_))),
        "{e:?}"
    );
    // Extra (unknown name).
    let mut ts = tensors(INT8);
    let mut extra = ts[1].clone();
    extra.name = "embed.weight.zero_point".into();
    ts.push(extra);
    let e = int8_err(Model::from_bytes(Box::leak(
        rewrite(INT8, &ts).into_boxed_slice(),
    )));
    assert!(matches!(e, QuantLoadError::Unknown { .. }), "{e:?}");
    // Duplicate.
    let mut ts = tensors(INT8);
    let dup = ts[2].clone();
    ts.push(dup);
    let e = int8_err(Model::from_bytes(Box::leak(
        rewrite(INT8, &ts).into_boxed_slice(),
    )));
    assert!(matches!(e, QuantLoadError::Duplicate(_)), "{e:?}");
    // The f32 file's tensors under an Int8 tag are rejected (wrong dtypes / missing scales).
    let f32s = tensors(F32);
    let mut bytes = rewrite(F32, &f32s);
    let c = Container::parse(&bytes).unwrap();
    let cfg = *c.config();
    let specs_owned = f32s.clone();
    let vals: Vec<Vec<f32>> = specs_owned
        .iter()
        .map(|t| {
            t.data
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let specs: Vec<TensorSpec<'_>> = specs_owned
        .iter()
        .zip(&vals)
        .map(|(t, v)| TensorSpec {
            name: &t.name,
            shape: &t.shape,
            data: TensorData::F32(v),
        })
        .collect();
    let n = write_model(&mut bytes, &cfg, Precision::Int8, &specs).unwrap();
    bytes.truncate(n);
    assert!(matches!(Model::from_bytes(&bytes), Err(LoadError::Int8(_))));
}

#[test]
fn version_1_files_ask_for_a_re_export() {
    for file in [F32, INT8] {
        let mut v1 = file.to_vec();
        v1[8] = 1;
        let e = Model::from_bytes(&v1).unwrap_err();
        assert_eq!(e, LoadError::UnsupportedVersion(1));
        assert_eq!(
            e.to_string(),
            "format version 1 is older than this build's versions 2..=3: re-export the model with this agtrl-export"
        );
    }
    let mut v4 = F32.to_vec();
    v4[8] = 4;
    assert_eq!(
        Model::from_bytes(&v4).unwrap_err().to_string(),
        "unsupported format version 4 (this build reads versions 2..=3)"
    );
}

#[test]
fn errors_have_messages() {
    let e = LoadError::Int8(QuantLoadError::BadScale {
        tensor: QTensor::Activations,
        element: 4,
        problem: ScaleProblem::Negative,
    });
    assert_eq!(
        e.to_string(),
        "int8 model: scale 4 of quant.activations is negative"
    );
}
