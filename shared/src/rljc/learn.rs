//! Algorithm 7.1, the RLJC loop, read top to bottom, with the value of a percept (Algorithm
//! 7.2), the greedy action (Algorithms 7.3–7.4) and value iteration on joint classes
//! (Algorithm 7.5).

use super::RljcParams;
use super::classifier::{ActionBox, CompatibleLeaf, JointClassifier, JointFeature};
use super::select::{ScoreJointCandidates, joint_candidates};
use crate::data::{Explorer, InteractionDatabase, PerceptId, collect};
use crate::env::{Action, Environment, Observation, Space};
use crate::exec::{ExecError, Executor, Shared, TaskError};
use crate::learn_error::LearnError;
use crate::param_error::ParamError;
use crate::policy::MalformedModel;
use crate::rlvc::{
    CandidateScore, Moments, PerceptFeatures, PerceptSet, Refining, Run, UnitSamples, better,
    calibrated_features, check_descriptor_lengths, check_features, features_taking_views,
};
use crate::seed::Seed;
use crate::vision::FeatureConfig;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// A learned RLJC model: the joint classifier and Q over its classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RljcModel {
    /// The joint classifier.
    pub classifier: JointClassifier,
    /// Q of each joint class.
    pub q: Vec<f64>,
    /// Interactions behind each class's Q: a class with none has no estimate and is left out
    /// of the values of percepts.
    pub samples: Vec<usize>,
    /// How image percepts become features.
    pub features: FeatureConfig,
}

/// The greedy choice for a percept (Algorithm 7.3): the best compatible joint class, its action
/// box and the action the seeker takes in it.
#[derive(Debug, Clone, PartialEq)]
pub struct Greedy {
    /// The optimal compatible joint class.
    pub class: usize,
    /// Its actions for this percept.
    pub region: ActionBox,
    /// The action the seeker finds in `region` ([`RljcModel::seek`]).
    pub action: Vec<f32>,
    /// Its Q; `None` when no compatible class has an estimate.
    pub value: Option<f64>,
}

/// The best of `leaves` by Q among classes with an estimate: the first in walk order among
/// equals (the lowest actions), so ties are broken the same way everywhere.
fn best_leaf<'a>(
    q: &[f64],
    samples: &[usize],
    leaves: impl IntoIterator<Item = (usize, &'a CompatibleLeaf)>,
) -> Option<(usize, f64)> {
    let mut best: Option<(usize, f64)> = None;
    for (i, leaf) in leaves {
        if samples.get(leaf.class).copied().unwrap_or(0) == 0 {
            continue;
        }
        let value = q[leaf.class];
        if best.is_none_or(|(_, b)| value > b) {
            best = Some((i, value));
        }
    }
    best
}

