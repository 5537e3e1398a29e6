//! The aliasing criterion (Algorithm 4.2) and feature selection (Algorithm 4.3).
//!
//! A visual class is aliased when, for some action, the Bellman residuals of its interactions
//! spread (their mean is always 0 at the estimated MDP's fixed point, so spread is the signal).
//! A candidate feature is scored by how much it reduces the variance of those residuals when it
//! splits them into "present" and "absent"; the best one is accepted only if a significance test
//! finds the two sides different at level α.
//!
//! The thesis scores and tests each (class, action) on its own, with a two-sample t-test
//! (`"welch"`, the default, or `"student"`). `"f-test"` scores and tests a class once, over the
//! residuals of all its actions: the samples are grouped by action, the gain is the variance
//! the split explains within each action, and an F-test of that side-within-action effect
//! decides. It pools every action's samples, so a class whose cells were each tried a few times
//! per move can still be split: the visual gridworld examples use it. With many samples per
//! class (navigation), it accepts more splits than the t-test and overfits (both measured in
//! bench/generalisation and recorded in the README).

use super::composite::OccurrenceMemo;
use super::percepts::{Feature, PerceptFeatures};
use crate::exec::{Shared, Task, TaskError, TaskId};
use crate::vision::{DescriptorSet, PresenceIndex};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use statrs::distribution::{ContinuousCDF, FisherSnedecor, StudentsT};
use std::cell::RefCell;
use std::fmt;
use std::ops::Deref;
use std::sync::{Arc, OnceLock};

/// Which test decides significance, and over which samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SignificanceTest {
    /// One F-test per class over all its actions' residuals, grouped by action.
    FTest,
    /// Welch's two-sample t-test per (class, action), as the thesis (unequal variances; the
    /// default).
    Welch,
    /// Student's two-sample t-test per (class, action), with pooled variance.
    Student,
}

impl SignificanceTest {
    /// Candidates are scored over a whole class (all actions at once) rather than per action.
    pub fn per_class(self) -> bool {
        self == SignificanceTest::FTest
    }

