#!/usr/bin/env bash
# Hostile input, for longer than the test suite tries it.
#
# 1. The property tests of the parsers (job files, CSV, model files) and of the coordinator's
#    requests: CASES cases per property (default 20000) from SEED (default: the time), stopped
#    after MINUTES (default 10). A failure prints the minimal input proptest found; rerun it
#    with the same SEED. The tests that check the valid inputs also write them to fuzz/corpus/,
#    the fuzz targets' seeds. They build in the test profile (already optimised), so the
#    suite's build serves.
# 2. When cargo-fuzz and a nightly toolchain are installed, each cargo-fuzz target of fuzz/ for
#    FUZZ_SECONDS (default 120), from SEED: the runs executed and whether it found a crash (a
#    panic, an input slower than 60 s, or more than 2 GiB of memory). A crash makes the script
#    exit non-zero and names the input libFuzzer saved; rerun it alone with the command printed.
#    FUZZ_SANITIZER (default none: vcp has no unsafe code of its own) is passed to cargo fuzz.
#
#   [CASES=20000] [SEED=...] [MINUTES=10] [FUZZ_SECONDS=120] [TARGETS="csv image"] bench/fuzz.sh
set -euo pipefail
cd "$(dirname "$0")/.."
seed=${SEED:-$(date +%s)}
corpus=$PWD/fuzz/corpus
echo "seed $seed, ${CASES:-20000} cases per property"
VCP_FUZZ_CASES=${CASES:-20000} VCP_FUZZ_SEED=$seed VCP_FUZZ_CORPUS=$corpus \
  timeout "$(( ${MINUTES:-10} * 60 ))" \
  cargo test -p vcp-core --test parsers_never_panic --test model_files \
    --test trees --test vision -- --nocapture mutated fuzz_seeds
VCP_FUZZ_CASES=${CASES:-20000} VCP_FUZZ_SEED=$seed VCP_FUZZ_CORPUS=$corpus \
  timeout "$(( ${MINUTES:-10} * 60 ))" \
  cargo test -p vcp-coordinator --test requests_never_panic -- --nocapture

if ! cargo +nightly fuzz --version >/dev/null 2>&1; then
  echo "no cargo-fuzz or no nightly toolchain: only the property tests ran" \
       "(rustup toolchain install nightly; cargo install cargo-fuzz)"
  exit 0
fi
sanitizer=${FUZZ_SANITIZER:-none}
seconds=${FUZZ_SECONDS:-120}
cargo +nightly fuzz build --sanitizer "$sanitizer"
targets=${TARGETS:-$(cargo +nightly fuzz list)}
crashes=0
for target in $targets; do
  mkdir -p "$corpus/$target" "fuzz/artifacts/$target"
  log=fuzz/artifacts/$target/last-run.log
  status=0
  cargo +nightly fuzz run --sanitizer "$sanitizer" "$target" "$corpus/$target" -- \
    -max_total_time="$seconds" -seed="$seed" -timeout=60 -rss_limit_mb=2048 \
    -print_final_stats=1 >"$log" 2>&1 || status=$?
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  artefact=$(sed -n 's/.*Test unit written to \([^ ]*\)$/\1/p' "$log" | head -1)
  if [ "$status" -eq 0 ]; then
    echo "$target: ${runs:-?} runs in ${seconds} s, no crash"
  else
    crashes=$(( crashes + 1 ))
    echo "$target: CRASH after ${runs:-?} runs: ${artefact:-no input saved} (log: $log)"
    grep -m1 -E "panicked at|ERROR: libFuzzer|SUMMARY" "$log" || true
    if [ -n "$artefact" ]; then
      echo "  rerun: cargo +nightly fuzz run --sanitizer $sanitizer $target $artefact"
    fi
  fi
done
[ "$crashes" -eq 0 ] || { echo "$crashes target(s) crashed"; exit 1; }
