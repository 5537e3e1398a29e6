"""scikit-learn side of the Extra-Trees benchmark (driven by bench/extratrees/run.sh).

Reads the rows written by `bench_trees gen DIR`, fits ExtraTreesRegressor with the same
M, K and n_min (REPEAT times, keeping the best time), and prints one key=value line in the
format of the Rust side.
"""
import gc
import json
import pickle
import resource
import sys
import time

import numpy as np
from sklearn.ensemble import ExtraTreesRegressor
from sklearn.metrics import r2_score


def load(directory, name, split, n, d):
    x = np.fromfile(f"{directory}/{name}.{split}.x.f32", dtype="<f4").reshape(n, d)
    y = np.fromfile(f"{directory}/{name}.{split}.y.f64", dtype="<f8")
    return x, y


def main():
    directory, name, threads = sys.argv[1], sys.argv[2], int(sys.argv[3])
    repeat = int(sys.argv[4]) if len(sys.argv) > 4 else 1
    with open(f"{directory}/{name}.json") as f:
        meta = json.load(f)
    d = meta["n_features"]
    x_train, y_train = load(directory, name, "train", meta["n_train"], d)
    x_test, y_test = load(directory, name, "test", meta["n_test"], d)
    fit_s = fit_cpu_s = float("inf")
    model = None
    for _ in range(max(repeat, 1)):
        del model
        gc.collect()
        model = ExtraTreesRegressor(
            n_estimators=meta["n_trees"],
            max_features=meta["k"],
            min_samples_split=meta["n_min"],
            n_jobs=threads,
            random_state=0,
        )
        started, cpu_started = time.perf_counter(), time.process_time()
        model.fit(x_train, y_train)
        fit_s = min(fit_s, time.perf_counter() - started)
        fit_cpu_s = min(fit_cpu_s, time.process_time() - cpu_started)

    started = time.perf_counter()
    predictions = model.predict(x_test)
    predict_10k_ms = (time.perf_counter() - started) * 1e3
    r2 = r2_score(y_test, predictions)

    repeats = 20
    started = time.perf_counter()
    for r in range(repeats):
        model.predict(x_test[r : r + 1])
    predict_1_us = (time.perf_counter() - started) * 1e6 / repeats

    nodes = sum(e.tree_.node_count for e in model.estimators_)
    size = len(pickle.dumps(model, protocol=pickle.HIGHEST_PROTOCOL))
    peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(
        f"impl=sklearn workload={name} threads={threads} fit_s={fit_s:.3f} "
        f"fit_cpu_s={fit_cpu_s:.2f} r2={r2:.5f} "
        f"nodes={nodes} bytes_per_node={size / nodes:.1f} predict_1_us={predict_1_us:.2f} "
        f"predict_10k_ms={predict_10k_ms:.1f} peak_mib={peak_mib:.0f}"
    )


if __name__ == "__main__":
    main()
