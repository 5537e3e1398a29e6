# Sourced, from the checkout's root, by the benchmarks that start vcp processes. Sets `vcp`
# (VCP, or a release build of the checkout) and `work` (a temporary folder); on exit, kills
# every process whose pid the bench added to `pids` and removes `work`. `wait_for_workers URL N`
# waits (up to 20 s) until N workers have registered with the coordinator at URL.
vcp=${VCP:-}
if [ -z "$vcp" ]; then
  cargo build --release --quiet -p vcp-coordinator
  vcp=${CARGO_TARGET_DIR:-target}/release/vcp
fi
work=$(mktemp -d)
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT

wait_for_workers() {
  for _ in $(seq 400); do
    [ "$("$vcp" workers --json --coordinator "$1" | grep -c worker_id)" -ge "$2" ] && return
    sleep 0.05
  done
}
