//! What RLVC perceives of a percept: its binary features (bits of a vector percept) or its local
//! visual descriptors (image percepts), and the presence test D_S(s, f) over them.

use crate::env::Observation;
use crate::vision::{FeatureConfig, Picture, extract_picture};
use serde::{Deserialize, Serialize};

/// The features of one percept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PerceptFeatures {
    /// A binary vector (`value > 0.5` is a set bit): a feature is "bit i is set".
    Bits(Vec<bool>),
    /// Local descriptors, `rows.len() / dim` of them: a feature is present when one of them lies
    /// within ε of it.
    Descriptors {
        /// Floats per descriptor.
        dim: usize,
        /// Row-major descriptors.
        rows: Vec<f32>,
    },
}

/// A perceptual feature RLVC can test.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Feature {
    /// Bit `i` of a binary percept is set.
    Bit(usize),
    /// A visual feature: some descriptor of the image lies within ε of this one.
    Descriptor(Vec<f32>),
}

impl PerceptFeatures {
    /// The features of an observation: bits of a vector, descriptors of an image.
    pub fn of(observation: &Observation, config: &FeatureConfig) -> Result<Self, String> {
        match observation {
            Observation::Vector(v) => {
                Ok(PerceptFeatures::Bits(v.iter().map(|&x| x > 0.5).collect()))
            }
            Observation::Image(img) => {
                let picture = Picture::from_dynamic(image::DynamicImage::ImageRgb8(img.clone()));
                let features = extract_picture(&picture, config);
                Ok(PerceptFeatures::Descriptors {
                    dim: features.dim,
                    rows: features.descriptors,
                })
            }
            Observation::Discrete(_) => Err(
                "RLVC perceives images or feature vectors; this task gives a bare state index"
                    .into(),
            ),
        }
    }

    /// D_S(s, f): whether `feature` is present in this percept (squared threshold `eps2`).
    pub fn has(&self, feature: &Feature, eps2: f32) -> bool {
        match (self, feature) {
            (PerceptFeatures::Bits(bits), Feature::Bit(i)) => {
                bits.get(*i).copied().unwrap_or(false)
            }
            (PerceptFeatures::Descriptors { dim, rows }, Feature::Descriptor(d)) => {
                *dim > 0
                    && *dim == d.len()
                    && crate::vision::presence::any_within(rows, *dim, d, eps2)
            }
            _ => false,
        }
    }

    /// Number of local descriptors (bits count as none).
    pub fn descriptor_count(&self) -> usize {
        match self {
            PerceptFeatures::Bits(_) => 0,
            PerceptFeatures::Descriptors { dim, rows } => rows.len() / (*dim).max(1),
        }
    }
}
