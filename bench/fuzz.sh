#!/usr/bin/env bash
# The parsers' property tests (job files, CSV, model files) for longer than the suite runs them:
# CASES cases per property (default 20000) from SEED (default: the time), stopped after
# MINUTES (default 10). A failure prints the minimal input proptest found; rerun it with SEED.
#   [CASES=20000] [SEED=...] [MINUTES=10] bench/fuzz.sh
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${SEED:-$(date +%s)}
echo "seed $seed, ${CASES:-20000} cases per property"
VCP_FUZZ_CASES=${CASES:-20000} VCP_FUZZ_SEED=$seed \
  timeout "$(( ${MINUTES:-10} * 60 ))" \
  cargo test --release -p vcp-shared --test parsers_never_panic --test model_files -- --nocapture mutated
