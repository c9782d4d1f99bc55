//! The `agtrl-export` binary end to end: the happy paths, and every class of bad input giving a
//! distinct, clear message and a non-zero exit status (never a panic).

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use agtrl_core::format::{Container, DType, TensorData, TensorSpec, write_model};
use safetensors::tensor::TensorView;

const BIN: &str = env!("CARGO_BIN_EXE_agtrl-export");
const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/fixtures");

fn fixture(name: &str) -> PathBuf {
    Path::new(DIR).join(name)
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN).args(args).output().expect("binary runs")
}

/// Asserts failure with `needle` in stderr and no panic; returns stderr.
fn fails_with(args: &[&str], needle: &str) -> String {
    let out = run(args);
    let err = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(!out.status.success(), "{args:?} succeeded");
    assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?} panicked: {err}");
    assert!(
        err.contains(needle),
        "{args:?}: expected {needle:?} in stderr, got: {err}"
    );
    err
}

fn ok(args: &[&str]) -> Output {
    let out = run(args);
    assert!(
        out.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn tmp() -> tempfile::TempDir {
    tempfile::tempdir().unwrap()
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// (name, shape, f32 values) of one safetensors tensor.
type Named = (String, Vec<usize>, Vec<f32>);

/// The tiny state_dict plus its metadata, for making bad files.
fn tiny_tensors() -> (Vec<Named>, HashMap<String, String>) {
    let bytes = std::fs::read(fixture("tiny.safetensors")).unwrap();
    let (_, meta) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = Vec::new();
    for (name, view) in st.tensors() {
        let vals = view
            .data()
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
            .collect();
        out.push((name, view.shape().to_vec(), vals));
    }
    (out, meta.metadata().clone().unwrap_or_default())
}

fn write_safetensors(path: &Path, tensors: &[Named], meta: Option<HashMap<String, String>>) {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect())
        .collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((n, shape, _), b)| {
            (
                n.clone(),
                TensorView::new(safetensors::Dtype::F32, shape.clone(), b).unwrap(),
            )
        })
        .collect();
    std::fs::write(path, safetensors::serialize(views, meta).unwrap()).unwrap();
}

#[test]
fn import_inspect_infer_embed_happy_path() {
    let d = tmp();
    let (f32_out, int8_out) = (d.path().join("m32.agtrl"), d.path().join("m8.agtrl"));
    let st = fixture("tiny.safetensors");
    ok(&[
        "import-safetensors",
        s(&st),
        "--format",
        "f32",
        "-o",
        s(&f32_out),
    ]);
    let out = ok(&[
        "import-safetensors",
        s(&st),
        "--format",
        "int8",
        "--calib",
        s(&fixture("tiny_io.json")),
        "-o",
        s(&int8_out),
    ]);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains("largest quantization error per weight tensor"));
    assert!(log.contains("layers.0.linear1.weight"));
    assert!(log.contains("greedy agreement"));
    // The export equals the pinned fixture.
    assert_eq!(
        std::fs::read(&int8_out).unwrap(),
        std::fs::read(fixture("tiny.int8.agtrl")).unwrap()
    );
    // inspect: text and JSON.
    let text = String::from_utf8(ok(&["inspect", s(&int8_out)]).stdout).unwrap();
    for needle in [
        "int8",
        "checksum",
        "embed.weight.requant",
        "grid step/2",
        "activations (bits, scale, zero point)",
        "measured at export",
    ] {
        assert!(text.contains(needle), "inspect lacks {needle}: {text}");
    }
    let json: serde_json::Value =
        serde_json::from_slice(&ok(&["inspect", s(&f32_out), "--json"]).stdout).unwrap();
    assert_eq!(json["precision"], "f32");
    assert_eq!(json["file_bytes"], 3280);
    // infer: one object in, one object out; a list in, a list out.
    let one = d.path().join("one.json");
    std::fs::write(
        &one,
        r#"{"obs": [[0.5, -1.0, 0.25, 2.0, 1.0, 0.0], [0.1, 0.2, 0.3, 0.4, 0.0, 1.0]],
            "allow": [[true, true], [false, true]], "available": [true, false, true, true]}"#,
    )
    .unwrap();
    let r: serde_json::Value =
        serde_json::from_slice(&ok(&["infer", s(&f32_out), "--input", s(&one)]).stdout).unwrap();
    assert_eq!(r["q"].as_array().unwrap().len(), 4);
    assert_eq!(r["probs"][1], 0.0, "unavailable action has probability 0");
    assert_ne!(r["greedy"], 1);
    let r8: serde_json::Value =
        serde_json::from_slice(&ok(&["infer", s(&int8_out), "--input", s(&one)]).stdout).unwrap();
    assert_eq!(r8["greedy"], r["greedy"]);
    let list: serde_json::Value = serde_json::from_slice(
        &ok(&[
            "infer",
            s(&int8_out),
            "--input",
            s(&fixture("tiny_io.json")),
        ])
        .stdout,
    )
    .unwrap();
    assert_eq!(list.as_array().unwrap().len(), 32);
    // embed: include_bytes! with a relative path, or inline.
    let rs = d.path().join("model.rs");
    ok(&["embed", s(&int8_out), "-o", s(&rs)]);
    let src = std::fs::read_to_string(&rs).unwrap();
    assert!(src.contains("#[repr(C, align(16))]"));
    assert!(src.contains("include_bytes!(\"m8.agtrl\")"), "{src}");
    ok(&["embed", s(&int8_out), "-o", s(&rs), "--inline"]);
    let src = std::fs::read_to_string(&rs).unwrap();
    assert!(src.contains("pub const MODEL_LEN: usize = 2944;"));
    assert!(!src.contains("include_bytes!"));
}

