//! The Harris corner detector (thesis §3.3.1, Figs 3.1–3.2): the second-moment matrix
//! `M = σ_D² · g(σ_I) * [[Lx², LxLy], [LxLy, Ly²]]` of the image smoothed at σ_D, its cornerness
//! `det M − κ (trace M)²`, 3×3 non-maximum suppression and a threshold relative to the strongest
//! corner; peaks are refined to sub-pixel accuracy by a parabola through their neighbours.

use serde::{Deserialize, Serialize};

use super::blur::{blur_row, gaussian_blur_into, gaussian_half_kernel, reflect};
use super::keypoint::Keypoint;
use super::raster::GrayF32;

/// Below this cornerness nothing is a corner, whatever the relative threshold: a flat image has
/// none.
const ABSOLUTE_FLOOR: f32 = 1e-10;

/// Parameters of the Harris detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HarrisParams {
    /// Differentiation scale σ_D, in pixels.
    pub sigma_d: f32,
    /// Integration scale σ_I, in pixels: also the scale given to the keypoints.
    pub sigma_i: f32,
    /// κ in `det − κ·trace²` (0.04–0.06).
    pub kappa: f32,
    /// Keep maxima above this fraction of the strongest cornerness of the image.
    pub relative_threshold: f32,
}

impl Default for HarrisParams {
    fn default() -> Self {
        // σ_D ≈ 0.7 σ_I as in scale-adapted Harris (Mikolajczyk & Schmid).
        HarrisParams {
            sigma_d: 1.0,
            sigma_i: 1.5,
            kappa: 0.05,
            relative_threshold: 0.01,
        }
    }
}

impl HarrisParams {
    /// Sets [`HarrisParams::sigma_d`].
    pub fn sigma_d(mut self, value: f32) -> Self {
        self.sigma_d = value;
        self
    }

    /// Sets [`HarrisParams::sigma_i`].
    pub fn sigma_i(mut self, value: f32) -> Self {
        self.sigma_i = value;
        self
    }

    /// Sets [`HarrisParams::kappa`].
    pub fn kappa(mut self, value: f32) -> Self {
        self.kappa = value;
        self
    }

    /// Sets [`HarrisParams::relative_threshold`].
    pub fn relative_threshold(mut self, value: f32) -> Self {
        self.relative_threshold = value;
        self
    }
}

/// The intermediate images of the detector, kept between calls so that their memory is reused.
#[derive(Debug, Default)]
pub struct HarrisWorkspace {
    smoothed: GrayF32,
    products: [GrayF32; 3],
    response: GrayF32,
}

/// The cornerness map of `image`.
pub fn cornerness(image: &GrayF32, params: &HarrisParams) -> GrayF32 {
    let mut workspace = HarrisWorkspace::default();
    cornerness_with(image, params, &mut workspace);
    workspace.response
}

/// [`cornerness`], reusing `workspace`'s memory; the map it returns lives in the workspace.
pub fn cornerness_with<'w>(
    image: &GrayF32,
    params: &HarrisParams,
    workspace: &'w mut HarrisWorkspace,
) -> &'w GrayF32 {
    let (w, h) = (image.width, image.height);
    if w < 3 || h < 3 {
        workspace.response = GrayF32::filled(w, h, 0.0);
        return &workspace.response;
    }
    gaussian_blur_into(image, params.sigma_d, &mut workspace.smoothed);
    let smoothed = &workspace.smoothed;
    let [xx, yy, xy] = &mut workspace.products;
    for plane in [&mut *xx, &mut *yy, &mut *xy] {
        plane.width = w;
        plane.height = h;
        plane.pixels.resize(w * h, 0.0);
    }
    // Central differences with mirrored borders (zero on the first and last row and column).
    for y in 0..h {
        let row = smoothed.row(y);
        let up = smoothed.row(reflect(y as isize - 1, h));
        let down = smoothed.row(reflect(y as isize + 1, h));
        let range = y * w..(y + 1) * w;
        let (pxx, pyy, pxy) = (
            &mut xx.pixels[range.clone()],
            &mut yy.pixels[range.clone()],
            &mut xy.pixels[range],
        );
        // Interior columns first, in one loop the compiler vectorises; the two border columns
        // have gx = 0.
        let interior = 1..w - 1;
        let (left, right) = (&row[..w - 2], &row[2..]);
        let (d, u) = (&down[interior.clone()], &up[interior.clone()]);
        let (ixx, iyy, ixy) = (
            &mut pxx[interior.clone()],
            &mut pyy[interior.clone()],
            &mut pxy[interior],
        );
        for k in 0..w - 2 {
            let gx = 0.5 * (right[k] - left[k]);
            let gy = 0.5 * (d[k] - u[k]);
            ixx[k] = gx * gx;
            iyy[k] = gy * gy;
            ixy[k] = gx * gy;
        }
        for x in [0, w - 1] {
            let gy = 0.5 * (down[x] - up[x]);
            (pxx[x], pyy[x], pxy[x]) = (0.0, gy * gy, 0.0);
        }
    }
    let kernel = gaussian_half_kernel(params.sigma_i);
    let norm = params.sigma_d.powi(4).max(f32::MIN_POSITIVE);
    let response = &mut workspace.response;
    response.width = w;
    response.height = h;
    response.pixels.resize(w * h, 0.0);
    integrate(
        &workspace.products,
        &kernel,
        params.kappa,
        norm,
        &mut response.pixels,
    );
    &workspace.response
}

