//! Separable Gaussian filtering (thesis §3.3.2, the scale space `L = g(σ) * I`), with exact
//! sampled kernels and mirrored borders, plus the resampling steps of an image pyramid.
//!
//! Both passes are written as "row += weight × shifted row" loops so that the compiler
//! vectorises them; the kernel's symmetry halves the multiplications.

use super::raster::GrayF32;

/// How far (in σ) the sampled kernel reaches: beyond 4σ the weights are below 3.4e-4 of the peak.
const KERNEL_REACH: f32 = 4.0;

/// The right half (centre first) of a normalised sampled Gaussian of standard deviation `sigma`.
pub fn gaussian_half_kernel(sigma: f32) -> Vec<f32> {
    let radius = ((KERNEL_REACH * sigma).round() as usize).max(1);
    let denominator = 2.0 * f64::from(sigma) * f64::from(sigma);
    let raw: Vec<f64> = (0..=radius)
        .map(|i| (-((i * i) as f64) / denominator).exp())
        .collect();
    let total = raw[0] + 2.0 * raw[1..].iter().sum::<f64>();
    raw.iter().map(|w| (w / total) as f32).collect()
}

/// Index `i` (possibly outside `0..n`) mirrored into `0..n` without repeating the edge pixel
/// (`…c b | a b c … | … b a`, OpenCV's `BORDER_REFLECT_101`); `n == 1` maps everything to 0.
#[inline]
pub fn reflect(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    (if m < n as isize { m } else { period - m }) as usize
}

/// `image` blurred by a Gaussian of standard deviation `sigma` (in pixels). `sigma <= 0` copies.
pub fn gaussian_blur(image: &GrayF32, sigma: f32) -> GrayF32 {
    let mut out = GrayF32::default();
    gaussian_blur_into(image, sigma, &mut out);
    out
}

