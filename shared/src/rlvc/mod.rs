//! RLVC — Reinforcement Learning of Visual Classes (thesis ch. 4; Jodogne & Piater 2005, 2007).
//!
//! A percept classifier (a tree of feature-presence tests, [`PerceptClassifier`]) turns percepts
//! into visual classes; the interactions mapped through it give a finite MDP, estimated by
//! frequencies and solved by value iteration; a class whose Bellman residuals spread is aliased
//! and is split by the feature that best explains the spread, if a significance test finds it significant.
//! [`learn`] repeats until no class is aliased or no significant feature remains.
//!
//! Features are bits or real values of vector percepts (the binary gridworld, car-on-the-hill's
//! (p, s)), or local visual descriptors and the global colour layout of image percepts
//! ([`crate::vision`]): presence tests for bits and descriptors, thresholds `[x_i < t]` for
//! real values. Where no primitive feature is significant in an aliased class, composite
//! features ([`composite`], thesis §5.2) test how such features are arranged. Candidate scoring runs as [`ScoreCandidates`] tasks
//! through an [`crate::exec::Executor`], and feature extraction as [`ExtractFeatures`] tasks.

pub mod bdd;
mod classifier;
pub mod composite;
mod learn;
mod percepts;
mod select;
mod separability;

pub use classifier::{Node, PerceptClassifier};
pub(crate) use classifier::{split_leaf, validate_nodes};
pub use composite::{Composite, OccurrenceMemo, Occurrences, draw_composites};
pub use learn::{
    ExtractFeatures, PerceptData, RlvcModel, RlvcRun, StageReport, StopReason, calibrated_features,
    features_of, learn, learn_observed,
};
pub(crate) use learn::{candidates, features_taking_views, midpoint_cuts};
pub use percepts::{Feature, PerceptError, PerceptFeatures};
pub use select::{
    CandidateScore, Moments, PerceptSet, ScoreCandidates, SignificanceTest, better, f_test_p_value,
    t_test_p_value,
};
pub(crate) use select::{PerceptPresence, SplitScorer, check_sample_percepts};
pub use separability::{IdenticalViews, ViewCheck, check_views};

pub use crate::data::ExplorationKind;
use crate::param_error::ParamError;
use crate::vision::FeatureConfig;
use serde::{Deserialize, Serialize};

/// Whether the interaction database is collected once or anew at each stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Refresh {
    /// One database for the whole run.
    Once,
    /// A new database at every stage, explored with the current policy.
    EachStage,
}

/// `[rlvc]` in a job file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RlvcParams {
    /// Interactions per database.
    pub interactions: usize,
    /// Step cap of an exploration episode (a truncation).
    pub max_episode_steps: usize,
    /// `"once"` or `"each-stage"`.
    pub refresh: Refresh,
    /// `"uniform"` (the default), `"balanced"` or `"epsilon-greedy"`.
    pub exploration: ExplorationKind,
    /// ε of ε-greedy exploration.
    pub epsilon: f64,
    /// Explore from every state (any cell, place or point) rather than the task's starts; the
    /// evaluation always uses the task's own starts.
    pub exploring_starts: bool,
    /// Discount γ of the mapped MDP.
    pub discount: f64,
    /// Stop after this many refinement stages.
    pub max_stages: usize,
    /// Stop refining once there are this many visual classes.
    pub max_classes: usize,
    /// Significance level α of the significance test.
    pub alpha: f64,
    /// `"welch"` (the default) or `"student"`: a t-test per (class, action), as the thesis;
    /// `"f-test"`: one test per class, its actions pooled.
    pub test: SignificanceTest,
    /// Fewest samples of a (class, action) to test it, and of each side of a split.
    pub min_samples: usize,
    /// A (class, action) is aliased when the variance of its residuals exceeds this.
    pub alias_variance: f64,
    /// Most candidate features scored per (class, action), drawn at random, near-duplicates merged.
    pub candidate_budget: usize,
    /// Threshold candidates `[x_i < t]` per real value (an image's colour layout, a vector
    /// percept's components), at evenly spaced quantiles of the values observed; 0: none.
    pub thresholds_per_value: usize,
    /// Candidates per scoring task.
    pub candidates_per_task: usize,
    /// Compaction (thesis §5.1, Algorithm 5.2): after every stage's solve, merge the classes
    /// whose Q agree, re-map the database and solve again. The classifier becomes a reduced
    /// ordered decision diagram, in which a class can be a union of tree leaves.
    pub compaction: bool,
    /// Compaction merges two classes when their Q(class, a) differ by at most this for every
    /// action a.
    pub merge_tolerance: f64,
    /// Composite features (thesis §5.2, Algorithms 5.3–5.4): in an aliased class where no
    /// primitive feature is significant, score composites of two features found at a given
    /// offset from each other. Image percepts only (their keypoints have positions).
    pub composites: bool,
    /// Composites drawn per scoring unit ((class, action), or class with the F-test) at a
    /// stage that needs them.
    pub composite_pairs: usize,
    /// τ of the composites drawn: how far, in pixels, an observed offset may be from δ.
    pub composite_tolerance: f32,
    /// The visual features of image percepts (`[rlvc.features]`).
    pub features: FeatureConfig,
}

