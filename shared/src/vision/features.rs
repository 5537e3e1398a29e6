//! The visual feature generator `G_V` (thesis §3.3.4): detector ∘ descriptor, configured from a
//! job file, producing one image's keypoints and descriptors in one call.

use crate::param_error::ParamError;
use serde::{Deserialize, Serialize};

use super::appearance::AppearanceConfig;
use super::calibrate::AutoParams;
use super::colour::{self, COLOUR_DIM, ColourSource};
use super::dense::{self, DenseParams};
use super::dog::{self, DogParams};
use super::harris::{self, HarrisParams, HarrisWorkspace};
use super::keypoint::{Keypoint, retain_strongest};
use super::orientation::assign_orientations;
use super::raster::{GrayF32, Picture};
use super::scale_space::{ScaleSpace, ScaleSpaceParams};
use super::{jet, sift};

/// Which interest point detector finds the keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    /// DoG at a contrast threshold calibrated on a sample of the task's own views
    /// ([`super::calibrate`]), with the dense grid filling in sparse views. A learner resolves it
    /// to `Dog` at the start of learning; an image extracted on its own is its own sample.
    Auto,
    /// Difference-of-Gaussians extrema (SIFT's detector): scale-invariant.
    Dog,
    /// Harris corners at one scale, σ_I.
    Harris,
    /// The dense grid alone ([`super::dense`]): upright keypoints at fixed places and scales.
    Dense,
    /// No local feature: a view is its global colour layout alone (`[features.appearance]`
    /// must be enabled). Cheap, and enough where the whole view tells places apart (navigation
    /// windows, whose local patches repeat across the photograph).
    None,
}

/// Which local descriptor describes each keypoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DescriptorKind {
    /// 128-d SIFT, unit length.
    Sift,
    /// 5-d Gaussian-derivative (local jet) rotation invariants.
    Jet,
}

impl DescriptorKind {
    /// Number of floats per descriptor.
    pub fn dim(self) -> usize {
        match self {
            DescriptorKind::Sift => sift::SIFT_DIM,
            DescriptorKind::Jet => jet::JET_DIM,
        }
    }

    /// The presence threshold ε used when a job does not set one.
    ///
    /// Calibrated by `bench_vision --calibrate` on the photographs in `assets/`: the 5th
    /// percentile of the distance from each descriptor to its nearest neighbour in a *different*
    /// photograph (thesis §2.4 recommendation), rounded. See `docs/vision.md`.
    pub fn default_epsilon(self) -> f32 {
        match self {
            DescriptorKind::Sift => SIFT_DEFAULT_EPSILON,
            DescriptorKind::Jet => JET_DEFAULT_EPSILON,
        }
    }
}

/// Default ε for SIFT descriptors (see [`DescriptorKind::default_epsilon`]).
pub const SIFT_DEFAULT_EPSILON: f32 = 0.35;
/// Default ε for jet descriptors (see [`DescriptorKind::default_epsilon`]).
pub const JET_DEFAULT_EPSILON: f32 = 0.016;
/// Default [`FeatureConfig::colour_weight`]: 2, so that 0.175 of one mean opponent channel
/// alone is the default SIFT ε (0.35).
pub const DEFAULT_COLOUR_WEIGHT: f32 = 2.0;

/// The `[features]` section of a job file: everything that decides what features an image has.
///
/// ```toml
/// [features]
/// detector = "auto"         # or "dog", "harris", "dense"
/// descriptor = "sift"       # or "jet"
/// colour_weight = 2.0       # colour moments appended with this weight; 0: grey only
/// max_keypoints = 300       # strongest kept; 0 keeps all
/// epsilon = 0.35            # presence threshold; omitted: the descriptor's default
/// [features.dense]
/// fill_below = 10           # grid points fill in views with fewer detected keypoints
/// [features.appearance]     # the view's global colour layout (on by default)
/// grid = 4
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FeatureConfig {
    /// The interest point detector.
    pub detector: DetectorKind,
    /// The local descriptor.
    pub descriptor: DescriptorKind,
    /// Keep at most this many keypoints per image, the strongest first (0: all).
    pub max_keypoints: usize,
    /// Presence threshold ε (Euclidean); `None` means [`DescriptorKind::default_epsilon`].
    pub epsilon: Option<f32>,
    /// The Gaussian pyramid (used by the DoG detector and by every descriptor).
    pub scale_space: ScaleSpaceParams,
    /// DoG detector parameters.
    pub dog: DogParams,
    /// Harris detector parameters.
    pub harris: HarrisParams,
    /// The dense grid (`detector = "dense"`, and the fill-in of the other detectors).
    pub dense: DenseParams,
    /// How `detector = "auto"` calibrates its contrast threshold.
    pub auto: AutoParams,
    /// Weight of the colour moments ([`super::colour`]) appended to each descriptor (0: none).
    /// At the default, a difference of 0.175 in one mean opponent channel alone (45 of 255 in
    /// R − G) is as far as the default SIFT ε: colour tightens presence, it never loosens it.
    pub colour_weight: f32,
    /// Appends each keypoint's place in the image, `(x / width, y / height)` times this weight,
    /// to its descriptor (0: descriptors alone). A descriptor says *what* a patch looks like;
    /// with its place, it also says *where* in the view it is, which tells neighbouring
    /// positions apart when the same patches are visible from all of them (navigation
    /// windows). Trees ignore the scale of an attribute; for presence tests the weight trades
    /// place against appearance in the ε distance.
    pub position_weight: f32,
    /// The view's global colour layout, beside its local descriptors ([`super::appearance`]).
    pub appearance: AppearanceConfig,
}

