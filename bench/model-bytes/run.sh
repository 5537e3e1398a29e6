#!/usr/bin/env bash
# The model bytes of every example, to show that a change which should not alter learning did
# not. Runs each example with `vcp run` and prints one line per model file (`model.json`, or
# `model.bin`, and V-API's `*.forest` files): its SHA-256 and the job's name. With --compare
# FILE, compares against an earlier run's output and prints `same` or `DIFFERS` per file; it
# exits with 1 if any differ. Not a test: run it by hand, e.g.
#   bench/model-bytes/run.sh > before.txt                  # the quick examples (~2 min)
#   ... change the code ...
#   bench/model-bytes/run.sh --compare before.txt
#   bench/model-bytes/run.sh examples/navigation.toml      # any jobs (navigation: 5–10 min)
#   VCP=/path/to/vcp bench/model-bytes/run.sh
set -euo pipefail
cd "$(dirname "$0")/../.."

compare=
if [ "${1:-}" = "--compare" ]; then
  compare=${2:?"--compare needs the file of an earlier run"}
  shift 2
fi
vcp=${VCP:-}
if [ -z "$vcp" ]; then
  cargo build --release --quiet -p vcp-coordinator
  vcp=${CARGO_TARGET_DIR:-target}/release/vcp
fi
jobs=("$@")
if [ ${#jobs[@]} -eq 0 ]; then
  jobs=(examples/gridworld-q-learning.toml examples/binary-gridworld.toml
    examples/visual-gridworld-small.toml examples/vapi-visual-gridworld.toml
    examples/visual-gridworld-large.toml examples/vapi-visual-gridworld-large.toml
    examples/campus.toml examples/iris-species.toml examples/iris-petal-width.toml
    examples/rlvc-car-on-the-hill-state.toml)
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

status=0
for job in "${jobs[@]}"; do
  name=$(basename "$job" .toml)
  "$vcp" run --quiet "$job" -o "$work/$name" >/dev/null
  for model in "$work/$name"/model* "$work/$name"/*.forest; do
    [ -e "$model" ] || continue
    line="$(sha256sum "$model" | cut -d' ' -f1) $name/$(basename "$model")"
    if [ -z "$compare" ]; then
      echo "$line"
    elif grep -qxF "$line" "$compare"; then
      echo "same     $line"
    else
      echo "DIFFERS  $line (was: $(grep " $name/$(basename "$model")\$" "$compare" || echo 'absent'))"
      status=1
    fi
  done
done
exit $status
