//! Dense sampling (as dense SIFT, Bosch et al. 2007; vlfeat's `dsift`): keypoints on a regular
//! grid at a few fixed scales, so that a view with no interest point still has descriptors.
//!
//! Grid keypoints are *upright* (angle 0): the views of one task are not rotated against each
//! other, so rotation invariance would only throw away what tells two views apart, and a grid
//! point has no stable dominant direction to normalise by anyway (a flat patch has none at all).
//! Their response is 0, below every detected keypoint's, so they never displace one.

use crate::param_error::ParamError;
use serde::{Deserialize, Serialize};

use super::keypoint::Keypoint;

/// The grid: `scales` scales, σ = `sigma`·2ᵏ, points `spacing`·σ apart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DenseParams {
    /// Scale σ of the finest grid, in input pixels.
    pub sigma: f32,
    /// Number of scales, each twice the previous one.
    pub scales: usize,
    /// Distance between neighbouring grid points, in units of their σ. A SIFT window is 12σ
    /// wide, so 6 makes neighbouring windows overlap by half.
    pub spacing: f32,
    /// With a detector (`dog`, `harris`, `auto`): when it finds fewer keypoints than this in an
    /// image, the grid fills the image's budget (`max_keypoints`) up. 0: never.
    pub fill_below: usize,
}

impl Default for DenseParams {
    fn default() -> Self {
        DenseParams {
            sigma: 2.0,
            scales: 2,
            spacing: 6.0,
            fill_below: 10,
        }
    }
}

/// The largest number of grid scales a job may ask for.
pub const MAX_SCALES: usize = 8;

impl DenseParams {
    /// Checks the values a job file can get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if !(self.sigma.is_finite() && self.sigma > 0.0) {
            return Err(ParamError::new(
                "features.dense.sigma",
                "a positive scale in pixels",
            ));
        }
        if !(1..=MAX_SCALES).contains(&self.scales) {
            return Err(ParamError::new(
                "features.dense.scales",
                format!("1 to {MAX_SCALES}"),
            ));
        }
        if !(self.spacing.is_finite() && self.spacing >= 0.5) {
            return Err(ParamError::new(
                "features.dense.spacing",
                "a spacing ≥ 0.5 (in σ)",
            ));
        }
        Ok(())
    }

    /// The largest grid σ.
    pub fn max_sigma(&self) -> f32 {
        self.sigma * (1u32 << (self.scales.clamp(1, MAX_SCALES) - 1)) as f32
    }
}

/// Grid keypoints of a `width × height` image, coarsest scale first, at most `budget` of them
/// (0: all). When a scale's grid does not fit in what is left of the budget, an evenly spread
/// subset of it is taken, so that the points still cover the whole image.
pub fn grid(width: usize, height: usize, params: &DenseParams, budget: usize) -> Vec<Keypoint> {
    let mut out = Vec::new();
    if width == 0 || height == 0 {
        return out;
    }
    for k in (0..params.scales.clamp(1, MAX_SCALES)).rev() {
        let sigma = params.sigma * (1u32 << k) as f32;
        let xs = axis(width, params.spacing * sigma);
        let ys = axis(height, params.spacing * sigma);
        let points: Vec<Keypoint> = ys
            .iter()
            .flat_map(|&y| {
                xs.iter().map(move |&x| Keypoint {
                    x,
                    y,
                    scale: sigma,
                    angle: 0.0,
                    response: 0.0,
                })
            })
            .collect();
        let room = if budget == 0 {
            points.len()
        } else {
            budget - out.len()
        };
        if points.len() <= room {
            out.extend(points);
        } else {
            // Evenly spread: point ⌊i·n/room⌋ for i < room.
            out.extend((0..room).map(|i| points[i * points.len() / room]));
        }
        if budget > 0 && out.len() >= budget {
            break;
        }
    }
    out
}

/// Positions `step` apart along a side of `len` pixels, centred (at least one, in the middle).
fn axis(len: usize, step: f32) -> Vec<f32> {
    let span = (len - 1) as f32;
    let n = (span / step).floor() as usize + 1;
    let start = 0.5 * (span - (n - 1) as f32 * step);
    (0..n).map(|i| start + i as f32 * step).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_is_centred_coarse_first_and_respects_the_budget() {
        let params = DenseParams::default();
        let all = grid(64, 64, &params, 0);
        // σ 4: step 24 → 3 × 3; σ 2: step 12 → 6 × 6.
        assert_eq!(all.len(), 9 + 36);
        assert!(all[..9].iter().all(|k| k.scale == 4.0));
        assert_eq!((all[0].x, all[0].y), (7.5, 7.5));
        assert_eq!(
            all[4].x, 31.5,
            "the middle point of the coarse grid is the centre"
        );
        let some = grid(64, 64, &params, 20);
        assert_eq!(some.len(), 20);
        // The fine points kept spread over the image, not just its top rows.
        let lowest = some.iter().map(|k| k.y).fold(0.0f32, f32::max);
        assert!(lowest > 50.0, "lowest kept row {lowest}");
        assert_eq!(grid(1, 1, &params, 0).len(), 2, "one point per scale");
    }
}