    /// The p-value of a candidate's split under this test.
    pub fn p_value(self, score: &CandidateScore) -> f64 {
        match self {
            SignificanceTest::FTest => f_test_p_value(&score.by_group),
            SignificanceTest::Welch => t_test_p_value(score.present, score.absent, false),
            SignificanceTest::Student => t_test_p_value(score.present, score.absent, true),
        }
    }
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

/// The two-sided p-value that two samples have equal means: Welch's t-test, or Student's with
/// `pooled_variance`.
pub fn t_test_p_value(a: Moments, b: Moments, pooled_variance: bool) -> f64 {
    if a.n < 2 || b.n < 2 {
        return 1.0;
    }
    let (n1, n2) = (a.n as f64, b.n as f64);
    let (se2, df) = match pooled_variance {
        false => {
            let (u1, u2) = (a.variance / n1, b.variance / n2);
            let se2 = u1 + u2;
            let df = se2 * se2 / (u1 * u1 / (n1 - 1.0) + u2 * u2 / (n2 - 1.0));
            (se2, df)
        }
        true => {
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

/// The p-value of an F-test that a split explains part of the residuals within groups: the
/// between-sides sum of squares of every group with both sides non-empty (one degree of freedom
/// each), against the within-side sum of squares of all groups.
pub fn f_test_p_value(by_group: &[[Moments; 2]]) -> f64 {
    let (mut between, mut within) = (0.0f64, 0.0f64);
    let (mut df_between, mut n, mut sides) = (0usize, 0usize, 0usize);
    let mut scale = 1.0f64;
    for [present, absent] in by_group {
        for side in [present, absent] {
            if side.n > 0 {
                n += side.n;
                sides += 1;
                within += (side.n - 1) as f64 * side.variance;
                scale = scale.max(side.mean.abs());
            }
        }
        if present.n > 0 && absent.n > 0 {
            let (n1, n2) = (present.n as f64, absent.n as f64);
            let difference = present.mean - absent.mean;
            between += n1 * n2 / (n1 + n2) * difference * difference;
            df_between += 1;
        }
    }
    if df_between == 0 {
        return 1.0;
    }
    let df_within = n - sides;
    if df_within == 0 || within <= f64::EPSILON * scale * scale * n as f64 {
        // Every side is constant: any difference between sides is a certain split.
        return if between > 1e-24 * scale * scale {
            0.0
        } else {
            1.0
        };
    }
    let f = (between / df_between as f64) / (within / df_within as f64);
    match FisherSnedecor::new(df_between as f64, df_within as f64) {
        Ok(dist) => (1.0 - dist.cdf(f)).clamp(0.0, 1.0),
        Err(_) => 1.0,
    }
}

/// The best candidate of a slice, with what the significance test needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CandidateScore {
    /// Index of the candidate in the full candidate list of its (class, action) or class.
    pub candidate: usize,
    /// Variance reduction within groups: Σ_g (n_g/n)·[Var_g(Δ) − (n⁺_g/n_g)·Var⁺_g −
    /// (n⁻_g/n_g)·Var⁻_g] (population variances; with one group, the thesis's gain).
    pub gain: f64,
    /// Residuals of the samples where it is present (all groups).
    pub present: Moments,
    /// Residuals of the samples where it is absent (all groups).
    pub absent: Moments,
    /// Per group (action) holding samples, in ascending order, the residuals where it is present
    /// and where it is absent.
    pub by_group: Vec<[Moments; 2]>,
}

/// Scores a slice of candidate features for one (class, action): a task, so the cluster can
/// split candidate scoring across workers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreCandidates {
    /// Stage, class, action and slice, for the task's identity.
    pub stage: usize,
    /// The class being refined.
    pub class: usize,
    /// The action whose residuals are split; `None` when all of the class's actions are, each
    /// sample's group being its action.
    pub action: Option<usize>,
    /// The distinct percepts of the samples: shared by every slice of the (class, action), so
    /// a cluster ships them once as a blob rather than once per slice, and a worker builds
    /// their presence index once.
    pub percepts: Shared<PerceptSet>,
    /// Each sample: (index into `percepts`, group, Bellman residual). The gain is the variance
    /// explained within groups; with one (class, action), every sample is in group 0.
    pub samples: Shared<Vec<(u32, u32, f64)>>,
    /// The candidates of this slice.
    pub candidates: Vec<Feature>,
    /// Index of `candidates[0]` in the full list.
    pub first_candidate: usize,
    /// Presence threshold ε.
    pub epsilon: f32,
    /// Both sides of a split must hold at least this many samples.
    pub min_samples: usize,
}

/// The distinct percepts of the samples of a (class, action), or of a class, with the presence
/// index over their descriptors. The index is built at the first slice that needs it and shared
/// by every slice that scores candidates over the same set in this process (a worker decodes
/// the set's blob once): one index per set rather than one per slice, which halves what a
/// scoring pass holds. On the wire, the percepts alone.
pub struct PerceptSet {
    percepts: Vec<Arc<PerceptFeatures>>,
    index: OnceLock<Option<PresenceIndex>>,
}

impl PerceptSet {
    /// The set of `percepts`; its index is not built yet.
    pub fn new(percepts: Vec<Arc<PerceptFeatures>>) -> Self {
        PerceptSet {
            percepts,
            index: OnceLock::new(),
        }
    }

    /// The presence index over the descriptors of the percepts, when they all are descriptor
    /// sets of one dimension (percept `i` of the index is `self[i]`); built at the first call.
    /// Its build runs on this thread alone ([`PresenceIndex::build`]): another task waiting
    /// here never holds up the one building it.
    pub fn descriptor_index(&self) -> Option<&PresenceIndex> {
        self.index
            .get_or_init(|| descriptor_index(&self.percepts))
            .as_ref()
    }
}

fn descriptor_index(percepts: &[Arc<PerceptFeatures>]) -> Option<PresenceIndex> {
    let dim = match percepts.first()?.as_ref() {
        PerceptFeatures::Descriptors { dim, .. } if *dim > 0 => *dim,
        _ => return None,
    };
    let rows = percepts.iter().map(|p| p.descriptor_count()).sum();
    let mut set = DescriptorSet::with_capacity(dim, rows, percepts.len());
    for p in percepts {
        match p.as_ref() {
            PerceptFeatures::Descriptors { dim: d, rows, .. } if *d == dim || rows.is_empty() => {
                set.push_image(rows).ok()?;
            }
            _ => return None,
        }
    }
    Some(PresenceIndex::build(set))
}

impl Deref for PerceptSet {
    type Target = [Arc<PerceptFeatures>];
    fn deref(&self) -> &Self::Target {
        &self.percepts
    }
}

impl From<Vec<Arc<PerceptFeatures>>> for PerceptSet {
    fn from(percepts: Vec<Arc<PerceptFeatures>>) -> Self {
        PerceptSet::new(percepts)
    }
}

impl Clone for PerceptSet {
    fn clone(&self) -> Self {
        PerceptSet::new(self.percepts.clone())
    }
}

impl PartialEq for PerceptSet {
    fn eq(&self, other: &Self) -> bool {
        self.percepts == other.percepts
    }
}

impl fmt::Debug for PerceptSet {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.percepts.fmt(f)
    }
}

impl Serialize for PerceptSet {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        self.percepts.serialize(serializer)
    }
}

