//! RETQ, the Raw Extra-Tree Q approximator (Algorithm 6.6): one regression forest per action
//! over the raw features of percepts; a percept's Q-value is the mean over its features.

use crate::env::Observation;
use crate::policy::MalformedModel;
use crate::rlvc::{PerceptError, PerceptFeatures};
use crate::trees::{Forest, ForestKind, TreesError};
use crate::vision::FeatureConfig;
use serde::{Deserialize, Serialize};

/// `G_R(s)`: the raw feature vectors of one percept, row-major.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RawFeatures {
    /// Floats per feature.
    pub dim: usize,
    /// `len() / dim` features of `dim` floats.
    pub rows: Vec<f32>,
}

impl RawFeatures {
    /// The raw features of an observation: an image's local descriptors with its colour layout
    /// (by `config`, see [`RawFeatures::from_percept`]), or a state vector as its single
    /// feature (the non-visual mode).
    pub fn of(
        observation: &Observation,
        config: &FeatureConfig,
    ) -> Result<RawFeatures, PerceptError> {
        match observation {
            Observation::Vector(v) => Ok(RawFeatures {
                dim: v.len(),
                rows: v.clone(),
            }),
            Observation::Image(_) => Ok(Self::from_percept(&PerceptFeatures::of(
                observation,
                config,
            )?)),
            Observation::Discrete(_) => Err(PerceptError::VapiStateIndex),
        }
    }

    /// From an RLVC percept's features. An image's colour layout is appended to each of its
    /// descriptors, so that trees can split on the whole view's appearance as well as on a
    /// patch's, and a view without any local feature has one row: zeros where a descriptor
    /// would be, then its layout (no SIFT descriptor is all zeros, so trees can tell the two
    /// kinds apart). A vector percept is its single feature.
    pub fn from_percept(features: &PerceptFeatures) -> RawFeatures {
        match features {
            PerceptFeatures::Vector(v) => RawFeatures {
                dim: v.len(),
                rows: v.clone(),
            },
            PerceptFeatures::Descriptors {
                dim,
                rows,
                appearance,
                ..
            } => {
                if appearance.is_empty() {
                    return RawFeatures {
                        dim: *dim,
                        rows: rows.clone(),
                    };
                }
                let blank = vec![0.0; *dim];
                let local: Vec<&[f32]> = if rows.is_empty() || *dim == 0 {
                    vec![&blank]
                } else {
                    rows.chunks_exact(*dim).collect()
                };
                RawFeatures {
                    dim: dim + appearance.len(),
                    rows: local
                        .into_iter()
                        .flat_map(|row| row.iter().chain(appearance).copied())
                        .collect(),
                }
            }
        }
    }

    /// Number of features.
    pub fn len(&self) -> usize {
        self.rows.len().checked_div(self.dim).unwrap_or(0)
    }

    /// Whether the percept has no feature at all (then its Q is the per-action fallback).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The features, one slice each.
    pub fn iter(&self) -> impl Iterator<Item = &[f32]> {
        self.rows.chunks_exact(self.dim.max(1)).take(self.len())
    }
}

/// A V-API model: Q(s, a) = mean over the features v of s of `forests[a](v)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ModelWire", into = "ModelWire")]
pub struct VapiModel {
    /// How image percepts become features (ignored for state vectors).
    pub features: FeatureConfig,
    /// Floats per feature the forests read.
    pub feature_dim: usize,
    /// One regression forest per action; `None` for an action no featured sample tried (its Q
    /// is then its `featureless` value for every percept).
    pub forests: Vec<Option<Forest>>,
    /// Q of a percept without any feature, per action: the mean target of such percepts in the
    /// last training set (0 if there were none).
    pub featureless: Vec<f64>,
}

