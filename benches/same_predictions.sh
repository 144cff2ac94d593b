#!/usr/bin/env bash
# Checks that two commits predict the same bits: every golden fixture case
# (each agent as the primary, 1 and 2 threads, examples/dump_predictions.rs),
# `predict --all` on every example scene, and `eval` on two ETH-UCY folds.
# Meant for refactors, which must not change one bit.
#
#   bash benches/same_predictions.sh BASE [NEW]      # NEW defaults to the work tree
#
# Builds BASE in a temporary git worktree (its own target dir, kept in
# $SAME_TARGET or /tmp/same-predictions-target between runs); the inputs are
# always the work tree's (fixtures, examples, weights) and ../shared/data.
# Needs the Python venv (.venv, converter/setup_venv.sh) to export the
# original-format checkpoints.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
base=${1:?usage: same_predictions.sh BASE [NEW]}
new=${2:-}
data="$root/../shared/data/eth-ucy"
work=$(mktemp -d)
trap 'git -C "$root" worktree remove --force "$work/base" >/dev/null 2>&1 || true; [ -n "$new" ] && git -C "$root" worktree remove --force "$work/new" >/dev/null 2>&1; rm -rf "$work"' EXIT

# build DIR TARGET: the CLI binary and the dump example of the tree at DIR.
build() {
    local dir=$1 target=$2
    # The dump program uses only the public API: the same file at every commit
    # from the float64 world-coordinate output on (`[[f64; 2]]`; an older BASE
    # needs its own copy of the dump).
    if [ "$dir" != "$root" ]; then
        mkdir -p "$dir/examples"
        cp "$root/examples/dump_predictions.rs" "$dir/examples/"
        cp "$root"/tests/common/*.rs "$dir/tests/common/"
    fi
    (cd "$dir" && CARGO_TARGET_DIR=$target cargo build --release --quiet --workspace --bins --example dump_predictions)
}

git -C "$root" worktree add --detach "$work/base" "$base" >/dev/null
base_target=${SAME_TARGET:-/tmp/same-predictions-target}
build "$work/base" "$base_target"
if [ -n "$new" ]; then
    git -C "$root" worktree add --detach "$work/new" "$new" >/dev/null
    new_dir="$work/new" new_target="$base_target-new"
else
    new_dir="$root" new_target="$root/target"
fi
build "$new_dir" "$new_target"

# The fixtures, plus the models of the original-format checkpoints
# (`*-orig.pth.tar`), which the tests export at run time.
cp -r "$root/tests/fixtures" "$work/fixtures"
for checkpoint in "$work"/fixtures/*-orig.pth.tar; do
    stem=$(basename "$checkpoint" .pth.tar)
    "$root/.venv/bin/python" "$root/converter/export.py" "$checkpoint" \
        "$work/fixtures/$stem.weights.safetensors" > /dev/null
done

# run NAME TARGET: every output of one build into $work/NAME/.
run() {
    local out="$work/out-$1" bin="$2/release/transmotion" dump="$2/release/examples/dump_predictions"
    mkdir -p "$out"
    "$dump" "$work/fixtures" > "$out/fixtures.txt"
    for scene in "$root"/examples/*.json; do
        case "$scene" in *.truth.json) continue ;; esac
        for threads in 1 2; do
            for all in "" --all; do
                # Errors (an agent that cannot be a primary under --all) are
                # compared too: output, message and exit status.
                { "$bin" predict $all --threads "$threads" --input "$scene" 2>&1 || echo "exit $?"; } \
                    > "$out/$(basename "$scene" .json)$all.$threads.json"
            done
        done
    done
    for fold in eth hotel; do
        "$bin" eval --weights "$root/weights/eth-ucy-$fold.safetensors" \
            --data "$data/$fold/test" > "$out/eval-$fold.txt"
    done
}
run base "$base_target"
run new "$new_target"

status=0
for f in "$work"/out-base/*; do
    name=$(basename "$f")
    if cmp -s "$f" "$work/out-new/$name"; then
        echo "same   $name ($(wc -l < "$f") lines)"
    else
        echo "DIFFER $name"
        diff <(head -c 2000 "$f") <(head -c 2000 "$work/out-new/$name") | head -5 || true
        status=1
    fi
done
cases=$(wc -l < "$work/out-base/fixtures.txt")
[ "$status" = 0 ] && echo "same bits: $cases fixture case runs, every example, eval on eth and hotel ($base vs ${new:-work tree})"
exit "$status"