impl<'de> Deserialize<'de> for PerceptSet {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        Vec::deserialize(deserializer).map(PerceptSet::new)
    }
}

/// Refuses samples `(percept, group, residual)` naming a percept past the `percepts` a scoring
/// task carries (they come from the wire).
pub(crate) fn check_sample_percepts(
    samples: &[(u32, u32, f64)],
    percepts: usize,
) -> Result<(), TaskError> {
    match samples.iter().find(|(p, _, _)| *p as usize >= percepts) {
        Some(&(bad, _, _)) => Err(TaskError::InvalidInput(format!(
            "sample refers to percept {bad} of {percepts}"
        ))),
        None => Ok(()),
    }
}

/// `a` is a better split than `b`: higher gain, then lower candidate index (deterministic).
pub fn better(a: &CandidateScore, b: &CandidateScore) -> bool {
    a.gain > b.gain || (a.gain == b.gain && a.candidate < b.candidate)
}

impl Task for ScoreCandidates {
    const KIND: &'static str = "rlvc-score-candidates";
    type Output = Option<CandidateScore>;

    fn id(&self) -> TaskId {
        match self.action {
            Some(action) => TaskId(format!(
                "rlvc/stage-{}/class-{}/action-{}/candidates-{}",
                self.stage, self.class, action, self.first_candidate
            )),
            None => TaskId(format!(
                "rlvc/stage-{}/class-{}/candidates-{}",
                self.stage, self.class, self.first_candidate
            )),
        }
    }

    fn run(&self) -> Result<Option<CandidateScore>, TaskError> {
        check_sample_percepts(&self.samples, self.percepts.len())?;
        let mut scorer = SplitScorer::new(&self.samples, self.min_samples);
        let presence = PerceptPresence::new(&self.percepts, &self.candidates, self.epsilon);
        let mut present_of = vec![false; self.percepts.len()];
        let mut best: Option<CandidateScore> = None;
        for (offset, candidate) in self.candidates.iter().enumerate() {
            presence.fill(candidate, &mut present_of)?;
            let Some(score) = scorer.score(self.first_candidate + offset, |t| {
                present_of[self.samples[t].0 as usize]
            }) else {
                continue;
            };
            if best.as_ref().is_none_or(|b| better(&score, b)) {
                best = Some(score);
            }
        }
        Ok(best)
    }
}

/// The presence of perceptual features in a set of percepts: D_S(s, f) for each percept, through
/// the set's k-d index over all their descriptors when descriptors are tested (several times
/// faster than scanning each percept per candidate).
pub(crate) struct PerceptPresence<'a> {
    percepts: &'a [Arc<PerceptFeatures>],
    index: Option<&'a PresenceIndex>,
    epsilon: f32,
    /// The occurrences of composites and their parts, shared by the candidates of the task.
    occurrences: RefCell<OccurrenceMemo<'a>>,
}

impl<'a> PerceptPresence<'a> {
    /// The presence tests of `percepts`, through their shared index when some of `candidates`
    /// are descriptors or composites (a slice of thresholds needs no index).
    pub(crate) fn new<'c>(
        percepts: &'a PerceptSet,
        candidates: impl IntoIterator<Item = &'c Feature>,
        epsilon: f32,
    ) -> Self {
        let index = candidates
            .into_iter()
            .any(|c| matches!(c, Feature::Descriptor(_) | Feature::Composite(_)))
            .then(|| percepts.descriptor_index())
            .flatten();
        PerceptPresence {
            percepts,
            index,
            epsilon,
            occurrences: RefCell::new(OccurrenceMemo::new(percepts, index, epsilon)),
        }
    }

    /// Sets `present[i]` to whether `feature` is present in percept `i`.
    pub(crate) fn fill(&self, feature: &Feature, present: &mut [bool]) -> Result<(), TaskError> {
        match (&self.index, feature) {
            (Some(index), Feature::Descriptor(d)) => {
                let bits = index
                    .presence(d, self.epsilon)
                    .map_err(|e| TaskError::InvalidInput(e.to_string()))?;
                for (i, slot) in present.iter_mut().enumerate() {
                    *slot = bits.get(i);
                }
            }
            (_, Feature::Composite(_)) => {
                let found = self.occurrences.borrow_mut().occurrences(feature)?;
                for (i, slot) in present.iter_mut().enumerate() {
                    *slot = !found.of(i).is_empty();
                }
            }
            _ => {
                let eps2 = self.epsilon * self.epsilon;
                for (slot, percept) in present.iter_mut().zip(self.percepts.iter()) {
                    *slot = percept.has(feature, eps2);
                }
            }
        }
        Ok(())
    }
}