impl VapiModel {
    /// Joins per-action forests, checking that they agree on the input size.
    pub fn new(
        features: FeatureConfig,
        feature_dim: usize,
        forests: Vec<Option<Forest>>,
        featureless: Vec<f64>,
    ) -> Result<VapiModel, MalformedModel> {
        if forests.is_empty() {
            return Err(MalformedModel(
                "a V-API model needs one forest per action, got none".into(),
            ));
        }
        if featureless.len() != forests.len() {
            return Err(MalformedModel(format!(
                "{} featureless values for {} actions",
                featureless.len(),
                forests.len()
            )));
        }
        if let Some(v) = featureless.iter().find(|v| !v.is_finite()) {
            return Err(MalformedModel(format!("a featureless Q-value is {v}")));
        }
        if !(1..=crate::trees::data::MAX_FEATURES).contains(&feature_dim) {
            return Err(MalformedModel(format!(
                "feature_dim is {feature_dim}, not between 1 and {}",
                crate::trees::data::MAX_FEATURES
            )));
        }
        let dim = feature_dim;
        for (a, forest) in forests.iter().enumerate() {
            let Some(forest) = forest else { continue };
            if forest.kind() != ForestKind::Regression {
                return Err(MalformedModel(format!(
                    "the forest of action {a} is not a regression forest"
                )));
            }
            if forest.n_features() != dim {
                return Err(MalformedModel(format!(
                    "the forest of action {a} reads {} attributes, the model {dim}",
                    forest.n_features()
                )));
            }
        }
        Ok(VapiModel {
            features,
            feature_dim,
            forests,
            featureless,
        })
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.forests.len()
    }

    /// Q(s, action) for a percept's raw features.
    pub fn q(&self, raw: &RawFeatures, action: usize) -> Result<f64, QError> {
        let forest = self.forests.get(action).ok_or(QError::NoSuchAction {
            action,
            n_actions: self.n_actions(),
        })?;
        if !raw.is_empty() && raw.dim != self.feature_dim {
            return Err(QError::FeatureLength {
                percept: raw.dim,
                model: self.feature_dim,
            });
        }
        let Some(forest) = forest.as_ref().filter(|_| !raw.is_empty()) else {
            return Ok(self.featureless[action]);
        };
        let mut sum = 0.0;
        for row in raw.iter() {
            sum += forest.predict_row(row)?;
        }
        Ok(sum / raw.len() as f64)
    }

    /// Q(s, a) for every action.
    pub fn q_values(&self, raw: &RawFeatures) -> Result<Vec<f64>, QError> {
        (0..self.n_actions()).map(|a| self.q(raw, a)).collect()
    }

    /// The greedy action for a percept's raw features (lowest index among ties).
    pub fn act(&self, raw: &RawFeatures) -> Result<usize, QError> {
        Ok(greedy(&self.q_values(raw)?))
    }

    /// The greedy action for an observation.
    pub fn act_on(&self, observation: &Observation) -> Result<usize, QError> {
        self.act(&RawFeatures::of(observation, &self.features)?)
    }
}

/// Why a V-API model gives no Q-value for a percept.
#[derive(Debug, thiserror::Error)]
pub enum QError {
    /// The action is not one of the model's.
    #[error("action {action} of {n_actions}")]
    NoSuchAction {
        /// The action asked for.
        action: usize,
        /// The model's actions.
        n_actions: usize,
    },
    /// The percept's features are not as long as those the forests read.
    #[error("the percept's features have {percept} floats, the model reads {model}")]
    FeatureLength {
        /// Floats per feature of the percept.
        percept: usize,
        /// Floats per feature the model reads.
        model: usize,
    },
    /// A forest could not predict.
    #[error("{0}")]
    Forest(#[from] TreesError),
    /// The observation has no features (a bare state index).
    #[error(transparent)]
    Percept(#[from] PerceptError),
}

/// The index of the largest value, the lowest among ties (0 for an empty slice).
pub(crate) fn greedy(values: &[f64]) -> usize {
    let mut best = 0;
    for (a, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = a;
        }
    }
    best
}

/// The serde form of [`VapiModel`]: forests in their compact binary format.
#[derive(Serialize, Deserialize)]
struct ModelWire {
    features: FeatureConfig,
    feature_dim: usize,
    forests: Vec<Option<Vec<u8>>>,
    featureless: Vec<f64>,
}

impl From<VapiModel> for ModelWire {
    fn from(model: VapiModel) -> ModelWire {
        ModelWire {
            features: model.features,
            feature_dim: model.feature_dim,
            forests: model
                .forests
                .iter()
                .map(|f| f.as_ref().map(Forest::to_bytes))
                .collect(),
            featureless: model.featureless,
        }
    }
}

impl TryFrom<ModelWire> for VapiModel {
    type Error = MalformedModel;
    fn try_from(wire: ModelWire) -> Result<VapiModel, MalformedModel> {
        let forests = wire
            .forests
            .iter()
            .enumerate()
            .map(|(a, bytes)| {
                bytes
                    .as_deref()
                    .map(Forest::from_bytes)
                    .transpose()
                    .map_err(|e| MalformedModel(format!("forest of action {a}: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        VapiModel::new(wire.features, wire.feature_dim, forests, wire.featureless)
    }
}
