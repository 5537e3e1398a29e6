//! vcp's separable Gaussian blur and central-difference gradients against imageproc 0.27's on
//! the same `f32` images, one thread, best of N runs (`bench/features/run.sh` runs it).
//!
//! imageproc's `gaussian_blur_f32` truncates its kernel at 2σ where vcp's reaches 4σ, so it is
//! also timed with vcp's own kernel (`separable_filter_equal`): the same taps, so the ratio is
//! about the implementation. Border handling differs (imageproc clamps, vcp mirrors), so the
//! differences are reported over pixels at least a kernel radius from the border.

use std::path::Path;
use std::time::Instant;

use image::{ImageBuffer, Luma};
use imageproc::filter::{filter_clamped, gaussian_blur_f32, separable_filter_equal};
use imageproc::kernel::Kernel;
use vcp_core::vision::GrayF32;
use vcp_core::vision::blur::{gaussian_blur, gaussian_half_kernel, gradients};

type Image = ImageBuffer<Luma<f32>, Vec<f32>>;

fn best_ms<T>(runs: usize, mut f: impl FnMut() -> T) -> f64 {
    std::hint::black_box(f());
    (0..runs)
        .map(|_| {
            let started = Instant::now();
            std::hint::black_box(f());
            started.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

/// Largest |a − b| over pixels at least `margin` from every border.
fn interior_diff(a: &[f32], b: &[f32], w: usize, h: usize, margin: usize) -> f32 {
    let mut worst = 0.0f32;
    for y in margin..h.saturating_sub(margin) {
        for x in margin..w.saturating_sub(margin) {
            worst = worst.max((a[y * w + x] - b[y * w + x]).abs());
        }
    }
    worst
}

fn main() {
    let assets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../assets");
    let runs = 15;
    println!(
        "vcp vs imageproc 0.27 (default features off), 1 thread, best of {runs}; ratio = vcp / imageproc"
    );
    println!(
        "{:<12} {:<22} {:>9} {:>13} {:>6} {:>16} {:>6} {:>9}",
        "image", "operation", "vcp", "imageproc", "ratio", "imageproc (same", "ratio", "max diff"
    );
    println!(
        "{:<12} {:<22} {:>9} {:>13} {:>6} {:>16} {:>6}",
        "", "", "", "(own kernel)", "", "kernel as vcp)", ""
    );
    for name in ["camera.png", "coffee.png"] {
        let picture = vcp_core::vision::load(&assets.join(name)).expect("cannot read the image");
        let gray: GrayF32 = picture.gray;
        let (w, h) = (gray.width, gray.height);
        let image: Image =
            ImageBuffer::from_raw(w as u32, h as u32, gray.pixels.clone()).expect("a w × h buffer");
        let label = format!("{}×{}", w, h);
        for sigma in [0.7f32, 1.0, 1.6, 3.2] {
            let half = gaussian_half_kernel(sigma);
            let full: Vec<f32> = half.iter().rev().chain(&half[1..]).copied().collect();
            let ours = best_ms(runs, || gaussian_blur(&gray, sigma));
            let theirs = best_ms(runs, || gaussian_blur_f32(&image, sigma));
            let same = best_ms(runs, || separable_filter_equal(&image, &full));
            let diff = interior_diff(
                &gaussian_blur(&gray, sigma).pixels,
                separable_filter_equal(&image, &full).as_raw(),
                w,
                h,
                half.len(),
            );
            println!(
                "{:<12} {:<22} {:>6.3} ms {:>10.3} ms {:>5.2}× {:>13.3} ms {:>5.2}× {:>9.1e}",
                label,
                format!("blur σ {sigma} ({} taps)", full.len()),
                ours,
                theirs,
                ours / theirs,
                same,
                ours / same,
                diff
            );
        }
        // Central differences (½·[−1 0 1]) in x and y, as vcp's `gradients`.
        let dx = [-0.5f32, 0.0, 0.5];
        let ours = best_ms(runs, || gradients(&gray));
        let theirs = best_ms(runs, || {
            let gx: Image = filter_clamped(&image, Kernel::new(&dx, 3, 1));
            let gy: Image = filter_clamped(&image, Kernel::new(&dx, 1, 3));
            (gx, gy)
        });
        let (gx, gy) = gradients(&gray);
        let their_gx: Image = filter_clamped(&image, Kernel::new(&dx, 3, 1));
        let their_gy: Image = filter_clamped(&image, Kernel::new(&dx, 1, 3));
        let diff = interior_diff(&gx.pixels, their_gx.as_raw(), w, h, 1).max(interior_diff(
            &gy.pixels,
            their_gy.as_raw(),
            w,
            h,
            1,
        ));
        println!(
            "{:<12} {:<22} {:>6.3} ms {:>10.3} ms {:>5.2}× {:>16} {:>6} {:>9.1e}",
            label,
            "gradients x, y",
            ours,
            theirs,
            ours / theirs,
            "",
            "",
            diff
        );
    }
}
