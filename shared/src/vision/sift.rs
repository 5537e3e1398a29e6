//! The SIFT descriptor (thesis §3.3.3, Fig. 3.9; Lowe 2004 §6): gradients around the keypoint,
//! in its own rotated and scaled frame, accumulated into 4×4 spatial cells × 8 orientation bins
//! with a Gaussian weight and trilinear interpolation; the 128 values are normalised to unit
//! length, clipped at 0.2 and normalised again, which tempers non-linear lighting changes.

use std::f32::consts::PI;

use super::keypoint::Keypoint;
use super::orientation::atan2;
use super::scale_space::ScaleSpace;

/// Length of a SIFT descriptor.
pub const SIFT_DIM: usize = 128;
/// Spatial cells per side.
const CELLS: usize = 4;
/// Orientation bins per cell.
const ORIENTATIONS: usize = 8;
/// Width of one cell, in keypoint σ's.
const CELL_WIDTH: f32 = 3.0;
/// Largest normalised component after clipping.
const CLIP: f32 = 0.2;

/// The SIFT descriptors of `keypoints`, row after row (`keypoints.len() × 128` floats).
pub fn describe(space: &ScaleSpace, keypoints: &[Keypoint]) -> Vec<f32> {
    let mut out = vec![0.0f32; keypoints.len() * SIFT_DIM];
    let mut samples = Samples::default();
    for (kp, row) in keypoints.iter().zip(out.chunks_exact_mut(SIFT_DIM)) {
        describe_one(space, kp, &mut samples, row);
    }
    out
}

/// The gradient samples of one keypoint's window, gathered first so that the costly per-sample
/// arithmetic (magnitude, direction) runs as one loop the compiler can vectorise.
#[derive(Default)]
struct Samples {
    gx: Vec<f32>,
    gy: Vec<f32>,
    rbin: Vec<f32>,
    cbin: Vec<f32>,
    weight: Vec<f32>,
    magnitude: Vec<f32>,
    direction: Vec<f32>,
}

impl Samples {
    fn clear(&mut self) {
        for v in [
            &mut self.gx,
            &mut self.gy,
            &mut self.rbin,
            &mut self.cbin,
            &mut self.weight,
        ] {
            v.clear();
        }
    }
}