/// Scores the splits of one set of residual samples `(percept, group, residual)`: the variance
/// each split explains within groups, with the moments the significance tests read. Whatever
/// the split tests (a perceptual feature for RLVC and RLJC, an action threshold for RLJC), the
/// score is the same arithmetic.
pub(crate) struct SplitScorer<'a> {
    samples: &'a [(u32, u32, f64)],
    /// Each sample's index among the groups that hold samples, in ascending group order (group
    /// ids come from the wire: only the groups present cost memory).
    slot_of: Vec<usize>,
    /// The residuals of each group, all samples.
    totals: Vec<Moments>,
    /// Per group, the residuals on the "present" side and on the other, in sample order.
    buffers: Vec<[Vec<f64>; 2]>,
    min_samples: usize,
}

impl<'a> SplitScorer<'a> {
    /// A scorer of `samples`, whose splits need `min_samples` on each side.
    pub(crate) fn new(samples: &'a [(u32, u32, f64)], min_samples: usize) -> Self {
        let mut group_ids: Vec<u32> = samples.iter().map(|s| s.1).collect();
        group_ids.sort_unstable();
        group_ids.dedup();
        let slot_of: Vec<usize> = samples
            .iter()
            .map(|s| group_ids.partition_point(|&g| g < s.1))
            .collect();
        let mut buffers: Vec<[Vec<f64>; 2]> = vec![[Vec::new(), Vec::new()]; group_ids.len()];
        for (&(_, _, residual), &slot) in samples.iter().zip(&slot_of) {
            buffers[slot][0].push(residual);
        }
        let totals: Vec<Moments> = buffers
            .iter()
            .map(|b| Moments::of(b[0].iter().copied()))
            .collect();
        SplitScorer {
            samples,
            slot_of,
            totals,
            buffers,
            min_samples,
        }
    }

    /// The score of candidate number `candidate`, which puts sample `t` on the "present" side
    /// when `present(t)`; `None` when a side holds fewer than `min_samples`.
    pub(crate) fn score(
        &mut self,
        candidate: usize,
        present: impl Fn(usize) -> bool,
    ) -> Option<CandidateScore> {
        let population = |m: Moments| {
            if m.n > 1 {
                m.variance * (m.n - 1) as f64 / m.n as f64
            } else {
                0.0
            }
        };
        let n = self.samples.len() as f64;
        // One pass sorts the residuals by (group, side), in sample order.
        for sides in self.buffers.iter_mut() {
            sides[0].clear();
            sides[1].clear();
        }
        for (t, (&(_, _, residual), &slot)) in self.samples.iter().zip(&self.slot_of).enumerate() {
            let side = usize::from(!present(t));
            self.buffers[slot][side].push(residual);
        }
        let buffers = &self.buffers;
        let count = |side: usize| buffers.iter().map(|b| b[side].len()).sum::<usize>();
        if count(0) < self.min_samples || count(1) < self.min_samples {
            return None;
        }
        let by_group: Vec<[Moments; 2]> = buffers
            .iter()
            .map(|[with, without]| {
                [
                    Moments::of(with.iter().copied()),
                    Moments::of(without.iter().copied()),
                ]
            })
            .collect();
        let side_total = |side: usize| match by_group.as_slice() {
            [only] => only[side],
            _ => Moments::of(buffers.iter().flat_map(|b| b[side].iter().copied())),
        };
        let (present, absent) = (side_total(0), side_total(1));
        let mut gain = 0.0;
        for (total, [with, without]) in self.totals.iter().zip(&by_group) {
            if total.n > 0 {
                // With one group, n_g/n is exactly 1: the thesis's gain, bit for bit.
                let m = total.n as f64;
                gain += (m / n)
                    * (population(*total)
                        - (with.n as f64 / m) * population(*with)
                        - (without.n as f64 / m) * population(*without));
            }
        }
        Some(CandidateScore {
            candidate,
            gain,
            present,
            absent,
            by_group,
        })
    }
}
