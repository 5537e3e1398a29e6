//! Benchmark of `vcp_core::vision` (not a test): per-image detect+describe time on one thread,
//! keypoint counts and repeatability under a known similarity (rotation 30°, scale 0.8) on the
//! photographs in `assets/` at 256×256, 512×512 and 640×480; Harris time; and the presence test
//! of 1,000 candidates over 1,000 images with 300 descriptors each, brute force and indexed.
//!
//! ```text
//! cargo run --release -p vcp-core --example bench_vision                 # the table
//! cargo run --release -p vcp-core --example bench_vision -- --out DIR    # also write the
//!     # prepared images and vcp.json for bench/features/run.sh's OpenCV side-by-side
//! cargo run --release -p vcp-core --example bench_vision -- --calibrate  # default ε's
//! cargo run --release -p vcp-core --example bench_vision -- --images-only  # skip presence
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use rand::RngExt;
use vcp_core::seed::Seed;
use vcp_core::vision::harris::{self, HarrisParams, HarrisWorkspace};
use vcp_core::vision::{
    self, DescriptorKind, DescriptorSet, FeatureConfig, Features, GrayF32, Keypoint, PresenceIndex,
    Workspace,
};

const ROTATION_DEGREES: f32 = 30.0;
const SCALE: f32 = 0.8;
/// A keypoint is repeated when the other image has one within this many pixels…
const REPEAT_PIXELS: f32 = 2.5;
/// …whose scale agrees within this factor.
const REPEAT_SCALE: f32 = 1.3;
/// Keypoints this close to the other image's border are not counted.
const MARGIN: f32 = 8.0;

fn assets() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets")
}

fn load(name: &str) -> GrayF32 {
    load_picture(name).gray
}

fn load_picture(name: &str) -> vision::Picture {
    let path = assets().join(name);
    match vision::load(&path) {
        Ok(p) => p,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    }
}

/// The pipeline OpenCV's SIFT also computes: DoG and grey SIFT, nothing calibrated, filled in or
/// appended.
fn dog_sift(max_keypoints: usize) -> FeatureConfig {
    FeatureConfig {
        detector: vision::DetectorKind::Dog,
        max_keypoints,
        colour_weight: 0.0,
        dense: vision::dense::DenseParams {
            fill_below: 0,
            ..Default::default()
        },
        ..FeatureConfig::default()
    }
}

/// Bilinear resampling of `image` to `width × height` (pixel centres aligned).
fn resize(image: &GrayF32, width: usize, height: usize) -> GrayF32 {
    let (sx, sy) = (
        image.width as f32 / width as f32,
        image.height as f32 / height as f32,
    );
    let blurred = if sx > 1.0 {
        vision::blur::gaussian_blur(image, 0.5 * (sx * sx - 1.0).sqrt())
    } else {
        image.clone()
    };
    GrayF32::from_fn(width, height, |x, y| {
        blurred.sample((x as f32 + 0.5) * sx - 0.5, (y as f32 + 0.5) * sy - 0.5)
    })
}

/// The similarity about the image centre that the warped view applies.
fn forward(x: f32, y: f32, w: usize, h: usize) -> (f32, f32) {
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    let (c, s) = (
        ROTATION_DEGREES.to_radians().cos(),
        ROTATION_DEGREES.to_radians().sin(),
    );
    let (dx, dy) = (x - cx, y - cy);
    (
        cx + SCALE * (c * dx - s * dy),
        cy + SCALE * (s * dx + c * dy),
    )
}

/// The warped view: black outside the original.
fn warp(image: &GrayF32) -> GrayF32 {
    let (w, h) = (image.width, image.height);
    let (cx, cy) = ((w as f32 - 1.0) / 2.0, (h as f32 - 1.0) / 2.0);
    let (c, s) = (
        ROTATION_DEGREES.to_radians().cos(),
        ROTATION_DEGREES.to_radians().sin(),
    );
    GrayF32::from_fn(w, h, |x, y| {
        let (dx, dy) = ((x as f32 - cx) / SCALE, (y as f32 - cy) / SCALE);
        let (sx, sy) = (cx + c * dx + s * dy, cy - s * dx + c * dy);
        if sx < 0.0 || sy < 0.0 || sx > (w - 1) as f32 || sy > (h - 1) as f32 {
            0.0
        } else {
            image.sample(sx, sy)
        }
    })
}

