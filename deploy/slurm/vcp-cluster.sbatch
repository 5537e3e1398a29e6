#!/usr/bin/env bash
# A vcp cluster inside one Slurm allocation: the coordinator on the first node, one worker per
# node (one task per allocated core), then the job, its result, and a clean stop.
#   sbatch --nodes=4 --cpus-per-task=16 deploy/slurm/vcp-cluster.sbatch examples/gridworld-q-learning.toml
# Needs `vcp` on PATH on every node and a shared directory for $VCP_STATE (the token and the
# coordinator's address); the coordinator's data stays on the first node's local disk. Workers
# serve their cached pieces to each other on port $VCP_WORKER_PORT (default 7879) of their node.
#SBATCH --job-name=vcp
#SBATCH --ntasks-per-node=1
#SBATCH --time=04:00:00
set -euo pipefail
job_file=${1:?usage: sbatch vcp-cluster.sbatch JOB.toml [RESULT_DIR]}
result_dir=${2:-results/${SLURM_JOB_ID}}
state=${VCP_STATE:-$PWD/.vcp-${SLURM_JOB_ID}}
mkdir -p "$state"
umask 077
head -c 32 /dev/urandom | base64 > "$state/token"
export VCP_TOKEN_FILE="$state/token"

head_node=$(scontrol show hostnames "$SLURM_JOB_NODELIST" | head -n 1)
data_dir=${VCP_DATA_DIR:-/tmp/vcp-${SLURM_JOB_ID}}
# The coordinator picks a free port and writes HOST:PORT once it listens.
srun --nodes=1 --ntasks=1 --nodelist="$head_node" --overlap \
  vcp coordinator --listen 0.0.0.0:0 --data-dir "$data_dir" --address-file "$state/address" &
coordinator_pid=$!
for _ in $(seq 600); do [ -s "$state/address" ] && break; sleep 0.1; done
[ -s "$state/address" ] || { echo "the coordinator did not start" >&2; exit 1; }
port=$(cut -d: -f2 < "$state/address")
export VCP_COORDINATOR="http://${head_node}:${port}"

# Slurm 22.05+ no longer passes sbatch's --cpus-per-task on to srun: give it again, or every
# worker is confined to one core.
cpus=()
if [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then cpus=(--cpus-per-task="$SLURM_CPUS_PER_TASK"); fi
worker_port=${VCP_WORKER_PORT:-7879}
# Each worker listens on its node and advertises that node's name, so workers share pieces.
srun --ntasks-per-node=1 "${cpus[@]}" --overlap bash -c \
  'exec vcp worker --threads "${SLURM_CPUS_PER_TASK:-0}" --listen "0.0.0.0:$1" --advertise "http://$(hostname):$1"' \
  vcp-worker "$worker_port" &
workers_pid=$!

status=0
job_id=$(vcp submit "$job_file") || status=$?
if [ "$status" -eq 0 ]; then
  vcp watch "$job_id" && vcp result "$job_id" -o "$result_dir" || status=$?
fi
# SIGTERM: workers finish their tasks, the coordinator stops cleanly.
kill -TERM "$workers_pid" "$coordinator_pid" 2>/dev/null || true
wait || true
exit "$status"
