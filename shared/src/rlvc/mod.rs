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
mod refining;
mod select;
mod separability;

pub use classifier::{FeatureTree, Node, PerceptClassifier};
pub use composite::{Composite, OccurrenceMemo, Occurrences, draw_composites};
pub use learn::{
    ExtractFeatures, PerceptData, RlvcModel, RlvcRun, StageReport, StopReason, calibrated_features,
    features_of, learn, learn_observed,
};
pub(crate) use learn::{
    candidates, check_descriptor_lengths, check_features, features_taking_views, midpoint_cuts,
};
pub use percepts::{Feature, PerceptError, PerceptFeatures};
pub use refining::Run;
pub(crate) use refining::{Refining, UnitSamples};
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

refinement_params! {
    /// `[rlvc]` in a job file.
    pub struct RlvcParams {
        /// Interactions per database.
        pub interactions: usize = 5000,
        /// Step cap of an exploration episode (a truncation).
        pub max_episode_steps: usize = 20,
        /// `"once"` or `"each-stage"`.
        pub refresh: Refresh = Refresh::Once,
        /// `"uniform"` (the default), `"balanced"` or `"epsilon-greedy"`.
        pub exploration: ExplorationKind = ExplorationKind::Uniform,
        /// ε of ε-greedy exploration.
        pub epsilon: f64 = 0.1,
        refinement {
            table: "rlvc",
            classes: "visual classes",
            tested: "(class, action)",
            tests: "a t-test per (class, action), as the thesis; `\"f-test\"`: one test per \
                    class, its actions pooled",
        }
        /// Candidates per scoring task.
        pub candidates_per_task: usize = 100,
        /// Compaction (thesis §5.1, Algorithm 5.2): after every stage's solve, merge the classes
        /// whose Q agree, re-map the database and solve again. The classifier becomes a reduced
        /// ordered decision diagram, in which a class can be a union of tree leaves.
        pub compaction: bool = false,
        /// Compaction merges two classes when their Q(class, a) differ by at most this for every
        /// action a.
        pub merge_tolerance: f64 = 1e-3,
        /// Composite features (thesis §5.2, Algorithms 5.3–5.4): in an aliased class where no
        /// primitive feature is significant, score composites of two features found at a given
        /// offset from each other. Image percepts only (their keypoints have positions).
        pub composites: bool = false,
        /// Composites drawn per scoring unit ((class, action), or class with the F-test) at a
        /// stage that needs them.
        pub composite_pairs: usize = 200,
        /// τ of the composites drawn: how far, in pixels, an observed offset may be from δ.
        pub composite_tolerance: f32 = 2.0,
        /// The visual features of image percepts (`[rlvc.features]`).
        pub features: FeatureConfig = FeatureConfig::default(),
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

/// Declares a refinement learner's parameter `table` (`[rlvc]`, `[rljc]`), its `Default` and
/// its `checked`: the learner's own keys, each with its default, around the settings of the
/// refinement loop both learners share, which are declared here once, in the learner's words
/// (the `classes` it refines, the unit `tested`, and what its `tests` are). A macro rather than a nested struct: serde's
/// `flatten` would lose `deny_unknown_fields`, which names a misspelt key. Keys keep their
/// order, so a resolved job reads the same.
macro_rules! refinement_params {
    (
        $(#[$doc:meta])*
        pub struct $name:ident {
            $(
                $(#[$before_doc:meta])*
                pub $before:ident: $before_type:ty = $before_default:expr,
            )*
            refinement {
                table: $table:literal,
                classes: $classes:literal,
                tested: $tested:literal,
                tests: $tests:literal $(,)?
            }
            $(
                $(#[$after_doc:meta])*
                pub $after:ident: $after_type:ty = $after_default:expr,
            )*
        }
    ) => {
        $(#[$doc])*
        #[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            $($(#[$before_doc])* pub $before: $before_type,)*
            /// Explore from every state (any cell, place or point) rather than the task's starts;
            /// the evaluation always uses the task's own starts.
            pub exploring_starts: bool,
            /// Discount γ.
            pub discount: f64,
            /// Stop after this many refinement stages.
            pub max_stages: usize,
            #[doc = concat!("Stop refining once there are this many ", $classes, ".")]
            pub max_classes: usize,
            /// Significance level α of the test that accepts a split.
            pub alpha: f64,
            #[doc = concat!("`\"welch\"` (the default) or `\"student\"`: ", $tests, ".")]
            pub test: $crate::rlvc::SignificanceTest,
            #[doc = concat!(
                "Fewest samples of a ", $tested, " to test it, and of each side of a split."
            )]
            pub min_samples: usize,
            #[doc = concat!(
                "A ", $tested, " is aliased when the variance of its residuals exceeds this."
            )]
            pub alias_variance: f64,
            #[doc = concat!(
                "Most perceptual candidates (bits and descriptors, near-duplicates within ε ",
                "merged) scored per ", $tested, "; value thresholds come on top."
            )]
            pub candidate_budget: usize,
            /// Threshold candidates `[x_i < t]` per real value (an image's colour layout, a
            /// vector percept's components), at evenly spaced quantiles of the values observed;
            /// 0: none.
            pub thresholds_per_value: usize,
            $($(#[$after_doc])* pub $after: $after_type,)*
        }

        impl Default for $name {
            fn default() -> Self {
                $name {
                    $($before: $before_default,)*
                    exploring_starts: true,
                    discount: 0.9,
                    max_stages: 50,
                    max_classes: 500,
                    alpha: 0.05,
                    test: $crate::rlvc::SignificanceTest::Welch,
                    min_samples: 5,
                    alias_variance: 1e-12,
                    candidate_budget: 500,
                    thresholds_per_value: 15,
                    $($after: $after_default,)*
                }
            }
        }

        impl $name {
            /// The parameters as the learner takes them: [`Self::validate`]d, an error naming
            /// the key within its table.
            pub(crate) fn checked(&self) -> Result<(), $crate::learn_error::LearnError> {
                use $crate::learn_error::LearnError;
                self.validate()
                    .map_err(|invalid| LearnError::parameter($table, invalid))
            }
        }
    };
}
pub(crate) use refinement_params;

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
