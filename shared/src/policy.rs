//! Learned policies of every kind, behind one type, so that evaluation, `vcp act` and `vcp eval`
//! treat all learners alike.

use crate::env::{Action, Observation, TabularPolicy};
use crate::exec::TaskError;
use crate::rljc::RljcModel;
use crate::rlvc::{PerceptFeatures, RlvcModel};
use crate::trees::Forest;
use crate::vapi::VapiModel;
use crate::vision::{AppearanceConfig, FeatureConfig};
use serde::{Deserialize, Serialize};

/// A policy that maps observations to actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Policy {
    /// One action per discrete observation (Q-learning).
    Tabular(TabularPolicy),
    /// A percept classifier and Q over its classes (RLVC).
    Rlvc(RlvcModel),
    /// One Extra-Trees forest per action over raw features (V-API).
    Vapi(VapiModel),
    /// A joint classifier of percepts and continuous actions and Q over its classes (RLJC).
    Rljc(RljcModel),
}

/// Remembers the action of each distinct observation (by content hash): a percept's features
/// are extracted once, however often an episode revisits it.
#[derive(Debug, Default)]
pub struct ActionCache {
    actions: std::collections::HashMap<[u8; 32], Action>,
}

impl ActionCache {
    /// The action of `policy` for `observation`, computed once per distinct observation.
    pub fn act(&mut self, policy: &Policy, observation: &Observation) -> Result<Action, TaskError> {
        if let Policy::Tabular(p) = policy {
            return p.act(observation);
        }
        let key = crate::data::observation_hash(observation);
        if let Some(action) = self.actions.get(&key) {
            return Ok(action.clone());
        }
        let action = policy.act(observation)?;
        self.actions.insert(key, action.clone());
        Ok(action)
    }
}

impl Policy {
    /// The action for `observation`.
    pub fn act(&self, observation: &Observation) -> Result<Action, TaskError> {
        match self {
            Policy::Tabular(p) => p.act(observation),
            Policy::Rlvc(model) => {
                let percept = PerceptFeatures::of(observation, &model.features)
                    .map_err(|e| TaskError::InvalidInput(e.to_string()))?;
                Ok(Action::Discrete(model.act(&percept)))
            }
            Policy::Vapi(model) => model
                .act_on(observation)
                .map(Action::Discrete)
                .map_err(|e| TaskError::InvalidInput(e.to_string())),
            Policy::Rljc(model) => model.act_on(observation),
        }
    }
}

/// Version of the `model.json` format written by this build. Version 2 added the colour layout
/// to image features: a version-1 file, which has none, is read with it switched off.
pub const MODEL_FORMAT_VERSION: u32 = 2;

/// What makes a learned model's parts disagree (a classifier's node out of range, a forest
/// reading another attribute count than the model): found when a model is read from a file or
/// assembled from what was learned. The text says which part and how.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct MalformedModel(pub String);

/// Why a model file could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The file could not be read.
    #[error("cannot read model {path}: {message}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        message: String,
    },
    /// The file is not a model this build understands.
    #[error("model {path} is invalid: {message}")]
    Invalid {
        /// The file.
        path: String,
        /// What is wrong.
        message: String,
    },
}

/// What `model.json` holds for an RLVC run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RlvcModelFile {
    /// Always `"rlvc"`.
    pub kind: String,
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// Number of actions of the task.
    pub n_actions: usize,
    /// The classifier (selected features with their descriptors, the tree) and Q.
    pub model: RlvcModel,
}

/// What `model.json` holds for an RLJC run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RljcModelFile {
    /// Always `"rljc"`.
    pub kind: String,
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// The joint classifier (its features, tree and action box) and Q.
    pub model: RljcModel,
}

/// What `model.json` holds for a V-API run; the forests are files beside it, in the compact
/// Extra-Trees format ([`crate::trees::format`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VapiModelFile {
    /// Always `"vapi"`.
    pub kind: String,
    /// [`MODEL_FORMAT_VERSION`].
    pub format_version: u32,
    /// Number of actions of the task.
    pub n_actions: usize,
    /// How image percepts become features.
    pub features: FeatureConfig,
    /// Floats per feature.
    pub feature_dim: usize,
    /// Q of a featureless percept, per action.
    pub featureless: Vec<f64>,
    /// The forest file of each action, relative to `model.json` (`null`: no forest, the
    /// featureless value for every percept).
    pub forests: Vec<Option<String>>,
}

impl VapiModelFile {
    /// The `model.json` content of `model` and the forest files it names, with their bytes.
    pub fn of(model: &VapiModel) -> (VapiModelFile, Vec<(String, Vec<u8>)>) {
        let mut files = Vec::new();
        let forests = model
            .forests
            .iter()
            .enumerate()
            .map(|(a, forest)| {
                forest.as_ref().map(|f| {
                    let name = format!("q-action-{a}.forest");
                    files.push((name.clone(), f.to_bytes()));
                    name
                })
            })
            .collect();
        let file = VapiModelFile {
            kind: "vapi".into(),
            format_version: MODEL_FORMAT_VERSION,
            n_actions: model.n_actions(),
            features: model.features,
            feature_dim: model.feature_dim,
            featureless: model.featureless.clone(),
            forests,
        };
        (file, files)
    }
}

#[derive(Deserialize)]
struct Header {
    kind: String,
    format_version: u32,
}

/// A `q-learning` model: its Q table (a row of `n_actions` values per state) and greedy policy.
#[derive(Deserialize)]
struct TabularFile {
    n_states: usize,
    n_actions: usize,
    q: Vec<Vec<f64>>,
    policy: Vec<Option<usize>>,
}

