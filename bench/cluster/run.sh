#!/usr/bin/env bash
# The cluster's cost: the same job run embedded (`vcp run`), then on a local coordinator with 1
# worker and with 2 workers, same total threads. Prints
#   - wall: embedded, the `vcp run` process; cluster, the coordinator's clock from the job's
#     submission to its end (artefacts stored);
#   - fit: the driver's own timing of the forest fit (`fit_seconds` in report.json): the tree
#     tasks, with the model written and scored tree by tree as the trees arrive;
#   - outside tasks (the direct measure, goal ≤ 5 %): the fraction of the job's wall time
#     (submission to end, on the coordinator) during which none of its tasks was executing on a
#     worker, from `vcp status --json` (`outside_tasks_fraction` = 1 − `task_busy_seconds` /
#     wall; busy time is the union of the workers' reported execution intervals);
#   - est. overhead (the older, indirect estimate): 1 − fit(embedded) / fit(cluster), the
#     fraction of the cluster's fit time not matched by `vcp run`'s fit;
#   - CPU: user + system CPU seconds of `vcp run`, or of the coordinator and workers together;
#     "extra CPU" is the cluster's share beyond what `vcp run` needs for the same job (the least
#     sensitive figure on a machine shared with other work).
# Checks the model bytes are identical. Best of REPEAT runs each. Not a test: run it by hand, e.g.
#   bench/cluster/run.sh                      # builds target/release/vcp if needed
#   VCP=/path/to/vcp THREADS=2 REPEAT=3 bench/cluster/run.sh
#   WORKER_FLAGS= VCP=old/vcp bench/cluster/run.sh   # a build without `vcp worker --listen`
set -euo pipefail
cd "$(dirname "$0")/../.."

threads=${THREADS:-2}
# Workers serve their pieces to each other, as README's deployment does.
worker_flags=${WORKER_FLAGS---listen 127.0.0.1:0}
repeat=${REPEAT:-3}
. bench/processes.sh

# Extra-Trees on Friedman #1: every model byte comes from tasks (one per tree).
cat > "$work/job.toml" <<EOF
name = "bench-forest"
kind = "extra-trees"
seed = 7

[data.synthetic]
generator = "friedman1"
rows = ${ROWS:-100000}
features = 10

[forest]
n_trees = ${TREES:-64}
EOF

now() { date +%s.%N; }
# CPU seconds (user + system) a process used so far, from /proc.
cpu_seconds() { awk -v hz="$(getconf CLK_TCK)" '{printf "%.3f", ($14 + $15) / hz}' "/proc/$1/stat"; }
fit_seconds() { awk -F'[:,]' '/"fit_seconds"/ {gsub(/ /, "", $2); print $2}' "$1/report.json"; }

# Best of $repeat, to keep the VM's noise out.
embedded_runs=()
embedded_fits=()
embedded_cpus=()
for i in $(seq "$repeat"); do
  start=$(now)
  TIMEFORMAT='%U %S'
  { time "$vcp" run --quiet --threads "$threads" --out "$work/embedded-$i" "$work/job.toml" > /dev/null; } 2> "$work/embedded-cpu-$i"
  embedded_runs+=("$(echo "$(now) - $start" | bc)")   # includes process start (a few ms)
  embedded_cpus+=("$(awk '{printf "%.3f", $1 + $2}' "$work/embedded-cpu-$i")")
  embedded_fits+=("$(fit_seconds "$work/embedded-$i")")
done
embedded=$(printf '%s\n' "${embedded_runs[@]}" | sort -g | head -n 1)
embedded_fit=$(printf '%s\n' "${embedded_fits[@]}" | sort -g | head -n 1)
embedded_cpu=$(printf '%s\n' "${embedded_cpus[@]}" | sort -g | head -n 1)