impl RljcModel {
    /// Checks a model read from a file: one Q and one count per class, the features, ε and
    /// the classifier's structure.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        self.classifier.validate()?;
        let n = self.classifier.tree.n_classes;
        if self.q.len() != n || self.samples.len() != n {
            return Err(MalformedModel(format!(
                "{} values of Q and {} sample counts for {n} joint classes",
                self.q.len(),
                self.samples.len()
            )));
        }
        if let Some(c) = self.q.iter().position(|v| !v.is_finite()) {
            return Err(MalformedModel(format!(
                "Q of joint class {c} is not a finite number"
            )));
        }
        check_features(&self.features, self.classifier.tree.epsilon)?;
        let dim = self.features.feature_dim();
        for (i, feature) in self.classifier.tree.features.iter().enumerate() {
            if let JointFeature::Percept(f) = feature {
                check_descriptor_lengths(i, f, dim)?;
            }
        }
        Ok(())
    }

    /// V(s) (Algorithm 7.2): the best Q among the joint classes compatible with the percept;
    /// `None` when none of them has an estimate.
    pub fn value(&self, percept: &PerceptFeatures) -> Option<f64> {
        let leaves = self.classifier.compatible(percept);
        best_leaf(&self.q, &self.samples, leaves.iter().enumerate()).map(|(_, v)| v)
    }

    /// π(s) (Algorithms 7.3–7.4): the best compatible joint class (ties: the first in walk
    /// order, i.e. the lowest actions) and the action [`Self::seek`] finds in its box; the
    /// first compatible class and its box's centre when none has an estimate.
    pub fn greedy(&self, percept: &PerceptFeatures) -> Greedy {
        let leaves = self.classifier.compatible(percept);
        let best = best_leaf(&self.q, &self.samples, leaves.iter().enumerate());
        let Some((i, value)) = best else {
            // A valid tree always has a leaf for a percept; a damaged one gets the whole box.
            let leaf = leaves.first().cloned().unwrap_or(CompatibleLeaf {
                class: 0,
                region: self.classifier.actions.clone(),
            });
            return Greedy {
                class: leaf.class,
                action: leaf.region.centre(),
                region: leaf.region,
                value: None,
            };
        };
        Greedy {
            class: leaves[i].class,
            action: self.seek(&leaves, i),
            region: leaves[i].region.clone(),
            value: Some(value),
        }
    }

    /// The action seeker (Algorithm 7.4) in the box of `leaves[best]`. Q is constant over a
    /// box, so the box alone says nothing of where in it the best action lies: its centre is
    /// the thesis's choice. The neighbouring boxes do say it. Along each component, Q at the
    /// centres of the box and of its two neighbours (the boxes just beyond its faces, at its
    /// centre in the other components) is fitted by a parabola, and its peak, kept inside the
    /// box, is the component's action. A periodic component (a heading) looks across its
    /// ends. At the end of a component that does not wrap, an inner neighbour of lower Q puts
    /// the action at the end itself: Q falls away from it. Without an estimate on either side,
    /// the action stays at the centre, as it does in a model written before this seeker.
    pub fn seek(&self, leaves: &[CompatibleLeaf], best: usize) -> Vec<f32> {
        let region = &leaves[best].region;
        let q0 = self.q[leaves[best].class];
        let centre = region.centre();
        let Some(periodic) = &self.classifier.periodic else {
            return centre;
        };
        let space = &self.classifier.actions;
        // Q and the centre (along `d`) of the compatible box holding `point`, with an estimate.
        let neighbour = |point: &[f32], d: usize| {
            leaves
                .iter()
                .find(|l| l.region.holds(point, space))
                .filter(|l| self.samples.get(l.class).copied().unwrap_or(0) > 0)
                .map(|l| (f64::from(l.region.centre()[d]), self.q[l.class]))
        };
        let mut action = centre.clone();
        for d in 0..centre.len() {
            let (lo, hi) = (f64::from(region.low[d]), f64::from(region.high[d]));
            let (space_lo, space_hi) = (f64::from(space.low[d]), f64::from(space.high[d]));
            let period = space_hi - space_lo;
            let periodic = periodic.get(d).copied().unwrap_or(false);
            // A point just beyond one face of the box; `shift` brings a wrapped neighbour's
            // centre to this side of the box.
            let beyond = |x: f64| -> Option<(Vec<f32>, f64)> {
                let (x, shift) = if x < space_lo {
                    (x + period, -period)
                } else if x > space_hi {
                    (x - period, period)
                } else {
                    (x, 0.0)
                };
                if shift != 0.0 && !periodic {
                    return None;
                }
                let mut point = centre.clone();
                point[d] = x as f32;
                Some((point, shift))
            };
            let step = 1e-4 * period;
            let side = |x: f64| {
                beyond(x)
                    .and_then(|(point, shift)| neighbour(&point, d).map(|(c, q)| (c + shift, q)))
            };
            // At a non-periodic end, `beyond` finds no neighbour.
            let (below, above) = (side(lo - step), side(hi + step));
            let x0 = f64::from(centre[d]);
            let peak = match (below, above) {
                (Some(a), Some(b)) => parabola_peak(a, (x0, q0), b),
                (None, Some((_, q))) if lo <= space_lo && !periodic && q < q0 => lo,
                (Some((_, q)), None) if hi >= space_hi && !periodic && q < q0 => hi,
                _ => x0,
            };
            action[d] = inside(peak, region.low[d], region.high[d], space.high[d]);
        }
        action
    }

    /// The greedy action for an observation: its percept's features, then [`Self::greedy`].
    pub fn act_on(&self, observation: &Observation) -> Result<Action, TaskError> {
        let percept = PerceptFeatures::of(observation, &self.features)
            .map_err(|e| TaskError::InvalidInput(e.to_string()))?;
        Ok(Action::Continuous(self.greedy(&percept).action))
    }
}

