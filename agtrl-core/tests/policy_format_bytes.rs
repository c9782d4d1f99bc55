//! Pins the exact bytes of a tiny weight file, so the format cannot drift silently: changing
//! anything the writer emits requires bumping `FORMAT_VERSION` and these bytes on purpose.

use agtrl_core::config::{AttentionKind, ModelConfig};
use agtrl_core::format::{
    self, Container, FORMAT_VERSION, Precision, TensorData, TensorSpec, crc32, expected_tensors,
};

/// feat 2, hidden 2, 1 head, 1 layer, ffn 2, 2 actions, 2 rows.
fn tiny_config() -> ModelConfig {
    ModelConfig {
        feat_dim: 2,
        hidden: 2,
        heads: 1,
        layers: 1,
        ffn: 2,
        n_actions: 2,
        max_rows: 2,
        attention: AttentionKind::Softmax,
    }
}

/// Writes the tiny model with element `i` of tensor `t` = `(t * 8 + i) / 16 - 1`.
fn tiny_file() -> Vec<u8> {
    let config = tiny_config();
    let keys: Vec<_> = expected_tensors(&config).collect();
    let names: Vec<String> = keys.iter().map(|k| k.to_string()).collect();
    let shapes: Vec<Vec<u32>> = keys
        .iter()
        .map(|k| k.expected_shape(&config).unwrap().dims().to_vec())
        .collect();
    let data: Vec<Vec<f32>> = shapes
        .iter()
        .enumerate()
        .map(|(t, s)| {
            let n: u32 = s.iter().product();
            (0..n)
                .map(|i| (t as f32 * 8.0 + i as f32) / 16.0 - 1.0)
                .collect()
        })
        .collect();
    let specs: Vec<TensorSpec<'_>> = (0..keys.len())
        .map(|t| TensorSpec {
            name: &names[t],
            shape: &shapes[t],
            data: TensorData::F32(&data[t]),
        })
        .collect();
    let len = format::required_len(&config, Precision::F32, &specs).unwrap();
    let mut out = vec![0xAAu8; len + 7];
    let written = format::write_model(&mut out, &config, Precision::F32, &specs).unwrap();
    assert_eq!(written, len);
    out.truncate(written);
    out
}

/// The 792 bytes of `tiny_file()` in format version 2 (preamble, header, payload). Version 2
/// changed the int8 tensor set only: these f32 bytes differ from version 1's in the version
/// field and the CRC alone (`...0100...93834960` in v1).
const PINNED_HEX: &str = concat!(
    "414754524c4e455402000000cf01000018030000989da2ec020201010202020000100c656d6265642e77656967687400",
    "02020200100a656d6265642e626961730001021008216c61796572732e302e73656c665f6174746e2e696e5f70726f6a",
    "5f7765696768740002060220301f6c61796572732e302e73656c665f6174746e2e696e5f70726f6a5f62696173000106",
    "5018226c61796572732e302e73656c665f6174746e2e6f75745f70726f6a2e776569676874000202027010206c617965",
    "72732e302e73656c665f6174746e2e6f75745f70726f6a2e62696173000102800108176c61796572732e302e6c696e65",
    "6172312e77656967687400020202900110156c61796572732e302e6c696e656172312e62696173000102a00108176c61",
    "796572732e302e6c696e656172322e77656967687400020202b00110156c61796572732e302e6c696e656172322e6269",
    "6173000102c00108156c61796572732e302e6e6f726d312e776569676874000102d00108136c61796572732e302e6e6f",
    "726d312e62696173000102e00108156c61796572732e302e6e6f726d322e776569676874000102f00108136c61796572",
    "732e302e6e6f726d322e626961730001028002080b686561642e7765696768740002020290021009686561642e626961",
    "73000102a00208000000000000000000000080bf000070bf000060bf000050bf000000bf0000e0be0000000000000000",
    "000000000000803d0000003e0000403e0000803e0000a03e0000c03e0000e03e0000003f0000103f0000203f0000303f",
    "0000003f0000103f0000203f0000303f0000403f0000503f00000000000000000000803f0000883f0000903f0000983f",
    "0000c03f0000c83f000000000000000000000040000004400000084000000c4000002040000024400000000000000000",
    "00004040000044400000484000004c400000604000006440000000000000000000008040000082400000000000000000",
    "000090400000924000000000000000000000a0400000a24000000000000000000000b0400000b2400000000000000000",
    "0000c0400000c2400000c4400000c6400000d0400000d240",
);

#[test]
fn format_bytes() {
    let file = tiny_file();
    let hex: String = file.iter().map(|b| format!("{b:02x}")).collect();
    // Version 3 added only the int-norm precision; f32 files are still written as version 2.
    assert_eq!(
        (FORMAT_VERSION, Precision::F32.min_version()),
        (3, 2),
        "bump the pinned bytes together with the version"
    );
    assert_eq!(
        hex, PINNED_HEX,
        "the writer's bytes changed: bump FORMAT_VERSION deliberately"
    );
}

#[test]
fn crc32_check_value() {
    assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
    assert_eq!(crc32(b""), 0);
}

#[test]
fn tiny_file_parses_back() {
    let file = tiny_file();
    let c = Container::parse(&file).unwrap();
    assert_eq!(*c.config(), tiny_config());
    assert_eq!(c.precision(), Precision::F32);
    assert_eq!(c.tensor_count(), 16);
    let names: Vec<&str> = c.tensors().map(|t| t.name).collect();
    assert_eq!(names[0], "embed.weight");
    assert_eq!(names[2], "layers.0.self_attn.in_proj_weight");
    assert_eq!(names[15], "head.bias");
    let w = c.tensor("layers.0.self_attn.in_proj_weight").unwrap();
    assert_eq!(w.shape.dims(), &[6, 2]);
    let vals: Vec<f32> = w.f32s().unwrap().iter().collect();
    assert_eq!(vals[0], 16.0 / 16.0 - 1.0);
    assert_eq!(vals[5], 21.0 / 16.0 - 1.0);
    // Every tensor is 16-byte aligned relative to the file start.
    for t in c.tensors() {
        let at = t.data.as_ptr() as usize - file.as_ptr() as usize;
        assert_eq!(at % 16, 0, "{}", t.name);
    }
}
