//! Extra-Trees benchmark against scikit-learn (see `bench/extratrees/run.sh`, which drives it).
//!
//! `bench_trees gen DIR` writes the workloads' data (row-major `f32` features, `f64` targets,
//! and a JSON description) so that scikit-learn fits exactly the same rows;
//! `bench_trees fit DIR WORKLOAD THREADS [REPEAT]` fits vcp's forest on them `REPEAT` times
//! (default 1; the best time is kept, and every refit must give the same bytes) and prints one
//! `key=value` line: fit time (wall and CPU), test R², nodes, model bytes per node, predict times, peak memory.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use rand::RngExt;
use vcp_core::exec::LocalExecutor;
use vcp_core::seed::{Rng, Seed, standard_normal};
use vcp_core::trees::{
    ExtraTreesParams, FeatureMatrix, LearningSet, fit_forest, friedman1_row, r_squared,
};

/// One benchmark configuration: a data generator and the forest's parameters.
struct Workload {
    name: &'static str,
    n_train: usize,
    n_features: usize,
    k: usize,
    n_min: usize,
    n_trees: usize,
}

const WORKLOADS: [Workload; 3] = [
    Workload {
        name: "friedman1",
        n_train: 100_000,
        n_features: 10,
        k: 10,
        n_min: 2,
        n_trees: 50,
    },
    Workload {
        name: "descriptors",
        n_train: 50_000,
        n_features: 128,
        k: 12,
        n_min: 2,
        n_trees: 50,
    },
    Workload {
        name: "carhill",
        n_train: 58_000,
        n_features: 3,
        k: 3,
        n_min: 2,
        n_trees: 50,
    },
];

const N_TEST: usize = 10_000;

/// Row-major features and targets of `n` rows of workload `w`.
fn generate(w: &Workload, n: usize, rng: &mut Rng) -> (Vec<f32>, Vec<f64>) {
    let d = w.n_features;
    let mut x = vec![0.0f32; n * d];
    let mut y = vec![0.0f64; n];
    match w.name {
        "friedman1" => {
            for (row, target) in x.chunks_exact_mut(d).zip(&mut y) {
                *target = friedman1_row(rng, row, 1.0).expect("friedman1 has 10 attributes");
            }
        }
        "descriptors" => {
            // SIFT-like: non-negative, sparse-ish vectors around 32 visual "words", the
            // target a value per word plus a smooth function of two coordinates.
            let mut prototype_rng = Seed::job(2006).rng();
            let prototypes: Vec<Vec<f32>> = (0..32)
                .map(|_| {
                    (0..d)
                        .map(|_| {
                            let v = standard_normal(&mut prototype_rng) as f32;
                            if v > 0.3 { v } else { 0.0 }
                        })
                        .collect()
                })
                .collect();
            let values: Vec<f64> = (0..32)
                .map(|_| standard_normal(&mut prototype_rng))
                .collect();
            for (row, target) in x.chunks_exact_mut(d).zip(&mut y) {
                let word = rng.random_range(0..32usize);
                for (v, &p) in row.iter_mut().zip(&prototypes[word]) {
                    *v = (p + 0.25 * standard_normal(rng) as f32).max(0.0);
                }
                *target = values[word]
                    + (2.0 * f64::from(row[0])).sin()
                    + 0.5 * f64::from(row[1])
                    + 0.1 * standard_normal(rng);
            }
        }
        _ => {
            // A smooth low-dimensional target: y = sin(6·x₀) + x₁·x₂ + 0.1·N(0, 1).
            for (row, target) in x.chunks_exact_mut(d).zip(&mut y) {
                row.iter_mut().for_each(|v| *v = rng.random::<f32>());
                let a = |i: usize| f64::from(row[i]);
                *target = (6.0 * a(0)).sin() + a(1) * a(2) + 0.1 * standard_normal(rng);
            }
        }
    }
    (x, y)
}

fn write_le<T: Copy>(path: &Path, values: &[T], to_bytes: impl Fn(T) -> Vec<u8>) {
    let bytes: Vec<u8> = values.iter().flat_map(|&v| to_bytes(v)).collect();
    std::fs::write(path, bytes).unwrap_or_else(|e| panic!("cannot write {}: {e}", path.display()));
}

