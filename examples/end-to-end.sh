#!/usr/bin/env bash
# The main job, end to end, on the embedded default (int8):
#   1. train a small MPE Spread (N = 3) policy with PPO and the paper's defaults (burn, CPU),
#   2. evaluate it greedily in burn (100 episodes),
#   3. export it to int8 (calibrated on the run's recorded observations) and to f32,
#   4. run the int8 model through agtrl-core, decentralised (each agent its own observation,
#      scratch and step, as firmware does), and compare it with f32 on the same rollouts.
#
# Usage: bash examples/end-to-end.sh            (RUN=runs/quickstart STEPS=... SEED=42 to change)
# Re-running continues (or, when finished, re-evaluates) the same run folder.
set -euo pipefail
cd "$(dirname "$0")/.."
RUN=${RUN:-runs/quickstart}
STEPS=${STEPS:-150000}
SEED=${SEED:-42}
EPISODES=${EPISODES:-100}

# AGTRL_SKIP_BUILD=1: use binaries built already (CI builds them once, in its test step).
if [ -z "${AGTRL_SKIP_BUILD:-}" ]; then
    cargo build --release -p agtrl-train --bin agtrl -p agtrl-export --bin agtrl-export
fi
BIN=${CARGO_TARGET_DIR:-target}/release

resume=()
[ -f "$RUN/config.json" ] && resume=(--resume)
echo "== train ($STEPS env steps, seed $SEED) -> $RUN"
"$BIN/agtrl" train --env spread --steps "$STEPS" --seed "$SEED" --out "$RUN" --eval-episodes 0 "${resume[@]}"

echo "== evaluate the burn policy ($EPISODES greedy episodes)"
"$BIN/agtrl" eval --run "$RUN" --episodes "$EPISODES"

echo "== export int8 and f32"
"$BIN/agtrl-export" export --run "$RUN" --format int8 -o "$RUN/model-int8.agtrl"
"$BIN/agtrl-export" export --run "$RUN" --format f32 -o "$RUN/model-f32.agtrl"
"$BIN/agtrl-export" inspect "$RUN/model-int8.agtrl"

echo "== run the int8 model through agtrl-core, per agent, and compare with f32"
"$BIN/agtrl-export" eval "$RUN/model-int8.agtrl" --run "$RUN" --episodes "$EPISODES"
"$BIN/agtrl-export" compare "$RUN/model-f32.agtrl" "$RUN/model-int8.agtrl" --run "$RUN" --episodes "$EPISODES"
