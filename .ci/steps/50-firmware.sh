# timeout: 2400
# Firmware proof: agtrl-core policies on an emulated Cortex-M4F, bit for bit.
#  1. installs qemu-system-arm, the thumb targets and llvm-tools (llvm-size);
#  2. builds the insn_count QEMU plugin against the installed QEMU's qemu-plugin.h;
#  3. the host tool records Spread observations and exports an f32, an int8 and an int-norm
#     int8 model (integer LayerNorm and softmax) with agtrl-export;
#  4. builds the firmware for thumbv7em-none-eabihf (f32 + int8 + int-norm) and
#     thumbv6m-none-eabi (int8 + int-norm), runs each under QEMU with a hard time limit and the
#     plugin; then the size-only image (agtrl-core + the int-norm model, R = 32) per target;
#  5. the host recomputes every step with agtrl-core and compares greedy actions and every
#     Q value bit for bit, then checks instructions/step, stack, flash and RAM against
#     examples/firmware-cortex-m/EXPECTED.md (fails on a regression beyond +25%).
# Any missing tool or failed check fails the step loudly. (No --locked: the firmware and host
# crates follow agtrl-core/env/export's dependencies as those crates evolve.)
set -euo pipefail
cd "$(dirname "$0")/../.."
root=$PWD
fw=$root/examples/firmware-cortex-m
work=${CARGO_TARGET_DIR:-$root/target}/firmware-ci
mkdir -p "$work"

fail() { echo "50-firmware: FAILED: $*" >&2; exit 1; }

echo "--- tools"
if ! command -v qemu-system-arm >/dev/null; then
    apt-get update -qq || fail "apt-get update"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-system-arm >/dev/null \
        || fail "apt-get install qemu-system-arm"
fi
qemu-system-arm --version > "$work/qemu-version.txt"; sed -n 1p "$work/qemu-version.txt"
rustup target add thumbv7em-none-eabihf thumbv6m-none-eabi || fail "rustup target add"
rustup component add llvm-tools || fail "rustup component add llvm-tools"
sysroot=$(rustc --print sysroot)
llvm_size=$(find "$sysroot" -name llvm-size -type f -print -quit)
[ -x "$llvm_size" ] || fail "llvm-size not found under $sysroot"

echo "--- insn_count plugin"
bash "$fw/qemu-insn-count/build.sh" "$work/plugin" || fail "building the QEMU plugin"
plugin=$work/plugin/libinsn_count.so

echo "--- host tool: record observations, export f32 and int8 models"
(cd "$fw/host" && CARGO_TARGET_DIR="$work/host-target" cargo build --release) \
    || fail "building the host tool"
host=$(find "$work/host-target" -path '*release/agtrl-fw-host' -type f -print -quit)
[ -x "$host" ] || fail "host tool binary not found"
"$host" gen "$work/data" || fail "generating firmware inputs"

# run_one TARGET KEY [cargo flags...]: build, run under QEMU, check against the host.
run_one() {
    local target=$1 key=$2; shift 2
    echo "--- firmware $target ($key) $*"
    (cd "$fw" && AGTRL_FW_DATA="$work/data" CARGO_TARGET_DIR="$work/fw-target" \
        cargo build --release --target "$target" --bin agtrl-firmware-cortex-m "$@") \
        || fail "building firmware for $target"
    local elf=$work/fw-target/$target/release/agtrl-firmware-cortex-m
    local log=$work/qemu-$key.log
    # ARMv6-M code runs on QEMU's Cortex-M4 model (a superset); see EXPECTED.md.
    if ! QEMU_TIMEOUT=300 "$fw/run-qemu.sh" "$elf" "$plugin" > "$log" 2>&1; then
        tail -n 30 "$log" >&2
        fail "firmware $key exited non-zero under QEMU"
    fi
    grep -E '^AGTRL (stack|done)' "$log"
    "$llvm_size" "$elf"
    read -r text data bss _ < <("$llvm_size" "$elf" | tail -n1)
    "$host" check "$work/data" "$log" --expected "$fw/EXPECTED.md" --key "$key" \
        --flash "$((text + data))" --ram "$((data + bss))" \
        || fail "firmware $key: host check failed"
}

# run_size TARGET KEY: the size-only image (no plugin needed: it is measured by llvm-size and
# its painted stack), checked bit for bit and against its recorded size.
run_size() {
    local target=$1 key=$2
    echo "--- size-only firmware $target ($key)"
    (cd "$fw" && AGTRL_FW_DATA="$work/data" CARGO_TARGET_DIR="$work/fw-target" \
        cargo build --profile size --target "$target" --bin agtrl-firmware-size \
        --no-default-features --features small) \
        || fail "building the size-only firmware for $target"
    local elf=$work/fw-target/$target/size/agtrl-firmware-size
    local log=$work/qemu-$key.log
    if ! QEMU_TIMEOUT=300 "$fw/run-qemu.sh" "$elf" > "$log" 2>&1; then
        tail -n 30 "$log" >&2
        fail "size-only firmware $key exited non-zero under QEMU"
    fi
    grep -E '^AGTRL (stack|done)' "$log"
    "$llvm_size" "$elf"
    read -r text data bss _ < <("$llvm_size" "$elf" | tail -n1)
    "$host" check "$work/data" "$log" --size-only --expected "$fw/EXPECTED.md" --key "$key" \
        --flash "$((text + data))" --ram "$((data + bss))" \
        || fail "size-only firmware $key: host check failed"
}

run_one thumbv7em-none-eabihf thumbv7em
run_one thumbv6m-none-eabi thumbv6m --no-default-features
run_size thumbv7em-none-eabihf thumbv7em-size
run_size thumbv6m-none-eabi thumbv6m-size
echo "50-firmware: firmware steps equal the host's bit for bit on thumbv7em and thumbv6m"
