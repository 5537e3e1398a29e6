//! A compact rotation-invariant descriptor from Gaussian derivatives up to order two (thesis
//! §3.3.3, Fig. 3.8): the five differential invariants of the local jet (Schmid & Mohr 1997),
//! `L`, `LᵢLᵢ`, `LᵢLᵢⱼLⱼ`, `Lᵢᵢ`, `LᵢⱼLⱼᵢ`.
//!
//! Derivatives are measured on the scale-space level whose blur matches the keypoint's scale and
//! normalised by σᵖ (order p), so they are comparable across scales. Each invariant is then
//! brought back to intensity units (square root of the quadratic ones, cube root of the cubic
//! one, keeping signs) so that a plain Euclidean distance weighs them alike.

use super::keypoint::Keypoint;
use super::raster::GrayF32;
use super::scale_space::ScaleSpace;

/// Length of a jet-invariant descriptor.
pub const JET_DIM: usize = 5;

/// The jet invariants of `keypoints`, row after row (`keypoints.len() × 5` floats).
pub fn describe(space: &ScaleSpace, keypoints: &[Keypoint]) -> Vec<f32> {
    let mut out = Vec::with_capacity(keypoints.len() * JET_DIM);
    for kp in keypoints {
        let (o, l, _) = space.level_for_scale(kp.scale);
        let octave = &space.octaves[o];
        let sigma = space.level_sigma(l as f32);
        out.extend_from_slice(&invariants(
            &octave.levels[l],
            kp.x / octave.spacing,
            kp.y / octave.spacing,
            sigma,
        ));
    }
    out
}

/// The five invariants at `(x, y)` of an image already blurred by `sigma` (its own pixels).
pub fn invariants(level: &GrayF32, x: f32, y: f32, sigma: f32) -> [f32; JET_DIM] {
    let at = |dx: f32, dy: f32| level.sample(x + dx, y + dy);
    let centre = at(0.0, 0.0);
    let lx = 0.5 * (at(1.0, 0.0) - at(-1.0, 0.0)) * sigma;
    let ly = 0.5 * (at(0.0, 1.0) - at(0.0, -1.0)) * sigma;
    let s2 = sigma * sigma;
    let lxx = (at(1.0, 0.0) + at(-1.0, 0.0) - 2.0 * centre) * s2;
    let lyy = (at(0.0, 1.0) + at(0.0, -1.0) - 2.0 * centre) * s2;
    let lxy = 0.25 * (at(1.0, 1.0) - at(1.0, -1.0) - at(-1.0, 1.0) + at(-1.0, -1.0)) * s2;
    let gradient_sq = lx * lx + ly * ly;
    let along = lx * lx * lxx + 2.0 * lx * ly * lxy + ly * ly * lyy;
    let laplacian = lxx + lyy;
    let hessian_sq = lxx * lxx + 2.0 * lxy * lxy + lyy * lyy;
    [
        centre,
        gradient_sq.sqrt(),
        along.cbrt(),
        laplacian,
        hessian_sq.sqrt(),
    ]
}
