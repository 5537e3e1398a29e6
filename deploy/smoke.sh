#!/usr/bin/env bash
# The compose file's cluster as plain processes on this machine: a coordinator and two workers
# started with compose.yaml's command lines (token file, data dir, each worker listening on all
# interfaces and advertising its address, a cache dir), then a job submitted, watched and
# fetched. For machines without a Docker daemon; about a minute with a built binary.
#   deploy/smoke.sh                    # builds target/debug/vcp if needed
#   VCP=target/release/vcp deploy/smoke.sh
set -euo pipefail
cd "$(dirname "$0")/.."
vcp=${VCP:-}
if [ -z "$vcp" ]; then
  cargo build --quiet -p vcp-coordinator
  vcp=${CARGO_TARGET_DIR:-target}/debug/vcp
fi
work=$(mktemp -d)
pids=()
cleanup() {
  for pid in "${pids[@]}"; do kill -TERM "$pid" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$work"
}
trap cleanup EXIT
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("", 0)); print(s.getsockname()[1])'; }

head -c 32 /dev/urandom | base64 > "$work/token"
chmod 600 "$work/token"
export VCP_TOKEN_FILE="$work/token"
# compose: coordinator --listen 0.0.0.0:7878 --data-dir /var/lib/vcp/data --token-file ...
RUST_LOG=info "$vcp" coordinator --listen 127.0.0.1:0 --data-dir "$work/data" \
  --token-file "$work/token" --address-file "$work/address" 2>"$work/coordinator.log" &
pids+=($!)
for _ in $(seq 100); do [ -s "$work/address" ] && break; sleep 0.1; done
[ -s "$work/address" ] || { cat "$work/coordinator.log" >&2; echo "the coordinator did not start" >&2; exit 1; }
export VCP_COORDINATOR="http://$(cat "$work/address")"

# compose: worker ... --listen 0.0.0.0:7879 --cache-dir ... and no --advertise: each worker
# advertises its own address towards the coordinator, 127.0.0.1 here (two on one machine:
# two ports).
urls=()
for n in 1 2; do
  port=$(free_port)
  urls+=("http://127.0.0.1:$port")
  RUST_LOG=info "$vcp" worker --coordinator "$VCP_COORDINATOR" --token-file "$work/token" \
    --listen "0.0.0.0:$port" \
    --cache-dir "$work/cache-$n" --threads 1 --name "worker-$n" 2>"$work/worker-$n.log" &
  pids+=($!)
done

cat > "$work/forest.toml" <<'JOB'
name = "deploy-smoke"
kind = "extra-trees"
seed = 1

[data.synthetic]
generator = "friedman1"
rows = 20000
test_rows = 1000

[forest]
n_trees = 8
n_min = 20
JOB
job=$("$vcp" submit "$work/forest.toml")
"$vcp" watch "$job" >/dev/null
"$vcp" result "$job" -o "$work/result" >/dev/null
[ -s "$work/result/model.bin" ] || { echo "no model.bin in the result" >&2; exit 1; }

# Both workers registered with the URLs they advertised.
"$vcp" workers --json > "$work/workers.json"
python3 - "$work/workers.json" "${urls[@]}" <<'PY'
import json, sys
workers = json.load(open(sys.argv[1]))
served = sorted(w["piece_url"] for w in workers)
wanted = sorted(sys.argv[2:])
if served != wanted:
    sys.exit(f"workers advertise {served}, expected {wanted}")
peers = sum(w["piece_bytes_from_peers"] for w in workers)
print(f"deploy smoke test: {len(workers)} workers serving pieces at {', '.join(served)}; "
      f"{peers} piece bytes fetched from peers")
PY
