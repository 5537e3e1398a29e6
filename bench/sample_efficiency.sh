#!/usr/bin/env bash
# The smallest interaction budget that gives the optimal policy from every cell for every seed,
# on a visual gridworld job of any learner (default: RLVC on the small gridworld, seeds 1..5).
# "env steps" counts every environment step the learner took: its interactions plus, for V-API,
# the on-line selection roll-outs that pick its best iteration (report.json's selection_steps).
#   [SEEDS=5] bench/sample_efficiency.sh [examples/visual-gridworld-small.toml] [budgets...]
#   SEEDS=3 bench/sample_efficiency.sh examples/vapi-visual-gridworld.toml 300 500 750 1000
set -euo pipefail
cd "$(dirname "$0")/.."
job=${1:-examples/visual-gridworld-small.toml}
shift || true
budgets=${*:-"100 200 300 400 500 750 1000 1500 2000 3000"}
seeds=${SEEDS:-5}
cargo build --release -q
vcp=target/release/vcp
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
printf '%-8s %-40s %-16s %s\n' budget "optimal cells per seed (1..$seeds)" "env steps (mean)" "wall s (mean)"
for budget in $budgets; do
  line=""; all=1; total=0; steps=0
  for seed in $(seq 1 "$seeds"); do
    sed -e "s/^seed = .*/seed = $seed/" -e "s/^interactions = .*/interactions = $budget/" "$job" > "$work/job.toml"
    start=$(date +%s.%N)
    "$vcp" run "$work/job.toml" -o "$work/run-$budget-$seed" -q > /dev/null
    end=$(date +%s.%N)
    total=$(echo "$total + $end - $start" | bc)
    read -r cells run_steps < <(python3 -c "import json; r=json.load(open('$work/run-$budget-$seed/report.json')); c=r['cells_with_optimal_action']; print(f'{c[0]}/{c[1]}', r['interactions'] + r.get('selection_steps', 0))")
    steps=$((steps + run_steps))
    line="$line $cells"
    [ "${cells%/*}" = "${cells#*/}" ] || all=0
  done
  printf '%-8s %-40s %-16s %.2f %s\n' "$budget" "$line" "$((steps / seeds))" "$(echo "$total / $seeds" | bc -l)" "$([ $all = 1 ] && echo '← all optimal')"
done