impl Default for FeatureConfig {
    fn default() -> Self {
        FeatureConfig {
            detector: DetectorKind::Auto,
            descriptor: DescriptorKind::Sift,
            max_keypoints: 300,
            epsilon: None,
            scale_space: ScaleSpaceParams::default(),
            dog: DogParams::default(),
            harris: HarrisParams::default(),
            dense: DenseParams::default(),
            auto: AutoParams::default(),
            colour_weight: DEFAULT_COLOUR_WEIGHT,
            position_weight: 0.0,
            appearance: AppearanceConfig::default(),
        }
    }
}

impl FeatureConfig {
    /// The ε in force: the configured one or the descriptor's default.
    pub fn epsilon(&self) -> f32 {
        self.epsilon
            .unwrap_or_else(|| self.descriptor.default_epsilon())
    }

    /// Checks the values a job file can get wrong; the error names the field.
    pub fn validate(&self) -> Result<(), ParamError> {
        if self.detector == DetectorKind::None && !self.appearance.enabled {
            return Err(ParamError::new(
                "features.detector",
                "a detector, since `\"none\"` leaves only the colour layout and \
                 [features.appearance] is disabled",
            ));
        }
        if let Some(eps) = self.epsilon
            && !(eps.is_finite() && eps > 0.0)
        {
            return Err(ParamError::new("features.epsilon", "a positive distance"));
        }
        if !(self.position_weight.is_finite() && self.position_weight >= 0.0) {
            return Err(ParamError::new("features.position_weight", "a weight ≥ 0"));
        }
        use crate::limits::{MAX_KEYPOINTS, MAX_SCALE_LEVELS, at_most};
        at_most(
            self.max_keypoints,
            MAX_KEYPOINTS,
            "descriptors are kept for every percept",
        )
        .map_err(|e| ParamError::new("features.max_keypoints", e))?;
        // Blurs beyond these widths cost kernels and borders as wide as the image, and find
        // nothing a smaller one does not.
        let blur = |v: f32, max: f32| v.is_finite() && v > 0.0 && v <= max;
        let space = &self.scale_space;
        if !blur(space.sigma0, 16.0) {
            return Err(ParamError::new(
                "features.scale_space.sigma0",
                format!("a blur in (0, 16] pixels (Lowe: 1.6), not {}", space.sigma0),
            ));
        }
        if !(space.assumed_blur.is_finite() && (0.0..=space.sigma0).contains(&space.assumed_blur)) {
            return Err(ParamError::new(
                "features.scale_space.assumed_blur",
                format!(
                    "a blur in [0, sigma0 = {}] pixels (Lowe: 0.5), not {}",
                    space.sigma0, space.assumed_blur
                ),
            ));
        }
        if space.intervals == 0 {
            return Err(ParamError::new(
                "features.scale_space.intervals",
                "at least 1 (Lowe: 3)",
            ));
        }
        at_most(
            space.intervals,
            MAX_SCALE_LEVELS,
            "every interval is a full-size level of each octave",
        )
        .map_err(|e| ParamError::new("features.scale_space.intervals", e))?;
        at_most(
            space.max_octaves,
            MAX_SCALE_LEVELS,
            "an image halves at every octave",
        )
        .map_err(|e| ParamError::new("features.scale_space.max_octaves", e))?;
        let dog = &self.dog;
        if !(dog.contrast_threshold.is_finite() && dog.contrast_threshold >= 0.0) {
            return Err(ParamError::new(
                "features.dog.contrast_threshold",
                format!("a contrast ≥ 0, not {}", dog.contrast_threshold),
            ));
        }
        if !(dog.edge_ratio.is_finite() && dog.edge_ratio >= 1.0) {
            return Err(ParamError::new(
                "features.dog.edge_ratio",
                format!("a curvature ratio ≥ 1 (Lowe: 10), not {}", dog.edge_ratio),
            ));
        }
        let harris = &self.harris;
        for (key, value) in [
            ("features.harris.sigma_d", harris.sigma_d),
            ("features.harris.sigma_i", harris.sigma_i),
        ] {
            if !blur(value, 32.0) {
                return Err(ParamError::new(
                    key,
                    format!("a scale in (0, 32] pixels, not {value}"),
                ));
            }
        }
        if !(harris.kappa.is_finite() && (0.0..=0.25).contains(&harris.kappa)) {
            return Err(ParamError::new(
                "features.harris.kappa",
                format!(
                    "a number in [0, 0.25] (usually 0.04–0.06), not {}",
                    harris.kappa
                ),
            ));
        }
        if !(harris.relative_threshold.is_finite()
            && (0.0..=1.0).contains(&harris.relative_threshold))
        {
            return Err(ParamError::new(
                "features.harris.relative_threshold",
                format!("a fraction in [0, 1], not {}", harris.relative_threshold),
            ));
        }
        if !(self.colour_weight.is_finite() && self.colour_weight >= 0.0) {
            return Err(ParamError::new("features.colour_weight", "a weight ≥ 0"));
        }
        self.dense.validate()?;
        self.auto.validate()?;
        self.appearance.validate()
    }

