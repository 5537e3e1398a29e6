//! The interest point record every detector produces (thesis §3.3: `(x, w)`, a location and a
//! window around it).

use serde::{Deserialize, Serialize};

/// A located, scaled and oriented interest point, in input-image pixel coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Keypoint {
    /// Column, in pixels (0 is the centre of the first column).
    pub x: f32,
    /// Row, in pixels, growing downwards.
    pub y: f32,
    /// Characteristic scale σ, in input pixels: the blur at which the point was found.
    pub scale: f32,
    /// Dominant gradient direction in radians, measured from +x towards +y (image axes), in
    /// (−π, π].
    pub angle: f32,
    /// Detector strength (|DoG| contrast or Harris cornerness): larger is more salient.
    pub response: f32,
}

/// Keeps the `max` strongest keypoints (all when `max == 0`), in a fixed order: by decreasing
/// response, ties broken by position, so the result never depends on the detector's scan order.
pub fn retain_strongest(keypoints: &mut Vec<Keypoint>, max: usize) {
    keypoints.sort_by(|a, b| {
        b.response
            .total_cmp(&a.response)
            .then(a.y.total_cmp(&b.y))
            .then(a.x.total_cmp(&b.x))
            .then(a.scale.total_cmp(&b.scale))
            .then(a.angle.total_cmp(&b.angle))
    });
    if max > 0 {
        keypoints.truncate(max);
    }
}
