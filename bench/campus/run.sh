#!/usr/bin/env bash
# Plain RLVC against compacted RLVC (`[rlvc] compaction = true`) on the campus example, whose
# poses have training views and held-out test views: classes, features, and success on each
# set of views (episodes reaching the goal, and views whose greedy action is optimal), per
# seed. Prints one tab-separated row per (seed, variant), keeps the table as
# bench/campus/runs/<time>.tsv and the run directories under runs/bench-campus-<time>/ (not
# committed). Not a test: run it by hand, e.g.
#   bench/campus/run.sh                                    # seeds 1–3, ~20 s per run
#   SEEDS="1 2 3 4 5" bench/campus/run.sh
#   VCP=/path/to/vcp bench/campus/run.sh examples/campus.toml --set rlvc.merge_tolerance=0.01
set -euo pipefail
cd "$(dirname "$0")/../.."

job=${1:-examples/campus.toml}
shift || true
seeds=${SEEDS:-1 2 3}
vcp=${VCP:-}
if [ -z "$vcp" ]; then
  cargo build --release --quiet -p vcp-coordinator
  vcp=${CARGO_TARGET_DIR:-target}/release/vcp
fi
time=$(date -u +%Y-%m-%dT%H%M)
out=runs/bench-campus-$time
table=bench/campus/runs/$time.tsv
mkdir -p "$out" bench/campus/runs

# One row of report.json's figures; the test views' success is blank for a job without them.
row() {
  python3 - "$1" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
e, t = r["evaluation"], r.get("test_evaluation")
pct = lambda x: f"{100 * x:.1f}"
ratio = lambda x: "" if x.get("steps_ratio") is None else f"{x['steps_ratio']:.3f}"
views = r.get("views_with_optimal_action") or {}
share = lambda v: "" if v is None else f"{v[0]}/{v[1]}"
print("\t".join([
    str(r["classes"]), str(r["features"]), str(len(r["stages"])), r["stopped"]["reason"],
    pct(e["success_rate"]), ratio(e),
    "" if t is None else pct(t["success_rate"]), "" if t is None else ratio(t),
    share(views.get("training")), share(views.get("test")),
    f"{r['learning_seconds']:.1f}",
]))
EOF
}

printf 'seed\tcompaction\tclasses\tfeatures\tstages\tstopped\ttrain_success_%%\ttrain_ratio\ttest_success_%%\ttest_ratio\ttrain_views_optimal\ttest_views_optimal\tlearning_s\n' |
  tee "$table"
for seed in $seeds; do
  for compaction in false true; do
    dir=$out/seed$seed-compaction-$compaction
    "$vcp" run --quiet "$job" --seed "$seed" --set "rlvc.compaction=$compaction" "$@" \
      -o "$dir" >/dev/null
    printf '%s\t%s\t%s\n' "$seed" "$compaction" "$(row "$dir/report.json")" | tee -a "$table"
  done
done
echo "table in $table, runs in $out" >&2
