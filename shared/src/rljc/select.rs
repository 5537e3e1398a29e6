//! Feature selection of RLJC (Algorithm 7.7): the candidates of an aliased joint class are
//! perceptual features of its percepts and thresholds on its actions, scored by the variance
//! they explain in the class's Bellman residuals and tested like RLVC's ([`crate::rlvc`]'s
//! scorer and t-tests, one home for both).

use super::classifier::JointFeature;
use crate::exec::{Shared, Task, TaskError, TaskId};
use crate::rlvc::{
    CandidateScore, Feature, PerceptFeatures, PerceptPresence, PerceptSet, SplitScorer, better,
    check_sample_percepts,
};
use serde::{Deserialize, Serialize};

/// Scores a slice of joint candidates for one joint class: a task, so the cluster can split
/// candidate scoring across workers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreJointCandidates {
    /// Stage, class and slice, for the task's identity.
    pub stage: usize,
    /// The joint class being refined.
    pub class: usize,
    /// The distinct percepts of the class's samples, shared by every slice of the class.
    pub percepts: Shared<PerceptSet>,
    /// Each sample: (index into `percepts`, 0, Bellman residual).
    pub samples: Shared<Vec<(u32, u32, f64)>>,
    /// Each sample's action.
    pub actions: Shared<Vec<Vec<f32>>>,
    /// The candidates of this slice.
    pub candidates: Vec<JointFeature>,
    /// Index of `candidates[0]` in the class's full list.
    pub first_candidate: usize,
    /// Presence threshold ε.
    pub epsilon: f32,
    /// Both sides of a split must hold at least this many samples.
    pub min_samples: usize,
}

impl Task for ScoreJointCandidates {
    const KIND: &'static str = "rljc-score-candidates";
    type Output = Option<CandidateScore>;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "rljc/stage-{}/class-{}/candidates-{}",
            self.stage, self.class, self.first_candidate
        ))
    }

    fn run(&self) -> Result<Option<CandidateScore>, TaskError> {
        check_sample_percepts(&self.samples, self.percepts.len())?;
        if self.actions.len() != self.samples.len() {
            return Err(TaskError::InvalidInput(format!(
                "{} actions for {} samples",
                self.actions.len(),
                self.samples.len()
            )));
        }
        let perceptual = self.candidates.iter().filter_map(|c| match c {
            JointFeature::Percept(f) => Some(f),
            JointFeature::ActionBelow { .. } => None,
        });
        let presence = PerceptPresence::new(&self.percepts, perceptual, self.epsilon);
        let mut scorer = SplitScorer::new(&self.samples, self.min_samples);
        let mut present_of = vec![false; self.percepts.len()];
        let mut best: Option<CandidateScore> = None;
        for (offset, candidate) in self.candidates.iter().enumerate() {
            let candidate_index = self.first_candidate + offset;
            let score = match candidate {
                JointFeature::Percept(f) => {
                    presence.fill(f, &mut present_of)?;
                    scorer.score(candidate_index, |t| present_of[self.samples[t].0 as usize])
                }
                JointFeature::ActionBelow { dim, threshold } => scorer
                    .score(candidate_index, |t| {
                        self.actions[t].get(*dim).is_some_and(|a| a < threshold)
                    }),
            };
            if let Some(score) = score
                && best.as_ref().is_none_or(|b| better(&score, b))
            {
                best = Some(score);
            }
        }
        Ok(best)
    }
}

/// The candidates of a joint class from its samples: RLVC's perceptual candidates of the
/// percepts ([`crate::rlvc`]: descriptors from the percepts of largest |residual| first, bits,
/// value thresholds), then up to `action_thresholds` thresholds `[a_i < t]` per action
/// component, at midpoints of the actions observed (evenly spaced quantiles when there are
/// more).
pub(crate) fn joint_candidates(
    percepts: &[&PerceptFeatures],
    weights: &[f64],
    actions: &[Vec<f32>],
    params: &super::RljcParams,
    seed: crate::seed::Seed,
) -> Vec<JointFeature> {
    let perceptual: Vec<Feature> = crate::rlvc::candidates(
        percepts,
        weights,
        params.features.epsilon(),
        params.candidate_budget,
        params.thresholds_per_value,
        seed,
    );
    let mut out: Vec<JointFeature> = perceptual.into_iter().map(JointFeature::Percept).collect();
    let dims = actions.iter().map(Vec::len).min().unwrap_or(0);
    for dim in 0..dims {
        let values: Vec<f32> = actions
            .iter()
            .map(|a| a[dim])
            .filter(|a| a.is_finite())
            .collect();
        out.extend(
            crate::rlvc::midpoint_cuts(values, params.action_thresholds)
                .into_iter()
                .map(|threshold| JointFeature::ActionBelow { dim, threshold }),
        );
    }
    out
}