/// [`gaussian_blur`] into `out`, reusing its allocation (fresh pages cost more than the blur's
/// arithmetic on large images).
pub fn gaussian_blur_into(image: &GrayF32, sigma: f32, out: &mut GrayF32) {
    out.width = image.width;
    out.height = image.height;
    if sigma <= 0.0 {
        out.pixels.clear();
        out.pixels.extend_from_slice(&image.pixels);
        return;
    }
    out.pixels.resize(image.pixels.len(), 0.0);
    if image.pixels.is_empty() {
        return;
    }
    let kernel = gaussian_half_kernel(sigma);
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            unsafe { blur_avx512(image, &kernel, &mut out.pixels) };
            return;
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            unsafe { blur_avx2(image, &kernel, &mut out.pixels) };
            return;
        }
    }
    blur_body(image, &kernel, &mut out.pixels);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn blur_avx512(image: &GrayF32, kernel: &[f32], out: &mut [f32]) {
    blur_body(image, kernel, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn blur_avx2(image: &GrayF32, kernel: &[f32], out: &mut [f32]) {
    blur_body(image, kernel, out)
}

/// The body is inlined into a plain, an AVX2 and an AVX-512 copy. Each output pixel is computed
/// by the same sequence of multiplications and additions in all of them (vectorisation runs
/// across pixels, and no fused multiply-add is allowed), so results are bit-identical on every
/// x86-64 machine.
#[inline(always)]
fn blur_body(image: &GrayF32, kernel: &[f32], out: &mut [f32]) {
    let w = image.width;
    let mut padded = vec![0.0f32; w + 2 * (kernel.len() - 1)];
    for (y, dst) in out.chunks_exact_mut(w).enumerate() {
        blur_row(image, kernel, y, &mut padded, dst);
    }
}

/// Row `y` of `image` blurred by the half kernel `kernel`, into `dst` (`width` floats), both
/// passes at once: the vertical pass writes the row into the middle of `padded`
/// (`width + 2·radius` floats), mirrors its ends, and the horizontal pass reads it from there,
/// so no intermediate image exists.
#[inline(always)]
pub(super) fn blur_row(
    image: &GrayF32,
    kernel: &[f32],
    y: usize,
    padded: &mut [f32],
    dst: &mut [f32],
) {
    blur_row_of(|i| image.row(i), image.height, kernel, y, padded, dst)
}

/// [`blur_row`] of an image of height `h` whose row `i` is `row(i)` (all `dst.len()` wide): the
/// rows may live in a ring buffer rather than in one image.
#[inline(always)]
pub(super) fn blur_row_of<'a>(
    row: impl Fn(usize) -> &'a [f32],
    h: usize,
    kernel: &[f32],
    y: usize,
    padded: &mut [f32],
    dst: &mut [f32],
) {
    let w = dst.len();
    let r = kernel.len() - 1;
    if r > MAX_RADIUS {
        vertical_sum_tap_by_tap(row, h, kernel, y, &mut padded[r..r + w]);
    } else {
        let mut pairs: [(&[f32], &[f32]); MAX_RADIUS] = [(&[], &[]); MAX_RADIUS];
        for (i, pair) in pairs.iter_mut().enumerate().take(r) {
            let offset = i as isize + 1;
            *pair = (
                &row(reflect(y as isize - offset, h))[..w],
                &row(reflect(y as isize + offset, h))[..w],
            );
        }
        let centre = &row(y)[..w];
        vertical_sum(kernel, centre, &pairs[..r], &mut padded[r..r + w]);
    }
    reflect_margins(padded, r, w);
    horizontal_sum(kernel, padded, dst);
}

/// Fills the `r` cells on each side of `padded[r..r + w]` with its mirror images, so the
/// horizontal pass reads past the row's ends as the vertical pass does past the image's.
#[inline(always)]
fn reflect_margins(padded: &mut [f32], r: usize, w: usize) {
    for j in 0..r {
        padded[j] = padded[r + reflect(j as isize - r as isize, w)];
        padded[r + w + j] = padded[r + reflect((w + j) as isize, w)];
    }
}

/// The largest kernel radius [`blur_row_of`] keeps its row slices on the stack for (σ ≤ 8).
const MAX_RADIUS: usize = 32;

// A block of pixels accumulates every tap in registers before it is stored: one load per input
// pixel and tap, instead of also loading and storing the running sum once per tap. Blocks of
// 64 pixels give four independent AVX-512 sums (eight AVX2 ones), so the additions do not wait on
// each other; the rest goes by 16, then one by one. Every pixel's sum keeps the order
// `k₀·c + k₁·(a₁ + b₁) + k₂·(a₂ + b₂) + …` of a tap-at-a-time loop.

/// `out[x] = k₀·centre[x] + Σᵢ kᵢ·(pairs[i−1].0[x] + pairs[i−1].1[x])`.
#[inline(always)]
fn vertical_sum(kernel: &[f32], centre: &[f32], pairs: &[(&[f32], &[f32])], out: &mut [f32]) {
    let w = out.len();
    let mut x = 0;
    while x + 64 <= w {
        vertical_block::<64>(kernel, centre, pairs, out, x);
        x += 64;
    }
    while x + 16 <= w {
        vertical_block::<16>(kernel, centre, pairs, out, x);
        x += 16;
    }
    while x < w {
        vertical_block::<1>(kernel, centre, pairs, out, x);
        x += 1;
    }
}

#[inline(always)]
fn vertical_block<const N: usize>(
    kernel: &[f32],
    centre: &[f32],
    pairs: &[(&[f32], &[f32])],
    out: &mut [f32],
    x: usize,
) {
    let c: &[f32; N] = centre[x..x + N].try_into().expect("a block");
    let mut acc = [0.0f32; N];
    for lane in 0..N {
        acc[lane] = kernel[0] * c[lane];
    }
    for (&k, &(a, b)) in kernel[1..].iter().zip(pairs) {
        let a: &[f32; N] = a[x..x + N].try_into().expect("a block");
        let b: &[f32; N] = b[x..x + N].try_into().expect("a block");
        for lane in 0..N {
            acc[lane] += k * (a[lane] + b[lane]);
        }
    }
    out[x..x + N].copy_from_slice(&acc);
}

/// `out[x] = k₀·p[r + x] + Σᵢ kᵢ·(p[r + x − i] + p[r + x + i])` over the padded row `p`.
#[inline(always)]
fn horizontal_sum(kernel: &[f32], padded: &[f32], out: &mut [f32]) {
    let w = out.len();
    let mut x = 0;
    while x + 64 <= w {
        horizontal_block::<64>(kernel, padded, out, x);
        x += 64;
    }
    while x + 16 <= w {
        horizontal_block::<16>(kernel, padded, out, x);
        x += 16;
    }
    while x < w {
        horizontal_block::<1>(kernel, padded, out, x);
        x += 1;
    }
}

#[inline(always)]
fn horizontal_block<const N: usize>(kernel: &[f32], padded: &[f32], out: &mut [f32], x: usize) {
    let r = kernel.len() - 1;
    let c: &[f32; N] = padded[r + x..r + x + N].try_into().expect("a block");
    let mut acc = [0.0f32; N];
    for lane in 0..N {
        acc[lane] = kernel[0] * c[lane];
    }
    for (i, &k) in kernel.iter().enumerate().skip(1) {
        let a: &[f32; N] = padded[r + x - i..r + x - i + N]
            .try_into()
            .expect("a block");
        let b: &[f32; N] = padded[r + x + i..r + x + i + N]
            .try_into()
            .expect("a block");
        for lane in 0..N {
            acc[lane] += k * (a[lane] + b[lane]);
        }
    }
    out[x..x + N].copy_from_slice(&acc);
}

/// [`vertical_sum`] for kernels wider than [`MAX_RADIUS`], into `column`: the same sums, a tap
/// at a time, reading the rows as it goes.
#[inline(never)]
fn vertical_sum_tap_by_tap<'a>(
    row: impl Fn(usize) -> &'a [f32],
    h: usize,
    kernel: &[f32],
    y: usize,
    column: &mut [f32],
) {
    for (d, &c) in column.iter_mut().zip(row(y)) {
        *d = kernel[0] * c;
    }
    for (i, &k) in kernel.iter().enumerate().skip(1) {
        let above = row(reflect(y as isize - i as isize, h));
        let below = row(reflect((y + i) as isize, h));
        for ((d, &a), &b) in column.iter_mut().zip(above).zip(below) {
            *d += k * (a + b);
        }
    }
}

