//! RLJC — Reinforcement Learning of Joint Classes (thesis ch. 7; Jodogne & Piater, ECML 2006):
//! visual control with continuous actions.
//!
//! RLVC ([`crate::rlvc`]) discretises the percepts and keeps a finite set of actions; RLJC
//! discretises the joint space of percepts and actions. A [`JointClassifier`] is a tree whose
//! tests bear on the percept (RLVC's perceptual features) or on the action (thresholds
//! `[a_i < t]` on a component of a box action space); each leaf, a joint class, carries one
//! value Q. The value of a percept is the best Q among the leaves compatible with it
//! (Algorithm 7.2), and the greedy action lies in the best leaf's action box (Algorithms
//! 7.3–7.4), where a parabola through the Q of the box and of its neighbours peaks. Q is
//! learned by sample-based value iteration on the joint classes (Algorithm 7.5); a class
//! whose Bellman residuals spread is aliased and is split by the perceptual or action feature
//! that explains the spread best, if the t-test finds it significant (Algorithms 7.6–7.7).
//! [`learn_observed`] repeats until no class is aliased or no significant feature remains.
//!
//! Candidate scoring runs as [`ScoreJointCandidates`] tasks and feature extraction as RLVC's
//! extraction tasks, through an [`crate::exec::Executor`]: one machine or a cluster give the
//! same model.

mod classifier;
mod learn;
mod select;

pub use classifier::{ActionBox, CompatibleLeaf, JointClassifier, JointFeature};
pub use learn::{
    Greedy, JointSample, JointSolution, JointStageReport, RljcModel, RljcRun, learn_observed,
    solve_joint_classes,
};
pub use select::ScoreJointCandidates;

use crate::param_error::ParamError;
use crate::rlvc::{refinement_of, refinement_params};
use crate::vision::FeatureConfig;

refinement_params! {
    /// `[rljc]` in a job file.
    pub struct RljcParams {
        /// Interactions in the database (collected once, actions drawn uniformly from the box).
        pub interactions: usize = 5000,
        /// Step cap of an exploration episode (a truncation).
        pub max_episode_steps: usize = 20,
        refinement {
            table: "rljc",
            classes: "joint classes",
            tested: "joint class",
            tests: "the two-sample t-test per joint class",
        }
        /// Threshold candidates `[a_i < t]` per action component, at midpoints of the actions
        /// observed in the class; 0: no action split (RLVC's classes over one action box).
        pub action_thresholds: usize = 31,
        /// The first joint classifier cuts each action component into this many equal parts
        /// (component by component; a missing entry: 1), as RLVC starts from a finite set of
        /// actions: refinement then splits percepts and parts from there. Empty: one joint class
        /// over the whole box (the thesis's start).
        pub initial_action_parts: Vec<usize> = Vec::new(),
        /// A perceptual split divides the percepts of the joint class's whole percept region,
        /// every box of actions it holds (as RLVC's split of a class holds for every action), at
        /// most one per region and stage; the joint classes a view is compatible with then always
        /// share one set of percepts. Off: the thesis's split of the one joint class.
        pub shared_percept_splits: bool = false,
        /// Candidates per scoring task.
        pub candidates_per_task: usize = 100,
        /// The visual features of image percepts (`[rljc.features]`).
        pub features: FeatureConfig = FeatureConfig::default(),
    }
}

impl RljcParams {
    /// Checks ranges; the error names the offending field and what was expected.
    pub fn validate(&self) -> Result<(), ParamError> {
        self.features.validate()?;
        if self.test.per_class() {
            return Err(ParamError::new(
                "test",
                "\"welch\" or \"student\": a joint class has no actions to group its residuals by",
            ));
        }
        if self.action_thresholds > 1000 {
            return Err(ParamError::new("action_thresholds", "at most 1000"));
        }
        if let Some(&parts) = self
            .initial_action_parts
            .iter()
            .find(|&&k| !(1..=64).contains(&k))
        {
            return Err(ParamError::new(
                "initial_action_parts",
                format!("parts per action component in 1..=64, not {parts}"),
            ));
        }
        let initial_classes = self
            .initial_action_parts
            .iter()
            .try_fold(1usize, |n, &k| n.checked_mul(k))
            .unwrap_or(usize::MAX);
        if initial_classes > self.max_classes {
            return Err(ParamError::new(
                "initial_action_parts",
                format!(
                    "at most max_classes ({}) joint classes in all, not {initial_classes}",
                    self.max_classes
                ),
            ));
        }
        refinement_of!(
            self,
            tested: "a joint class",
            stage_work: "re-solves Q and scores candidates",
            class_growth: "each percept's compatible leaves grow with the joint classes",
            scored_against: "every sample of its joint class"
        )
        .check()
    }
}

#[cfg(test)]
mod tests;
