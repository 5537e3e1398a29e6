//! The scale-invariant detector of SIFT (thesis §3.3.2; Lowe 2004 §3–4): extrema of the
//! difference-of-Gaussians over 3×3×3 neighbourhoods of scale space, refined to sub-pixel and
//! sub-scale accuracy by a quadratic fit, then filtered by contrast and by the principal
//! curvature ratio that rejects points on edges.

use serde::{Deserialize, Serialize};

use super::keypoint::Keypoint;
use super::raster::GrayF32;
use super::scale_space::ScaleSpace;

/// Pixels at the border of each octave where no extremum is looked for (as OpenCV).
const BORDER: usize = 5;
/// Quadratic-fit iterations before a drifting extremum is abandoned.
const MAX_REFINE_STEPS: usize = 5;

/// Parameters of the DoG detector; the defaults are Lowe's (and OpenCV's `SIFT_create()`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DogParams {
    /// Minimum |DoG| contrast at the refined extremum, for intensities in [0, 1], expressed
    /// for 3 intervals (it is divided by the number of intervals, as in OpenCV).
    pub contrast_threshold: f32,
    /// Largest ratio r of principal curvatures: points with `tr²/det ≥ (r+1)²/r` lie on edges.
    pub edge_ratio: f32,
}

impl Default for DogParams {
    fn default() -> Self {
        DogParams {
            contrast_threshold: 0.04,
            edge_ratio: 10.0,
        }
    }
}

impl DogParams {
    /// Sets [`DogParams::contrast_threshold`].
    pub fn contrast_threshold(mut self, value: f32) -> Self {
        self.contrast_threshold = value;
        self
    }

    /// Sets [`DogParams::edge_ratio`].
    pub fn edge_ratio(mut self, value: f32) -> Self {
        self.edge_ratio = value;
        self
    }
}

/// DoG keypoints of `space`, with `angle == 0`: orientations are assigned afterwards by
/// [`super::orientation::assign_orientations`].
pub fn detect(space: &ScaleSpace, params: &DogParams) -> Vec<Keypoint> {
    detect_with(space, params, &mut Vec::new())
}

/// [`detect`] with a reusable buffer for the DoG levels.
pub fn detect_with(
    space: &ScaleSpace,
    params: &DogParams,
    dog: &mut Vec<GrayF32>,
) -> Vec<Keypoint> {
    let s = space.params.intervals;
    let mut keypoints = Vec::new();
    for (o, octave) in space.octaves.iter().enumerate() {
        let (w, h) = (octave.levels[0].width, octave.levels[0].height);
        if w <= 2 * BORDER || h <= 2 * BORDER {
            continue;
        }
        space.dog_into(o, dog);
        let levels = &dog[..];
        let prefilter = 0.5 * params.contrast_threshold / s as f32;
        let mut candidates = Vec::new();
        for l in 1..=s {
            for y in BORDER..h - BORDER {
                let row = levels[l].row(y);
                row_candidates(row, prefilter, &mut candidates);
                for &x in &candidates {
                    if !is_extremum(levels, l, x, y, row[x]) {
                        continue;
                    }
                    if let Some(kp) = refine(space, levels, params, o, l, x, y) {
                        keypoints.push(kp);
                    }
                }
            }
        }
    }
    keypoints
}

