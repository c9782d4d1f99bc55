//! Loader rejections: every way a weight file can be wrong gets its own typed error, and no
//! truncation or single-byte corruption of a valid file loads (or panics).

mod policy_support;

use agtrl_core::config::{AttentionKind, ConfigError, ModelConfig};
use agtrl_core::error::LoadError;
use agtrl_core::format::{
    self, DType, LayerTensor, Precision, TensorData, TensorKey, TensorSpec, crc32,
};
use agtrl_core::model::Model;
use policy_support::{Tensors, random_tensors, write};

fn tiny() -> ModelConfig {
    ModelConfig {
        feat_dim: 3,
        hidden: 4,
        heads: 2,
        layers: 1,
        ffn: 3,
        n_actions: 2,
        max_rows: 4,
        attention: AttentionKind::Softmax,
    }
}

fn tiny_file() -> Vec<u8> {
    write(&tiny(), &random_tensors(&tiny(), 7, 0.5))
}

/// Re-stamps the CRC so a deliberate edit reaches the checks after the checksum.
fn fix_crc(file: &mut [u8]) {
    let mut covered = file[..20].to_vec();
    covered.extend_from_slice(&file[24..]);
    let crc = crc32(&covered);
    file[20..24].copy_from_slice(&crc.to_le_bytes());
}

fn with(config: &ModelConfig, edit: impl FnOnce(&mut Tensors)) -> Vec<u8> {
    let mut t = random_tensors(&tiny(), 7, 0.5);
    edit(&mut t);
    write(config, &t)
}

#[test]
fn valid_file_loads() {
    let file = tiny_file();
    let m = Model::from_bytes(&file).unwrap();
    assert_eq!(*m.config(), tiny());
    assert_eq!(m.precision(), Precision::F32);
    assert_eq!(m.container().tensor_count(), 16);
}

#[test]
fn rejects_wrong_magic() {
    let mut f = tiny_file();
    f[0] = b'X';
    assert_eq!(Model::from_bytes(&f).unwrap_err(), LoadError::BadMagic);
}

#[test]
fn rejects_other_version_and_flags() {
    let mut f = tiny_file();
    f[8] = 4;
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::UnsupportedVersion(4)
    );
    let mut f = tiny_file();
    f[8] = 1;
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::UnsupportedVersion(1)
    );
    let mut f = tiny_file();
    f[10] = 1;
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::UnsupportedFlags(1)
    );
}

/// Version 3 readers read version 2 files (what the writer emits for f32) and a version-3
/// container of an f32 network alike; a version-2 file cannot claim the int-norm precision.
#[test]
fn version_2_and_3_load_and_int_norm_needs_3() {
    let f = tiny_file();
    assert_eq!(f[8], 2, "f32 files are written as version 2");
    assert!(Model::from_bytes(&f).is_ok());
    let mut v3 = f.clone();
    v3[8] = 3;
    fix_crc(&mut v3);
    let m = Model::from_bytes(&v3).unwrap();
    assert_eq!(m.container().version(), 3);
    // The precision tag follows the eight config varints of the header (all < 128 here).
    let mut p2 = f.clone();
    assert_eq!(p2[24 + 8], 0, "f32 precision tag");
    p2[24 + 8] = 2;
    fix_crc(&mut p2);
    assert_eq!(
        Model::from_bytes(&p2).unwrap_err(),
        LoadError::UnsupportedPrecision(Precision::Int8IntNorm)
    );
}

#[test]
fn rejects_checksum_mismatch() {
    let mut f = tiny_file();
    let last = f.len() - 1;
    f[last] ^= 0x40;
    assert!(matches!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::ChecksumMismatch { .. }
    ));
}

#[test]
fn rejects_trailing_bytes() {
    let mut f = tiny_file();
    let n = f.len();
    f.push(0);
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::TrailingBytes {
            declared: n as u32,
            actual: n + 1
        }
    );
}

