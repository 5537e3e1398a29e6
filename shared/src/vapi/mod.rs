//! V-API — Visual Approximate Policy Iteration (thesis ch. 6; Jodogne & Piater, ECML 2006).
//!
//! Nonparametric approximate policy iteration (Algorithm 6.1) over a fixed batch of
//! interactions: the policy π_k is never tabulated, it is greedy for the approximator Q_k
//! (§6.3.2); evaluating it is modified policy evaluation (Algorithm 6.3), `H` fitted backups
//! toward `r + γ·Q̂(s', π_k(s'))`; the loop stops when the greedy actions agree on every percept
//! of the batch (Algorithm 6.2) or after `K_max` iterations, and returns the best policy
//! measured by evaluation episodes, not merely the last one (API oscillates).
//!
//! The approximator is RETQ (Algorithm 6.6, [`VapiModel`]): one Extra-Trees regressor per
//! action over the *raw features* of percepts — the local descriptors of an image
//! ([`crate::vision`]), or the state vector itself in the non-visual mode — trained with one
//! sample per feature carrying its percept's target; a percept's Q-value is the mean of its
//! features' predictions. Every forest is fitted as [`crate::trees::TreeTask`]s through the
//! executor, with seeds derived from (iteration, backup, action), so a cluster builds the same
//! forests as one machine.

mod learn;
mod model;

pub use learn::{IterationReport, VapiRun, learn, learn_observed};
pub use model::{QError, RawFeatures, VapiModel};

use crate::data::ExplorationKind;
use crate::param_error::ParamError;
use crate::trees::ExtraTreesParams;
use crate::vision::FeatureConfig;
use serde::{Deserialize, Serialize};

/// `[vapi]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VapiParams {
    /// Interactions in the batch, collected once before any policy exists.
    pub interactions: usize,
    /// `"uniform"` (the default) or `"balanced"` (from each view, the action tried fewest times
    /// from it).
    pub exploration: ExplorationKind,
    /// Step cap of an exploration episode (a truncation).
    pub max_episode_steps: usize,
    /// Explore from every state (any cell, place or point) rather than the task's starts; the
    /// evaluation always uses the task's own starts.
    pub exploring_starts: bool,
    /// Discount γ.
    pub discount: f64,
    /// `K_max`: most policy-iteration steps.
    pub iterations: usize,
    /// `H`: fitted backups per policy evaluation.
    pub backups: usize,
    /// Start each evaluation from the previous iteration's Q rather than from 0 (modified
    /// policy iteration's warm start: fewer backups reach the same horizon).
    pub warm_start: bool,
    /// `M`: trees per forest.
    pub trees: usize,
    /// `K`: attributes drawn per node (unset: all of them, Geurts's regression default).
    pub k: Option<usize>,
    /// `n_min`: a node with fewer samples is a leaf.
    pub n_min: usize,
    /// Optional depth bound of the trees.
    pub max_depth: Option<u32>,
    /// Evaluation episodes that measure each iteration's policy to keep the best one (0: keep
    /// the last policy).
    pub selection_episodes: u64,
    /// Step cap of a selection episode.
    pub selection_max_steps: usize,
    /// The local features of image percepts (`[vapi.features]`).
    pub features: FeatureConfig,
}

impl Default for VapiParams {
    fn default() -> Self {
        VapiParams {
            interactions: 2000,
            exploration: ExplorationKind::Uniform,
            max_episode_steps: 20,
            exploring_starts: true,
            discount: 0.9,
            iterations: 10,
            backups: 10,
            warm_start: true,
            trees: 50,
            k: None,
            n_min: 2,
            max_depth: None,
            selection_episodes: 50,
            selection_max_steps: 200,
            features: FeatureConfig::default(),
        }
    }
}

impl VapiParams {
    /// Checks ranges; the error names the offending field and what was expected.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.features.validate()?;
        crate::limits::check_interactions(self.interactions, self.max_episode_steps)?;
        if !(0.0..1.0).contains(&self.discount) {
            return Err(ParamError::new("discount", "a number in [0, 1)"));
        }
        if self.iterations == 0 {
            return Err(ParamError::new("iterations", "at least 1"));
        }
        if self.exploration == ExplorationKind::EpsilonGreedy {
            return Err(ParamError::new(
                "exploration",
                "\"balanced\" or \"uniform\" (V-API collects its batch before any policy exists)",
            ));
        }
        if self.backups == 0 {
            return Err(ParamError::new("backups", "at least 1"));
        }
        if self.trees == 0 {
            return Err(ParamError::new("trees", "at least 1"));
        }
        if self.k == Some(0) {
            return Err(ParamError::new(
                "k",
                "at least 1 (or unset for all attributes)",
            ));
        }
        if self.n_min < 2 {
            return Err(ParamError::new("n_min", "at least 2"));
        }
        if self.selection_max_steps == 0 {
            return Err(ParamError::new("selection_max_steps", "at least 1"));
        }
        use crate::limits::{self as l, at_most};
        let why = "each backup of each iteration fits one forest per action";
        at_most(self.iterations, l::MAX_ITERATIONS, why)
            .map_err(|e| ParamError::new("iterations", e))?;
        at_most(self.backups, l::MAX_ITERATIONS, why).map_err(|e| ParamError::new("backups", e))?;
        at_most(self.trees, l::MAX_TREES, l::TREES_WHY).map_err(|e| ParamError::new("trees", e))?;
        if self.selection_episodes > 0 {
            l::check_episodes(
                ["selection_episodes", "selection_max_steps"],
                (self.selection_episodes, l::MAX_EVALUATION_EPISODES),
                self.selection_max_steps,
                "each selection episode keeps its outcome",
            )?;
        } else {
            at_most(self.selection_max_steps, l::MAX_EPISODE_STEPS, l::STEPS_WHY)
                .map_err(|e| ParamError::new("selection_max_steps", e))?;
        }
        Ok(())
    }

    /// The Extra-Trees parameters of every forest.
    pub fn forest(&self) -> ExtraTreesParams {
        ExtraTreesParams {
            n_trees: self.trees,
            k: self.k,
            n_min: self.n_min,
            max_depth: self.max_depth,
        }
    }
}

#[cfg(test)]
mod tests;
