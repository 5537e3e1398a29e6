#!/usr/bin/env bash
# Regenerates the README's pictures from the tour's RLVC run (examples/visual-gridworld-small.toml,
# with every stage evaluated for the learning curve):
#   docs/img/make.sh            (from anywhere; builds vcp in release mode first)
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$repo"
cargo build --release --locked -p vcp-coordinator
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The pictures show every stage's evaluation, which jobs leave off by default.
sed 's/^\[evaluation\]$/[evaluation]\nduring_learning = true/' examples/visual-gridworld-small.toml \
  >"$work/job.toml"
grep -q '^during_learning = true$' "$work/job.toml"
target/release/vcp run "$work/job.toml" --out "$work/run" --quiet
for picture in summary learning_curve value classes policy; do
  cp "$work/run/$picture.png" "docs/img/rlvc-${picture//_/-}.png"
done
ls -l docs/img/*.png