impl Default for RlvcParams {
    fn default() -> Self {
        RlvcParams {
            interactions: 5000,
            max_episode_steps: 20,
            refresh: Refresh::Once,
            exploration: ExplorationKind::Uniform,
            epsilon: 0.1,
            exploring_starts: true,
            discount: 0.9,
            max_stages: 50,
            max_classes: 500,
            alpha: 0.05,
            test: SignificanceTest::Welch,
            min_samples: 5,
            alias_variance: 1e-12,
            candidate_budget: 500,
            thresholds_per_value: 15,
            candidates_per_task: 100,
            compaction: false,
            merge_tolerance: 1e-3,
            composites: false,
            composite_pairs: 200,
            composite_tolerance: 2.0,
            features: FeatureConfig::default(),
        }
    }
}

impl RlvcParams {
    /// Checks ranges; the error names the offending field and what was expected.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.features.validate()?;
        if !(0.0..=1.0).contains(&self.epsilon) {
            return Err(ParamError::new("epsilon", "a probability in [0, 1]"));
        }
        if !(self.merge_tolerance >= 0.0 && self.merge_tolerance.is_finite()) {
            return Err(ParamError::new("merge_tolerance", "a non-negative number"));
        }
        if !(self.composite_tolerance.is_finite() && self.composite_tolerance >= 0.0) {
            return Err(ParamError::new(
                "composite_tolerance",
                "a distance ≥ 0, in pixels",
            ));
        }
        if self.composite_pairs == 0 {
            return Err(ParamError::new("composite_pairs", "at least 1"));
        }
        crate::limits::at_most(
            self.composite_pairs,
            crate::limits::MAX_CANDIDATES,
            "each composite drawn is scored against every percept of its (class, action)",
        )
        .map_err(|e| ParamError::new("composite_pairs", e))?;
        refinement_of!(
            self,
            tested: "a (class, action)",
            stage_work: "re-solves the mapped MDP and scores candidates",
            class_growth: "Q and the samples of each (class, action) grow with classes × actions",
            scored_against: "every percept of its (class, action)"
        )
        .check()
    }
}

/// The [`Refinement`] of a learner's parameters `$params`, whose shared settings bear the same
/// names, with the learner's own words for what it tests and what its work grows with.
macro_rules! refinement_of {
    ($params:expr, $($words:ident: $text:expr),+) => {
        $crate::rlvc::Refinement {
            interactions: $params.interactions,
            max_episode_steps: $params.max_episode_steps,
            discount: $params.discount,
            max_stages: $params.max_stages,
            max_classes: $params.max_classes,
            alpha: $params.alpha,
            min_samples: $params.min_samples,
            alias_variance: $params.alias_variance,
            candidate_budget: $params.candidate_budget,
            candidates_per_task: $params.candidates_per_task,
            thresholds_per_value: $params.thresholds_per_value,
            $($words: $text),+
        }
    };
}
pub(crate) use refinement_of;

/// The refinement settings RLVC and RLJC share, checked the same way; each learner names what
/// it tests and what its work grows with.
pub(crate) struct Refinement {
    pub interactions: usize,
    pub max_episode_steps: usize,
    pub discount: f64,
    pub max_stages: usize,
    pub max_classes: usize,
    pub alpha: f64,
    pub min_samples: usize,
    pub alias_variance: f64,
    pub candidate_budget: usize,
    pub candidates_per_task: usize,
    pub thresholds_per_value: usize,
    /// What a significance test is run on: "a (class, action)", "a joint class".
    pub tested: &'static str,
    /// What a stage does besides splitting.
    pub stage_work: &'static str,
    /// What grows with the classes.
    pub class_growth: &'static str,
    /// What each candidate is scored against.
    pub scored_against: &'static str,
}

impl Refinement {
    /// The first setting out of its range, named.
    pub fn check(&self) -> Result<(), ParamError> {
        use crate::limits::{self as l, at_most};
        l::check_interactions(self.interactions, self.max_episode_steps)?;
        if !(0.0..1.0).contains(&self.discount) {
            return Err(ParamError::new("discount", "a number in [0, 1)"));
        }
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return Err(ParamError::new("alpha", "a level in (0, 1)"));
        }
        if self.min_samples < 2 {
            return Err(ParamError::new("min_samples", "at least 2"));
        }
        if !(self.alias_variance >= 0.0 && self.alias_variance.is_finite()) {
            return Err(ParamError::new("alias_variance", "a non-negative number"));
        }
        if self.candidate_budget == 0 || self.candidates_per_task == 0 {
            return Err(ParamError::new(
                "candidate_budget",
                "at least 1 (and candidates_per_task too)",
            ));
        }
        if self.thresholds_per_value > 1000 {
            return Err(ParamError::new("thresholds_per_value", "at most 1000"));
        }
        if self.max_classes < 1 {
            return Err(ParamError::new("max_classes", "at least 1"));
        }
        let stage = format!("each stage {}", self.stage_work);
        at_most(self.max_stages, l::MAX_STAGES, &stage)
            .map_err(|e| ParamError::new("max_stages", e))?;
        at_most(self.max_classes, l::MAX_CLASSES, self.class_growth)
            .map_err(|e| ParamError::new("max_classes", e))?;
        let samples = format!(
            "{} cannot have more samples than the database has interactions",
            self.tested
        );
        at_most(self.min_samples, self.interactions, &samples)
            .map_err(|e| ParamError::new("min_samples", e))?;
        let scored = format!("each candidate is scored against {}", self.scored_against);
        at_most(self.candidate_budget, l::MAX_CANDIDATES, &scored)
            .map_err(|e| ParamError::new("candidate_budget", e))?;
        at_most(self.candidates_per_task, l::MAX_CANDIDATES, &scored)
            .map_err(|e| ParamError::new("candidates_per_task", e))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests;