#[test]
fn export_from_a_run_folder() {
    let d = tmp();
    let runs = d.path().join("run");
    std::fs::create_dir(&runs).unwrap();
    std::fs::copy(fixture("tiny.safetensors"), runs.join("model.safetensors")).unwrap();
    std::fs::copy(fixture("tiny_io.json"), runs.join("calib.json")).unwrap();
    // The trainer's config.json: sizes at the top level.
    std::fs::write(
        runs.join("config.json"),
        r#"{"env": "spread", "hidden": 8, "heads": 2, "layers": 1, "ffn": 16, "seed": 1}"#,
    )
    .unwrap();
    let out = d.path().join("m8.agtrl");
    let o = ok(&[
        "export",
        "--run",
        s(&runs),
        "--format",
        "int8",
        "-o",
        s(&out),
    ]);
    let log = String::from_utf8_lossy(&o.stderr);
    assert!(log.contains("calib.json"), "{log}");
    assert!(!log.contains("warning"), "{log}");
    // Same calibration data, same bytes as the pinned import.
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(fixture("tiny.int8.agtrl")).unwrap()
    );
    // Without calib.json: synthetic calibration, with a warning.
    std::fs::remove_file(runs.join("calib.json")).unwrap();
    let o = ok(&[
        "export",
        "--run",
        s(&runs),
        "--format",
        "int8",
        "-o",
        s(&out),
    ]);
    assert!(String::from_utf8_lossy(&o.stderr).contains("warning: no calibration"));
    // Mismatching config.json.
    std::fs::write(runs.join("config.json"), r#"{"hidden": 16}"#).unwrap();
    fails_with(
        &[
            "export",
            "--run",
            s(&runs),
            "--format",
            "f32",
            "-o",
            s(&out),
        ],
        "config.json says hidden = 16, but the model's agtrl_config says 8",
    );
    // Not a run folder.
    fails_with(
        &[
            "export",
            "--run",
            s(d.path()),
            "--format",
            "f32",
            "-o",
            s(&out),
        ],
        "has no model.safetensors",
    );
}

#[test]
fn bad_weight_files_each_get_their_own_message() {
    let d = tmp();
    let good = std::fs::read(fixture("tiny.f32.agtrl")).unwrap();
    let write = |name: &str, bytes: &[u8]| {
        let p = d.path().join(name);
        std::fs::write(&p, bytes).unwrap();
        p
    };
    // Wrong magic: a safetensors file given to inspect.
    fails_with(
        &["inspect", s(&fixture("tiny.safetensors"))],
        "not an agtrl weight file (bad magic)",
    );
    // Unsupported version.
    let mut v4 = good.clone();
    v4[8] = 4;
    let p = write("v4.agtrl", &v4);
    fails_with(
        &["inspect", s(&p)],
        "unsupported format version 4 (this build reads versions 2..=3)",
    );
    // A format-1 file (int8 activations, int8 embedding) names the fix.
    let mut v1 = good.clone();
    v1[8] = 1;
    let p = write("v1.agtrl", &v1);
    fails_with(
        &["inspect", s(&p)],
        "format version 1 is older than this build's versions 2..=3: re-export the model",
    );
    // Checksum mismatch (a payload byte).
    let mut flipped = good.clone();
    let last = flipped.len() - 5;
    flipped[last] ^= 0x40;
    let p = write("flip.agtrl", &flipped);
    fails_with(&["inspect", s(&p)], "checksum mismatch");
    // Truncated.
    let p = write("short.agtrl", &good[..good.len() - 1]);
    fails_with(
        &["infer", s(&p), "--input", s(&fixture("tiny_io.json"))],
        "truncated",
    );
    // Missing file.
    fails_with(
        &["inspect", "/nonexistent/x.agtrl"],
        "cannot read /nonexistent/x.agtrl",
    );
    // int8 scales: zero and negative, rewritten with a valid checksum.
    let int8 = std::fs::read(fixture("tiny.int8.agtrl")).unwrap();
    for (value, needle) in [
        (0.0f32, "is zero"),
        (-0.5, "is negative"),
        (f32::NAN, "is not finite"),
    ] {
        let p = write("scale.agtrl", &with_scale(&int8, value));
        fails_with(&["inspect", s(&p)], needle);
    }
}

