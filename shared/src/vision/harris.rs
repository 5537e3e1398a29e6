//! The Harris corner detector (thesis §3.3.1, Figs 3.1–3.2): the second-moment matrix
//! `M = σ_D² · g(σ_I) * [[Lx², LxLy], [LxLy, Ly²]]` of the image smoothed at σ_D, its cornerness
//! `det M − κ (trace M)²`, 3×3 non-maximum suppression and a threshold relative to the strongest
//! corner; peaks are refined to sub-pixel accuracy by a parabola through their neighbours.

use serde::{Deserialize, Serialize};

use super::blur::{blur_row, blur_row_of, gaussian_half_kernel, reflect};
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

/// The detector's buffers, kept between calls so that their memory is reused.
///
/// The image is processed as a stream of rows: smoothed rows, then rows of the three
/// gradient products, live in small ring buffers only as long as the σ_I window needs them, so
/// only the input and the cornerness map are whole images. (With whole intermediate images,
/// writing and re-reading them cost about as much as the arithmetic.)
#[derive(Debug, Default)]
pub struct HarrisWorkspace {
    /// The last three rows smoothed at σ_D.
    smoothed: Vec<f32>,
    /// The last `2·radius(σ_I) + 1` rows of `Lx², Ly², LxLy`, plane after plane in each slot.
    products: Vec<f32>,
    /// One integrated row of each product.
    integrated: Vec<f32>,
    /// The padded rows of the two blurs.
    padded_d: Vec<f32>,
    padded_i: Vec<f32>,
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
    let response = &mut workspace.response;
    response.width = w;
    response.height = h;
    if w < 3 || h < 3 {
        response.pixels.clear();
        response.pixels.resize(w * h, 0.0);
        return &workspace.response;
    }
    response.pixels.resize(w * h, 0.0);
    let kernel_d = gaussian_half_kernel(params.sigma_d);
    let kernel_i = gaussian_half_kernel(params.sigma_i);
    let slots = 2 * kernel_i.len() - 1;
    workspace.smoothed.resize(3 * w, 0.0);
    workspace.products.resize(slots * 3 * w, 0.0);
    workspace.integrated.resize(3 * w, 0.0);
    workspace.padded_d.resize(w + 2 * (kernel_d.len() - 1), 0.0);
    workspace.padded_i.resize(w + 2 * (kernel_i.len() - 1), 0.0);
    let stream = Stream {
        image,
        kernel_d: &kernel_d,
        kernel_i: &kernel_i,
        kappa: params.kappa,
        norm: params.sigma_d.powi(4).max(f32::MIN_POSITIVE),
    };
    stream.run(workspace);
    &workspace.response
}

/// One cornerness computation: the input and the constants of [`Stream::body`].
struct Stream<'a> {
    image: &'a GrayF32,
    kernel_d: &'a [f32],
    kernel_i: &'a [f32],
    kappa: f32,
    norm: f32,
}

impl Stream<'_> {
    /// Runs the SIMD copy of [`Stream::body`] the CPU supports (as in [`super::blur`]).
    fn run(&self, ws: &mut HarrisWorkspace) {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { self.body_avx512(ws) };
            }
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { self.body_avx2(ws) };
            }
        }
        self.body(ws)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn body_avx512(&self, ws: &mut HarrisWorkspace) {
        self.body(ws)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn body_avx2(&self, ws: &mut HarrisWorkspace) {
        self.body(ws)
    }

    /// Blur at σ_D, central differences and products, integration at σ_I and `det − κ·trace²`,
    /// row by row. Every pixel gets the same operations, in the same order, as blurring whole
    /// images would give it (a test checks the bits), and no fused multiply-add is used, so the
    /// plain and SIMD copies agree.
    #[inline(always)]
    fn body(&self, ws: &mut HarrisWorkspace) {
        let (w, h) = (self.image.width, self.image.height);
        let slots = 2 * self.kernel_i.len() - 1;
        let HarrisWorkspace {
            smoothed,
            products,
            integrated,
            padded_d,
            padded_i,
            response,
        } = ws;
        // Rows are made in increasing order, each once; row `j` of a ring lives in slot
        // `j % slots` until `slots` later rows have been made, which the windows never outlast.
        let (mut next_smoothed, mut next_product) = (0, 0);
        for (y, out) in response.pixels.chunks_exact_mut(w).enumerate() {
            let last_product = (y + self.kernel_i.len() - 1).min(h - 1);
            while next_product <= last_product {
                let j = next_product;
                while next_smoothed <= (j + 1).min(h - 1) {
                    let slot = &mut smoothed[(next_smoothed % 3) * w..][..w];
                    blur_row(self.image, self.kernel_d, next_smoothed, padded_d, slot);
                    next_smoothed += 1;
                }
                let smoothed_row = |i: usize| &smoothed[(i % 3) * w..][..w];
                let row = smoothed_row(j);
                let up = smoothed_row(reflect(j as isize - 1, h));
                let down = smoothed_row(reflect(j as isize + 1, h));
                let slot = &mut products[(j % slots) * 3 * w..][..3 * w];
                let (pxx, rest) = slot.split_at_mut(w);
                let (pyy, pxy) = rest.split_at_mut(w);
                gradient_products(row, up, down, pxx, pyy, pxy);
                next_product += 1;
            }
            for (plane, dst) in integrated.chunks_exact_mut(w).enumerate() {
                let product_row = |i: usize| &products[((i % slots) * 3 + plane) * w..][..w];
                blur_row_of(product_row, h, self.kernel_i, y, padded_i, dst);
            }
            let (a, rest) = integrated.split_at(w);
            let (b, c) = rest.split_at(w);
            for (((d, &a), &b), &c) in out.iter_mut().zip(a).zip(b).zip(c) {
                let trace = a + b;
                *d = self.norm * (a * b - c * c - self.kappa * trace * trace);
            }
        }
    }
}