    /// Floats per feature row: the descriptor's, plus 6 with colour, plus 2 with positions.
    pub fn feature_dim(&self) -> usize {
        self.descriptor.dim()
            + if self.colour_weight > 0.0 {
                COLOUR_DIM
            } else {
                0
            }
            + if self.position_weight > 0.0 { 2 } else { 0 }
    }

    /// A stable digest of what decides the features, part of every cache key: changing any
    /// such parameter must not return features computed under the old one.
    pub fn digest(&self) -> blake3::Hash {
        // ε decides presence, not features: changing it must keep the cache.
        let features_only = FeatureConfig {
            epsilon: None,
            ..*self
        };
        let bytes = postcard::to_stdvec(&features_only).unwrap_or_default();
        blake3::Hasher::new_derive_key("vcp feature config v1")
            .update(&bytes)
            .finalize()
    }
}

/// `G_V(s)` for one image: its keypoints and their descriptors (row `i` describes keypoint `i`).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Features {
    /// The keypoints, strongest first.
    pub keypoints: Vec<Keypoint>,
    /// Floats per row: the descriptor, then the keypoint's place if configured.
    pub dim: usize,
    /// `keypoints.len() × dim` floats, row-major.
    pub descriptors: Vec<f32>,
}

impl Features {
    /// Number of keypoints (and descriptors).
    pub fn len(&self) -> usize {
        self.keypoints.len()
    }

    /// Whether the image has no features.
    pub fn is_empty(&self) -> bool {
        self.keypoints.is_empty()
    }

    /// Descriptor of keypoint `i`.
    pub fn descriptor(&self, i: usize) -> &[f32] {
        &self.descriptors[i * self.dim..(i + 1) * self.dim]
    }
}

/// Images smaller than this on either side have no features (no 3×3 neighbourhood fits).
pub const MIN_SIDE: usize = 3;

/// Detects keypoints of a grey `image` and describes them, as `config` says (colour moments, if
/// configured, read the grey levels as R = G = B). Deterministic and single-threaded
/// (parallelism belongs to the caller, over images).
pub fn extract(image: &GrayF32, config: &FeatureConfig) -> Features {
    extract_with(image, config, &mut Workspace::default())
}

/// [`extract`] of a decoded picture: the detectors see its grey levels, the colour moments its
/// colour.
pub fn extract_picture(picture: &Picture, config: &FeatureConfig) -> Features {
    extract_picture_with(picture, config, &mut Workspace::default())
}

/// The memory [`extract_with`] reuses from one image to the next: the pyramid, the DoG levels
/// and Harris's intermediate images. Keep one per thread when extracting many images.
#[derive(Debug, Default)]
pub struct Workspace {
    space: Option<ScaleSpace>,
    dog: Vec<GrayF32>,
    harris: HarrisWorkspace,
}