/// The int8 fixture with element 0 of `layers.0.linear2.weight.scale` replaced.
fn with_scale(file: &[u8], value: f32) -> Vec<u8> {
    let c = Container::parse(file).unwrap();
    let owned: Vec<(String, Vec<u32>, DType, Vec<u8>)> = c
        .tensors()
        .map(|t| {
            let mut data = t.data.to_vec();
            if t.name == "layers.0.linear2.weight.scale" {
                data[..4].copy_from_slice(&value.to_le_bytes());
            }
            (t.name.to_string(), t.shape.dims().to_vec(), t.dtype, data)
        })
        .collect();
    let f32s: Vec<Vec<f32>> = owned
        .iter()
        .map(|t| {
            t.3.chunks_exact(4)
                .map(|b| f32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i32s: Vec<Vec<i32>> = owned
        .iter()
        .map(|t| {
            t.3.chunks_exact(4)
                .map(|b| i32::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i8s: Vec<Vec<i8>> = owned
        .iter()
        .map(|t| t.3.iter().map(|b| *b as i8).collect())
        .collect();
    let i16s: Vec<Vec<i16>> = owned
        .iter()
        .map(|t| {
            t.3.chunks_exact(2)
                .map(|b| i16::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let i64s: Vec<Vec<i64>> = owned
        .iter()
        .map(|t| {
            t.3.chunks_exact(8)
                .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
                .collect()
        })
        .collect();
    let specs: Vec<TensorSpec<'_>> = owned
        .iter()
        .enumerate()
        .map(|(i, t)| TensorSpec {
            name: &t.0,
            shape: &t.1,
            data: match t.2 {
                DType::F32 => TensorData::F32(&f32s[i]),
                DType::I32 => TensorData::I32(&i32s[i]),
                DType::I16 => TensorData::I16(&i16s[i]),
                DType::I64 => TensorData::I64(&i64s[i]),
                _ => TensorData::I8(&i8s[i]),
            },
        })
        .collect();
    let mut out = vec![0u8; file.len() + 1024];
    let n = write_model(&mut out, c.config(), c.precision(), &specs).unwrap();
    out.truncate(n);
    out
}

#[test]
fn bad_safetensors_each_get_their_own_message() {
    let d = tmp();
    let out = d.path().join("o.agtrl");
    let (tensors, meta) = tiny_tensors();
    let case = |name: &str, ts: &[Named], meta: Option<HashMap<String, String>>, needle: &str| {
        let p = d.path().join(name);
        write_safetensors(&p, ts, meta);
        fails_with(
            &[
                "import-safetensors",
                s(&p),
                "--format",
                "int8",
                "-o",
                s(&out),
            ],
            needle,
        );
    };
    // Missing tensor.
    let missing: Vec<_> = tensors
        .iter()
        .filter(|t| t.0 != "head.bias")
        .cloned()
        .collect();
    case(
        "missing.safetensors",
        &missing,
        Some(meta.clone()),
        "missing tensor head.bias",
    );
    // Extra tensor.
    let mut extra = tensors.clone();
    extra.push(("layers.0.adapter.weight".into(), vec![2], vec![0.0, 1.0]));
    case(
        "extra.safetensors",
        &extra,
        Some(meta.clone()),
        "unexpected tensor layers.0.adapter.weight",
    );
    // Shape mismatch against the config.
    let mut shaped = tensors.clone();
    let t = shaped
        .iter_mut()
        .find(|t| t.0 == "layers.0.linear1.weight")
        .unwrap();
    t.1 = vec![8, 16];
    case(
        "shape.safetensors",
        &shaped,
        Some(meta.clone()),
        "tensor layers.0.linear1.weight has shape [8, 16], the config implies [16, 8]",
    );
    // NaN and inf weights.
    for (v, file) in [
        (f32::NAN, "nan.safetensors"),
        (f32::INFINITY, "inf.safetensors"),
    ] {
        let mut bad = tensors.clone();
        bad.iter_mut().find(|t| t.0 == "embed.weight").unwrap().2[3] = v;
        case(
            file,
            &bad,
            Some(meta.clone()),
            "tensor embed.weight element 3 is not finite",
        );
    }
    // No config metadata; a config that disagrees with the shapes; a broken config.
    case(
        "nometa.safetensors",
        &tensors,
        None,
        "no \"agtrl_config\" key",
    );
    let mut wrong = meta.clone();
    wrong.insert(
        "agtrl_config".into(),
        r#"{"feat_dim": 6, "hidden": 8, "heads": 2, "layers": 2, "ffn": 16, "n_actions": 4}"#
            .into(),
    );
    case(
        "config.safetensors",
        &tensors,
        Some(wrong),
        "missing tensor layers.1.",
    );
    let mut heads = meta.clone();
    heads.insert(
        "agtrl_config".into(),
        r#"{"feat_dim": 6, "hidden": 8, "heads": 3, "layers": 1, "ffn": 16, "n_actions": 4}"#
            .into(),
    );
    case(
        "heads.safetensors",
        &tensors,
        Some(heads),
        "heads does not divide hidden",
    );
    // Not safetensors at all.
    let junk = d.path().join("junk.safetensors");
    std::fs::write(&junk, b"definitely not a safetensors file").unwrap();
    fails_with(
        &[
            "import-safetensors",
            s(&junk),
            "--format",
            "f32",
            "-o",
            s(&out),
        ],
        "not a safetensors file",
    );
    assert!(!out.exists(), "no output is written on failure");
}

#[test]
fn bad_observation_json_is_named() {
    let model = fixture("tiny.int8.agtrl");
    let d = tmp();
    let case = |json: &str, needle: &str| {
        let p = d.path().join("in.json");
        std::fs::write(&p, json).unwrap();
        fails_with(&["infer", s(&model), "--input", s(&p)], needle);
    };
    case(
        r#"{"obs": [[1.0, 2.0]], "allow": [[true]]}"#,
        "sample 0 row 0: 2 features, the model takes 6",
    );
    case(
        r#"{"obs": [[1,2,3,4,5,6],[1,2,3,4,5,6]], "allow": [[true, false], [false, false]]}"#,
        "allow[1][1] must be true",
    );
    case(
        r#"{"obs": [[1,2,3,4,5,6]], "allow": [[true, true]]}"#,
        "allow must be 1×1",
    );
    case(
        r#"{"obs": [[1,2,3,4,5,6]], "allow": [[true]], "available": [false, false, false, false]}"#,
        "available must hold 4 flags with at least one true",
    );
    case(r#"{"samples": []}"#, "holds no samples");
    case(r#"[1, 2, 3]"#, "not a sample file");
    let rows = vec!["[1,2,3,4,5,6]"; 17].join(",");
    let allow: Vec<String> = (0..17)
        .map(|i| {
            let r: Vec<&str> = (0..17)
                .map(|k| if k == i { "true" } else { "false" })
                .collect();
            format!("[{}]", r.join(","))
        })
        .collect();
    case(
        &format!(r#"{{"obs": [{rows}], "allow": [{}]}}"#, allow.join(",")),
        "17 rows, the model takes 1..=16",
    );
    // Unknown flags and values are clap errors (exit 2), still no panic.
    let out = run(&["import-safetensors", "x", "--format", "int4", "-o", "y"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("invalid value 'int4'"));
}

/// `--int-norm` writes the pinned version-3 file that `inspect` names, and is an error where
/// it cannot apply (an f32 export).
#[test]
fn int_norm_export_and_its_misuse() {
    let d = tmp();
    let out = d.path().join("n.agtrl");
    let st = fixture("tiny.safetensors");
    let calib = fixture("tiny_io.json");
    ok(&[
        "import-safetensors",
        s(&st),
        "--format",
        "int8",
        "--int-norm",
        "--calib",
        s(&calib),
        "-o",
        s(&out),
    ]);
    assert_eq!(
        std::fs::read(&out).unwrap(),
        std::fs::read(fixture("tiny.intnorm.agtrl")).unwrap()
    );
    let text = String::from_utf8(ok(&["inspect", s(&out)]).stdout).unwrap();
    assert!(text.contains("agtrl v3 (int8-int-norm)"), "{text}");
    assert!(text.contains("quant.norm_shifts"), "{text}");
    fails_with(
        &[
            "import-safetensors",
            s(&st),
            "--format",
            "f32",
            "--int-norm",
            "-o",
            s(&d.path().join("f.agtrl")),
        ],
        "--int-norm applies to --format int8 only",
    );
}
