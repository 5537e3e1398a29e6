#!/usr/bin/env bash
# Regenerates the README's pictures from the tour's RLVC run (examples/visual-gridworld-small.toml):
#   docs/img/make.sh            (from anywhere; builds vcp in release mode first)
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$repo"
cargo build --release --locked -p vcp-coordinator
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
target/release/vcp run examples/visual-gridworld-small.toml --out "$work/run" --quiet
for picture in summary learning_curve value classes policy; do
  cp "$work/run/$picture.png" "docs/img/rlvc-${picture//_/-}.png"
done
ls -l docs/img/*.png
