//! The aliasing criterion (Algorithm 4.2) and feature selection (Algorithm 4.3).
//!
//! A visual class is aliased when, for some action, the Bellman residuals of its interactions
//! spread (their mean is always 0 at the estimated MDP's fixed point, so spread is the signal).
//! A candidate feature is scored by how much it reduces the variance of those residuals when it
//! splits them into "present" and "absent"; the best one is accepted only if a two-sample t-test
//! finds the two groups' means different at level α.

use super::percepts::{Feature, PerceptFeatures};
use crate::exec::{Shared, Task, TaskError, TaskId};
use serde::{Deserialize, Serialize};
use statrs::distribution::{ContinuousCDF, StudentsT};
use std::sync::Arc;

/// Which two-sample t-test decides significance.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignificanceTest {
    /// Welch's test: unequal variances (the default; safer when one side is much noisier).
    Welch,
    /// Student's test with pooled variance.
    Student,
}

/// Mean, unbiased variance and count of a sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Count.
    pub n: usize,
    /// Mean.
    pub mean: f64,
    /// Unbiased variance (0 for n < 2).
    pub variance: f64,
}

impl Moments {
    /// The moments of `values` (two-pass, for accuracy).
    pub fn of(values: impl Iterator<Item = f64> + Clone) -> Self {
        let (n, sum) = values
            .clone()
            .fold((0usize, 0.0), |(n, s), v| (n + 1, s + v));
        if n == 0 {
            return Moments {
                n,
                mean: 0.0,
                variance: 0.0,
            };
        }
        let mean = sum / n as f64;
        let ss: f64 = values.map(|v| (v - mean) * (v - mean)).sum();
        Moments {
            n,
            mean,
            variance: if n > 1 { ss / (n - 1) as f64 } else { 0.0 },
        }
    }
}

/// The two-sided p-value that two samples have equal means.
pub fn p_value(a: Moments, b: Moments, test: SignificanceTest) -> f64 {
    if a.n < 2 || b.n < 2 {
        return 1.0;
    }
    let (n1, n2) = (a.n as f64, b.n as f64);
    let (se2, df) = match test {
        SignificanceTest::Welch => {
            let (u1, u2) = (a.variance / n1, b.variance / n2);
            let se2 = u1 + u2;
            let df = se2 * se2 / (u1 * u1 / (n1 - 1.0) + u2 * u2 / (n2 - 1.0));
            (se2, df)
        }
        SignificanceTest::Student => {
            let pooled = ((n1 - 1.0) * a.variance + (n2 - 1.0) * b.variance) / (n1 + n2 - 2.0);
            (pooled * (1.0 / n1 + 1.0 / n2), n1 + n2 - 2.0)
        }
    };
    let difference = (a.mean - b.mean).abs();
    let scale = a.mean.abs().max(b.mean.abs()).max(1.0);
    if se2 <= f64::EPSILON * scale * scale {
        // Both groups are constant: different means are a certain split, equal ones none.
        return if difference > 1e-12 * scale { 0.0 } else { 1.0 };
    }
    let t = difference / se2.sqrt();
    let df = if df.is_finite() && df > 0.0 {
        df
    } else {
        n1 + n2 - 2.0
    };
    match StudentsT::new(0.0, 1.0, df) {
        Ok(dist) => (2.0 * (1.0 - dist.cdf(t))).clamp(0.0, 1.0),
        Err(_) => 1.0,
    }
}

/// The best candidate of a slice, with what the significance test needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateScore {
    /// Index of the candidate in the full candidate list of its (class, action).
    pub candidate: usize,
    /// Variance reduction: Var(Δ) − (n⁺/n)·Var⁺ − (n⁻/n)·Var⁻ (population variances).
    pub gain: f64,
    /// Residuals of the samples where it is present.
    pub present: Moments,
    /// Residuals of the samples where it is absent.
    pub absent: Moments,
}

/// Scores a slice of candidate features for one (class, action): a task, so the cluster can
/// split candidate scoring across workers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreCandidates {
    /// Stage, class, action and slice, for the task's identity.
    pub stage: usize,
    /// The class being refined.
    pub class: usize,
    /// The action whose residuals are split.
    pub action: usize,
    /// The distinct percepts of the samples: shared by every slice of the (class, action), so
    /// a cluster ships them once as a blob rather than once per slice.
    pub percepts: Shared<Vec<Arc<PerceptFeatures>>>,
    /// Each sample: (index into `percepts`, Bellman residual).
    pub samples: Shared<Vec<(u32, f64)>>,
    /// The candidates of this slice.
    pub candidates: Vec<Feature>,
    /// Index of `candidates[0]` in the full list.
    pub first_candidate: usize,
    /// Presence threshold ε.
    pub epsilon: f32,
    /// Both sides of a split must hold at least this many samples.
    pub min_samples: usize,
}

