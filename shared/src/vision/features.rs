//! The visual feature generator `G_V` (thesis §3.3.4): detector ∘ descriptor, configured from a
//! job file, producing one image's keypoints and descriptors in one call.

use serde::{Deserialize, Serialize};

use super::appearance::AppearanceConfig;
use super::dog::{self, DogParams};
use super::harris::{self, HarrisParams, HarrisWorkspace};
use super::keypoint::{Keypoint, retain_strongest};
use super::orientation::assign_orientations;
use super::raster::GrayF32;
use super::scale_space::{ScaleSpace, ScaleSpaceParams};
use super::{jet, sift};

/// Which interest point detector finds the keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorKind {
    /// Difference-of-Gaussians extrema (SIFT's detector): scale-invariant.
    Dog,
    /// Harris corners at one scale, σ_I.
    Harris,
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

/// The `[features]` section of a job file: everything that decides what features an image has.
///
/// ```toml
/// [features]
/// detector = "dog"          # or "harris"
/// descriptor = "sift"       # or "jet"
/// max_keypoints = 300       # strongest kept; 0 keeps all
/// epsilon = 0.35            # presence threshold; omitted: the descriptor's default
/// [features.dog]
/// contrast_threshold = 0.04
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
            detector: DetectorKind::Dog,
            descriptor: DescriptorKind::Sift,
            max_keypoints: 300,
            epsilon: None,
            scale_space: ScaleSpaceParams::default(),
            dog: DogParams::default(),
            harris: HarrisParams::default(),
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
    pub fn validate(&self) -> Result<(), (&'static str, String)> {
        if let Some(eps) = self.epsilon
            && !(eps.is_finite() && eps > 0.0)
        {
            return Err(("features.epsilon", "a positive distance".into()));
        }
        if !(self.position_weight.is_finite() && self.position_weight >= 0.0) {
            return Err(("features.position_weight", "a weight ≥ 0".into()));
        }
        self.appearance.validate()
    }

    /// Floats per feature row: the descriptor's, plus 2 when positions are appended.
    pub fn feature_dim(&self) -> usize {
        self.descriptor.dim() + if self.position_weight > 0.0 { 2 } else { 0 }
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

/// Detects keypoints of `image` and describes them, as `config` says. Deterministic and
/// single-threaded (parallelism belongs to the caller, over images).
pub fn extract(image: &GrayF32, config: &FeatureConfig) -> Features {
    extract_with(image, config, &mut Workspace::default())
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
    let params = match config.detector {
        DetectorKind::Dog => config.scale_space,
        // Descriptors only need the octave that holds σ_I at the image's own resolution.
        DetectorKind::Harris => ScaleSpaceParams {
            upsample: false,
            max_octaves: octaves_reaching(config.harris.sigma_i, &config.scale_space),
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
    let mut keypoints = match config.detector {
        DetectorKind::Dog => dog::detect_with(space, &config.dog, &mut workspace.dog),
        DetectorKind::Harris => harris::detect_with(image, &config.harris, &mut workspace.harris),
    };
    // Trim before orienting so that a few thousand weak points cost nothing, then once more
    // because a point may have several orientations.
    retain_strongest(&mut keypoints, config.max_keypoints);
    let mut keypoints = assign_orientations(space, &keypoints);
    retain_strongest(&mut keypoints, config.max_keypoints);
    let descriptors = match config.descriptor {
        DescriptorKind::Sift => sift::describe(space, &keypoints),
        DescriptorKind::Jet => jet::describe(space, &keypoints),
    };
    let dim = config.descriptor.dim();
    let descriptors = if config.position_weight > 0.0 {
        let (w, h) = (image.width.max(1) as f32, image.height.max(1) as f32);
        descriptors
            .chunks_exact(dim)
            .zip(&keypoints)
            .flat_map(|(d, k)| {
                d.iter().copied().chain([
                    config.position_weight * k.x / w,
                    config.position_weight * k.y / h,
                ])
            })
            .collect()
    } else {
        descriptors
    };
    Features {
        keypoints,
        dim: config.feature_dim(),
        descriptors,
    }
}

/// How many octaves (without upsampling) a pyramid needs for level blur `sigma` to exist.
fn octaves_reaching(sigma: f32, params: &ScaleSpaceParams) -> usize {
    let ratio = (sigma / params.sigma0).max(1.0);
    ratio.log2().floor() as usize + 1
}