/// [`extract`], reusing `workspace`'s memory. The result does not depend on the workspace.
pub fn extract_with(
    image: &GrayF32,
    config: &FeatureConfig,
    workspace: &mut Workspace,
) -> Features {
    extract_view(image, ColourSource::Gray(image), config, workspace)
}

/// [`extract_picture`], reusing `workspace`'s memory.
pub fn extract_picture_with(
    picture: &Picture,
    config: &FeatureConfig,
    workspace: &mut Workspace,
) -> Features {
    extract_view(
        &picture.gray,
        ColourSource::Rgb(&picture.rgb),
        config,
        workspace,
    )
}

fn extract_view(
    image: &GrayF32,
    colour: ColourSource<'_>,
    config: &FeatureConfig,
    workspace: &mut Workspace,
) -> Features {
    if image.width < MIN_SIDE || image.height < MIN_SIDE {
        return Features {
            dim: config.feature_dim(),
            ..Features::default()
        };
    }
    if config.detector == DetectorKind::None {
        return Features {
            dim: config.feature_dim(),
            ..Features::default()
        };
    }
    // An unresolved `auto` (an image on its own, not a learner's task) calibrates on itself.
    let config = &config.calibrated([image]);
    let params = match config.detector {
        DetectorKind::Dog | DetectorKind::Auto | DetectorKind::None => config.scale_space,
        // Descriptors only need the octave that holds the keypoints' σ at the image's own
        // resolution.
        DetectorKind::Harris => ScaleSpaceParams {
            upsample: false,
            max_octaves: octaves_reaching(config.harris.sigma_i, &config.scale_space),
            ..config.scale_space
        },
        DetectorKind::Dense => ScaleSpaceParams {
            upsample: false,
            max_octaves: octaves_reaching(config.dense.max_sigma(), &config.scale_space),
            ..config.scale_space
        },
    };
    let space = match &mut workspace.space {
        Some(space) => {
            space.rebuild(image, params);
            space
        }
        empty => empty.insert(ScaleSpace::build(image, params)),
    };
    let detected = match config.detector {
        DetectorKind::Dog | DetectorKind::Auto => {
            dog::detect_with(space, &config.dog, &mut workspace.dog)
        }
        DetectorKind::Harris => harris::detect_with(image, &config.harris, &mut workspace.harris),
        DetectorKind::Dense | DetectorKind::None => Vec::new(),
    };
    let mut keypoints = if detected.is_empty() {
        detected
    } else {
        // Trim before orienting so that a few thousand weak points cost nothing, then once
        // more because a point may have several orientations.
        let mut detected = detected;
        retain_strongest(&mut detected, config.max_keypoints);
        let mut oriented = assign_orientations(space, &detected);
        retain_strongest(&mut oriented, config.max_keypoints);
        oriented
    };
    let fill = config.detector == DetectorKind::Dense || keypoints.len() < config.dense.fill_below;
    if fill {
        let budget = match config.max_keypoints {
            0 => 0,
            max => max.saturating_sub(keypoints.len()),
        };
        if config.max_keypoints == 0 || budget > 0 {
            keypoints.extend(dense::grid(
                image.width,
                image.height,
                &config.dense,
                budget,
            ));
        }
    }
    let descriptors = match config.descriptor {
        DescriptorKind::Sift => sift::describe(space, &keypoints),
        DescriptorKind::Jet => jet::describe(space, &keypoints),
    };
    let colours = (config.colour_weight > 0.0)
        .then(|| colour::describe(colour, &keypoints, config.colour_weight));
    let dim = config.descriptor.dim();
    let (w, h) = (image.width.max(1) as f32, image.height.max(1) as f32);
    let mut rows = Vec::with_capacity(keypoints.len() * config.feature_dim());
    for (i, (d, k)) in descriptors.chunks_exact(dim).zip(&keypoints).enumerate() {
        rows.extend_from_slice(d);
        if let Some(c) = &colours {
            rows.extend_from_slice(&c[i * COLOUR_DIM..(i + 1) * COLOUR_DIM]);
        }
        if config.position_weight > 0.0 {
            rows.extend([
                config.position_weight * k.x / w,
                config.position_weight * k.y / h,
            ]);
        }
    }
    Features {
        keypoints,
        dim: config.feature_dim(),
        descriptors: rows,
    }
}

/// How many octaves (without upsampling) a pyramid needs for level blur `sigma` to exist.
fn octaves_reaching(sigma: f32, params: &ScaleSpaceParams) -> usize {
    let ratio = (sigma / params.sigma0).max(1.0);
    ratio.log2().floor() as usize + 1
}