/// The peak of the parabola through three points, the middle one highest or level with the
/// others; the middle x when they are level or in line.
fn parabola_peak(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> f64 {
    let (ab, cb) = (b.0 - a.0, b.0 - c.0);
    let numerator = ab * ab * (b.1 - c.1) - cb * cb * (b.1 - a.1);
    let denominator = ab * (b.1 - c.1) - cb * (b.1 - a.1);
    if denominator.abs() < f64::EPSILON * (numerator.abs() + 1.0) || !denominator.is_finite() {
        return b.0;
    }
    let peak = b.0 - 0.5 * numerator / denominator;
    if peak.is_finite() { peak } else { b.0 }
}

/// `x` kept in the box `[low, high)`, or `[low, high]` when `high` is the space's own bound.
fn inside(x: f64, low: f32, high: f32, space_high: f32) -> f32 {
    let x = x as f32;
    if x < low {
        low
    } else if x >= high {
        if high == space_high {
            high
        } else {
            high.next_down().max(low)
        }
    } else {
        x
    }
}

/// One interaction as value iteration reads it: its joint class, its reward, and the
/// compatible classes of its next percept (an index into a list of them; `None`: terminal).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointSample {
    /// J_k(s_t, a_t).
    pub class: usize,
    /// r_{t+1}.
    pub reward: f64,
    /// Which list of compatible classes is s_{t+1}'s; `None` when s_{t+1} is terminal.
    pub next: Option<usize>,
}

/// The solution of [`solve_joint_classes`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointSolution {
    /// Q of each joint class (0 for a class without samples).
    pub q: Vec<f64>,
    /// Samples of each class.
    pub samples: Vec<usize>,
    /// V of each list of compatible classes at the fixed point.
    pub values: Vec<f64>,
    /// Sweeps until convergence.
    pub iterations: usize,
}

/// Most sweeps of value iteration: at γ = 0.999 it converges in about 25,000.
const MAX_SWEEPS: usize = 100_000;

/// Algorithm 7.5: sample-based value iteration on joint classes. Q(c) is the mean of
/// `r + γ·V(s')` over the samples of class c, V(s') the best Q among the classes compatible
/// with s' (`compatible[next]`) that have samples, 0 when none has (and after a terminal
/// state). An average of maxima is a γ-contraction: sweeps stop once the distance to the fixed
/// point is below 1e-10 of the rewards' scale. Sums run in sample order, so the result is the
/// same on every machine.
pub fn solve_joint_classes(
    samples: &[JointSample],
    compatible: &[Vec<usize>],
    n_classes: usize,
    discount: f64,
) -> JointSolution {
    let mut count = vec![0usize; n_classes];
    for s in samples {
        count[s.class] += 1;
    }
    let scale = samples
        .iter()
        .map(|s| s.reward.abs())
        .fold(1.0f64, f64::max);
    let tolerance = 1e-10 * scale;
    let mut q = vec![0.0f64; n_classes];
    let mut values = vec![0.0f64; compatible.len()];
    let mut iterations = 0;
    while iterations < MAX_SWEEPS {
        iterations += 1;
        best_compatible_values(&mut values, compatible, &count, &q);
        let mut sums = vec![0.0f64; n_classes];
        for s in samples {
            let next = s.next.map_or(0.0, |i| values[i]);
            sums[s.class] += s.reward + discount * next;
        }
        let mut change = 0.0f64;
        for c in 0..n_classes {
            let new = if count[c] > 0 {
                sums[c] / count[c] as f64
            } else {
                0.0
            };
            change = change.max((new - q[c]).abs());
            q[c] = new;
        }
        // The distance to the fixed point is at most change·γ/(1 − γ).
        if change * discount <= tolerance * (1.0 - discount) {
            break;
        }
    }
    best_compatible_values(&mut values, compatible, &count, &q);
    JointSolution {
        q,
        samples: count,
        values,
        iterations,
    }
}

