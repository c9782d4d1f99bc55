# timeout: 900
# agtrl-env: the trace-replay CLI on every mpe2 trace (recorded fixtures + the generated ones
# in agtrl-train/agtrl-env/tests/traces) and every JaxMARL SMAX trace, and proof that it
# exits non-zero on a deviating or malformed trace of either kind. (The same replays also run as tests in `cargo test --workspace`;
# this step checks the binary and its exit codes.)
set -euo pipefail
fixtures=agtrl-train/agtrl-env/tests/fixtures/mpe
smax=agtrl-train/agtrl-env/tests/fixtures/smax
cargo build --release -p agtrl-env --bin agtrl-replay-trace
bin="${CARGO_TARGET_DIR:-target}/release/agtrl-replay-trace"
"$bin" "$fixtures" agtrl-train/agtrl-env/tests/traces "$smax" "$smax-more"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
# A trace with one action changed (agent 0 at t = 4: 0 -> 1, anything else -> 0) must fail
# the 1e-9 check.
sed -E 's/("t":4,"actions":\[)0/\1X/; s/("t":4,"actions":\[)[1-4]/\10/; s/("t":4,"actions":\[)X/\11/' \
    "$fixtures/simple_spread_N3_seed2.json" > "$tmp/corrupted.json"
if cmp -s "$fixtures/simple_spread_N3_seed2.json" "$tmp/corrupted.json"; then
    echo "ERROR: could not corrupt the trace (format changed?)" >&2
    exit 1
fi
head -c 1000 "$fixtures/simple_tag_g1_a3_o2_seed1.json" > "$tmp/truncated.json"
# SMAX: ally 0's first action in the random 5m_vs_6m trace, south (2) -> north (0); and the
# first half of a file.
sed -E '0,/"ally_actions":\[2,/s//"ally_actions":[0,/' \
    "$smax/5m_vs_6m_random_seed1.json" > "$tmp/smax-corrupted.json"
if cmp -s "$smax/5m_vs_6m_random_seed1.json" "$tmp/smax-corrupted.json"; then
    echo "ERROR: could not corrupt the SMAX trace (format changed?)" >&2
    exit 1
fi
head -c 40000 "$smax/3m_heuristic_seed5.json" > "$tmp/smax-truncated.json"
for bad in corrupted truncated smax-corrupted smax-truncated; do
    if "$bin" "$tmp/$bad.json"; then
        echo "ERROR: agtrl-replay-trace accepted the $bad trace" >&2
        exit 1
    fi
    echo "ok: $bad trace rejected"
done