fn read_le<T>(path: &Path, width: usize, from_bytes: impl Fn(&[u8]) -> T) -> Vec<T> {
    let bytes =
        std::fs::read(path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    bytes.chunks_exact(width).map(from_bytes).collect()
}

fn generate_all(dir: &Path) {
    std::fs::create_dir_all(dir).expect("cannot create the data directory");
    for (i, w) in WORKLOADS.iter().enumerate() {
        let mut rng = Seed::job(2026).child(i).rng();
        for (split, n) in [("train", w.n_train), ("test", N_TEST)] {
            let (x, y) = generate(w, n, &mut rng);
            write_le(&dir.join(format!("{}.{split}.x.f32", w.name)), &x, |v| {
                v.to_le_bytes().to_vec()
            });
            write_le(&dir.join(format!("{}.{split}.y.f64", w.name)), &y, |v| {
                v.to_le_bytes().to_vec()
            });
        }
        let meta = format!(
            "{{\"n_train\": {}, \"n_test\": {N_TEST}, \"n_features\": {}, \"k\": {}, \"n_min\": {}, \"n_trees\": {}}}\n",
            w.n_train, w.n_features, w.k, w.n_min, w.n_trees
        );
        std::fs::write(dir.join(format!("{}.json", w.name)), meta).expect("cannot write meta");
    }
}

fn load(dir: &Path, w: &Workload, split: &str, n: usize) -> LearningSet {
    let x = read_le(&dir.join(format!("{}.{split}.x.f32", w.name)), 4, |b| {
        f32::from_le_bytes([b[0], b[1], b[2], b[3]])
    });
    let y = read_le(&dir.join(format!("{}.{split}.y.f64", w.name)), 8, |b| {
        let mut w = [0u8; 8];
        w.copy_from_slice(b);
        f64::from_le_bytes(w)
    });
    let features = FeatureMatrix::from_rows(n, w.n_features, &x).expect("bad data file");
    LearningSet::regression(features, y).expect("bad data file")
}

/// CPU time (user + system, all threads) of this process so far, in seconds, from
/// `/proc/self/stat` (Linux clock ticks of 10 ms): unlike wall time it does not count the time
/// other processes of a shared machine held the cores.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // The fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let after_name = stat.rsplit_once(')').map_or("", |(_, rest)| rest);
    let fields: Vec<&str> = after_name.split_whitespace().collect();
    let ticks = |i: usize| {
        fields
            .get(i)
            .and_then(|f| f.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (ticks(11) + ticks(12)) / 100.0
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB.
fn peak_rss_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn fit_one(dir: &Path, name: &str, threads: usize, repeat: usize) {
    let w = WORKLOADS
        .iter()
        .find(|w| w.name == name)
        .unwrap_or_else(|| panic!("unknown workload {name}"));
    let train = Arc::new(load(dir, w, "train", w.n_train));
    let test = load(dir, w, "test", N_TEST);
    let params = ExtraTreesParams {
        n_trees: w.n_trees,
        k: Some(w.k),
        n_min: w.n_min,
        max_depth: None,
    };
    let executor = LocalExecutor::new(threads).expect("cannot start the pool");
    let mut fit_seconds = f64::INFINITY;
    let mut fit_cpu_seconds = f64::INFINITY;
    let mut forest = None;
    let mut first_bytes = None;
    for _ in 0..repeat.max(1) {
        drop(forest.take());
        let (started, cpu_started) = (Instant::now(), cpu_seconds());
        let fitted =
            fit_forest(&executor, Arc::clone(&train), &params, Seed::job(0)).expect("fit failed");
        fit_seconds = fit_seconds.min(started.elapsed().as_secs_f64());
        fit_cpu_seconds = fit_cpu_seconds.min(cpu_seconds() - cpu_started);
        let bytes = blake3::hash(&fitted.to_bytes());
        assert_eq!(
            *first_bytes.get_or_insert(bytes),
            bytes,
            "a refit gave other bytes"
        );
        forest = Some(fitted);
    }
    let forest = forest.expect("at least one fit");

    let started = Instant::now();
    let predictions = forest.predict(test.features()).expect("predict failed");
    let predict_10k_ms = started.elapsed().as_secs_f64() * 1e3;
    let vcp_core::trees::Targets::Regression(y) = test.targets() else {
        unreachable!("the workloads are regressions")
    };
    let r2 = r_squared(y, &predictions);

    let mut row = vec![0.0f32; w.n_features];
    let repeats = 2000;
    let mut checksum = 0.0;
    let started = Instant::now();
    for r in 0..repeats {
        test.features().copy_row(r, &mut row);
        checksum += forest.predict_row(&row).expect("predict failed");
    }
    let predict_1_us = started.elapsed().as_secs_f64() * 1e6 / repeats as f64;
    std::hint::black_box(checksum);

    let bytes = forest.to_bytes().len();
    println!(
        "impl=vcp workload={name} threads={threads} fit_s={fit_seconds:.3} fit_cpu_s={fit_cpu_seconds:.2} r2={r2:.5} nodes={} \
         bytes_per_node={:.1} predict_1_us={predict_1_us:.2} predict_10k_ms={predict_10k_ms:.1} \
         peak_mib={:.0}",
        forest.n_nodes(),
        bytes as f64 / forest.n_nodes() as f64,
        peak_rss_mib()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match args
        .iter()
        .map(String::as_str)
        .collect::<Vec<_>>()
        .as_slice()
    {
        ["gen", dir] => generate_all(&PathBuf::from(dir)),
        ["fit", dir, name, threads, rest @ ..] if rest.len() <= 1 => fit_one(
            &PathBuf::from(dir),
            name,
            threads.parse().expect("THREADS must be a number"),
            rest.first()
                .map_or(1, |r| r.parse().expect("REPEAT must be a number")),
        ),
        _ => {
            eprintln!("usage: bench_trees gen DIR | bench_trees fit DIR WORKLOAD THREADS [REPEAT]");
            std::process::exit(2);
        }
    }
}