/// V of each percept: the best Q of its compatible joint classes that have samples (Algorithm
/// 7.2), 0 when none has.
fn best_compatible_values(
    values: &mut [f64],
    compatible: &[Vec<usize>],
    count: &[usize],
    q: &[f64],
) {
    for (v, classes) in values.iter_mut().zip(compatible) {
        *v = classes
            .iter()
            .filter(|&&c| count[c] > 0)
            .map(|&c| q[c])
            .reduce(f64::max)
            .unwrap_or(0.0);
    }
}

/// One stage of refinement, as reported to progress observers and in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointStageReport {
    /// Stage index k.
    pub stage: usize,
    /// Joint classes before the stage's splits.
    pub classes: usize,
    /// Classes found aliased.
    pub aliased: usize,
    /// Classes split at this stage.
    pub splits: usize,
    /// Of those, splits on the action.
    pub action_splits: usize,
    /// Perceptual features selected so far (after the stage).
    pub percept_features: usize,
    /// Action thresholds selected so far (after the stage).
    pub action_features: usize,
    /// Interactions in the database.
    pub interactions: usize,
    /// Distinct percepts in the database.
    pub percepts: usize,
    /// Candidates scored at this stage.
    pub candidates: usize,
    /// Sweeps of value iteration at this stage.
    pub value_iterations: usize,
    /// Seconds since the start of learning.
    pub elapsed_seconds: f64,
}

/// The result of [`learn_observed`].
pub type RljcRun = Run<RljcModel, JointStageReport>;

/// The database mapped through a joint classifier: every interaction's class, and the
/// compatible classes of each distinct next percept, computed once per percept (they change
/// only with the tree).
fn map_samples(
    db: &InteractionDatabase,
    features: &[Arc<PerceptFeatures>],
    classifier: &JointClassifier,
) -> (Vec<JointSample>, Vec<Vec<usize>>) {
    let mut list_of: HashMap<PerceptId, usize> = HashMap::new();
    let mut compatible: Vec<Vec<usize>> = Vec::new();
    let samples = db
        .interactions
        .iter()
        .zip(&db.continuous_actions)
        .map(|(it, action)| {
            let next = (!it.terminal).then(|| {
                *list_of.entry(it.next_percept).or_insert_with(|| {
                    let leaves = classifier.compatible(&features[it.next_percept as usize]);
                    compatible.push(leaves.into_iter().map(|l| l.class).collect());
                    compatible.len() - 1
                })
            });
            JointSample {
                class: classifier.classify(&features[it.percept as usize], action),
                reward: it.reward,
                next,
            }
        })
        .collect();
    (samples, compatible)
}

