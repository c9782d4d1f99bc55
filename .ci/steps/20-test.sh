# timeout: 2700
# The README's test command, verbatim, in a copy of the clone placed where nothing is beside
# it (no shared/ folder, no other checkout): every fixture a test reads must be committed.
# The copy reuses this checkout's target directory, so dependencies are not rebuilt; the
# binaries it leaves in target/release serve the later steps.
set -euo pipefail
here=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$here/target}"
bare=$(mktemp -d)
trap 'rm -rf "$bare"' EXIT
git clone --quiet --no-hardlinks "$here" "$bare/agtrl"
# Uncommitted edits (a local run of .ci/run) come along, so the step tests the work tree.
git -C "$here" diff HEAD --binary > "$bare/wip.patch"
if [ -s "$bare/wip.patch" ]; then git -C "$bare/agtrl" apply "$bare/wip.patch"; fi
git -C "$here" ls-files --others --exclude-standard -z | (cd "$here" && xargs -0 -r cp --parents -t "$bare/agtrl")
ls -A "$bare"
cd "$bare/agtrl"
cargo test --workspace --release