/// Fraction of the keypoints of `a` that land well inside the warped image and have a
/// counterpart in `b` (same protocol as bench/features/opencv_bench.py).
fn repeatability(a: &[Keypoint], b: &[Keypoint], w: usize, h: usize) -> f32 {
    let (mut visible, mut repeated) = (0usize, 0usize);
    for k in a {
        let (x, y) = forward(k.x, k.y, w, h);
        if x < MARGIN || y < MARGIN || x > w as f32 - MARGIN || y > h as f32 - MARGIN {
            continue;
        }
        visible += 1;
        let found = b.iter().any(|q| {
            let ratio = q.scale / (k.scale * SCALE);
            ((q.x - x).powi(2) + (q.y - y).powi(2)).sqrt() <= REPEAT_PIXELS
                && ratio < REPEAT_SCALE
                && ratio > 1.0 / REPEAT_SCALE
        });
        repeated += usize::from(found);
    }
    repeated as f32 / visible.max(1) as f32
}

/// Nanoseconds this thread has spent on a CPU (`CLOCK_THREAD_CPUTIME_ID`, what Python's
/// `time.thread_time_ns` reads), or wall-clock nanoseconds off Linux. The machine is shared: CPU
/// time leaves out the time other processes hold the core, which wall time would add at random.
#[cfg(target_os = "linux")]
fn thread_ns(_origin: Instant) -> u128 {
    const CLOCK_THREAD_CPUTIME_ID: i32 = 3;
    cpu_clock_ns(CLOCK_THREAD_CPUTIME_ID).expect("clock_gettime(CLOCK_THREAD_CPUTIME_ID) failed")
}

/// The CPU time of a Linux clock (`clock_gettime`), in nanoseconds; `None` if the call fails.
#[cfg(target_os = "linux")]
fn cpu_clock_ns(clock: i32) -> Option<u128> {
    #[repr(C)]
    struct Timespec {
        seconds: i64,
        nanoseconds: i64,
    }
    unsafe extern "C" {
        fn clock_gettime(clock: i32, time: *mut Timespec) -> i32;
    }
    let mut t = Timespec {
        seconds: 0,
        nanoseconds: 0,
    };
    // SAFETY: `t` is a valid, writable timespec for the duration of the call.
    let status = unsafe { clock_gettime(clock, &mut t) };
    (status == 0).then_some((t.seconds as u128) * 1_000_000_000 + t.nanoseconds as u128)
}

#[cfg(not(target_os = "linux"))]
fn thread_ns(origin: Instant) -> u128 {
    origin.elapsed().as_nanos()
}

/// CPU seconds used so far by all threads of this process (`CLOCK_PROCESS_CPUTIME_ID`), or
/// `None` off Linux: divided by the thread count, the wall time an otherwise idle machine would
/// show.
#[cfg(target_os = "linux")]
fn process_cpu_s() -> Option<f64> {
    const CLOCK_PROCESS_CPUTIME_ID: i32 = 2;
    cpu_clock_ns(CLOCK_PROCESS_CPUTIME_ID).map(|ns| ns as f64 * 1e-9)
}

#[cfg(not(target_os = "linux"))]
fn process_cpu_s() -> Option<f64> {
    None
}

/// Wall seconds and CPU seconds (all threads) of `f`.
fn wall_and_cpu<T>(f: impl FnOnce() -> T) -> (f64, Option<f64>, T) {
    let (start, cpu_start) = (Instant::now(), process_cpu_s());
    let out = f();
    let cpu = cpu_start.zip(process_cpu_s()).map(|(a, b)| b - a);
    (start.elapsed().as_secs_f64(), cpu, out)
}

/// Fastest of `runs` calls, in milliseconds of this thread's CPU time.
fn time_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> (f64, T) {
    let origin = Instant::now();
    let mut last = f();
    let mut times = Vec::with_capacity(runs);
    for _ in 0..runs {
        let start = thread_ns(origin);
        last = f();
        times.push((thread_ns(origin) - start) as f64 / 1e6);
    }
    times.sort_by(f64::total_cmp);
    (times[0], last)
}