/// Learns a joint classifier and Q over its classes on `env` (a box action space), handing
/// `on_stage` each stage's report and model (the classifier J_k the stage started from and Q_k
/// over its classes). The observer draws no randomness from learning, so
/// the learned model is the same with any observer.
pub fn learn_observed(
    env: &mut dyn Environment,
    params: &RljcParams,
    seed: Seed,
    executor: &impl Executor,
    on_stage: &mut dyn FnMut(&JointStageReport, &RljcModel) -> Result<(), ExecError>,
) -> Result<RljcRun, LearnError> {
    params.checked()?;
    let Space::Box { low, high } = env.action_space() else {
        return Err(LearnError::Environment(
            "RLJC needs a box (continuous) action space".into(),
        ));
    };
    let started = Instant::now();
    let epsilon = params.features.epsilon();
    if params.initial_action_parts.len() > low.len() {
        return Err(LearnError::parameter(
            "rljc",
            ParamError::new(
                "initial_action_parts",
                format!(
                    "at most one entry per action component: the task's actions have {}",
                    low.len()
                ),
            ),
        ));
    }
    let mut classifier = JointClassifier::action_grid(
        epsilon,
        ActionBox { low, high },
        &params.initial_action_parts,
    );
    classifier.periodic = Some(env.periodic_actions());
    classifier
        .validate()
        .map_err(|e| LearnError::Environment(format!("the task's action space: {e}")))?;

    // PLUMBING: one database, actions drawn uniformly from the box, and its percepts' features.
    let mut db = InteractionDatabase::default();
    collect(
        env,
        params.interactions,
        params.max_episode_steps,
        &Explorer::Uniform,
        seed.child("collect"),
        &mut db,
    )?;
    let feature_config = calibrated_features(&params.features, &db, seed.child("features"));
    let mut cache = HashMap::new();
    let features = features_taking_views(&mut db, &mut cache, &feature_config, executor)?;
    drop(cache);

    let mut refining = Refining::new(params.test, params.max_classes, params.max_stages);
    let mut solution;
    let mut stage = 0;
    loop {
        // ALGORITHM: map the database through J_k, value iteration (7.5), residuals.
        let (samples, compatible) = map_samples(&db, &features, &classifier);
        let n_classes = classifier.tree.n_classes;
        solution = solve_joint_classes(&samples, &compatible, n_classes, params.discount);
        let residuals: Vec<f64> = samples
            .iter()
            .map(|s| {
                let next = s.next.map_or(0.0, |i| solution.values[i]);
                s.reward + params.discount * next - solution.q[s.class]
            })
            .collect();

        // ALGORITHM: Algorithm 7.6 per joint class, then candidate scoring (Algorithm 7.7).
        let mut by_class: Vec<Vec<usize>> = vec![Vec::new(); n_classes];
        for (t, s) in samples.iter().enumerate() {
            by_class[s.class].push(t);
        }
        let aliased: Vec<usize> = (0..n_classes)
            .filter(|&c| {
                by_class[c].len() >= params.min_samples
                    && Moments::of(by_class[c].iter().map(|&t| residuals[t])).variance
                        > params.alias_variance
            })
            .collect();
        refining.testing(stage, n_classes, aliased.len());
        let refine = stage < params.max_stages && n_classes < params.max_classes;
        let mut tasks = Vec::new();
        let mut pools: Vec<(usize, Vec<JointFeature>)> = Vec::new();
        for &c in aliased.iter().filter(|_| refine) {
            let members = &by_class[c];
            if members.len() < 2 * params.min_samples {
                continue;
            }
            let unit = UnitSamples::of(members.iter().map(|&t| (t, 0)), &db, &features, &residuals);
            let actions: Vec<Vec<f32>> = members
                .iter()
                .map(|&t| db.continuous_actions[t].clone())
                .collect();
            let refs: Vec<&PerceptFeatures> = unit.percepts.iter().map(|p| p.as_ref()).collect();
            let pool = joint_candidates(
                &refs,
                &unit.weights,
                &actions,
                params,
                seed.child("candidates").child(stage).child(c),
            );
            let percepts = Shared::new(Arc::new(PerceptSet::new(unit.percepts)));
            let triples = Shared::new(Arc::new(unit.triples));
            let actions = Shared::new(Arc::new(actions));
            for (chunk_index, chunk) in pool.chunks(params.candidates_per_task).enumerate() {
                tasks.push(ScoreJointCandidates {
                    stage,
                    class: c,
                    percepts: percepts.clone(),
                    samples: triples.clone(),
                    actions: actions.clone(),
                    candidates: chunk.to_vec(),
                    first_candidate: chunk_index * params.candidates_per_task,
                    epsilon,
                    min_samples: params.min_samples,
                });
            }
            pools.push((c, pool));
        }
        let owners: Vec<usize> = tasks.iter().map(|t| t.class).collect();
        let candidates_scored: usize = tasks.iter().map(|t| t.candidates.len()).sum();
        let scores = executor.run(tasks)?;

        // Per aliased class: the best candidate over all slices, then the t-test.
        let mut best: Vec<Option<CandidateScore>> = vec![None; n_classes];
        for (&c, score) in owners.iter().zip(scores) {
            if let Some(score) = score
                && best[c].as_ref().is_none_or(|b| better(&score, b))
            {
                best[c] = Some(score);
            }
        }
        let stage_model = RljcModel {
            classifier: classifier.clone(),
            q: solution.q.clone(),
            samples: solution.samples.clone(),
            features: feature_config,
        };
        let (mut splits, mut action_splits) = (0, 0);
        let mut region_splits: Vec<(f64, usize, crate::rlvc::Feature)> = Vec::new();
        for (c, pool) in &pools {
            let Some(score) = &best[*c] else { continue };
            if classifier.tree.n_classes >= params.max_classes {
                break;
            }
            let p = refining.p_value(score);
            if p < params.alpha {
                let feature = pool[score.candidate].clone();
                tracing::debug!(stage, class = c, p, gain = score.gain, ?feature, "split");
                match feature {
                    // Split later, one per percept region.
                    JointFeature::Percept(f) if params.shared_percept_splits => {
                        region_splits.push((p, *c, f));
                    }
                    feature => {
                        let on_action = feature.is_action();
                        if classifier.split(*c, feature).is_some() {
                            splits += 1;
                            action_splits += usize::from(on_action);
                        }
                    }
                }
            }
        }
        // Shared perceptual splits: the most significant of each percept region (the lowest
        // class among equals), each copying its region's action partition.
        region_splits.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        let mut regions_split = std::collections::HashSet::new();
        let regions: Vec<Option<usize>> = region_splits
            .iter()
            .map(|(_, c, _)| classifier.region_root(*c))
            .collect();
        for ((_, c, feature), region) in region_splits.into_iter().zip(regions) {
            let Some(region) = region else { continue };
            let leaves = classifier.region_classes(c).unwrap_or(usize::MAX);
            if !regions_split.insert(region) {
                continue;
            }
            if classifier.tree.n_classes.saturating_add(leaves) > params.max_classes {
                refining.held_by_class_cap();
                continue;
            }
            if classifier.split_percept_region(c, feature).is_some() {
                splits += 1;
            }
        }
        let report = JointStageReport {
            stage,
            classes: n_classes,
            aliased: aliased.len(),
            splits,
            action_splits,
            percept_features: classifier.tree.features.len() - classifier.action_features(),
            action_features: classifier.action_features(),
            interactions: db.interactions.len(),
            percepts: db.n_percepts(),
            candidates: candidates_scored,
            value_iterations: solution.iterations,
            elapsed_seconds: started.elapsed().as_secs_f64(),
        };
        if refining.end_stage(splits, report, &stage_model, on_stage)? {
            break;
        }
        stage += 1;
    }
    // The final Q must belong to the final classifier: re-solve if the last stage split.
    if classifier.tree.n_classes != solution.q.len() {
        let (samples, compatible) = map_samples(&db, &features, &classifier);
        solution = solve_joint_classes(
            &samples,
            &compatible,
            classifier.tree.n_classes,
            params.discount,
        );
    }
    let model = RljcModel {
        classifier,
        q: solution.q,
        samples: solution.samples,
        features: feature_config,
    };
    Ok(refining.finish(model, db.interactions.len()))
}