/// Every second pixel in each direction, starting at (0, 0), into `out`: pixel `(i, j)` of the
/// result is pixel `(2i, 2j)` of the input, so coordinates scale by exactly 2.
pub fn downsample_half_into(image: &GrayF32, out: &mut GrayF32) {
    let (w, h) = (image.width.div_ceil(2), image.height.div_ceil(2));
    out.width = w;
    out.height = h;
    out.pixels.clear();
    for y in 0..h {
        out.pixels.extend(image.row(2 * y).iter().step_by(2));
    }
}

/// Bilinear doubling on the same grid, into `out`: pixel `(2i, 2j)` of the result is pixel
/// `(i, j)` of the input and odd pixels are averages, so coordinates scale by exactly ½.
pub fn upsample_double_into(image: &GrayF32, out: &mut GrayF32) {
    let (w, h) = (image.width, image.height);
    out.width = 2 * w;
    out.height = 2 * h;
    out.pixels.resize(4 * w * h, 0.0);
    let mut even = vec![0.0f32; 2 * w];
    let mut odd = vec![0.0f32; 2 * w];
    let widen = |src: &[f32], dst: &mut [f32]| {
        for x in 0..w {
            let next = src[(x + 1).min(w - 1)];
            dst[2 * x] = src[x];
            dst[2 * x + 1] = 0.5 * (src[x] + next);
        }
    };
    for y in 0..h {
        widen(image.row(y), &mut even);
        widen(image.row((y + 1).min(h - 1)), &mut odd);
        out.pixels[2 * y * 2 * w..(2 * y + 1) * 2 * w].copy_from_slice(&even);
        let odd_row = &mut out.pixels[(2 * y + 1) * 2 * w..(2 * y + 2) * 2 * w];
        for ((d, &a), &b) in odd_row.iter_mut().zip(&even).zip(&odd) {
            *d = 0.5 * (a + b);
        }
    }
}

/// Central-difference derivatives `(∂I/∂x, ∂I/∂y)` with mirrored borders. On a level of the scale
/// space these are the Gaussian derivatives `Lx, Ly` at that level's σ.
pub fn gradients(image: &GrayF32) -> (GrayF32, GrayF32) {
    let (w, h) = (image.width, image.height);
    let mut gx = GrayF32::filled(w, h, 0.0);
    let mut gy = GrayF32::filled(w, h, 0.0);
    for y in 0..h {
        let (row, up, down) = neighbour_rows(image, y);
        for x in 1..w.saturating_sub(1) {
            gx.pixels[y * w + x] = 0.5 * (row[x + 1] - row[x - 1]);
        }
        for x in 0..w {
            gy.pixels[y * w + x] = 0.5 * (down[x] - up[x]);
        }
    }
    (gx, gy)
}

/// Second derivatives `(Lxx, Lxy, Lyy)` by central differences with mirrored borders.
pub fn hessian(image: &GrayF32) -> (GrayF32, GrayF32, GrayF32) {
    let (w, h) = (image.width, image.height);
    let (mut xx, mut xy, mut yy) = (
        GrayF32::filled(w, h, 0.0),
        GrayF32::filled(w, h, 0.0),
        GrayF32::filled(w, h, 0.0),
    );
    for y in 0..h {
        let (row, up, down) = neighbour_rows(image, y);
        for x in 0..w {
            let (left, right) = (reflect(x as isize - 1, w), reflect(x as isize + 1, w));
            let i = y * w + x;
            xx.pixels[i] = row[left] + row[right] - 2.0 * row[x];
            yy.pixels[i] = up[x] + down[x] - 2.0 * row[x];
            xy.pixels[i] = 0.25 * (down[right] - down[left] - up[right] + up[left]);
        }
    }
    (xx, xy, yy)
}

