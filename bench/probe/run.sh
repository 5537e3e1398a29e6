#!/usr/bin/env bash
# The hostile-input probe: hundreds of malformed local inputs through the CLI (job files, CSVs,
# images, model files, flags) and over a hundred hostile calls against a live coordinator on
# 127.0.0.1 (and a fake coordinator served to `vcp result`), each classified as refused clearly,
# accepted (valid controls only), panic, hang, unclear message, silent acceptance or leak. A
# benchmark, not a test: a run takes a few minutes.
#
#   bench/probe/run.sh                 # both campaigns
#   bench/probe/run.sh --only local    # or --only cluster; --keep keeps the scratch files
#   VCP=path/to/vcp bench/probe/run.sh # a given binary instead of the release build
#
# It sets up a Python virtual environment with grpcio, grpcio-tools and blake3 from PyPI
# (BENCH_VENV, default ~/.cache/vcp-bench/probe-venv), compiles proto/vcp.proto into a
# temporary directory, and prints one line per failing case and a table of counts per class.
# The exit code is 1 when any case is a panic, hang, silent acceptance, leak or coordinator death.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"

. "$here/../venv.sh" probe-venv
bench_venv "$venv" "grpc, grpc_tools, blake3" grpcio grpcio-tools blake3

if [ -z "${VCP:-}" ]; then
    (cd "$repo" && CARGO_TARGET_DIR="$target" cargo build --quiet --release -p vcp-coordinator)
    VCP="$target/release/vcp"
fi

stubs="$(mktemp -d)"
trap 'rm -rf "$stubs"' EXIT
"$venv/bin/python" -m grpc_tools.protoc -I "$repo/proto" --python_out="$stubs" \
    --grpc_python_out="$stubs" "$repo/proto/vcp.proto"
cd "$here"
"$venv/bin/python" probe.py --vcp "$VCP" --repo "$repo" --stubs "$stubs" "$@"