/// `Lx², Ly², LxLy` of one row by central differences, given the smoothed row and its mirrored
/// neighbours (`Lx = 0` on the first and last column).
#[inline(always)]
fn gradient_products(
    row: &[f32],
    up: &[f32],
    down: &[f32],
    pxx: &mut [f32],
    pyy: &mut [f32],
    pxy: &mut [f32],
) {
    let w = row.len();
    // Interior columns first, in one loop the compiler vectorises.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::vision::blur::gaussian_blur;

    /// The detector as whole images: blur, products, then each product blurred at σ_I.
    fn whole_image_cornerness(image: &GrayF32, params: &HarrisParams) -> Vec<f32> {
        let (w, h) = (image.width, image.height);
        let smoothed = gaussian_blur(image, params.sigma_d);
        let mut planes = [0, 1, 2].map(|_| GrayF32::filled(w, h, 0.0));
        for y in 0..h {
            let up = smoothed.row(reflect(y as isize - 1, h));
            let down = smoothed.row(reflect(y as isize + 1, h));
            let [xx, yy, xy] = &mut planes;
            let range = y * w..(y + 1) * w;
            gradient_products(
                smoothed.row(y),
                up,
                down,
                &mut xx.pixels[range.clone()],
                &mut yy.pixels[range.clone()],
                &mut xy.pixels[range],
            );
        }
        let [a, b, c] = planes.map(|p| gaussian_blur(&p, params.sigma_i).pixels);
        let norm = params.sigma_d.powi(4);
        (0..w * h)
            .map(|i| {
                let trace = a[i] + b[i];
                norm * (a[i] * b[i] - c[i] * c[i] - params.kappa * trace * trace)
            })
            .collect()
    }

    #[test]
    fn streamed_rows_give_the_bits_of_whole_images() {
        let mut workspace = HarrisWorkspace::default();
        // Heights below, at and above the σ_I window, so the rings wrap and mirror.
        for (w, h) in [(37, 23), (5, 3), (4, 9), (64, 48)] {
            let image = GrayF32::from_fn(w, h, |x, y| ((x * 7 + y * 13) % 17) as f32 / 17.0);
            for params in [
                HarrisParams::default(),
                HarrisParams::default().sigma_d(0.7).sigma_i(1.0),
            ] {
                let streamed = cornerness_with(&image, &params, &mut workspace);
                assert_eq!(
                    streamed.pixels,
                    whole_image_cornerness(&image, &params),
                    "{w}×{h}"
                );
            }
        }
    }

    #[test]
    fn every_simd_copy_gives_the_same_bits() {
        let image = GrayF32::from_fn(41, 29, |x, y| ((x * 5 + y * 11) % 19) as f32 / 19.0);
        let params = HarrisParams::default();
        let mut plain = HarrisWorkspace::default();
        cornerness_with(&image, &params, &mut plain);
        let kernel_d = gaussian_half_kernel(params.sigma_d);
        let kernel_i = gaussian_half_kernel(params.sigma_i);
        let stream = Stream {
            image: &image,
            kernel_d: &kernel_d,
            kernel_i: &kernel_i,
            kappa: params.kappa,
            norm: params.sigma_d.powi(4),
        };
        // The dispatched copy filled `plain`; the portable body refills a copy of its buffers.
        let mut portable = HarrisWorkspace::default();
        cornerness_with(&image, &params, &mut portable);
        portable.response.pixels.fill(f32::NAN);
        stream.body(&mut portable);
        assert_eq!(portable.response.pixels, plain.response.pixels);
    }
}
