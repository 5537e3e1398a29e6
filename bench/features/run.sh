#!/usr/bin/env bash
# Side-by-side benchmark of vcp's visual features against OpenCV, not a test.
#
# Sets up its own Python virtual environment with opencv-python-headless, builds and runs
# `shared/examples/bench_vision.rs` (which prepares the images, times vcp and writes vcp.json),
# then times OpenCV on the very same images and prints both with their ratios.
#
# Usage: bench/features/run.sh [WORK_DIR]   (default: /tmp/vcp-bench-vision)
# Environment: VENV (default /tmp/vcp-bench-venv), CARGO_TARGET_DIR as usual,
# FEATURES=bench-kornia to add kornia-imgproc's SIFT (a ready-made Rust SIFT) to the table, and
# IMAGEPROC=0 to skip the blur/gradient comparison with imageproc (bench/features/imageproc-cmp,
# a separate crate so that imageproc never enters the project's own dependencies).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
work="${1:-/tmp/vcp-bench-vision}"
venv="${VENV:-/tmp/vcp-bench-venv}"

if [ ! -x "$venv/bin/python" ]; then
    python3 -m venv "$venv"
fi
if ! "$venv/bin/python" -c "import cv2" 2>/dev/null; then
    "$venv/bin/pip" install --quiet opencv-python-headless
fi

mkdir -p "$work"
echo "== vcp =="
(cd "$root" && cargo run --quiet --release -p vcp-core --features "${FEATURES:-}" --example bench_vision -- --out "$work")
echo
echo "== vcp vs OpenCV (same images, same repeatability protocol) =="
"$venv/bin/python" "$here/opencv_bench.py" "$work"

if [ "${IMAGEPROC:-1}" != 0 ]; then
    echo
    echo "== vcp vs imageproc: Gaussian blur and gradients =="
    (cd "$here/imageproc-cmp" && CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target}" cargo run --quiet --release)
fi