fn neighbour_rows(image: &GrayF32, y: usize) -> (&[f32], &[f32], &[f32]) {
    let h = image.height;
    (
        image.row(y),
        image.row(reflect(y as isize - 1, h)),
        image.row(reflect(y as isize + 1, h)),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kernel_sums_to_one_and_reflect_mirrors() {
        let k = gaussian_half_kernel(1.6);
        let sum: f32 = k[0] + 2.0 * k[1..].iter().sum::<f32>();
        assert!((sum - 1.0).abs() < 1e-6);
        assert_eq!(
            [reflect(-1, 5), reflect(-2, 5), reflect(5, 5), reflect(6, 5)],
            [1, 2, 3, 2]
        );
        assert_eq!(reflect(-7, 3), 1);
    }

    #[test]
    fn blur_preserves_mean_and_variance_adds() {
        // A single bright pixel spreads into a Gaussian of the requested σ.
        let mut img = GrayF32::filled(41, 41, 0.0);
        img.pixels[20 * 41 + 20] = 1.0;
        let b = gaussian_blur(&img, 2.0);
        let total: f32 = b.pixels.iter().sum();
        assert!((total - 1.0).abs() < 1e-4);
        let var: f32 = (0..41)
            .map(|x| b.at(x, 20) * ((x as f32 - 20.0).powi(2)))
            .sum::<f32>()
            / (0..41).map(|x| b.at(x, 20)).sum::<f32>();
        assert!((var - 4.0).abs() < 0.05, "variance {var}");
    }

    #[test]
    fn derivatives_of_a_quadratic_are_exact() {
        // I = x² + 3xy − y² has Lx = 2x + 3y, Ly = 3x − 2y, Lxx = 2, Lxy = 3, Lyy = −2.
        let img = GrayF32::from_fn(9, 9, |x, y| {
            let (x, y) = (x as f32, y as f32);
            x * x + 3.0 * x * y - y * y
        });
        let (gx, gy) = gradients(&img);
        let (xx, xy, yy) = hessian(&img);
        assert_eq!((gx.at(4, 5), gy.at(4, 5)), (23.0, 2.0));
        assert_eq!((xx.at(4, 5), xy.at(4, 5), yy.at(4, 5)), (2.0, 3.0, -2.0));
    }

    #[test]
    fn blocked_sums_give_the_bits_of_a_tap_at_a_time() {
        // Widths with and without 64- and 16-pixel blocks and tails; kernels of several radii,
        // one beyond `MAX_RADIUS`.
        for (w, h) in [(1, 4), (15, 9), (16, 5), (83, 12), (150, 7)] {
            let img = GrayF32::from_fn(w, h, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0 + 0.1);
            for sigma in [0.7, 1.0, 1.6, 3.2, 10.0] {
                let kernel = gaussian_half_kernel(sigma);
                let r = kernel.len() - 1;
                let mut padded = vec![0.0; w + 2 * r];
                let (mut blocked, mut column) = (vec![0.0; w], vec![0.0; w]);
                for y in 0..h {
                    blur_row(&img, &kernel, y, &mut padded, &mut blocked);
                    // The vertical pass, a tap at a time, then the horizontal one.
                    vertical_sum_tap_by_tap(|i| img.row(i), h, &kernel, y, &mut column);
                    assert_eq!(&padded[r..r + w], column, "{w}×{h}, σ {sigma}, row {y}");
                    let mut reference: Vec<f32> =
                        padded[r..r + w].iter().map(|&c| kernel[0] * c).collect();
                    for (i, &k) in kernel.iter().enumerate().skip(1) {
                        for (x, d) in reference.iter_mut().enumerate() {
                            *d += k * (padded[r + x - i] + padded[r + x + i]);
                        }
                    }
                    assert_eq!(blocked, reference, "{w}×{h}, σ {sigma}, row {y}");
                }
            }
        }
    }

    #[test]
    fn every_simd_copy_of_the_blur_gives_the_same_bits() {
        let img = GrayF32::from_fn(37, 23, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0);
        let kernel = gaussian_half_kernel(1.7);
        let mut plain = vec![0.0; img.pixels.len()];
        blur_body(&img, &kernel, &mut plain);
        assert_eq!(gaussian_blur(&img, 1.7).pixels, plain, "dispatched copy");
        #[cfg(target_arch = "x86_64")]
        for (name, available) in [
            ("avx2", std::is_x86_feature_detected!("avx2")),
            ("avx512f", std::is_x86_feature_detected!("avx512f")),
        ] {
            if !available {
                continue;
            }
            let mut simd = vec![0.0; img.pixels.len()];
            // SAFETY: the feature was detected just above.
            unsafe {
                if name == "avx2" {
                    blur_avx2(&img, &kernel, &mut simd)
                } else {
                    blur_avx512(&img, &kernel, &mut simd)
                }
            };
            assert_eq!(simd, plain, "{name}");
        }
    }
}