cluster_run() { # workers, threads per worker, label
  local workers=$1 per_worker=$2 label=$3 times=() fits=() cpus=() busies=() outsides=()
  for i in $(seq "$repeat"); do
    local data="$work/data-$label-$i" address="$work/address-$label-$i"
    "$vcp" coordinator --listen 127.0.0.1:0 --data-dir "$data" --address-file "$address" \
      2> "$work/coordinator-$label-$i.log" &
    local coordinator=$!
    pids+=("$coordinator")
    for _ in $(seq 200); do [ -s "$address" ] && break; sleep 0.05; done
    local url="http://$(cat "$address")" worker_pids=()
    for w in $(seq "$workers"); do
      # shellcheck disable=SC2086 # flags are words
      "$vcp" worker --coordinator "$url" --threads "$per_worker" $worker_flags 2> "$work/worker-$label-$i-$w.log" &
      worker_pids+=("$!")
      pids+=("$!")
    done
    # Wait until every worker registered, so the timing starts with the cluster ready.
    wait_for_workers "$url" "$workers"
    local job
    job=$("$vcp" submit --coordinator "$url" "$work/job.toml")
    "$vcp" watch --coordinator "$url" "$job" > /dev/null 2>&1
    # The coordinator's own clock: submission stored to job finished (artefacts stored).
    "$vcp" status --json --coordinator "$url" "$job" > "$work/status-$label-$i.json"
    times+=("$(awk -F'[:,]' '/submitted_unix_ms/ {s=$2} /finished_unix_ms/ {f=$2} END {printf "%.3f", (f - s) / 1000}' "$work/status-$label-$i.json")")
    # The coordinator's direct measure: task execution time (union) and the rest of the wall.
    busies+=("$(awk -F'[:,]' '/"task_busy_seconds"/ {gsub(/ /, "", $2); printf "%.3f", $2}' "$work/status-$label-$i.json")")
    outsides+=("$(awk -F'[:,]' '/"outside_tasks_fraction"/ {gsub(/ /, "", $2); printf "%.4f", $2}' "$work/status-$label-$i.json")")
    "$vcp" result --coordinator "$url" "$job" -o "$work/result-$label-$i" > /dev/null
    fits+=("$(fit_seconds "$work/result-$label-$i")")
    local total
    total=$(cpu_seconds "$coordinator")
    for pid in "${worker_pids[@]}"; do total=$(echo "$total + $(cpu_seconds "$pid")" | bc); done
    cpus+=("$total")
    cmp -s "$work/embedded-1/model.bin" "$work/result-$label-$i/model.bin" \
      || { echo "model bytes differ for $label" >&2; exit 1; }
    kill "${worker_pids[@]}" "$coordinator" 2>/dev/null || true
    wait "${worker_pids[@]}" "$coordinator" 2>/dev/null || true
  done
  # The best of each figure, as $label, ${label}_fit, …; every run's outside share as ${label}_all.
  printf -v "$label" '%s' "$(printf '%s\n' "${times[@]}" | sort -g | head -n 1)"
  printf -v "${label}_fit" '%s' "$(printf '%s\n' "${fits[@]}" | sort -g | head -n 1)"
  printf -v "${label}_cpu" '%s' "$(printf '%s\n' "${cpus[@]}" | sort -g | head -n 1)"
  printf -v "${label}_busy" '%s' "$(printf '%s\n' "${busies[@]}" | sort -g | tail -n 1)"
  printf -v "${label}_outside" '%s' "$(printf '%s\n' "${outsides[@]}" | sort -g | head -n 1)"
  printf -v "${label}_all" '%s' "$(printf '%s\n' "${outsides[@]}" | awk '{printf "%s%.1f%%", (NR > 1 ? " " : ""), 100 * $1}')"
}

cluster_run 1 "$threads" one
cluster_run 2 $(( threads > 1 ? threads / 2 : 1 )) two

trees=${TREES:-64}
echo "vcp cluster bench: extra-trees, friedman1 ${ROWS:-100000} rows x 10, $trees trees (one task each), $threads threads in total, best of $repeat"
echo "machine: $(nproc) cores, $(uname -sr)"
overhead() { echo "100 * (1 - $embedded_fit / $1)" | bc -l; }
extra() { echo "100 * (1 - $embedded_cpu / $1)" | bc -l; }
percent() { echo "100 * $1" | bc -l; }
per_worker=$(( threads > 1 ? threads / 2 : 1 ))
printf '%-26s %7s %7s %7s %8s %9s %8s %10s\n' "run" "wall s" "fit s" "busy s" "outside" "est. ovh" "CPU s" "extra CPU"
printf '%-26s %7.3f %7.3f %7s %8s %9s %7.3fs %10s\n' "embedded (vcp run)" "$embedded" "$embedded_fit" "-" "-" "-" "$embedded_cpu" "-"
printf '%-26s %7.3f %7.3f %7.3f %7.1f%% %8.1f%% %7.3fs %9.1f%%\n' "1 worker x $threads threads" "$one" "$one_fit" "$one_busy" "$(percent "$one_outside")" "$(overhead "$one_fit")" "$one_cpu" "$(extra "$one_cpu")"
printf '%-26s %7.3f %7.3f %7.3f %7.1f%% %8.1f%% %7.3fs %9.1f%%\n' "2 workers x $per_worker threads" "$two" "$two_fit" "$two_busy" "$(percent "$two_outside")" "$(overhead "$two_fit")" "$two_cpu" "$(extra "$two_cpu")"
echo "outside   = coordinator time outside task execution: 1 - busy / wall, where busy is the time"
echo "            (union) during which at least one of the job's tasks was executing on a worker,"
echo "            as the workers report it, and wall is submission to end on the coordinator"
echo "            (every run: 1 worker $one_all; 2 workers $two_all)"
echo "est. ovh  = the older estimate 1 - fit(embedded) / fit(cluster): the cluster fit's time not"
echo "            matched by vcp run's fit"
echo "extra CPU = 1 - CPU(vcp run) / CPU(coordinator + workers): the cluster machinery's share of all CPU used"
echo "model.bin identical in every run"
