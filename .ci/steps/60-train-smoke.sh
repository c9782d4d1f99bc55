# timeout: 1500
# agtrl-train: a tiny `agtrl train` + `eval` + `plot` + `replay-trace` in release, with
# bounded time; checks the run folder's files and the exit codes of bad input.
set -euo pipefail
fixtures=agtrl-train/agtrl-env/tests/fixtures/mpe
# The binary `cargo test --workspace --release` (step 20) already built: a per-package
# `cargo build` resolves features differently (dev-dependencies) and would rebuild burn.
cargo test --workspace --release --no-run
bin="${CARGO_TARGET_DIR:-target}/release/agtrl"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
run="$tmp/runs/smoke"
timeout 600 "$bin" train --env spread --steps 800 --seed 42 --n-envs 4 --rollout-len 25 \
    --eval-episodes 10 --quiet --out "$run"
for f in config.json metrics.csv checkpoint.safetensors model.safetensors calib.json curves.png eval.json; do
    if [ ! -s "$run/$f" ]; then
        echo "ERROR: run folder lacks $f" >&2
        exit 1
    fi
done
rows=$(($(wc -l < "$run/metrics.csv") - 1))
if [ "$rows" -ne 8 ]; then
    echo "ERROR: expected 8 metrics rows (800 steps / 100 per update), got $rows" >&2
    exit 1
fi
timeout 300 "$bin" eval --run "$run" --episodes 20 --comm-dropout 0.4 --drop-edges 1
timeout 300 "$bin" eval --run "$run" --episodes 10 --agents 6 --fov 360
"$bin" plot --run "$run" --out "$tmp/curves.png"
test -s "$tmp/curves.png"
"$bin" replay-trace "$fixtures" agtrl-train/agtrl-env/tests/traces \
    agtrl-train/agtrl-env/tests/fixtures/smax agtrl-train/agtrl-env/tests/fixtures/smax-more
# A SMAX trace cut short must be refused by `agtrl replay-trace` too.
head -c 5000 agtrl-train/agtrl-env/tests/fixtures/smax/3m_heuristic_seed5.json > "$tmp/smax-truncated.json"
if "$bin" replay-trace "$tmp/smax-truncated.json" 2> "$tmp/err"; then
    echo "ERROR: agtrl replay-trace accepted a truncated SMAX trace" >&2
    exit 1
fi
echo "ok: truncated SMAX trace refused ($(head -c 160 "$tmp/err"))"
# Bad input: each must exit non-zero.
head -c 1000 "$run/checkpoint.safetensors" > "$tmp/trunc" && cp "$tmp/trunc" "$run/checkpoint.safetensors"
for cmd in \
    "train --env sprad --steps 10 --out $tmp/x" \
    "train --env spread --steps 10 --out $tmp/x --ablation no-wings" \
    "train --env spread --steps 10 --out $run" \
    "train --env spread --steps 900 --seed 42 --n-envs 4 --rollout-len 25 --eval-episodes 10 --quiet --out $run --resume"; do
    if $bin $cmd 2> "$tmp/err"; then
        echo "ERROR: accepted: agtrl $cmd" >&2
        exit 1
    fi
    echo "ok: refused ($(head -c 160 "$tmp/err"))"
done
