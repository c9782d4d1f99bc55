# timeout: 2700
# The README's test command, verbatim, in a copy of the clone placed where nothing is beside
# it (no shared/ folder, no other checkout): every fixture a test reads must be committed.
# The copy reuses this checkout's target directory, so dependencies are not rebuilt; the
# binaries it leaves in target/release serve the later steps.
set -euo pipefail
here=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$here/target}"
bare=$(mktemp -d)
patch=$(mktemp)
trap 'rm -rf "$bare" "$patch"' EXIT
git clone --quiet --no-hardlinks "$here" "$bare/agtrl"
# Uncommitted edits (a local run of .ci/run) come along, so the step tests the work tree.
git -C "$here" diff HEAD --binary > "$patch"
if [ -s "$patch" ]; then git -C "$bare/agtrl" apply "$patch"; fi
git -C "$here" ls-files --others --exclude-standard -z | (cd "$here" && xargs -0 -r cp --parents -t "$bare/agtrl")
echo "testing in $bare/agtrl, beside it: $(ls -A "$bare" | tr '\n' ' ')"
cd "$bare/agtrl"
cargo test --workspace --release
# Cargo names a workspace member's artifacts relative to the workspace root, so the copy's
# test binaries (which have the copy's deleted paths compiled in) would look fresh to the
# checkout. Newer sources make the later steps and any local `cargo test` rebuild them.
find "$here" -path "$here/target" -prune -o -name '*.rs' -type f -exec touch {} +
