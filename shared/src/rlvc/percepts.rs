//! What RLVC perceives of a percept: the components of a vector percept, or the local visual
//! descriptors and the global colour layout of an image; and the tests D_S(s, f) over them —
//! presence of a bit or of a descriptor, and thresholds `[x_i < t]` on real values (thesis
//! §4.1.2, general perceptual features).

use super::composite::Composite;
use crate::env::Observation;
use crate::policy::MalformedModel;
use crate::vision::{FeatureConfig, Picture, colour_layout, extract_picture};
use serde::{Deserialize, Serialize};

/// The features of one percept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PerceptFeatures {
    /// A vector percept's components: bit `i` is set when `x_i > 0.5`; thresholds test `x_i`.
    Vector(Vec<f32>),
    /// An image: local descriptors, `rows.len() / dim` of them (a descriptor feature is present
    /// when one of them lies within ε of it), and its global colour layout.
    Descriptors {
        /// Floats per descriptor.
        dim: usize,
        /// Row-major descriptors.
        rows: Vec<f32>,
        /// Where each descriptor's keypoint is, `[x, y]` in the image's pixels (row `i`'s at
        /// `positions[i]`): what composite features ([`super::composite`]) measure offsets
        /// between.
        positions: Vec<[f32; 2]>,
        /// The view's colour layout ([`crate::vision::appearance`]; empty when off): what
        /// threshold features test.
        appearance: Vec<f32>,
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
    /// Real value `index` of the percept (a vector's component, an image's colour layout) is
    /// below `threshold`.
    Below {
        /// Which value.
        index: usize,
        /// The threshold t of `[x_index < t]`.
        threshold: f32,
    },
    /// Two components (descriptors or composites) found at a given offset from each other
    /// (thesis §5.2).
    Composite(Box<Composite>),
}

impl Feature {
    /// Checks what a hand-edited file can get wrong in a feature.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        match self {
            Feature::Below { threshold, .. } if !threshold.is_finite() => Err(MalformedModel(
                format!("threshold {threshold} is not a finite number"),
            )),
            Feature::Descriptor(d) if d.iter().any(|x| !x.is_finite()) => Err(MalformedModel(
                "a descriptor holds a value that is not a finite number".into(),
            )),
            Feature::Composite(c) => c.validate(),
            _ => Ok(()),
        }
    }

    /// What this test asks of `percept`, with what the percept has, for explanations
    /// (`vcp act -v`); `config` names an image's values.
    pub fn explain(&self, percept: &PerceptFeatures, config: &FeatureConfig) -> String {
        let value = |i: usize| {
            percept
                .values()
                .get(i)
                .map_or("none".to_string(), |x| format!("{x:.4}"))
        };
        match self {
            Feature::Bit(i) => format!("bit {i} set (x_{i} = {})", value(*i)),
            Feature::Descriptor(d) => format!(
                "a descriptor within ε of the feature's ({}), among the percept's {}",
                super::composite::descriptor_name(d),
                percept.descriptor_count()
            ),
            Feature::Below { index, threshold } => {
                let name = match percept {
                    PerceptFeatures::Vector(_) => format!("x_{index}"),
                    PerceptFeatures::Descriptors { .. } => config.appearance.describe(*index),
                };
                format!("{name} < {threshold:.4} (it is {})", value(*index))
            }
            Feature::Composite(c) => {
                let eps2 = config.epsilon() * config.epsilon();
                let found = percept.occurrences(self, eps2);
                let at = match found.first() {
                    Some([x, y]) => format!(", found at ({x:.1}, {y:.1})"),
                    None => String::new(),
                };
                format!(
                    "the composite {}{at}{}",
                    c.summary(),
                    if found.len() > 1 {
                        format!(" and {} more places", found.len() - 1)
                    } else {
                        String::new()
                    }
                )
            }
        }
    }
}

/// An observation a learner of percepts cannot perceive: a bare state index (a gridworld's)
/// has no features to tell states apart by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PerceptError {
    /// RLVC was shown a state index.
    #[error("RLVC perceives images or feature vectors; this task gives a bare state index")]
    RlvcStateIndex,
    /// V-API was shown a state index.
    #[error(
        "V-API perceives images or state vectors; this task gives a bare state index \
         (use q-learning)"
    )]
    VapiStateIndex,
}

impl PerceptFeatures {
    /// The features of an observation: a vector's components, an image's descriptors and colour
    /// layout.
    pub fn of(observation: &Observation, config: &FeatureConfig) -> Result<Self, PerceptError> {
        match observation {
            Observation::Vector(v) => Ok(PerceptFeatures::Vector(v.clone())),
            Observation::Image(img) => {
                let picture = Picture::from_dynamic(image::DynamicImage::ImageRgb8(img.clone()));
                let features = extract_picture(&picture, config);
                Ok(PerceptFeatures::Descriptors {
                    dim: features.dim,
                    rows: features.descriptors,
                    positions: features.keypoints.iter().map(|k| [k.x, k.y]).collect(),
                    appearance: colour_layout(img, &config.appearance),
                })
            }
            Observation::Discrete(_) => Err(PerceptError::RlvcStateIndex),
        }
    }

    /// D_S(s, f): whether `feature` is present in this percept (squared threshold `eps2`).
    pub fn has(&self, feature: &Feature, eps2: f32) -> bool {
        match (self, feature) {
            (PerceptFeatures::Vector(values), Feature::Bit(i)) => {
                values.get(*i).is_some_and(|&x| x > 0.5)
            }
            (PerceptFeatures::Descriptors { dim, rows, .. }, Feature::Descriptor(d)) => {
                *dim > 0
                    && *dim == d.len()
                    && crate::vision::presence::any_within(rows, *dim, d, eps2)
            }
            (PerceptFeatures::Descriptors { .. }, Feature::Composite(_)) => {
                !self.occurrences(feature, eps2).is_empty()
            }
            // A value the percept does not have (a file made for another task) is not below.
            (_, Feature::Below { index, threshold }) => {
                self.values().get(*index).is_some_and(|&x| x < *threshold)
            }
            _ => false,
        }
    }

    /// The real values threshold features test: a vector's components, an image's colour
    /// layout.
    pub fn values(&self) -> &[f32] {
        match self {
            PerceptFeatures::Vector(values) => values,
            PerceptFeatures::Descriptors { appearance, .. } => appearance,
        }
    }

    /// Number of local descriptors (a vector's components count as none).
    pub fn descriptor_count(&self) -> usize {
        match self {
            PerceptFeatures::Vector(_) => 0,
            PerceptFeatures::Descriptors { dim, rows, .. } => rows.len() / (*dim).max(1),
        }
    }
}