impl TabularFile {
    /// The shapes the file declares against the data it holds, so that a damaged table is
    /// refused on load rather than evaluated as if it were whole.
    fn validate(&self) -> Result<(), String> {
        if self.n_actions == 0 || self.n_actions > crate::limits::MAX_ACTIONS {
            return Err(format!(
                "n_actions is {}, expected 1 to {}",
                self.n_actions,
                crate::limits::MAX_ACTIONS
            ));
        }
        if self.q.len() != self.n_states || self.policy.len() != self.n_states {
            return Err(format!(
                "n_states is {} but q has {} rows and policy {} entries",
                self.n_states,
                self.q.len(),
                self.policy.len()
            ));
        }
        if let Some(state) = self.q.iter().position(|row| row.len() != self.n_actions) {
            return Err(format!(
                "q row {state} has {} values for {} actions",
                self.q[state].len(),
                self.n_actions
            ));
        }
        if let Some(state) = self
            .policy
            .iter()
            .position(|action| action.is_some_and(|a| a >= self.n_actions))
        {
            return Err(format!(
                "policy of state {state} is action {}, but there are {} actions",
                self.policy[state].unwrap_or_default(),
                self.n_actions
            ));
        }
        Ok(())
    }
}

/// Parses JSON text into `T`; an error names the key it is about (`q[3]: invalid type …`).
fn parse_json<T: serde::de::DeserializeOwned>(text: &str) -> Result<T, String> {
    serde_path_to_error::deserialize(&mut serde_json::Deserializer::from_str(text)).map_err(|e| {
        let path = e.path().to_string();
        if path == "." {
            e.into_inner().to_string()
        } else {
            format!("`{path}`: {}", e.into_inner())
        }
    })
}

/// Reads a `model.json` (or the `model.json` inside a run directory) of any learner.
pub fn load_model(path: &std::path::Path) -> Result<Policy, ModelError> {
    let file = if path.is_dir() {
        path.join("model.json")
    } else {
        path.to_owned()
    };
    let label = file.display().to_string();
    let invalid = |message: String| ModelError::Invalid {
        path: label.clone(),
        message,
    };
    let text = crate::limits::read_text_bounded(&file, crate::limits::MAX_MODEL_FILE_BYTES)
        .map_err(|e| ModelError::Read {
            path: label.clone(),
            message: e.to_string(),
        })?;
    let header: Header = parse_json(&text).map_err(|e| invalid(format!("not a vcp model: {e}")))?;
    if header.format_version > MODEL_FORMAT_VERSION {
        return Err(invalid(format!(
            "format version {} is newer than this build reads ({MODEL_FORMAT_VERSION}); upgrade vcp",
            header.format_version
        )));
    }
    match header.kind.as_str() {
        "rlvc" => {
            let mut saved: RlvcModelFile = parse_json(&text).map_err(invalid)?;
            if header.format_version < 2 {
                saved.model.features.appearance = AppearanceConfig::off();
            }
            saved.model.validate().map_err(|e| invalid(e.0))?;
            if saved.n_actions != saved.model.q.n_actions() {
                return Err(invalid(format!(
                    "n_actions is {} but Q has {} actions",
                    saved.n_actions,
                    saved.model.q.n_actions()
                )));
            }
            Ok(Policy::Rlvc(saved.model))
        }
        "rljc" => {
            let saved: RljcModelFile = parse_json(&text).map_err(invalid)?;
            saved.model.validate().map_err(|e| invalid(e.0))?;
            Ok(Policy::Rljc(saved.model))
        }
        "vapi" => {
            let mut saved: VapiModelFile = parse_json(&text).map_err(invalid)?;
            if header.format_version < 2 {
                saved.features.appearance = AppearanceConfig::off();
            }
            saved
                .features
                .validate()
                .map_err(|e| invalid(e.to_string()))?;
            if saved.forests.len() != saved.n_actions {
                return Err(invalid(format!(
                    "{} forests for {} actions",
                    saved.forests.len(),
                    saved.n_actions
                )));
            }
            let folder = file.parent().unwrap_or(std::path::Path::new("."));
            let mut forests = Vec::with_capacity(saved.forests.len());
            for name in &saved.forests {
                let Some(name) = name else {
                    forests.push(None);
                    continue;
                };
                // Forest files sit beside model.json: refuse paths that would leave it.
                if name.contains(['/', '\\']) || name.starts_with('.') {
                    return Err(invalid(format!(
                        "forest file name {name:?} is not a plain name"
                    )));
                }
                let path = folder.join(name);
                let bytes = crate::limits::read_bounded(&path, crate::limits::MAX_MODEL_FILE_BYTES)
                    .map_err(|e| ModelError::Read {
                        path: path.display().to_string(),
                        message: e.to_string(),
                    })?;
                forests.push(Some(Forest::from_bytes(&bytes).map_err(|e| {
                    ModelError::Invalid {
                        path: path.display().to_string(),
                        message: e.to_string(),
                    }
                })?));
            }
            let model = VapiModel::new(
                saved.features,
                saved.feature_dim,
                forests,
                saved.featureless,
            )
            .map_err(|e| invalid(e.0))?;
            Ok(Policy::Vapi(model))
        }
        "q-learning" => {
            let saved: TabularFile = parse_json(&text).map_err(invalid)?;
            saved.validate().map_err(invalid)?;
            Ok(Policy::Tabular(TabularPolicy {
                actions: saved.policy,
            }))
        }
        other => Err(invalid(format!("unknown model kind {other:?}"))),
    }
}
