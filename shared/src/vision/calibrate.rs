//! `detector = "auto"`: the DoG contrast threshold chosen from a sample of the task's own views
//! rather than written into each job file.
//!
//! The rule (docs/vision.md): detect each sampled view's DoG extrema at the lowest threshold
//! allowed, `min_contrast`; the view *asks* for the threshold at which it keeps
//! `target_keypoints` of them (the target-th strongest contrast), or for `min_contrast` when it
//! has fewer. The threshold is the median of what the views ask for, clamped to
//! `[min_contrast, max_contrast]`: half the views have at least the target, and
//! views with very few keypoints are then filled in by the dense grid. The default ceiling is
//! Lowe's 0.04, so the rule never keeps fewer keypoints than SIFT's own default would.
//!
//! The sample is drawn from the views by a seed, so the threshold is deterministic; a learner
//! resolves it once, at the start of learning, and records it in its model (the detector becomes
//! `dog` with that threshold), so that `vcp act` and the cluster's workers see the same features.

use crate::param_error::ParamError;
use image::RgbImage;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::dog;
use super::features::{DetectorKind, FeatureConfig};
use super::raster::GrayF32;
use super::scale_space::ScaleSpace;
use crate::seed::Seed;

/// Parameters of the `auto` detector's calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AutoParams {
    /// Keypoints the median sampled view keeps at the calibrated threshold; 0: `max_keypoints`
    /// (or [`DEFAULT_TARGET`] when that keeps all).
    pub target_keypoints: usize,
    /// Views sampled.
    pub sample: usize,
    /// Lowest threshold the rule may choose.
    pub min_contrast: f32,
    /// Highest threshold the rule may choose.
    pub max_contrast: f32,
}

/// The target when neither `target_keypoints` nor `max_keypoints` sets one.
pub const DEFAULT_TARGET: usize = 300;

impl Default for AutoParams {
    fn default() -> Self {
        AutoParams {
            target_keypoints: 0,
            sample: 64,
            min_contrast: 0.0025,
            max_contrast: 0.04,
        }
    }
}

impl AutoParams {
    /// Checks the values a job file can get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.sample == 0 {
            return Err(ParamError::new("features.auto.sample", "at least 1 view"));
        }
        if !(self.min_contrast.is_finite() && self.min_contrast > 0.0) {
            return Err(ParamError::new(
                "features.auto.min_contrast",
                "a positive contrast",
            ));
        }
        if !(self.max_contrast.is_finite() && self.max_contrast >= self.min_contrast) {
            return Err(ParamError::new(
                "features.auto.max_contrast",
                format!("a contrast ≥ min_contrast ({})", self.min_contrast),
            ));
        }
        Ok(())
    }
}

/// The contrast threshold the rule picks on `views` (`max_contrast` when there are none).
pub fn contrast_threshold<'a>(
    views: impl IntoIterator<Item = &'a GrayF32>,
    config: &FeatureConfig,
) -> f32 {
    let auto = &config.auto;
    let target = match (auto.target_keypoints, config.max_keypoints) {
        (0, 0) => DEFAULT_TARGET,
        (0, max) => max,
        (target, _) => target,
    };
    let floor = config.dog.contrast_threshold(auto.min_contrast);
    let intervals = config.scale_space.intervals.max(1) as f32;
    let mut space: Option<ScaleSpace> = None;
    let mut buffer = Vec::new();
    let mut asked: Vec<f32> = Vec::new();
    for view in views {
        let space = match &mut space {
            Some(space) => {
                space.rebuild(view, config.scale_space);
                space
            }
            empty => empty.insert(ScaleSpace::build(view, config.scale_space)),
        };
        let mut contrasts: Vec<f32> = dog::detect_with(space, &floor, &mut buffer)
            .iter()
            // The detector compares |DoG| × intervals with the threshold.
            .map(|k| k.response * intervals)
            .collect();
        contrasts.sort_by(|a, b| b.total_cmp(a));
        asked.push(
            contrasts
                .get(target.max(1) - 1)
                .copied()
                .unwrap_or(auto.min_contrast),
        );
    }
    if asked.is_empty() {
        return auto.max_contrast;
    }
    asked.sort_by(f32::total_cmp);
    asked[(asked.len() - 1) / 2].clamp(auto.min_contrast, auto.max_contrast)
}

impl FeatureConfig {
    /// This configuration with `auto` resolved on `views`: the DoG detector at the threshold
    /// [`contrast_threshold`] picks. Any other detector is returned unchanged.
    pub fn calibrated<'a>(&self, views: impl IntoIterator<Item = &'a GrayF32>) -> FeatureConfig {
        if self.detector != DetectorKind::Auto {
            return *self;
        }
        FeatureConfig {
            detector: DetectorKind::Dog,
            dog: self.dog.contrast_threshold(contrast_threshold(views, self)),
            ..*self
        }
    }

    /// [`FeatureConfig::calibrated`] on `auto.sample` of `images` drawn by `seed` (all of them
    /// when there are fewer; unchanged when there are none). What a learner calls once, on its
    /// first interactions.
    pub fn calibrated_on<'a>(
        &self,
        images: impl IntoIterator<Item = &'a RgbImage>,
        seed: Seed,
    ) -> FeatureConfig {
        let mut pool: Vec<&RgbImage> = images.into_iter().collect();
        // Without views (a task of vectors) there is nothing to calibrate on, nor to detect.
        if self.detector != DetectorKind::Auto || pool.is_empty() {
            return *self;
        }
        let take = self.auto.sample.min(pool.len());
        // A partial Fisher–Yates shuffle: the first `take` are a uniform sample.
        let mut rng = seed.rng();
        for i in 0..take {
            let j = rng.random_range(i..pool.len());
            pool.swap(i, j);
        }
        let views: Vec<GrayF32> = pool[..take].iter().map(|img| gray_of(img)).collect();
        self.calibrated(&views)
    }
}

/// The grey levels of an RGB image, as [`super::raster::Picture`] computes them.
pub fn gray_of(image: &RgbImage) -> GrayF32 {
    GrayF32::from_luma8(&image::DynamicImage::ImageRgb8(image.clone()).to_luma8())
}
