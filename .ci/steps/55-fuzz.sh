# timeout: 1800
# The cargo-fuzz targets, each for a bounded time on the committed seed corpus (nightly through
# rustup, cargo-fuzz from crates.io). A crash fails the step; libFuzzer prints the input and
# the reproducer command, and the crashing input is kept under agtrl-core/fuzz/artifacts/.
set -euo pipefail
secs=${AGTRL_FUZZ_SECS:-60}
rustup toolchain install nightly --profile minimal
if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
    cargo install --locked cargo-fuzz
fi
cd agtrl-core/fuzz
for target in loader step; do
    corpus=$(mktemp -d)
    cp seeds/"$target"/* "$corpus"/
    extra=""
    if [ "$target" = loader ]; then extra="-max_len=8192"; fi
    echo "--- fuzz $target for ${secs}s"
    log=$(mktemp)
    # shellcheck disable=SC2086
    if ! cargo +nightly fuzz run "$target" "$corpus" -- -max_total_time="$secs" $extra >"$log" 2>&1; then
        tail -n 80 "$log"
        echo "55-fuzz: $target found a crash; the input and the reproducer are above" >&2
        exit 1
    fi
    tail -n 3 "$log"
    rm -rf "$corpus" "$log"
done