/// Writes the descriptor of `kp` into `out` (128 floats).
fn describe_one(space: &ScaleSpace, kp: &Keypoint, samples: &mut Samples, out: &mut [f32]) {
    let (o, l, sigma) = space.level_for_scale(kp.scale);
    let octave = &space.octaves[o];
    let image = &octave.levels[l];
    let (w, h) = (image.width as isize, image.height as isize);
    let (x, y) = (kp.x / octave.spacing, kp.y / octave.spacing);
    let (cx, cy) = (x.round() as isize, y.round() as isize);
    let cell = CELL_WIDTH * sigma;
    let half = CELLS as f32 / 2.0;
    let radius = ((cell * std::f32::consts::SQRT_2 * (CELLS as f32 + 1.0) * 0.5).round() as isize)
        .min(((w * w + h * h) as f32).sqrt() as isize);
    let (cos_t, sin_t) = (kp.angle.cos() / cell, kp.angle.sin() / cell);
    // The Gaussian weight exp(−(u² + v²)/(2·(CELLS/2)²)) is rotation invariant, hence the
    // product of one factor per row and one per column of the window.
    let weight_scale = -1.0 / (0.5 * (CELLS * CELLS) as f32 * cell * cell);
    let (fx, fy) = (x - cx as f32, y - cy as f32);
    let factor = |d: f32| (d * d * weight_scale).exp();
    let column_weight: Vec<f32> = (-radius..=radius).map(|j| factor(j as f32 - fx)).collect();

    samples.clear();
    for i in -radius..=radius {
        let py = cy + i;
        if py <= 0 || py >= h - 1 {
            continue;
        }
        let dy = i as f32 - fy;
        let row_weight = factor(dy);
        let (row, above, below) = (
            image.row(py as usize),
            image.row(py as usize - 1),
            image.row(py as usize + 1),
        );
        // The columns whose rotated position can fall inside the cells (a conservative range;
        // the exact test below still decides), clipped to the image interior.
        let (lo, hi) = columns_inside(cos_t, sin_t, dy, half + 0.5);
        let j_lo = ((lo + fx).floor() as isize - 1).max(-radius).max(1 - cx);
        let j_hi = ((hi + fx).ceil() as isize + 1).min(radius).min(w - 2 - cx);
        for j in j_lo..=j_hi {
            let px = cx + j;
            let dx = j as f32 - fx;
            // Rotate the offset into the keypoint's frame and express it in cells.
            let u = cos_t * dx + sin_t * dy;
            let v = -sin_t * dx + cos_t * dy;
            let (cbin, rbin) = (u + half - 0.5, v + half - 0.5);
            if cbin <= -1.0 || cbin >= CELLS as f32 || rbin <= -1.0 || rbin >= CELLS as f32 {
                continue;
            }
            let p = px as usize;
            samples.gx.push(row[p + 1] - row[p - 1]);
            samples.gy.push(below[p] - above[p]);
            samples.rbin.push(rbin);
            samples.cbin.push(cbin);
            samples
                .weight
                .push(row_weight * column_weight[(j + radius) as usize]);
        }
    }
    let n = samples.gx.len();
    samples.magnitude.resize(n, 0.0);
    samples.direction.resize(n, 0.0);
    for k in 0..n {
        let (gx, gy) = (samples.gx[k], samples.gy[k]);
        samples.magnitude[k] = (gx * gx + gy * gy).sqrt() * samples.weight[k];
        samples.direction[k] = atan2(gy, gx);
    }

    // Histogram with one guard cell on each side of each spatial axis and one guard bin, so
    // that interpolation never branches; the guards are folded back at the end.
    const SIDE: usize = CELLS + 2;
    const DEPTH: usize = ORIENTATIONS + 2;
    let mut hist = [0.0f32; SIDE * SIDE * DEPTH];
    let bins_per_radian = ORIENTATIONS as f32 / (2.0 * PI);
    for k in 0..n {
        let mut relative = samples.direction[k] - kp.angle;
        if relative < 0.0 {
            relative += 2.0 * PI;
        }
        if relative < 0.0 {
            relative += 2.0 * PI;
        }
        let obin = relative * bins_per_radian;
        let (rbin, cbin) = (samples.rbin[k] + 1.0, samples.cbin[k] + 1.0);
        // rbin, cbin > 0 and obin ≥ 0 here, so truncation is floor.
        let (r0, c0, o0) = (rbin as usize, cbin as usize, obin as usize);
        let (dr, dc, dob) = (rbin - r0 as f32, cbin - c0 as f32, obin - o0 as f32);
        let o0 = o0 % ORIENTATIONS;
        let magnitude = samples.magnitude[k];
        for (ri, wr) in [(r0, 1.0 - dr), (r0 + 1, dr)] {
            for (ci, wc) in [(c0, 1.0 - dc), (c0 + 1, dc)] {
                let base = (ri * SIDE + ci) * DEPTH + o0;
                let m = magnitude * wr * wc;
                hist[base] += m * (1.0 - dob);
                hist[base + 1] += m * dob;
            }
        }
    }

    for r in 0..CELLS {
        for c in 0..CELLS {
            let base = ((r + 1) * SIDE + c + 1) * DEPTH;
            // Bin ORIENTATIONS wraps to bin 0.
            let wrapped = hist[base + ORIENTATIONS];
            for k in 0..ORIENTATIONS {
                out[(r * CELLS + c) * ORIENTATIONS + k] =
                    hist[base + k] + if k == 0 { wrapped } else { 0.0 };
            }
        }
    }
    normalise_clip(out);
}

/// The interval of offsets `dx` for which both `|cos·dx + sin·dy| < reach` and
/// `|−sin·dx + cos·dy| < reach` can hold (empty when `lo > hi`).
fn columns_inside(cos_t: f32, sin_t: f32, dy: f32, reach: f32) -> (f32, f32) {
    let mut lo = f32::NEG_INFINITY;
    let mut hi = f32::INFINITY;
    for (slope, offset) in [(cos_t, sin_t * dy), (-sin_t, cos_t * dy)] {
        if slope.abs() < 1e-12 {
            if offset.abs() >= reach {
                return (1.0, -1.0);
            }
            continue;
        }
        let (a, b) = ((-reach - offset) / slope, (reach - offset) / slope);
        lo = lo.max(a.min(b));
        hi = hi.min(a.max(b));
    }
    (lo, hi)
}

/// Unit length, components clipped at [`CLIP`], unit length again (all zeros stay zeros).
fn normalise_clip(v: &mut [f32]) {
    let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
    if norm <= 0.0 {
        return;
    }
    let cap = CLIP * norm;
    for a in v.iter_mut() {
        *a = a.min(cap);
    }
    let norm = v
        .iter()
        .map(|a| a * a)
        .sum::<f32>()
        .sqrt()
        .max(f32::MIN_POSITIVE);
    for a in v.iter_mut() {
        *a /= norm;
    }
}