struct Row {
    name: String,
    width: usize,
    height: usize,
    sift_ms: f64,
    fresh_ms: f64,
    /// kornia-imgproc's SIFT on one thread (`--features bench-kornia`), and its keypoint count.
    kornia: Option<(f64, usize)>,
    keypoints: usize,
    repeatability: f32,
    harris_map_ms: f64,
    harris_ms: f64,
    harris_keypoints: usize,
}

fn prepared_images() -> Vec<(String, GrayF32)> {
    let camera = load("camera.png");
    let coffee = load("coffee.png");
    // 600×400 → 720×480, centre 640 columns.
    let wide = resize(&coffee, 720, 480);
    let coffee_vga = GrayF32::from_fn(640, 480, |x, y| wide.at(x + 40, y));
    vec![
        ("camera_256x256".to_owned(), resize(&camera, 256, 256)),
        ("camera_512x512".to_owned(), camera),
        ("coffee_640x480".to_owned(), coffee_vga),
    ]
}

fn bench_images(out: Option<&Path>) -> Vec<Row> {
    // One thread, as OpenCV is run: extract() never spawns, so this is the caller's thread.
    let config = dog_sift(0);
    // cv2.cornerHarris(blockSize=3, ksize=3) integrates over a 3×3 box after 3×3 Sobel
    // derivatives: the Gaussian scales closest to that are σ_D = 0.7 and σ_I = 1.0.
    let harris_params = HarrisParams::default().sigma_d(0.7).sigma_i(1.0);
    let mut rows = Vec::new();
    for (name, image) in prepared_images() {
        let warped = warp(&image);
        if let Some(dir) = out {
            for (suffix, img) in [("", &image), ("_warped", &warped)] {
                let path = dir.join(format!("{name}{suffix}.png"));
                if let Err(e) = img.to_luma8().save(&path) {
                    eprintln!("cannot write {}: {e}", path.display());
                    std::process::exit(2);
                }
            }
        }
        let (fresh_ms, _) = time_ms(7, || vision::extract(&image, &config));
        let mut workspace = Workspace::default();
        let (sift_ms, features): (f64, Features) =
            time_ms(7, || vision::extract_with(&image, &config, &mut workspace));
        let on_warped = vision::extract(&warped, &config);
        let rep = repeatability(
            &features.keypoints,
            &on_warped.keypoints,
            image.width,
            image.height,
        );
        let mut scratch = HarrisWorkspace::default();
        let (harris_map_ms, _) = time_ms(15, || {
            harris::cornerness_with(&image, &harris_params, &mut scratch)
                .pixels
                .len()
        });
        let (harris_ms, corners) = time_ms(15, || {
            harris::detect_with(&image, &harris_params, &mut scratch)
        });
        rows.push(Row {
            name,
            width: image.width,
            height: image.height,
            sift_ms,
            fresh_ms,
            kornia: kornia_sift(&image),
            keypoints: features.len(),
            repeatability: rep,
            harris_map_ms,
            harris_ms,
            harris_keypoints: corners.len(),
        });
    }
    rows
}

/// kornia-imgproc's SIFT (OpenCV's defaults, 2× first octave, reused workspace) on a one-thread
/// rayon pool: the ready-made crate a user would try before writing SIFT.
#[cfg(feature = "bench-kornia")]
fn kornia_sift(image: &GrayF32) -> Option<(f64, usize)> {
    use kornia_imgproc::features::{
        FirstOctave, SiftConfig, SiftWorkspace, sift_detect_and_compute,
    };
    // kornia needs intensities in 0..255.
    let src: Vec<f32> = image.pixels.iter().map(|v| v * 255.0).collect();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .ok()?;
    pool.install(|| {
        let mut workspace = SiftWorkspace::new();
        let config = SiftConfig::default();
        let (ms, count) = time_ms(5, || {
            sift_detect_and_compute(
                &mut workspace,
                &src,
                image.width,
                image.height,
                &config,
                FirstOctave::Double,
                usize::MAX,
                false,
            )
            .map(|f| f.len())
            .unwrap_or(0)
        });
        Some((ms, count))
    })
}

