//! Colour moments of a keypoint's patch, appended to its grey-level descriptor (van de Sande,
//! Gevers & Snoek 2010 compare them with colour SIFT variants): the Gaussian-weighted mean and
//! standard deviation of the three opponent colour channels
//! `O1 = (R − G)/√2`, `O2 = (R + G − 2B)/√6`, `O3 = (R + G + B)/√3`.
//!
//! SIFT is normalised to unit length, so it drops both colour and absolute intensity: two flat
//! patches of different colours, or of different greys, have the same (zero) SIFT vector. O1 and
//! O2 carry the colour, O3 the intensity; the standard deviations tell a textured patch from a flat
//! one of the same mean colour.
//!
//! The patch is the central part of the SIFT window: a Gaussian of σ_w = 3σ (one SIFT cell)
//! sampled on a fixed 9 × 9 grid reaching 2σ_w, so the cost per keypoint does not grow with its
//! scale. Samples are the nearest pixel, clamped to the image, in a fixed order: the result is
//! deterministic and the same on every machine.

use image::RgbImage;

use super::keypoint::Keypoint;
use super::raster::GrayF32;

/// Floats of colour per keypoint: mean O1, O2, O3, then their standard deviations.
pub const COLOUR_DIM: usize = 6;
/// Window σ as a multiple of the keypoint's σ.
const WINDOW_FACTOR: f32 = 3.0;
/// Samples per side of the patch grid (odd, so the keypoint itself is a sample).
const SAMPLES: usize = 9;
/// The grid reaches this many window σ's from the keypoint.
const REACH: f32 = 2.0;

/// Where the colour comes from: the decoded colour image, or a grey image (a colourless
/// picture: O1 = O2 = 0).
#[derive(Debug, Clone, Copy)]
pub enum ColourSource<'a> {
    /// 8-bit RGB, the same size as the grey image the keypoints were found on.
    Rgb(&'a RgbImage),
    /// Grey levels in [0, 1], read as R = G = B.
    Gray(&'a GrayF32),
}

impl ColourSource<'_> {
    fn size(&self) -> (usize, usize) {
        match self {
            ColourSource::Rgb(img) => (img.width() as usize, img.height() as usize),
            ColourSource::Gray(g) => (g.width, g.height),
        }
    }

    /// `(O1, O2, O3)` of pixel `(x, y)`, channels in [0, 1].
    fn opponent(&self, x: usize, y: usize) -> [f32; 3] {
        let [r, g, b] = match self {
            ColourSource::Rgb(img) => img
                .get_pixel(x as u32, y as u32)
                .0
                .map(|v| f32::from(v) / 255.0),
            ColourSource::Gray(image) => [image.at(x, y); 3],
        };
        [
            (r - g) * std::f32::consts::FRAC_1_SQRT_2,
            (r + g - 2.0 * b) * (1.0 / 6f32.sqrt()),
            (r + g + b) * (1.0 / 3f32.sqrt()),
        ]
    }
}

/// The colour moments of `keypoints`, times `weight`, row after row (`keypoints.len() × 6`).
pub fn describe(source: ColourSource<'_>, keypoints: &[Keypoint], weight: f32) -> Vec<f32> {
    let (w, h) = source.size();
    let mut out = Vec::with_capacity(keypoints.len() * COLOUR_DIM);
    if w == 0 || h == 0 {
        out.resize(keypoints.len() * COLOUR_DIM, 0.0);
        return out;
    }
    let half = (SAMPLES / 2) as isize;
    // Gaussian weights of the grid, in units of the sample step (the same for every scale).
    let step_in_sigmas = REACH / half as f32;
    let gauss: Vec<f32> = (-half..=half)
        .map(|i| (-0.5 * (i as f32 * step_in_sigmas).powi(2)).exp())
        .collect();
    let mut samples = [([0.0f32; 3], 0.0f32); SAMPLES * SAMPLES];
    for kp in keypoints {
        let step = step_in_sigmas * WINDOW_FACTOR * kp.scale;
        let mut n = 0;
        for (i, gy) in (-half..=half).zip(&gauss) {
            let y = (kp.y + i as f32 * step).round().clamp(0.0, (h - 1) as f32) as usize;
            for (j, gx) in (-half..=half).zip(&gauss) {
                let x = (kp.x + j as f32 * step).round().clamp(0.0, (w - 1) as f32) as usize;
                samples[n] = (source.opponent(x, y), gy * gx);
                n += 1;
            }
        }
        let total: f32 = samples.iter().map(|&(_, g)| g).sum();
        let mut mean = [0.0f32; 3];
        for &(o, g) in &samples {
            for c in 0..3 {
                mean[c] += g * o[c];
            }
        }
        mean = mean.map(|m| m / total);
        // Two passes: the spread of a flat patch comes out exactly 0, not a rounding residue.
        let mut spread = [0.0f32; 3];
        for &(o, g) in &samples {
            for c in 0..3 {
                spread[c] += g * (o[c] - mean[c]) * (o[c] - mean[c]);
            }
        }
        out.extend(mean.iter().map(|m| weight * m));
        out.extend(spread.iter().map(|s| weight * (s / total).sqrt()));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(x: f32, y: f32, scale: f32) -> Keypoint {
        Keypoint {
            x,
            y,
            scale,
            angle: 0.0,
            response: 0.0,
        }
    }

    #[test]
    fn flat_patches_give_their_opponent_colour_and_no_spread() {
        let red = RgbImage::from_pixel(20, 20, image::Rgb([255, 0, 0]));
        let d = describe(ColourSource::Rgb(&red), &[at(10.0, 10.0, 2.0)], 1.0);
        let s2 = std::f32::consts::FRAC_1_SQRT_2;
        let expected = [s2, 1.0 / 6f32.sqrt(), 1.0 / 3f32.sqrt(), 0.0, 0.0, 0.0];
        for (got, want) in d.iter().zip(expected) {
            assert!((got - want).abs() < 1e-5, "{d:?}");
        }
        // A grey image read as colour has no chroma.
        let grey = GrayF32::filled(20, 20, 0.5);
        let g = describe(ColourSource::Gray(&grey), &[at(3.0, 3.0, 1.0)], 2.0);
        assert!(g[0].abs() < 1e-6 && g[1].abs() < 1e-6);
        assert!((g[2] - 2.0 * 1.5 / 3f32.sqrt()).abs() < 1e-5);
    }

    #[test]
    fn a_two_colour_patch_has_spread() {
        let img = RgbImage::from_fn(40, 40, |x, _| {
            if x < 20 {
                image::Rgb([0, 0, 255])
            } else {
                image::Rgb([255, 255, 0])
            }
        });
        let d = describe(ColourSource::Rgb(&img), &[at(19.5, 20.0, 2.0)], 1.0);
        assert!(d[4] > 0.3, "O2 spread {d:?}");
    }
}
