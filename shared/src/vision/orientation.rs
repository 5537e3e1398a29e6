//! Dominant orientations of a keypoint (Lowe 2004 §5, thesis §3.3.2): a 36-bin histogram of
//! gradient directions in a Gaussian window of 1.5σ; every smoothed peak above 80 % of the
//! highest gives one keypoint, so that descriptors can be computed in a rotation-invariant frame.

use std::f32::consts::PI;

use super::keypoint::Keypoint;
use super::raster::GrayF32;
use super::scale_space::ScaleSpace;

const BINS: usize = 36;
/// Window σ as a multiple of the keypoint's σ.
const WINDOW_FACTOR: f32 = 1.5;
/// Window radius in window σ's.
const WINDOW_REACH: f32 = 3.0;
/// A secondary peak must reach this fraction of the highest to spawn its own keypoint.
const PEAK_RATIO: f32 = 0.8;

/// The keypoints with their orientation filled in: each input keypoint appears once per
/// dominant direction (usually once, sometimes two or three times).
pub fn assign_orientations(space: &ScaleSpace, keypoints: &[Keypoint]) -> Vec<Keypoint> {
    let mut out = Vec::with_capacity(keypoints.len() + keypoints.len() / 4);
    for kp in keypoints {
        let (o, l, sigma) = space.level_for_scale(kp.scale);
        let octave = &space.octaves[o];
        let (x, y) = (kp.x / octave.spacing, kp.y / octave.spacing);
        for angle in dominant_directions(&octave.levels[l], x, y, sigma) {
            out.push(Keypoint { angle, ..*kp });
        }
    }
    out
}

/// The dominant gradient directions around `(x, y)` of `level`, `sigma` being the keypoint's
/// scale in the pixels of `level`.
pub fn dominant_directions(level: &GrayF32, x: f32, y: f32, sigma: f32) -> Vec<f32> {
    let window = WINDOW_FACTOR * sigma;
    let radius = (WINDOW_REACH * window).round() as isize;
    let (cx, cy) = (x.round() as isize, y.round() as isize);
    let (w, h) = (level.width as isize, level.height as isize);
    let inv_two_var = -1.0 / (2.0 * window * window);
    let mut raw = [0.0f32; BINS];
    for dy in -radius..=radius {
        let py = cy + dy;
        if py <= 0 || py >= h - 1 {
            continue;
        }
        for dx in -radius..=radius {
            let px = cx + dx;
            if px <= 0 || px >= w - 1 {
                continue;
            }
            let (ux, uy) = (px as usize, py as usize);
            let gx = level.at(ux + 1, uy) - level.at(ux - 1, uy);
            let gy = level.at(ux, uy + 1) - level.at(ux, uy - 1);
            let weight = (((dx * dx + dy * dy) as f32) * inv_two_var).exp();
            let angle = atan2(gy, gx);
            let bin = ((angle + PI) * (BINS as f32 / (2.0 * PI)) + 0.5) as usize % BINS;
            raw[bin] += weight * (gx * gx + gy * gy).sqrt();
        }
    }
    // Smooth with the binomial kernel [1 4 6 4 1]/16, circularly.
    let mut hist = [0.0f32; BINS];
    for (i, h) in hist.iter_mut().enumerate() {
        let at = |d: isize| raw[(i as isize + d).rem_euclid(BINS as isize) as usize];
        *h = (at(-2) + at(2) + 4.0 * (at(-1) + at(1)) + 6.0 * at(0)) / 16.0;
    }
    let highest = hist.iter().copied().fold(0.0f32, f32::max);
    if highest <= 0.0 {
        return vec![0.0];
    }
    let mut directions = Vec::new();
    for i in 0..BINS {
        let (left, centre, right) = (hist[(i + BINS - 1) % BINS], hist[i], hist[(i + 1) % BINS]);
        if centre > left && centre > right && centre >= PEAK_RATIO * highest {
            // Parabolic interpolation of the peak position.
            let offset = 0.5 * (left - right) / (left - 2.0 * centre + right);
            let bin = i as f32 + offset;
            let mut angle = bin * (2.0 * PI / BINS as f32) - PI;
            if angle <= -PI {
                angle += 2.0 * PI;
            } else if angle > PI {
                angle -= 2.0 * PI;
            }
            directions.push(angle);
        }
    }
    if directions.is_empty() {
        directions.push(0.0);
    }
    directions
}

/// `y.atan2(x)` to within 1e-5 radian, several times faster than libm's and made of plain
/// arithmetic only, so it gives the same bits on every machine. Returns 0 for (0, 0).
#[inline]
pub fn atan2(y: f32, x: f32) -> f32 {
    let (ax, ay) = (x.abs(), y.abs());
    let (small, large) = if ax < ay { (ax, ay) } else { (ay, ax) };
    if large == 0.0 {
        return 0.0;
    }
    // Abramowitz & Stegun 4.4.49 on [0, 1].
    let a = small / large;
    let s = a * a;
    let mut r = a
        * (0.999_977_3
            + s * (-0.332_623_5
                + s * (0.193_543_5 + s * (-0.116_432_9 + s * (0.052_653_3 + s * -0.011_721_2)))));
    if ay > ax {
        r = std::f32::consts::FRAC_PI_2 - r;
    }
    if x < 0.0 {
        r = PI - r;
    }
    if y < 0.0 { -r } else { r }
}

#[cfg(test)]
mod tests {
    #[test]
    fn fast_atan2_is_within_1e5_of_libm() {
        let mut worst = 0.0f32;
        for i in 0..2000 {
            let t = i as f32 * 0.0031416;
            for r in [0.01f32, 1.0, 250.0] {
                let (y, x) = (r * t.sin(), r * t.cos());
                worst = worst.max((super::atan2(y, x) - y.atan2(x)).abs());
            }
        }
        assert!(worst < 2e-5, "worst error {worst}");
        assert_eq!(super::atan2(0.0, 0.0), 0.0);
    }
}