#[cfg(not(feature = "bench-kornia"))]
fn kornia_sift(_image: &GrayF32) -> Option<(f64, usize)> {
    None
}

/// Real SIFT descriptors of the photographs, the pool the synthetic images draw from.
fn descriptor_pool() -> Vec<f32> {
    let config = dog_sift(0);
    let mut pool = Vec::new();
    for (_, image) in prepared_images() {
        pool.extend(vision::extract(&image, &config).descriptors);
        pool.extend(vision::extract(&warp(&image), &config).descriptors);
    }
    pool
}

/// 1,000 images × 300 descriptors: real descriptors with small seeded perturbations, so that
/// near neighbours exist as they do between successive frames of one scene.
fn presence_workload(pool: &[f32]) -> (DescriptorSet, Vec<f32>) {
    let dim = 128;
    let n_pool = pool.len() / dim;
    let mut rng = Seed::job(2026).child("bench presence").rng();
    let mut set = DescriptorSet::new(dim);
    for _ in 0..1000 {
        let mut rows = Vec::with_capacity(300 * dim);
        for _ in 0..300 {
            let src = rng.random_range(0..n_pool);
            let mut v: Vec<f32> = pool[src * dim..(src + 1) * dim]
                .iter()
                .map(|x| (x + rng.random_range(-0.03f32..0.03)).max(0.0))
                .collect();
            let norm = v.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-12);
            v.iter_mut().for_each(|x| *x /= norm);
            rows.extend(v);
        }
        set.push_image(&rows).expect("rows are a multiple of 128");
    }
    let candidates = (0..1000)
        .flat_map(|_| set.row(rng.random_range(0..set.rows())).to_vec())
        .collect();
    (set, candidates)
}

fn bench_presence() -> serde_json::Value {
    let pool = descriptor_pool();
    let (set, candidates) = presence_workload(&pool);
    let eps = DescriptorKind::Sift.default_epsilon();
    let threads = rayon::current_num_threads();
    let (brute_s, brute_cpu, brute) =
        wall_and_cpu(|| set.presence_many(&candidates, eps).expect("dims match"));
    let (build_s, build_cpu, index) = wall_and_cpu(|| PresenceIndex::build(&set));
    let (query_s, query_cpu, indexed) =
        wall_and_cpu(|| index.presence_many(&candidates, eps).expect("dims match"));
    let agree = brute == indexed;
    let mean_present =
        brute.iter().map(|b| b.count_ones()).sum::<usize>() as f64 / brute.len() as f64;
    let cpu = |c: Option<f64>| c.map_or("n/a".to_owned(), |c| format!("{c:.3} CPU-s"));
    let index_cpu = build_cpu.zip(query_cpu).map(|(a, b)| a + b);
    println!(
        "\npresence: 1000 candidates × 1000 images × 300 descriptors (128-d, ε = {eps}), {threads} threads"
    );
    println!(
        "  brute force      {brute_s:>8.3} s wall, {}",
        cpu(brute_cpu)
    );
    println!(
        "  k-d index        {:>8.3} s wall, {} (build {build_s:.3} s, queries {query_s:.3} s)",
        build_s + query_s,
        cpu(index_cpu)
    );
    println!(
        "  bitsets agree: {agree}; a candidate is present in {mean_present:.1} images on average"
    );
    serde_json::json!({ "threads": threads, "epsilon": eps, "brute_s": brute_s,
        "brute_cpu_s": brute_cpu, "index_build_s": build_s, "index_query_s": query_s,
        "index_cpu_s": index_cpu, "agree": agree, "mean_present": mean_present })
}

