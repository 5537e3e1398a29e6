#!/usr/bin/env bash
# A job's memory estimate (what `vcp run`, a coordinator and a worker check against their
# --memory-mb budget) against the peak resident memory of `vcp run` on it. Prints one row per
# job: the estimate, the measured peak (GNU time's "Maximum resident set size") and their
# ratio. The estimate is meant to be at most ~10 % below the peak and not far above it. Not a
# test: run it by hand, e.g.
#   bench/memory/run.sh                                    # the quick examples
#   bench/memory/run.sh examples/navigation.toml           # any jobs (navigation: 5–10 min)
#   VCP=/path/to/vcp THREADS=2 bench/memory/run.sh
set -euo pipefail
cd "$(dirname "$0")/../.."

threads=${THREADS:-0}
vcp=${VCP:-}
if [ -z "$vcp" ]; then
  cargo build --release --quiet -p vcp-coordinator
  vcp=${CARGO_TARGET_DIR:-target}/release/vcp
fi
if [ ! -x /usr/bin/time ]; then
  echo "bench/memory: needs GNU time at /usr/bin/time (apt-get install time)" >&2
  exit 1
fi
jobs=("$@")
if [ ${#jobs[@]} -eq 0 ]; then
  jobs=(examples/gridworld-q-learning.toml examples/binary-gridworld.toml
    examples/visual-gridworld-small.toml examples/vapi-visual-gridworld.toml
    examples/visual-gridworld-large.toml examples/vapi-visual-gridworld-large.toml
    examples/car-on-the-hill-state.toml examples/rlvc-car-on-the-hill-state.toml
    examples/vapi-car-on-the-hill-visual.toml examples/campus.toml)
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT

printf '%-40s %12s %12s %8s %8s\n' job estimate_MiB peak_MiB est/peak wall_s
for job in "${jobs[@]}"; do
  name=$(basename "$job" .toml)
  # A budget of 1 MiB refuses every job with an estimate at once, and the refusal names it; a
  # job without one (extra-trees, `max_keypoints = 0`) would run: stopped after 10 s.
  estimate=$(timeout 10 "$vcp" run --quiet --memory-mb 1 "$job" -o "$work/refused-$name" 2>&1 |
    sed -n 's/.*needs about \([0-9]*\) MiB.*/\1/p' || true)
  rm -rf "$work/refused-$name"
  /usr/bin/time -v -o "$work/$name.time" "$vcp" run --quiet --threads "$threads" "$job" \
    -o "$work/$name" >/dev/null
  peak_kib=$(sed -n 's/.*Maximum resident set size (kbytes): \([0-9]*\).*/\1/p' "$work/$name.time")
  wall=$(sed -n 's/.*Elapsed (wall clock) time (h:mm:ss or m:ss): \(.*\)/\1/p' "$work/$name.time")
  awk -v job="$name" -v e="${estimate:-0}" -v p="$peak_kib" -v w="$wall" 'BEGIN {
    peak = p / 1024
    ratio = (e > 0) ? sprintf("%.2f", e / peak) : "-"
    printf "%-40s %12s %12.0f %8s %8s\n", job, (e > 0 ? e : "none"), peak, ratio, w
  }'
done
