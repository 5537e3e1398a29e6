#!/usr/bin/env bash
# How a learning set reaches the workers: real processes on 127.0.0.1 (a coordinator and N
# workers, `vcp` release build) run one extra-trees job whose learning set travels as a blob
# of 1 MiB pieces, for N = 1, 2, 4, 8, 16, twice each:
#   - peers: workers started with `--listen 127.0.0.1:0`, serving their pieces to each other
#     (the coordinator seeds each piece once, the workers swap the rest);
#   - plain: workers without `--listen`, so every worker downloads the set from the coordinator.
# Every process's piece service is held to a bandwidth limit (a token bucket, set by the
# benchmark-only VCP_BENCH_UPLOAD_BYTES_PER_SEC), so loopback behaves like a network where the
# coordinator's uplink is as fast as a worker's. Prints per run:
#   - upload ÷ set: piece bytes the coordinator served, over the set's size;
#   - peers MiB: piece bytes the workers fetched from each other;
#   - all hold s: from the first piece announced to every worker holding the whole set
#     (polled every 0.1 s through `vcp workers --json`);
#   - job wall s: the coordinator's clock from submission to the job's end.
# Checks that every run's model.bin equals `vcp run`'s. Not a test: run it by hand, e.g.
#   bench/distribution/run.sh                         # 256 MiB, 1 2 4 8 16 workers
#   bench/distribution/run.sh --mib 64 --workers "1 4 16" --rate 26214400
#   VCP=/path/to/vcp bench/distribution/run.sh --mib 32
set -euo pipefail
cd "$(dirname "$0")/../.."

mib=256
counts="1 2 4 8 16"
rate=$((25 * 1024 * 1024))
trees=16
usage() {
  echo "usage: $0 [--mib SIZE] [--workers \"1 2 4 8 16\"] [--rate BYTES_PER_SEC] [--trees N]" >&2
  exit 2
}
while [ $# -gt 0 ]; do
  case "$1" in
    --mib) mib=${2:?}; shift 2 ;;
    --workers) counts=${2:?}; shift 2 ;;
    --rate) rate=${2:?}; shift 2 ;;
    --trees) trees=${2:?}; shift 2 ;;
    *) usage ;;
  esac
done
max_workers=$(printf '%s\n' $counts | sort -n | tail -n 1)
[ "$trees" -ge "$max_workers" ] || { echo "--trees $trees: at least one tree per worker ($max_workers) so every worker fetches the set" >&2; exit 2; }

. bench/processes.sh

# Friedman #1 with its 5 attributes: 28 bytes a row in the learning set's blob (5 f32 and an
# f64 target), so 256 MiB stays under the learning set's 50,000,000 cells. Shallow trees: the
# work is small, so the job's time is mostly the data's.
features=5
rows=$(( mib * 1024 * 1024 / (4 * features + 8) ))
cat > "$work/job.toml" <<EOF
name = "bench-distribution"
kind = "extra-trees"
seed = 5

[data.synthetic]
generator = "friedman1"
rows = $rows
features = $features
test_rows = 1000

[forest]
n_trees = $trees
split_depth = 2
max_depth = 4
EOF
"$vcp" run --quiet --threads 2 --out "$work/embedded" "$work/job.toml" > /dev/null

# Polls `vcp workers --json` until every worker holds the set (or the job ends); prints the
# seconds from the first piece announced to that moment.
watch_distribution() { # url, workers, job
  python3 - "$vcp" "$1" "$2" "$3" <<'EOF'
import json, subprocess, sys, time
vcp, url, workers, job = sys.argv[1], sys.argv[2], int(sys.argv[3]), sys.argv[4]
first = None
deadline = time.monotonic() + 3600
while time.monotonic() < deadline:
    listed = json.loads(subprocess.run([vcp, "workers", "--json", "--coordinator", url],
                                       check=True, capture_output=True).stdout)
    now = time.monotonic()
    moved = sum(w["piece_bytes_from_peers"] + w["piece_bytes_from_coordinator"] for w in listed)
    if first is None and moved > 0:
        first = now
    if sum(1 for w in listed if w["blobs_held"] >= 1) >= workers:
        print(f"{now - first:.2f}")
        sys.exit(0)
    status = json.loads(subprocess.run([vcp, "status", "--json", "--coordinator", url, job],
                                       check=True, capture_output=True).stdout)
    if status["state"] != "running":
        print("nan")  # the batch ended before every worker was seen holding the set
        sys.exit(0)
    time.sleep(0.1)
print("nan")
EOF
}

