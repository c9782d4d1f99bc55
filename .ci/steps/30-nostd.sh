# timeout: 1500
# no_std and no-alloc proofs for agtrl-core:
#  1. agtrl-core builds for two bare-metal targets (Cortex-M4F, and Cortex-M0 without
#     FPU or atomic CAS) — so it cannot use std;
#  2. examples/no-alloc-check, a #![no_std] #![no_main] x86_64 binary with NO global
#     allocator, builds, runs and passes its own checks — so nothing in agtrl-core's
#     dependency graph links `alloc` (rustc refuses such a binary);
#  3. the deliberate negatives: the same binary with a dependency that uses `alloc`
#     (feature `negative-alloc`: boxes a value; `negative-alloc-link-only`: only declares
#     `extern crate alloc`) must FAIL to build with rustc's missing-allocator error — so
#     check 2 has teeth.
set -euo pipefail
cd "$(dirname "$0")/../.."

targets=(thumbv7em-none-eabihf thumbv6m-none-eabi)
if ! rustup target add "${targets[@]}"; then
    echo "30-nostd: FAILED to install rustup targets ${targets[*]} (network? rustup?)" >&2
    exit 1
fi

for t in "${targets[@]}"; do
    echo "--- cargo build -p agtrl-core --target $t"
    cargo build -p agtrl-core --target "$t" --release
done

check=examples/no-alloc-check
# Its own target dir (it is its own workspace); under the caller's CARGO_TARGET_DIR if set.
# No --locked: its Cargo.lock follows agtrl-core's dependencies when they change.
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$PWD/target}/no-alloc-check"
bin="$CARGO_TARGET_DIR/release/no-alloc-check"
log="$CARGO_TARGET_DIR/negative.log"

echo "--- no-alloc-check: build and run (no global allocator)"
(cd "$check" && cargo build --release)
out=$("$bin")
echo "$out"
case "$out" in
    *"failures = 0"*) ;;
    *) echo "30-nostd: no-alloc-check ran but reported failures" >&2; exit 1 ;;
esac
# Belt and braces: no allocator entry points in the linked binary either.
if nm "$bin" | grep -E '__rust_alloc|__rust_dealloc|\bmalloc\b|\bcalloc\b|\brealloc\b'; then
    echo "30-nostd: allocator symbols found in no-alloc-check" >&2
    exit 1
fi

mkdir -p "$CARGO_TARGET_DIR"
# A dependency that boxes a value, and one that only declares `extern crate alloc`.
for feature in negative-alloc negative-alloc-link-only; do
    echo "--- no-alloc-check --features $feature: must FAIL to build"
    if (cd "$check" && cargo build --release --features "$feature") >"$log" 2>&1; then
        cat "$log"
        echo "30-nostd: the negative build ($feature: a dependency links alloc) SUCCEEDED: the check has no teeth" >&2
        exit 1
    fi
    if ! grep -q "no global memory allocator found" "$log"; then
        cat "$log"
        echo "30-nostd: the negative build ($feature) failed, but not for the missing allocator" >&2
        exit 1
    fi
    echo "negative build failed as required: $(grep -m1 'no global memory allocator' "$log")"
done
echo "30-nostd: ok"