/// The columns `x` of `row` (borders excluded) whose value passes the contrast prefilter and is
/// an extremum against its left and right neighbours: a cheap vectorised first cut before the
/// full 26-neighbour test.
fn row_candidates(row: &[f32], prefilter: f32, out: &mut Vec<usize>) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            return unsafe { row_candidates_avx512(row, prefilter, out) };
        }
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU supports AVX2, checked just above.
            return unsafe { row_candidates_avx2(row, prefilter, out) };
        }
    }
    row_candidates_body(row, prefilter, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn row_candidates_avx512(row: &[f32], prefilter: f32, out: &mut Vec<usize>) {
    row_candidates_body(row, prefilter, out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn row_candidates_avx2(row: &[f32], prefilter: f32, out: &mut Vec<usize>) {
    row_candidates_body(row, prefilter, out)
}

/// Comparisons only, so every SIMD copy finds the same columns.
#[inline(always)]
fn row_candidates_body(row: &[f32], prefilter: f32, out: &mut Vec<usize>) {
    const CHUNK: usize = 16;
    out.clear();
    let end = row.len() - BORDER;
    let mut x = BORDER;
    while x < end {
        let n = CHUNK.min(end - x);
        let mut pass = [false; CHUNK];
        let (left, centre, right) = (
            &row[x - 1..x - 1 + n],
            &row[x..x + n],
            &row[x + 1..x + 1 + n],
        );
        for k in 0..n {
            let (v, a, b) = (centre[k], left[k], right[k]);
            let peak = (v > 0.0 && v >= a && v >= b) || (v < 0.0 && v <= a && v <= b);
            pass[k] = peak & (v.abs() > prefilter);
        }
        if pass.iter().any(|&p| p) {
            out.extend((0..n).filter(|&k| pass[k]).map(|k| x + k));
        }
        x += n;
    }
}

/// Whether `v = dog[l](x, y)` is ≥ (for a maximum) or ≤ (for a minimum) all 26 neighbours.
/// The 8 neighbours in its own level come first: they reject most candidates.
#[inline]
fn is_extremum(dog: &[GrayF32], l: usize, x: usize, y: usize, v: f32) -> bool {
    let w = dog[l].width;
    let at = |level: usize, offset: usize| dog[level].pixels[offset];
    let centre = y * w + x;
    let ring = [
        centre - w - 1,
        centre - w,
        centre - w + 1,
        centre - 1,
        centre + 1,
        centre + w - 1,
        centre + w,
        centre + w + 1,
    ];
    let beats = |n: f32| if v > 0.0 { v >= n } else { v <= n };
    ring.iter().all(|&o| beats(at(l, o)))
        && [l - 1, l + 1]
            .iter()
            .all(|&level| beats(at(level, centre)) && ring.iter().all(|&o| beats(at(level, o))))
}

/// Lowe's interpolation: moves to the neighbouring sample while the fitted offset exceeds ½
/// in any of (x, y, scale), then applies the contrast and edge tests.
fn refine(
    space: &ScaleSpace,
    dog: &[GrayF32],
    params: &DogParams,
    o: usize,
    mut l: usize,
    mut x: usize,
    mut y: usize,
) -> Option<Keypoint> {
    let s = space.params.intervals;
    let (w, h) = (dog[0].width, dog[0].height);
    let d = |l: usize, x: usize, y: usize| dog[l].pixels[y * w + x];
    let mut offset = [0.0f32; 3];
    let mut gradient = [0.0f32; 3];
    let mut converged = false;
    for _ in 0..MAX_REFINE_STEPS {
        let centre = d(l, x, y);
        gradient = [
            0.5 * (d(l, x + 1, y) - d(l, x - 1, y)),
            0.5 * (d(l, x, y + 1) - d(l, x, y - 1)),
            0.5 * (d(l + 1, x, y) - d(l - 1, x, y)),
        ];
        let dxx = d(l, x + 1, y) + d(l, x - 1, y) - 2.0 * centre;
        let dyy = d(l, x, y + 1) + d(l, x, y - 1) - 2.0 * centre;
        let dss = d(l + 1, x, y) + d(l - 1, x, y) - 2.0 * centre;
        let dxy = 0.25
            * (d(l, x + 1, y + 1) - d(l, x - 1, y + 1) - d(l, x + 1, y - 1) + d(l, x - 1, y - 1));
        let dxs = 0.25
            * (d(l + 1, x + 1, y) - d(l + 1, x - 1, y) - d(l - 1, x + 1, y) + d(l - 1, x - 1, y));
        let dys = 0.25
            * (d(l + 1, x, y + 1) - d(l + 1, x, y - 1) - d(l - 1, x, y + 1) + d(l - 1, x, y - 1));
        let hessian = [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]];
        let step = solve3(hessian, gradient)?;
        offset = [-step[0], -step[1], -step[2]];
        if offset.iter().all(|v| v.abs() < 0.5) {
            converged = true;
            break;
        }
        if offset.iter().any(|v| v.abs() > 1e6) {
            return None;
        }
        let nx = x as isize + offset[0].round() as isize;
        let ny = y as isize + offset[1].round() as isize;
        let nl = l as isize + offset[2].round() as isize;
        if nl < 1 || nl > s as isize || nx < BORDER as isize || ny < BORDER as isize {
            return None;
        }
        if nx >= (w - BORDER) as isize || ny >= (h - BORDER) as isize {
            return None;
        }
        (x, y, l) = (nx as usize, ny as usize, nl as usize);
    }
    if !converged {
        return None;
    }
    let contrast = d(l, x, y)
        + 0.5 * (gradient[0] * offset[0] + gradient[1] * offset[1] + gradient[2] * offset[2]);
    if contrast.abs() * (s as f32) < params.contrast_threshold {
        return None;
    }
    // Edge rejection on the 2×2 spatial Hessian at the final sample.
    let centre = d(l, x, y);
    let dxx = d(l, x + 1, y) + d(l, x - 1, y) - 2.0 * centre;
    let dyy = d(l, x, y + 1) + d(l, x, y - 1) - 2.0 * centre;
    let dxy =
        0.25 * (d(l, x + 1, y + 1) - d(l, x - 1, y + 1) - d(l, x + 1, y - 1) + d(l, x - 1, y - 1));
    let (trace, det) = (dxx + dyy, dxx * dyy - dxy * dxy);
    let r = params.edge_ratio;
    if det <= 0.0 || trace * trace * r >= (r + 1.0) * (r + 1.0) * det {
        return None;
    }
    let spacing = space.octaves[o].spacing;
    Some(Keypoint {
        x: (x as f32 + offset[0]) * spacing,
        y: (y as f32 + offset[1]) * spacing,
        // DoG level l is the difference of Gaussian levels l and l + 1: its scale lies half an
        // interval above level l (Lowe reports level l's σ, which underestimates a blob's σ by
        // 2^(1/(2S)), 11 % for S = 3).
        scale: space.level_sigma(l as f32 + offset[2] + 0.5) * spacing,
        angle: 0.0,
        response: contrast.abs(),
    })
}

/// Solves `a · v = b` for a symmetric 3×3 `a` by Cramer's rule; `None` when singular.
fn solve3(a: [[f32; 3]; 3], b: [f32; 3]) -> Option<[f32; 3]> {
    let det3 = |m: [[f32; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let det = det3(a);
    if det.abs() < 1e-24 || !det.is_finite() {
        return None;
    }
    let mut out = [0.0f32; 3];
    for (col, value) in out.iter_mut().enumerate() {
        let mut m = a;
        for row in 0..3 {
            m[row][col] = b[row];
        }
        *value = det3(m) / det;
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_simd_copy_of_the_candidate_scan_finds_the_same_columns() {
        let row: Vec<f32> = (0..203)
            .map(|i| ((i * 37 % 101) as f32 / 50.0 - 1.0) * 0.05)
            .collect();
        let mut plain = Vec::new();
        row_candidates_body(&row, 0.01, &mut plain);
        assert!(!plain.is_empty());
        let mut dispatched = Vec::new();
        row_candidates(&row, 0.01, &mut dispatched);
        assert_eq!(dispatched, plain);
        #[cfg(target_arch = "x86_64")]
        {
            let mut simd = Vec::new();
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: detected just above.
                unsafe { row_candidates_avx2(&row, 0.01, &mut simd) };
                assert_eq!(simd, plain);
            }
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: detected just above.
                unsafe { row_candidates_avx512(&row, 0.01, &mut simd) };
                assert_eq!(simd, plain);
            }
        }
        // The scan agrees with the definition.
        let expected: Vec<usize> = (BORDER..row.len() - BORDER)
            .filter(|&x| {
                let (v, a, b) = (row[x], row[x - 1], row[x + 1]);
                v.abs() > 0.01 && ((v > 0.0 && v >= a && v >= b) || (v < 0.0 && v <= a && v <= b))
            })
            .collect();
        assert_eq!(plain, expected);
    }
}