rows_out=()
run() { # workers, mode (peers | plain)
  local n=$1 mode=$2 label="$1-$2"
  local data="$work/data-$label" address="$work/address-$label" flags=""
  [ "$mode" = peers ] && flags="--listen 127.0.0.1:0"
  VCP_BENCH_UPLOAD_BYTES_PER_SEC=$rate "$vcp" coordinator --listen 127.0.0.1:0 \
    --data-dir "$data" --address-file "$address" 2> "$work/coordinator-$label.log" &
  local coordinator=$!
  pids+=("$coordinator")
  for _ in $(seq 200); do [ -s "$address" ] && break; sleep 0.05; done
  local url="http://$(cat "$address")" worker_pids=()
  for w in $(seq "$n"); do
    # shellcheck disable=SC2086 # flags are words
    VCP_BENCH_UPLOAD_BYTES_PER_SEC=$rate "$vcp" worker --coordinator "$url" --threads 1 \
      --name "w$w" $flags 2> "$work/worker-$label-$w.log" &
    worker_pids+=("$!")
    pids+=("$!")
  done
  wait_for_workers "$url" "$n"
  local job hold
  job=$("$vcp" submit --coordinator "$url" "$work/job.toml")
  hold=$(watch_distribution "$url" "$n" "$job")
  "$vcp" watch --coordinator "$url" "$job" > /dev/null 2>&1
  "$vcp" status --json --coordinator "$url" "$job" > "$work/status-$label.json"
  "$vcp" workers --json --coordinator "$url" > "$work/workers-$label.json"
  "$vcp" workers --coordinator "$url" > "$work/workers-$label.txt"
  "$vcp" result --coordinator "$url" "$job" -o "$work/result-$label" > /dev/null
  cmp -s "$work/embedded/model.bin" "$work/result-$label/model.bin" \
    || { echo "model bytes differ for $label" >&2; exit 1; }
  rows_out+=("$(python3 - "$work" "$label" "$n" "$mode" "$hold" <<'EOF'
import json, sys
work, label, n, mode, hold = sys.argv[1:]
workers = json.load(open(f"{work}/workers-{label}.json"))
status = json.load(open(f"{work}/status-{label}.json"))
text = open(f"{work}/workers-{label}.txt").read()
served = next(int(l.split()[2]) for l in text.splitlines() if l.startswith("piece bytes: "))
fetched = [w["piece_bytes_from_peers"] + w["piece_bytes_from_coordinator"] for w in workers]
size = max(fetched)
peers = sum(w["piece_bytes_from_peers"] for w in workers)
wall = (status["finished_unix_ms"] - status["submitted_unix_ms"]) / 1000
print(f"{n:>7} {mode:>5} {size / 2**20:>8.1f} {served / size:>13.2f} {peers / 2**20:>9.1f} "
      f"{hold:>10} {wall:>10.2f}")
EOF
)")
  kill "${worker_pids[@]}" "$coordinator" 2>/dev/null || true
  wait "${worker_pids[@]}" "$coordinator" 2>/dev/null || true
}

for n in $counts; do
  run "$n" peers
  run "$n" plain
done

echo "vcp distribution bench: a ${mib} MiB learning set (friedman1, $rows rows x $features), $trees shallow trees, 1 thread a worker"
echo "every piece service limited to $rate bytes/s (VCP_BENCH_UPLOAD_BYTES_PER_SEC); $(nproc) cores, $(uname -sr)"
printf '%7s %5s %8s %13s %9s %10s %10s\n' "workers" "mode" "set MiB" "upload ÷ set" "peers MiB" "all hold s" "job wall s"
printf '%s\n' "${rows_out[@]}"
echo "peers: workers serve pieces to each other (--listen); plain: every worker downloads from the coordinator"
echo "model.bin identical to vcp run's in every run"
