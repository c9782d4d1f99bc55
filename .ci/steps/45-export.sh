# timeout: 1200
# agtrl-export end to end on the committed fixtures (the pinned int8 bytes must come out again),
# and the cargo-fuzz targets (outside the workspace) must still compile against
# agtrl-core. Running the fuzzers is a manual step: agtrl-core/fuzz/README.md.
set -euo pipefail
fx=agtrl-export/tests/fixtures
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# The binary built by the test step (same feature resolution: no second build).
cargo test --workspace --release --no-run
bin=${CARGO_TARGET_DIR:-target}/release/agtrl-export
"$bin" import-safetensors "$fx/tiny.safetensors" --format int8 --calib "$fx/tiny_io.json" -o "$tmp/m.agtrl"
cmp "$tmp/m.agtrl" "$fx/tiny.int8.agtrl"
"$bin" inspect "$tmp/m.agtrl"
# The independent Python reader (written from FORMAT.md) must read the three pinned files, and
# refuse a format-1 file with the re-export hint.
command -v python3 >/dev/null || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq python3 >/dev/null; } \
    || { echo "45-export: python3 is needed for agtrl-core/fixtures/read_agtrl.py" >&2; exit 1; }
# (Output goes to a file before grep: `reader | grep -q` under pipefail fails whenever grep exits
# before the reader's last write, a race that depends on the machine.)
python3 agtrl-core/fixtures/read_agtrl.py "$fx/tiny.int8.agtrl" > "$tmp/py-int8.txt"
grep -q '^activations (bits, scale, zero point)' "$tmp/py-int8.txt"
python3 agtrl-core/fixtures/read_agtrl.py "$fx/tiny.f32.agtrl" > "$tmp/py-f32.txt"
grep -q '^version 2, precision f32' "$tmp/py-f32.txt"
python3 agtrl-core/fixtures/read_agtrl.py "$fx/tiny.intnorm.agtrl" > "$tmp/py-intnorm.txt"
grep -q '^version 3, precision int8-int-norm' "$tmp/py-intnorm.txt"
if python3 agtrl-core/fixtures/read_agtrl.py agtrl-core/fuzz/seeds/loader/v1_tiny.int8.agtrl 2> "$tmp/v1.txt"; then
    echo "the Python reader accepted a format-1 file" >&2; exit 1
fi
grep -q 're-export' "$tmp/v1.txt"
"$bin" infer "$tmp/m.agtrl" --input "$fx/tiny_io.json" > "$tmp/out.json"
"$bin" embed "$tmp/m.agtrl" -o "$tmp/model.rs"
grep -q 'align(16)' "$tmp/model.rs"
# A corrupted file (its stored CRC's first byte zeroed: it is 0xb7) must fail with a message.
cp "$tmp/m.agtrl" "$tmp/bad.agtrl"
printf '\x00' | dd of="$tmp/bad.agtrl" bs=1 seek=20 conv=notrunc status=none
if "$bin" inspect "$tmp/bad.agtrl" 2> "$tmp/err.txt"; then
    echo "a corrupted model was accepted" >&2; exit 1
fi
grep -q 'checksum mismatch' "$tmp/err.txt"
# The fuzz targets must still compile against agtrl-core. `cargo check` needs no nightly (only
# `cargo fuzz run` does, for the sanitizer flags), so the check runs on the machine's stable
# toolchain and never depends on fetching another one. (No --locked: the fuzz crate keeps
# cargo-fuzz's .gitignore, which leaves its Cargo.lock out of git.)
cargo check --manifest-path agtrl-core/fuzz/Cargo.toml --bins