/// The 5th percentile of nearest-neighbour distances between descriptors of *different*
/// photographs: the calibration behind `DescriptorKind::default_epsilon`, on grey descriptors,
/// then with the default colour moments appended (what ε means once colour is part of a row).
fn calibrate() {
    for (descriptor, colour_weight) in [
        (DescriptorKind::Sift, 0.0),
        (DescriptorKind::Jet, 0.0),
        (DescriptorKind::Sift, FeatureConfig::default().colour_weight),
        (DescriptorKind::Jet, FeatureConfig::default().colour_weight),
    ] {
        let config = FeatureConfig {
            descriptor,
            colour_weight,
            ..dog_sift(300)
        };
        let per_image: Vec<Features> = ["camera.png", "coffee.png", "rocket.jpg"]
            .iter()
            .map(|name| vision::extract_picture(&load_picture(name), &config))
            .collect();
        let mut nearest = Vec::new();
        for (i, f) in per_image.iter().enumerate() {
            for r in 0..f.len() {
                let q = f.descriptor(r);
                let mut best = f32::INFINITY;
                for (j, g) in per_image.iter().enumerate() {
                    if i == j {
                        continue;
                    }
                    for s in 0..g.len() {
                        let d: f32 = q
                            .iter()
                            .zip(g.descriptor(s))
                            .map(|(a, b)| (a - b) * (a - b))
                            .sum();
                        best = best.min(d);
                    }
                }
                nearest.push(best.sqrt());
            }
        }
        nearest.sort_by(f32::total_cmp);
        let q = |p: f64| nearest[((nearest.len() - 1) as f64 * p) as usize];
        println!(
            "{descriptor:?} (colour weight {colour_weight}): {} descriptors; NN distance to other photographs: p1 {:.4} p5 {:.4} p25 {:.4} median {:.4}",
            nearest.len(),
            q(0.01),
            q(0.05),
            q(0.25),
            q(0.5)
        );
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.iter().any(|a| a == "--calibrate") {
        calibrate();
        return;
    }
    let out = args
        .iter()
        .position(|a| a == "--out")
        .and_then(|i| args.get(i + 1))
        .map(PathBuf::from);
    if let Some(dir) = &out
        && let Err(e) = std::fs::create_dir_all(dir)
    {
        eprintln!("cannot create {}: {e}", dir.display());
        std::process::exit(2);
    }
    let rows = bench_images(out.as_deref());
    println!(
        "vcp vision, 1 thread, CPU time, best of 7 (Harris: 15) runs; repeatability under rotation {ROTATION_DEGREES}° + scale {SCALE};\n\
         DoG+SIFT with a reused Workspace (fresh: a new one per call); Harris at σ_D 0.7, σ_I 1.0\n\
         (the Gaussian equivalent of cv2.cornerHarris(blockSize=3, ksize=3))"
    );
    println!(
        "{:<16} {:>10} {:>10} {:>6} {:>6} {:>13} {:>12} {:>7}",
        "image", "DoG+SIFT", "(fresh)", "kpts", "rep", "Harris map", "Harris+NMS", "corners"
    );
    for r in &rows {
        println!(
            "{:<16} {:>7.1} ms {:>7.1} ms {:>6} {:>5.1}% {:>10.2} ms {:>9.2} ms {:>7}",
            r.name,
            r.sift_ms,
            r.fresh_ms,
            r.keypoints,
            100.0 * r.repeatability,
            r.harris_map_ms,
            r.harris_ms,
            r.harris_keypoints
        );
    }
    for r in &rows {
        if let Some((ms, count)) = r.kornia {
            println!(
                "{:<16} kornia-imgproc 0.2 SIFT: {ms:.1} ms, {count} keypoints ({:.1}x vcp)",
                r.name,
                ms / r.sift_ms
            );
        }
    }
    let presence = if args.iter().any(|a| a == "--images-only") {
        None
    } else {
        Some(bench_presence())
    };
    if let Some(dir) = out {
        let images: Vec<serde_json::Value> = rows
            .iter()
            .map(|r| serde_json::json!({ "name": r.name, "width": r.width, "height": r.height, "sift_ms": r.sift_ms,
                "keypoints": r.keypoints, "repeatability": r.repeatability, "harris_map_ms": r.harris_map_ms,
                "harris_ms": r.harris_ms, "harris_keypoints": r.harris_keypoints,
                "kornia_ms": r.kornia.map(|k| k.0), "kornia_keypoints": r.kornia.map(|k| k.1) }))
            .collect();
        let report = serde_json::json!({ "images": images, "presence": presence });
        let path = dir.join("vcp.json");
        if let Err(e) = std::fs::write(&path, report.to_string()) {
            eprintln!("cannot write {}: {e}", path.display());
            std::process::exit(2);
        }
    }
}
