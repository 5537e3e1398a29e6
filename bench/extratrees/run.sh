#!/usr/bin/env bash
# Extra-Trees benchmark: vcp against scikit-learn's ExtraTreesRegressor, side by side, on the
# same rows. Not a test: run it by hand on a quiet machine.
#
#   bench/extratrees/run.sh            # all workloads, 1 and 2 threads
#   WORKLOADS="carhill" THREADS="1" REPEAT=1 bench/extratrees/run.sh
#
# It builds the Rust side (`cargo run --release -p vcp-core --example bench_trees`), makes
# its own Python virtual environment with scikit-learn from PyPI (BENCH_VENV, default
# ~/.cache/vcp-bench/venv), writes the data once (BENCH_DATA, default /tmp/vcp-trees-bench),
# runs each configuration in a fresh process (so peak memory is per configuration), fitting
# REPEAT times (default 2) and keeping the best fit time of each side, prints a table and keeps
# the raw lines in bench/extratrees/runs/<date>-<host>.txt.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
data="${BENCH_DATA:-/tmp/vcp-trees-bench}"
workloads="${WORKLOADS:-friedman1 descriptors carhill}"
threads="${THREADS:-1 2}"
repeat="${REPEAT:-2}"

. "$here/../venv.sh" venv
bench_venv "$venv" "sklearn, numpy" scikit-learn numpy
sk_version="$("$venv/bin/python" -c 'import sklearn; print(sklearn.__version__)')"

(cd "$repo" && CARGO_TARGET_DIR="$target" cargo build --quiet --release -p vcp-core --example bench_trees)
bench="$target/release/examples/bench_trees"
"$bench" gen "$data"

mkdir -p "$here/runs"
raw="$here/runs/$(date -u +%Y-%m-%dT%H%M)-$(hostname).txt"
{
    echo "# $(date -u +%FT%TZ) $(hostname) $(nproc) cpus, $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), scikit-learn $sk_version"
    echo "# load average before: $(cut -d' ' -f1-3 /proc/loadavg); best of $repeat fits per side"
} > "$raw"
for w in $workloads; do
    for t in $threads; do
        "$bench" fit "$data" "$w" "$t" "$repeat" | tee -a "$raw"
        "$venv/bin/python" "$here/sklearn_et.py" "$data" "$w" "$t" "$repeat" | tee -a "$raw"
    done
done
echo "# load average after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$raw"

python3 - "$raw" <<'PY'
import sys
rows = {}
for line in open(sys.argv[1]):
    if line.startswith("#") or "=" not in line:
        continue
    fields = dict(kv.split("=", 1) for kv in line.split())
    rows[(fields["workload"], int(fields["threads"]), fields["impl"])] = fields
print()
print(open(sys.argv[1]).readline().strip())
header = (f"{'workload':<12}{'thr':>4}{'fit vcp':>10}{'fit skl':>10}{'ratio':>7}{'CPU s':>13}{'CPU ratio':>10}{'R² vcp':>9}{'R² skl':>9}"
          f"{'nodes':>11}{'B/node':>12}{'1-row µs':>16}{'10k-row ms':>14}{'peak MiB':>13}")
print(header)
print("-" * len(header))
for (w, t, impl), v in sorted(rows.items()):
    if impl != "vcp" or (w, t, "sklearn") not in rows:
        continue
    s = rows[(w, t, "sklearn")]
    ratio = float(s["fit_s"]) / float(v["fit_s"])
    cpu_ratio = float(s["fit_cpu_s"]) / float(v["fit_cpu_s"])
    print(f"{w:<12}{t:>4}{float(v['fit_s']):>9.2f}s{float(s['fit_s']):>9.2f}s{ratio:>6.2f}×"
          f"{float(v['fit_cpu_s']):>6.1f}/{float(s['fit_cpu_s']):<6.1f}{cpu_ratio:>9.2f}×"
          f"{float(v['r2']):>9.4f}{float(s['r2']):>9.4f}{int(v['nodes']):>11}"
          f"{v['bytes_per_node']:>6}/{s['bytes_per_node']:<5}"
          f"{float(v['predict_1_us']):>7.1f}/{float(s['predict_1_us']):<8.0f}"
          f"{float(v['predict_10k_ms']):>6.0f}/{float(s['predict_10k_ms']):<7.0f}"
          f"{v['peak_mib']:>6}/{s['peak_mib']:<6}")
print()
for w in sorted({k[0] for k in rows}):
    for impl in ("vcp", "sklearn"):
        one, two = rows.get((w, 1, impl)), rows.get((w, 2, impl))
        if one and two:
            print(f"2-thread speed-up  {w:<12} {impl:<8} {float(one['fit_s']) / float(two['fit_s']):.2f}×")
print("(pairs are vcp/scikit-learn; ratio = scikit-learn fit time / vcp fit time, wall clock;")
print(" CPU s = process CPU time of the fit, all threads, which other load on the machine inflates less)")
PY
