# timeout: 2400
# agtrl-train's GPU backends must at least compile (compile checks only: nothing runs on a GPU).
# Own target dir: the GPU feature sets resolve burn differently and must not invalidate the
# CPU build the other steps reuse. Measured cold on the 2-core dev machine: the wgpu check
# is ~340 s of CPU (305 s user + 34 s sys).
set -euo pipefail
gpu_target="${CARGO_TARGET_DIR:-target}/gpu-check"
echo "== cargo check -p agtrl-train --features wgpu"
CARGO_TARGET_DIR="$gpu_target" cargo check -p agtrl-train --features wgpu
echo "== cargo check -p agtrl-train --features cuda"
log=$(mktemp)
if CARGO_TARGET_DIR="$gpu_target" cargo check -p agtrl-train --features cuda 2>&1 | tee "$log"; then
    echo "cuda: compiles"
elif grep -q "tracel-llvm-bundler" "$log" && grep -q "failed to lookup address information\|Connection refused\|error sending request\|dns error" "$log"; then
    # cubecl-cuda -> cubecl-llvm -> tracel-llvm-bundler downloads an LLVM bundle in its
    # build script; without network access to its host that cannot be had here.
    echo "########################################################################" >&2
    echo "WARNING: cuda backend NOT checked: tracel-llvm-bundler's build script could not" >&2
    echo "download its LLVM bundle (no network to its host). Not an agtrl code error." >&2
    echo "########################################################################" >&2
else
    echo "ERROR: cargo check --features cuda failed (see above)" >&2
    exit 1
fi
rm -f "$log"
