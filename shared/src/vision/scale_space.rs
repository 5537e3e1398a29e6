//! The Gaussian scale space and its difference-of-Gaussians (thesis §3.3.2; Lowe 2004 §3):
//! octaves of progressively blurred images, each octave half the size of the previous one.
//!
//! Geometry: octave `o` has pixel spacing [`Octave::spacing`] input pixels (½ for the doubled
//! first octave), and level `l` of every octave is blurred by `σ₀·2^(l/S)` of *its own* pixels,
//! `S` being the number of intervals. Each octave holds `S + 3` Gaussian levels so that the
//! `S + 2` DoG levels have scale extrema at `l = 1..=S`.

use serde::{Deserialize, Serialize};

use super::blur::{downsample_half_into, gaussian_blur_into, upsample_double_into};
use super::raster::GrayF32;

/// The parameters of a Gaussian pyramid; the defaults are Lowe's (and OpenCV's).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScaleSpaceParams {
    /// Blur of level 0 of each octave, in that octave's pixels (Lowe: 1.6).
    pub sigma0: f32,
    /// Intervals `S` per octave (Lowe: 3, i.e. scales step by 2^(1/3)).
    pub intervals: usize,
    /// Double the image first: finds about four times more small-scale keypoints (Lowe §3.3).
    pub upsample: bool,
    /// The blur the camera already applied, in input pixels (Lowe: 0.5).
    pub assumed_blur: f32,
    /// At most this many octaves (0: as many as fit, down to about 8×8 pixels).
    pub max_octaves: usize,
}

impl Default for ScaleSpaceParams {
    fn default() -> Self {
        ScaleSpaceParams {
            sigma0: 1.6,
            intervals: 3,
            upsample: true,
            assumed_blur: 0.5,
            max_octaves: 0,
        }
    }
}

/// One octave: `intervals + 3` Gaussian levels of the same size.
#[derive(Debug, Clone)]
pub struct Octave {
    /// Input pixels per pixel of this octave (0.5, 1, 2, 4, …).
    pub spacing: f32,
    /// The blurred levels, least blurred first.
    pub levels: Vec<GrayF32>,
}

/// A Gaussian pyramid of one image.
#[derive(Debug, Clone)]
pub struct ScaleSpace {
    /// How it was built.
    pub params: ScaleSpaceParams,
    /// The octaves, finest first.
    pub octaves: Vec<Octave>,
}

impl ScaleSpace {
    /// Builds the pyramid of `image` (Lowe's incremental blurring: each level blurs the previous
    /// one by just enough to reach its target σ).
    pub fn build(image: &GrayF32, params: ScaleSpaceParams) -> Self {
        let mut space = ScaleSpace {
            params,
            octaves: Vec::new(),
        };
        space.rebuild(image, params);
        space
    }

    /// [`ScaleSpace::build`] in place, reusing the memory of the previous pyramid: on large
    /// images, touching fresh pages costs as much as the blurring itself.
    pub fn rebuild(&mut self, image: &GrayF32, params: ScaleSpaceParams) {
        let s = params.intervals.max(1);
        self.params = ScaleSpaceParams {
            intervals: s,
            ..params
        };
        let (base_side, prior) = if params.upsample {
            (2 * image.width.min(image.height), 2.0 * params.assumed_blur)
        } else {
            (image.width.min(image.height), params.assumed_blur)
        };
        let fit = ((base_side as f32).log2() - 2.0).round().max(1.0) as usize;
        let n_octaves = if params.max_octaves == 0 {
            fit
        } else {
            params.max_octaves.min(fit)
        };
        self.octaves.truncate(n_octaves);
        while self.octaves.len() < n_octaves {
            self.octaves.push(Octave {
                spacing: 0.0,
                levels: Vec::new(),
            });
        }

        let k = 2f32.powf(1.0 / s as f32);
        let first = (params.sigma0 * params.sigma0 - prior * prior)
            .max(0.01)
            .sqrt();
        let mut spacing = if params.upsample { 0.5f32 } else { 1.0 };
        for o in 0..n_octaves {
            let (done, rest) = self.octaves.split_at_mut(o);
            let octave = &mut rest[0];
            octave.spacing = spacing;
            octave.levels.resize_with(s + 3, GrayF32::default);
            let (head, tail) = octave.levels.split_at_mut(1);
            match done.last() {
                // Level S of the previous octave has blur 2σ₀: halved, it is σ₀ again.
                Some(previous) => downsample_half_into(&previous.levels[s], &mut head[0]),
                None if params.upsample => {
                    // Level 1 is free until it is blurred below: a scratch for the doubled image.
                    upsample_double_into(image, &mut tail[0]);
                    gaussian_blur_into(&tail[0], first, &mut head[0]);
                }
                None => gaussian_blur_into(image, first, &mut head[0]),
            }
            for l in 1..s + 3 {
                let (below, above) = octave.levels.split_at_mut(l);
                let increment = params.sigma0 * k.powi(l as i32 - 1) * (k * k - 1.0).sqrt();
                gaussian_blur_into(&below[l - 1], increment, &mut above[0]);
            }
            spacing *= 2.0;
        }
    }

    /// The blur of level `level` in its octave's pixels: `σ₀·2^(level/S)`.
    pub fn level_sigma(&self, level: f32) -> f32 {
        self.params.sigma0 * 2f32.powf(level / self.params.intervals as f32)
    }

    /// The octave and level whose blur is closest to `sigma` input pixels, with σ expressed in
    /// that octave's pixels: where a descriptor of a keypoint of that scale should be sampled.
    pub fn level_for_scale(&self, sigma: f32) -> (usize, usize, f32) {
        let s = self.params.intervals as f32;
        let first_spacing = self.octaves[0].spacing;
        // Index of the level on a single scale axis, counted from octave 0 level 0.
        let position = s
            * (sigma / (first_spacing * self.params.sigma0))
                .max(1e-6)
                .log2();
        let index = position.round().max(0.0) as usize;
        let max_octave = self.octaves.len() - 1;
        let (mut octave, mut level) =
            (index / self.params.intervals, index % self.params.intervals);
        if octave > max_octave {
            octave = max_octave;
            level = self.params.intervals;
        }
        (octave, level, sigma / self.octaves[octave].spacing)
    }

    /// The difference-of-Gaussians levels of octave `o`: `levels[l + 1] − levels[l]`.
    pub fn dog(&self, o: usize) -> Vec<GrayF32> {
        let mut out = Vec::new();
        self.dog_into(o, &mut out);
        out
    }

    /// [`ScaleSpace::dog`] into `out`, reusing its memory.
    pub fn dog_into(&self, o: usize, out: &mut Vec<GrayF32>) {
        let levels = &self.octaves[o].levels;
        out.resize_with(levels.len() - 1, GrayF32::default);
        for (d, pair) in out.iter_mut().zip(levels.windows(2)) {
            d.width = pair[0].width;
            d.height = pair[0].height;
            d.pixels.resize(pair[0].pixels.len(), 0.0);
            for ((v, b), a) in d
                .pixels
                .iter_mut()
                .zip(&pair[1].pixels)
                .zip(&pair[0].pixels)
            {
                *v = b - a;
            }
        }
    }
}