#[test]
fn every_truncation_is_an_error() {
    let f = tiny_file();
    for len in 0..f.len() {
        assert_eq!(
            Model::from_bytes(&f[..len]).unwrap_err(),
            LoadError::Truncated,
            "prefix of {len} bytes"
        );
    }
}

#[test]
fn every_single_byte_flip_is_an_error() {
    let f = tiny_file();
    for i in 0..f.len() {
        for mask in [0x01u8, 0x80, 0xFF] {
            let mut g = f.clone();
            g[i] ^= mask;
            assert!(Model::from_bytes(&g).is_err(), "flip {mask:#x} at byte {i}");
        }
    }
}

#[test]
fn rejects_nan_and_infinite_weights() {
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY] {
        let f = with(&tiny(), |t| t[5].2[1] = bad);
        let key = TensorKey::parse(&random_tensors(&tiny(), 7, 0.5)[5].0).unwrap();
        assert_eq!(
            Model::from_bytes(&f).unwrap_err(),
            LoadError::NonFiniteWeight {
                tensor: key,
                element: 1
            }
        );
    }
}

#[test]
fn rejects_wrong_shape() {
    // linear1.weight stored as [3, 4] → [4, 3] (same element count).
    let f = with(&tiny(), |t| {
        let e = t
            .iter_mut()
            .find(|e| e.0 == "layers.0.linear1.weight")
            .unwrap();
        e.1 = vec![4, 3];
    });
    let err = Model::from_bytes(&f).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::ShapeMismatch {
                tensor: TensorKey::Layer(0, LayerTensor::Linear1Weight),
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn rejects_config_shape_disagreement() {
    // Same tensors, config claims 5 features: embed.weight [4, 3] no longer fits.
    let cfg = ModelConfig {
        feat_dim: 5,
        ..tiny()
    };
    let err = Model::from_bytes(&with(&cfg, |_| {})).unwrap_err();
    assert!(
        matches!(
            err,
            LoadError::ShapeMismatch {
                tensor: TensorKey::EmbedWeight,
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn rejects_missing_duplicate_unknown_tensors() {
    let f = with(&tiny(), |t| {
        t.retain(|e| e.0 != "head.bias");
    });
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::MissingTensor(TensorKey::HeadBias)
    );
    let f = with(&tiny(), |t| {
        let dup = t[0].clone();
        t.push(dup);
    });
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::DuplicateTensor(TensorKey::EmbedWeight)
    );
    let f = with(&tiny(), |t| {
        t.push(("extra.weight".into(), vec![1], vec![0.0]))
    });
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::UnknownTensor { index: 16 }
    );
    // A layer beyond `layers`, a Mean tensor in a Softmax model, a non-canonical index.
    for name in [
        "layers.1.norm1.bias",
        "layers.0.message.bias",
        "layers.00.norm1.bias",
    ] {
        let f = with(&tiny(), |t| t.push((name.into(), vec![4], vec![0.0; 4])));
        assert_eq!(
            Model::from_bytes(&f).unwrap_err(),
            LoadError::UnknownTensor { index: 16 },
            "{name}"
        );
    }
}

#[test]
fn rejects_wrong_dtype() {
    let cfg = tiny();
    let t = random_tensors(&cfg, 7, 0.5);
    let as_i32: Vec<i32> = vec![0; 2];
    let specs: Vec<TensorSpec<'_>> = t
        .iter()
        .map(|(n, s, v)| TensorSpec {
            name: n,
            shape: s,
            data: if n == "head.bias" {
                TensorData::I32(&as_i32)
            } else {
                TensorData::F32(v)
            },
        })
        .collect();
    let mut out = vec![0; format::required_len(&cfg, Precision::F32, &specs).unwrap()];
    format::write_model(&mut out, &cfg, Precision::F32, &specs).unwrap();
    assert_eq!(
        Model::from_bytes(&out).unwrap_err(),
        LoadError::WrongDtype {
            tensor: TensorKey::HeadBias,
            expected: DType::F32,
            found: DType::I32
        }
    );
}

#[test]
fn rejects_invalid_configs() {
    let cases = [
        (
            ModelConfig { heads: 3, ..tiny() },
            ConfigError::HeadsDoNotDivideHidden,
        ),
        (ModelConfig { ffn: 0, ..tiny() }, ConfigError::ZeroDimension),
        (
            ModelConfig {
                max_rows: 65,
                ..tiny()
            },
            ConfigError::TooLarge,
        ),
        (
            ModelConfig {
                layers: 9,
                ..tiny()
            },
            ConfigError::TooLarge,
        ),
    ];
    for (cfg, want) in cases {
        assert_eq!(
            Model::from_bytes(&with(&cfg, |_| {})).unwrap_err(),
            LoadError::InvalidConfig(want)
        );
    }
}

#[test]
fn int8_without_int8_tensors_is_rejected() {
    let cfg = tiny();
    let t = random_tensors(&cfg, 7, 0.5);
    let specs: Vec<TensorSpec<'_>> = t
        .iter()
        .map(|(n, s, v)| TensorSpec {
            name: n,
            shape: s,
            data: TensorData::F32(v),
        })
        .collect();
    let mut out = vec![0; format::required_len(&cfg, Precision::Int8, &specs).unwrap()];
    format::write_model(&mut out, &cfg, Precision::Int8, &specs).unwrap();
    assert!(Model::from_bytes(&out).is_err());
}

#[test]
fn header_edits_behind_a_valid_crc_are_caught() {
    // header_len one larger than the header: entries no longer end where declared.
    let mut f = tiny_file();
    let hl = u32::from_le_bytes(f[12..16].try_into().unwrap());
    let payload_start = (24 + hl as usize).div_ceil(16) * 16;
    assert!(
        (24 + hl as usize) < payload_start,
        "the tiny file has header padding"
    );
    f[12..16].copy_from_slice(&(hl + 1).to_le_bytes());
    fix_crc(&mut f);
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::HeaderLengthMismatch
    );
    // header_len pointing past the file.
    let mut f = tiny_file();
    f[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
    fix_crc(&mut f);
    assert_eq!(
        Model::from_bytes(&f).unwrap_err(),
        LoadError::MalformedHeader
    );
    // Garbage header bytes with a valid CRC: an error, never a panic.
    for seed in 0..200u8 {
        let mut f = tiny_file();
        for (i, b) in f[24..24 + hl as usize].iter_mut().enumerate() {
            *b = b.wrapping_mul(seed).wrapping_add(i as u8 ^ seed);
        }
        fix_crc(&mut f);
        let _ = Model::from_bytes(&f);
    }
}

#[test]
fn errors_display_clearly() {
    let msg = LoadError::ShapeMismatch {
        tensor: TensorKey::Layer(1, LayerTensor::InProjWeight),
        expected: format::Shape::new(&[96, 32]).unwrap(),
        found: format::Shape::new(&[32, 96]).unwrap(),
    }
    .to_string();
    assert_eq!(
        msg,
        "tensor layers.1.self_attn.in_proj_weight has shape [32, 96], expected [96, 32]"
    );
}

#[test]
fn loads_and_steps_from_a_misaligned_buffer() {
    use agtrl_core::policy::step;
    use agtrl_core::scratch::Scratch;
    let f = tiny_file();
    let mut shifted = vec![0u8; f.len() + 3];
    shifted[3..].copy_from_slice(&f);
    let a = Model::from_bytes(&f).unwrap();
    let b = Model::from_bytes(&shifted[3..]).unwrap();
    let obs = [0.5, -1.0, 0.25, 1.0, 0.0, 2.0];
    let (mut s1, mut s2) = (Scratch::<4, 4, 3, 2>::new(), Scratch::<4, 4, 3, 2>::new());
    let qa = step(&a, &obs, &[3, 2], None, &mut s1).unwrap().q.to_vec();
    let qb = step(&b, &obs, &[3, 2], None, &mut s2).unwrap().q.to_vec();
    assert_eq!(qa, qb);
}