/// A presence index over the descriptors of `percepts`, when they all are descriptor sets of
/// one dimension (percept `i` of the index is `percepts[i]`).
fn descriptor_index(percepts: &[Arc<PerceptFeatures>]) -> Option<crate::vision::PresenceIndex> {
    let dim = match percepts.first()?.as_ref() {
        PerceptFeatures::Descriptors { dim, .. } if *dim > 0 => *dim,
        _ => return None,
    };
    let mut set = crate::vision::DescriptorSet::new(dim);
    for p in percepts {
        match p.as_ref() {
            PerceptFeatures::Descriptors { dim: d, rows, .. } if *d == dim || rows.is_empty() => {
                set.push_image(rows).ok()?;
            }
            _ => return None,
        }
    }
    Some(crate::vision::PresenceIndex::build(&set))
}

/// `a` is a better split than `b`: higher gain, then lower candidate index (deterministic).
pub fn better(a: &CandidateScore, b: &CandidateScore) -> bool {
    a.gain > b.gain || (a.gain == b.gain && a.candidate < b.candidate)
}

impl Task for ScoreCandidates {
    const KIND: &'static str = "rlvc-score-candidates";
    type Output = Option<CandidateScore>;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "rlvc/stage-{}/class-{}/action-{}/candidates-{}",
            self.stage, self.class, self.action, self.first_candidate
        ))
    }

    fn run(&self) -> Result<Option<CandidateScore>, TaskError> {
        if let Some(&(bad, _)) = self
            .samples
            .iter()
            .find(|(p, _)| *p as usize >= self.percepts.len())
        {
            return Err(TaskError::InvalidInput(format!(
                "sample refers to percept {bad} of {}",
                self.percepts.len()
            )));
        }
        let eps2 = self.epsilon * self.epsilon;
        let n = self.samples.len() as f64;
        let total = Moments::of(self.samples.iter().map(|s| s.1));
        let population = |m: Moments| {
            if m.n > 1 {
                m.variance * (m.n - 1) as f64 / m.n as f64
            } else {
                0.0
            }
        };
        let mut best: Option<CandidateScore> = None;
        let mut present_of = vec![false; self.percepts.len()];
        // Descriptor percepts: one k-d index over all their descriptors answers every candidate
        // of the slice (several times faster than scanning each percept per candidate). A slice
        // of thresholds only needs none.
        let index = self
            .candidates
            .iter()
            .any(|c| matches!(c, Feature::Descriptor(_)))
            .then(|| descriptor_index(&self.percepts))
            .flatten();
        for (offset, candidate) in self.candidates.iter().enumerate() {
            match (&index, candidate) {
                (Some(index), Feature::Descriptor(d)) => {
                    let bits = index
                        .presence(d, self.epsilon)
                        .map_err(|e| TaskError::InvalidInput(e.to_string()))?;
                    for (i, slot) in present_of.iter_mut().enumerate() {
                        *slot = bits.get(i);
                    }
                }
                _ => {
                    for (slot, percept) in present_of.iter_mut().zip(self.percepts.iter()) {
                        *slot = percept.has(candidate, eps2);
                    }
                }
            }
            let with = self
                .samples
                .iter()
                .filter(|s| present_of[s.0 as usize])
                .map(|s| s.1);
            let without = self
                .samples
                .iter()
                .filter(|s| !present_of[s.0 as usize])
                .map(|s| s.1);
            let (present, absent) = (Moments::of(with), Moments::of(without));
            if present.n < self.min_samples || absent.n < self.min_samples {
                continue;
            }
            let gain = population(total)
                - (present.n as f64 / n) * population(present)
                - (absent.n as f64 / n) * population(absent);
            let score = CandidateScore {
                candidate: self.first_candidate + offset,
                gain,
                present,
                absent,
            };
            if best.as_ref().is_none_or(|b| better(&score, b)) {
                best = Some(score);
            }
        }
        Ok(best)
    }
}