/// Integrates the three products with the σ_I kernel and writes `det − κ·trace²`, one row at a
/// time, so the integrated planes never exist as images (SIMD copies as in [`super::blur`]).
fn integrate(products: &[GrayF32; 3], kernel: &[f32], kappa: f32, norm: f32, out: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            return unsafe { integrate_avx512(products, kernel, kappa, norm, out) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { integrate_avx2(products, kernel, kappa, norm, out) };
        }
    }
    integrate_body(products, kernel, kappa, norm, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn integrate_avx512(
    products: &[GrayF32; 3],
    kernel: &[f32],
    kappa: f32,
    norm: f32,
    out: &mut [f32],
) {
    integrate_body(products, kernel, kappa, norm, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn integrate_avx2(products: &[GrayF32; 3], kernel: &[f32], kappa: f32, norm: f32, out: &mut [f32]) {
    integrate_body(products, kernel, kappa, norm, out)
}

#[inline(always)]
fn integrate_body(products: &[GrayF32; 3], kernel: &[f32], kappa: f32, norm: f32, out: &mut [f32]) {
    let w = products[0].width;
    let mut padded = vec![0.0f32; w + 2 * (kernel.len() - 1)];
    let mut rows = [vec![0.0f32; w], vec![0.0f32; w], vec![0.0f32; w]];
    for (y, dst) in out.chunks_exact_mut(w).enumerate() {
        for (product, row) in products.iter().zip(&mut rows) {
            blur_row(product, kernel, y, &mut padded, row);
        }
        let [a, b, c] = &rows;
        for (((d, &a), &b), &c) in dst.iter_mut().zip(a).zip(b).zip(c) {
            let trace = a + b;
            *d = norm * (a * b - c * c - kappa * trace * trace);
        }
    }
}

/// Harris corners of `image` with `scale = σ_I` and `angle == 0` (orientations are assigned
/// afterwards by [`super::orientation::assign_orientations`]).
pub fn detect(image: &GrayF32, params: &HarrisParams) -> Vec<Keypoint> {
    detect_with(image, params, &mut HarrisWorkspace::default())
}

/// [`detect`], reusing `workspace`'s memory.
pub fn detect_with(
    image: &GrayF32,
    params: &HarrisParams,
    workspace: &mut HarrisWorkspace,
) -> Vec<Keypoint> {
    let (w, h) = (image.width, image.height);
    if w < 3 || h < 3 {
        return Vec::new();
    }
    let r = cornerness_with(image, params, workspace);
    let strongest = r.pixels.iter().copied().fold(0.0f32, f32::max);
    let threshold = (params.relative_threshold * strongest).max(ABSOLUTE_FLOOR);
    let mut keypoints = Vec::new();
    for y in 1..h - 1 {
        let (up, row, down) = (r.row(y - 1), r.row(y), r.row(y + 1));
        for x in 1..w - 1 {
            let v = row[x];
            if v <= threshold {
                continue;
            }
            // Strict against earlier neighbours, non-strict against later ones: a plateau
            // yields exactly one point.
            let earlier = [up[x - 1], up[x], up[x + 1], row[x - 1]];
            let later = [row[x + 1], down[x - 1], down[x], down[x + 1]];
            if earlier.iter().any(|&n| n >= v) || later.iter().any(|&n| n > v) {
                continue;
            }
            let dx = parabola_peak(row[x - 1], v, row[x + 1]);
            let dy = parabola_peak(up[x], v, down[x]);
            keypoints.push(Keypoint {
                x: x as f32 + dx,
                y: y as f32 + dy,
                scale: params.sigma_i,
                angle: 0.0,
                response: v,
            });
        }
    }
    keypoints
}

/// Offset in (−½, ½) of the vertex of the parabola through `(−1, a)`, `(0, b)`, `(1, c)`.
fn parabola_peak(a: f32, b: f32, c: f32) -> f32 {
    let curvature = a - 2.0 * b + c;
    if curvature >= 0.0 {
        return 0.0;
    }
    (0.5 * (a - c) / curvature).clamp(-0.5, 0.5)
}
