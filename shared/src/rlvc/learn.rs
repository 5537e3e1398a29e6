//! Algorithm 4.1, the RLVC loop, read top to bottom.

use super::classifier::PerceptClassifier;
use super::percepts::{Feature, PerceptFeatures};
use super::refining::{Refining, Run, UnitSamples};
use super::select::{CandidateScore, Moments, PerceptSet, ScoreCandidates, better};
use super::{ExplorationKind, Refresh, RlvcParams};
use crate::data::{Explorer, InteractionDatabase, collect};
use crate::env::{Environment, Observation, Space};
use crate::exec::{ExecError, Executor, Shared, Task, TaskError, TaskId};
use crate::learn_error::LearnError;
use crate::policy::MalformedModel;
use crate::rl::{
    Interaction, QTable, SolveOptions, UnvisitedPairs, bellman_residuals, estimate_mdp,
    value_iteration,
};
use crate::seed::Seed;
use crate::vision::FeatureConfig;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Instant;

/// A percept in a serialisable form, for feature-extraction tasks.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PerceptData {
    /// A feature vector.
    Vector(Vec<f32>),
    /// An RGB image, row-major bytes.
    Image {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
        /// `width × height × 3` bytes.
        rgb: Vec<u8>,
    },
}

impl PerceptData {
    fn of(observation: Observation) -> Result<Self, String> {
        match observation {
            Observation::Vector(v) => Ok(PerceptData::Vector(v)),
            Observation::Image(img) => Ok(PerceptData::Image {
                width: img.width(),
                height: img.height(),
                rgb: img.into_raw(),
            }),
            Observation::Discrete(_) => Err(
                "RLVC perceives images or feature vectors; this task gives a bare state index"
                    .into(),
            ),
        }
    }

    fn observation(&self) -> Result<Observation, TaskError> {
        match self {
            PerceptData::Vector(v) => Ok(Observation::Vector(v.clone())),
            PerceptData::Image { width, height, rgb } => {
                image::RgbImage::from_raw(*width, *height, rgb.clone())
                    .map(Observation::Image)
                    .ok_or_else(|| {
                        TaskError::InvalidInput(format!(
                            "image {width}×{height} has {} bytes",
                            rgb.len()
                        ))
                    })
            }
        }
    }
}

/// Extracts the features of a slice of percepts: a task, so extraction spreads over workers.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ExtractFeatures {
    /// Index of the first percept, for the identity.
    pub first: usize,
    /// The percepts.
    pub percepts: Vec<PerceptData>,
    /// The feature generator's configuration.
    pub config: FeatureConfig,
}

impl Task for ExtractFeatures {
    const KIND: &'static str = "rlvc-extract-features";
    type Output = Vec<PerceptFeatures>;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "rlvc/features/percepts-{}-{}",
            self.first,
            self.first + self.percepts.len()
        ))
    }

    fn run(&self) -> Result<Vec<PerceptFeatures>, TaskError> {
        self.percepts
            .iter()
            .map(|p| {
                PerceptFeatures::of(&p.observation()?, &self.config)
                    .map_err(|e| TaskError::InvalidInput(e.to_string()))
            })
            .collect()
    }
}

/// One stage of refinement, as reported to progress observers and in the report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageReport {
    /// Stage index k.
    pub stage: usize,
    /// Visual classes before the stage's splits (after its merges).
    pub classes: usize,
    /// Visual classes before the stage's merges (`compaction`; `classes` without it).
    pub classes_before_merge: usize,
    /// Classes found aliased.
    pub aliased: usize,
    /// Classes split (significant features found).
    pub splits: usize,
    /// Features selected so far (after the stage).
    pub features: usize,
    /// Interactions in the database.
    pub interactions: usize,
    /// Distinct percepts in the database.
    pub percepts: usize,
    /// Candidates scored at this stage, composites included.
    pub candidates: usize,
    /// Of them, composites (drawn for aliased classes where no primitive was significant).
    pub composites: usize,
    /// Seconds since the start of learning.
    pub elapsed_seconds: f64,
}

/// Checks what a model read from a file (RLVC's or RLJC's) extracts its percepts with: the
/// feature settings, and the classifier's ε, a positive distance.
pub(crate) fn check_features(features: &FeatureConfig, epsilon: f32) -> Result<(), MalformedModel> {
    features
        .validate()
        .map_err(|e| MalformedModel(e.to_string()))?;
    if !(epsilon.is_finite() && epsilon > 0.0) {
        return Err(MalformedModel(format!(
            "the classifier's epsilon is {epsilon}, not a positive distance"
        )));
    }
    Ok(())
}

/// Checks that every descriptor of a model's `i`-th selected `feature` (a composite's too) has
/// the `dim` floats its feature settings extract: another length would never match a percept.
pub(crate) fn check_descriptor_lengths(
    i: usize,
    feature: &Feature,
    dim: usize,
) -> Result<(), MalformedModel> {
    let mut lengths = Vec::new();
    match feature {
        Feature::Descriptor(d) => lengths.push(d.len()),
        Feature::Composite(c) => c.each_descriptor(&mut |d| lengths.push(d.len())),
        Feature::Bit(_) | Feature::Below { .. } => {}
    }
    match lengths.into_iter().find(|&n| n != dim) {
        Some(wrong) => Err(MalformedModel(format!(
            "feature {i} holds a descriptor of {wrong} floats, but these feature settings \
             extract {dim}"
        ))),
        None => Ok(()),
    }
}

/// A learned RLVC model: the classifier and Q over its classes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RlvcModel {
    /// The percept classifier.
    pub classifier: PerceptClassifier,
    /// Q(class, action).
    pub q: QTable,
    /// How image percepts become features (needed to classify new images).
    pub features: FeatureConfig,
}

impl RlvcModel {
    /// Checks a model read from a file, shapes first (so no count from the file sizes an
    /// allocation before the data behind it is seen): Q over at least one action and one row per
    /// class, the feature settings, the classifier's structure, and every selected descriptor
    /// of the length these settings extract.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        if self.q.n_actions() == 0 {
            return Err(MalformedModel("Q has no action".into()));
        }
        if self.q.n_states() != self.classifier.n_classes {
            return Err(MalformedModel(format!(
                "Q has {} classes but the classifier {}",
                self.q.n_states(),
                self.classifier.n_classes
            )));
        }
        check_features(&self.features, self.classifier.epsilon)?;
        self.classifier.validate()?;
        let dim = self.features.feature_dim();
        for (i, feature) in self.classifier.features.iter().enumerate() {
            check_descriptor_lengths(i, feature, dim)?;
        }
        Ok(())
    }

    /// The action for a percept's features (lowest index among ties; 0 for an unknown class).
    pub fn act(&self, percept: &PerceptFeatures) -> usize {
        let class = self.classifier.classify(percept);
        if class < self.q.n_states() {
            self.q.greedy(class).unwrap_or(0)
        } else {
            0
        }
    }
}

/// Why refinement ended (§3.8's stopping rule, or one of its caps).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", tag = "reason")]
pub enum StopReason {
    /// No class is aliased: the residuals of every (class, action) are within `alias_variance`.
    NoAliasedClass,
    /// Aliased classes remain, but no class's best candidate passed the significance test.
    NoSignificantFeature {
        /// Classes still aliased.
        aliased: usize,
        /// The smallest p-value among the tested candidates (none when no candidate had
        /// `min_samples` on both sides).
        best_p: Option<f64>,
        /// Samples on the smaller side of that candidate's split.
        smaller_side: Option<usize>,
    },
    /// The stage cap `max_stages` was reached.
    StageCap,
    /// The class cap `max_classes` was reached.
    ClassCap,
}

impl StopReason {
    /// Why a stage that made no split ends refinement: nothing left aliased, a cap, or no
    /// significant candidate (`most_significant`: the smallest p-value tested and the samples on
    /// its smaller side).
    pub(crate) fn after_a_stage_without_split(
        aliased: usize,
        [classes, max_classes]: [usize; 2],
        [stage, max_stages]: [usize; 2],
        most_significant: Option<(f64, usize)>,
    ) -> StopReason {
        if aliased == 0 {
            StopReason::NoAliasedClass
        } else if classes >= max_classes {
            StopReason::ClassCap
        } else if stage >= max_stages {
            StopReason::StageCap
        } else {
            StopReason::NoSignificantFeature {
                aliased,
                best_p: most_significant.map(|(p, _)| p),
                smaller_side: most_significant.map(|(_, n)| n),
            }
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::NoAliasedClass => write!(f, "no class is aliased"),
            StopReason::NoSignificantFeature {
                aliased,
                best_p,
                smaller_side,
            } => {
                let plural = if *aliased == 1 { "" } else { "es" };
                write!(
                    f,
                    "no significant feature in {aliased} aliased class{plural}"
                )?;
                if let (Some(p), Some(n)) = (best_p, smaller_side) {
                    write!(f, " (best p = {p:.3}, {n} samples on its smaller side)")?;
                }
                Ok(())
            }
            StopReason::StageCap => write!(f, "stage cap (max_stages)"),
            StopReason::ClassCap => write!(f, "class cap (max_classes)"),
        }
    }
}

/// The result of [`learn`].
pub type RlvcRun = Run<RlvcModel, StageReport>;

/// Percepts whose pixels are put into extraction tasks at a time: the copies of one wave only,
/// rather than of the whole database (20,000 navigation views are 1 GB of pixels).
const EXTRACTION_WAVE: usize = 2048;

/// Features of every percept of `db`, computed once per content hash, extraction running as
/// [`ExtractFeatures`] tasks. (V-API takes its images' descriptors from here too.) The features
/// are shared with the cache, not copied: a navigation database's descriptors are hundreds of MB.
pub fn features_of(
    db: &InteractionDatabase,
    cache: &mut HashMap<[u8; 32], Arc<PerceptFeatures>>,
    config: &FeatureConfig,
    executor: &impl Executor,
) -> Result<Vec<Arc<PerceptFeatures>>, LearnError> {
    extract_missing(&db.hashes, cache, config, executor, |i| {
        match db.percepts.get(i) {
            Some(observation) => PerceptData::of(observation.clone()),
            None => Err(format!(
                "the view of percept {i} is no longer in the database"
            )),
        }
    })?;
    Ok(db.hashes.iter().map(|h| Arc::clone(&cache[h])).collect())
}

/// [`features_of`] for a database whose views are read once: each view is moved into its
/// extraction task and freed with it, so the pixels and the features extracted from them are
/// never all in memory together.
pub(crate) fn features_taking_views(
    db: &mut InteractionDatabase,
    cache: &mut HashMap<[u8; 32], Arc<PerceptFeatures>>,
    config: &FeatureConfig,
    executor: &impl Executor,
) -> Result<Vec<Arc<PerceptFeatures>>, LearnError> {
    let mut views: Vec<Option<Observation>> =
        db.take_observations().into_iter().map(Some).collect();
    extract_missing(&db.hashes, cache, config, executor, |i| {
        match views.get_mut(i).and_then(Option::take) {
            Some(observation) => PerceptData::of(observation),
            None => Err(format!("the view of percept {i} was taken twice")),
        }
    })?;
    Ok(db.hashes.iter().map(|h| Arc::clone(&cache[h])).collect())
}

/// Extracts, wave by wave, the features of every percept whose hash (`hashes[i]`) is not in
/// `cache`, reading percept `i` through `percept(i)`.
fn extract_missing(
    hashes: &[[u8; 32]],
    cache: &mut HashMap<[u8; 32], Arc<PerceptFeatures>>,
    config: &FeatureConfig,
    executor: &impl Executor,
    mut percept: impl FnMut(usize) -> Result<PerceptData, String>,
) -> Result<(), LearnError> {
    let missing: Vec<usize> = (0..hashes.len())
        .filter(|&i| !cache.contains_key(&hashes[i]))
        .collect();
    for wave in missing.chunks(EXTRACTION_WAVE) {
        let per_task = wave
            .len()
            .div_ceil(executor.parallelism().max(1) * 4)
            .max(1);
        let mut tasks = Vec::new();
        for chunk in wave.chunks(per_task) {
            let percepts = chunk
                .iter()
                .map(|&i| percept(i))
                .collect::<Result<Vec<_>, _>>()
                .map_err(LearnError::Environment)?;
            tasks.push(ExtractFeatures {
                first: chunk[0],
                percepts,
                config: *config,
            });
        }
        let outputs = executor.run(tasks)?;
        for (chunk, features) in wave.chunks(per_task).zip(outputs) {
            for (&i, f) in chunk.iter().zip(features) {
                cache.insert(hashes[i], Arc::new(f));
            }
        }
        return_freed_memory();
    }
    Ok(())
}

/// Returns the memory the allocator holds free to the system. glibc keeps freed blocks in its
/// arenas: the views of an extraction wave, freed once extracted, would stay resident while the
/// features are allocated by other threads' arenas (navigation: 0.9 GiB of views).
fn return_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: `malloc_trim` takes no pointer and only releases memory that no one holds.
    unsafe {
        libc::malloc_trim(0);
    }
}

/// The feature configuration a learner uses on `db`: `detector = "auto"` calibrated on a sample
/// of its image percepts drawn by `seed` (any other detector as configured). Resolved once, on
/// the first interactions, and recorded in the model.
pub fn calibrated_features(
    config: &FeatureConfig,
    db: &InteractionDatabase,
    seed: Seed,
) -> FeatureConfig {
    let images: Vec<&image::RgbImage> = db
        .percepts
        .iter()
        .filter_map(|p| match p {
            Observation::Image(img) => Some(img),
            _ => None,
        })
        .collect();
    let resolved = config.calibrated_on(images.iter().copied(), seed);
    if resolved != *config {
        tracing::info!(
            contrast_threshold = resolved.dog.contrast_threshold,
            sampled = images.len().min(config.auto.sample),
            "DoG contrast threshold calibrated on the task's views"
        );
    }
    resolved
}

/// Candidate features from the percepts of one (class, action): at most `budget` bits that vary
/// among them or descriptors of theirs (near-duplicates within ε merged), then up to
/// `thresholds_per_value` thresholds on each real value ([`threshold_candidates`]).
///
/// Descriptors are taken from the percepts with the largest |residual| first: a feature that
/// explains the spread of the residuals must be present in (or absent from) exactly those
/// percepts, and with thousands of percepts a uniform draw would rarely pick them. Within a
/// percept, rows are shuffled by `seed` so that no keypoint order is favoured.
pub(crate) fn candidates(
    percepts: &[&PerceptFeatures],
    weights: &[f64],
    epsilon: f32,
    budget: usize,
    thresholds_per_value: usize,
    seed: Seed,
) -> Vec<Feature> {
    let eps2 = epsilon * epsilon;
    let mut chosen: Vec<Feature> = match percepts.first() {
        Some(PerceptFeatures::Vector(first)) => (0..first.len())
            .filter(|&i| {
                let set = percepts
                    .iter()
                    .filter(|p| p.has(&Feature::Bit(i), 0.0))
                    .count();
                set > 0 && set < percepts.len()
            })
            .take(budget)
            .map(Feature::Bit)
            .collect(),
        Some(PerceptFeatures::Descriptors { dim, .. }) => {
            let dim = *dim;
            let mut order: Vec<usize> = (0..percepts.len()).collect();
            order.sort_by(|&a, &b| weights[b].total_cmp(&weights[a]).then(a.cmp(&b)));
            let mut rng = seed.rng();
            let mut chosen: Vec<Feature> = Vec::new();
            'percepts: for i in order {
                let PerceptFeatures::Descriptors { rows, .. } = percepts[i] else {
                    continue;
                };
                if dim == 0 {
                    continue;
                }
                let mut own: Vec<&[f32]> = rows.chunks_exact(dim).collect();
                for k in (1..own.len()).rev() {
                    own.swap(k, rng.random_range(0..=k));
                }
                for row in own {
                    if chosen.len() >= budget {
                        break 'percepts;
                    }
                    let duplicate = chosen.iter().any(|c| match c {
                        Feature::Descriptor(d) => crate::vision::presence::within(d, row, eps2),
                        Feature::Bit(_) | Feature::Below { .. } | Feature::Composite(_) => false,
                    });
                    if !duplicate {
                        chosen.push(Feature::Descriptor(row.to_vec()));
                    }
                }
            }
            chosen
        }
        None => Vec::new(),
    };
    chosen.extend(threshold_candidates(percepts, thresholds_per_value));
    chosen
}

/// Thresholds `[x_i < t]` on each real value `i` of `percepts` (a vector's non-binary
/// components, an image's colour layout): the midpoints between consecutive distinct values
/// observed, or, when there are more than `per_value` of them, the midpoints at `per_value`
/// evenly spaced quantiles of those values. A value that is 0 or 1 everywhere is left to bit
/// tests.
pub(super) fn threshold_candidates(
    percepts: &[&PerceptFeatures],
    per_value: usize,
) -> Vec<Feature> {
    let n_values = percepts.iter().map(|p| p.values().len()).min().unwrap_or(0);
    let mut out = Vec::new();
    if per_value == 0 {
        return out;
    }
    for index in 0..n_values {
        let values: Vec<f32> = percepts
            .iter()
            .map(|p| p.values()[index])
            .filter(|x| x.is_finite())
            .collect();
        let is_bit = matches!(percepts.first(), Some(PerceptFeatures::Vector(_)))
            && values.iter().all(|&x| x == 0.0 || x == 1.0);
        if is_bit {
            continue;
        }
        out.extend(
            midpoint_cuts(values, per_value)
                .into_iter()
                .map(|threshold| Feature::Below { index, threshold }),
        );
    }
    out
}

/// Thresholds t of tests `[x < t]` that cut `values` (finite): the midpoints between
/// consecutive distinct values, or, when there are more than `per_value` of them, the midpoints
/// at `per_value` evenly spaced quantiles. What perceptual thresholds and RLJC's action
/// thresholds are drawn from.
pub(crate) fn midpoint_cuts(mut values: Vec<f32>, per_value: usize) -> Vec<f32> {
    values.sort_by(f32::total_cmp);
    values.dedup();
    let m = values.len();
    if m < 2 || per_value == 0 {
        return Vec::new();
    }
    // Cut j separates values[..j] (below) from values[j..].
    let cuts: Vec<usize> = if m - 1 <= per_value {
        (1..m).collect()
    } else {
        let mut cuts: Vec<usize> = (1..=per_value)
            .map(|k| ((k * m + per_value.div_ceil(2)) / (per_value + 1)).clamp(1, m - 1))
            .collect();
        cuts.dedup();
        cuts
    };
    cuts.into_iter()
        .map(|j| {
            let (below, above) = (values[j - 1], values[j]);
            let middle = ((f64::from(below) + f64::from(above)) / 2.0) as f32;
            // Rounding may land the midpoint on `below`; `above` itself still separates them.
            if below < middle && middle <= above {
                middle
            } else {
                above
            }
        })
        .collect()
}

/// The interactions of `db` mapped through the classifier: percepts become visual classes
/// (§4.4.1).
fn map_interactions(
    db: &InteractionDatabase,
    features: &[Arc<PerceptFeatures>],
    classifier: &PerceptClassifier,
) -> Vec<Interaction> {
    let class_of: Vec<usize> = features.iter().map(|f| classifier.classify(f)).collect();
    db.interactions
        .iter()
        .map(|it| Interaction {
            state: class_of[it.percept as usize],
            action: it.action,
            reward: it.reward,
            next_state: class_of[it.next_percept as usize],
            terminal: it.terminal,
        })
        .collect()
}

/// Q of the MDP over visual classes estimated from `mapped` (never-tried pairs unavailable).
/// Algorithm 5.2's groups: classes whose Q(class, a) agree within `tolerance` for every
/// action. Closeness is not transitive, so classes are swept in order of their value, each
/// joining the group of the first class it is close to there. Groups are numbered in the order
/// of their smallest class; `None` when no two classes merge.
fn equivalent_classes(q: &QTable, tolerance: f64) -> Option<Vec<usize>> {
    let n = q.n_states();
    let row = |c: usize| (0..q.n_actions()).map(move |a| q.get(c, a));
    let value = |c: usize| row(c).fold(f64::NEG_INFINITY, f64::max);
    let mut by_value: Vec<usize> = (0..n).collect();
    by_value.sort_by(|&a, &b| value(a).total_cmp(&value(b)).then(a.cmp(&b)));
    let mut leader = vec![0usize; n];
    let mut current = by_value[0];
    for &c in &by_value {
        let close = row(c)
            .zip(row(current))
            .all(|(x, y)| (x - y).abs() <= tolerance);
        if !close {
            current = c;
        }
        leader[c] = current;
    }
    let mut number: HashMap<usize, usize> = HashMap::new();
    let group: Vec<usize> = leader
        .iter()
        .map(|l| {
            let next = number.len();
            *number.entry(*l).or_insert(next)
        })
        .collect();
    (number.len() < n).then_some(group)
}

fn solve_mapped(
    mapped: &[Interaction],
    n_classes: usize,
    n_actions: usize,
    discount: f64,
) -> Result<QTable, LearnError> {
    let model = |e: crate::rl::RlError| LearnError::Model(e.to_string());
    let estimated = estimate_mdp(
        n_classes,
        n_actions,
        discount,
        mapped,
        UnvisitedPairs::Unavailable,
    )
    .map_err(model)?;
    Ok(value_iteration(&estimated.mdp, SolveOptions::default())
        .map_err(model)?
        .q)
}

/// The samples of one (class, action), or of one class under the F-test, that candidates are
/// scored over: what its primitive and composite rounds share.
struct ScoringUnit {
    class: usize,
    action: Option<usize>,
    /// Plain `Arc`s, not [`Shared`] values: a `Shared` keeps its encoded blob, and with it the
    /// executor's decoded copy, for as long as it lives, and the units live through the
    /// composite round. Each round's tasks share one `Shared`, dropped with them.
    percepts: Arc<PerceptSet>,
    samples: Arc<Vec<(u32, u32, f64)>>,
    /// Index of its candidate list.
    pool: usize,
    /// Where its composites are drawn from.
    composite_seed: Seed,
}

impl ScoringUnit {
    /// Scoring tasks for `candidates`, numbered from `first` in the unit's candidate list, and
    /// each task's (class, candidate list) in `owners`.
    #[allow(clippy::too_many_arguments)]
    fn push_tasks(
        &self,
        candidates: &[Feature],
        first: usize,
        stage: usize,
        epsilon: f32,
        params: &RlvcParams,
        tasks: &mut Vec<ScoreCandidates>,
        owners: &mut Vec<(usize, usize)>,
    ) {
        let percepts = Shared::new(Arc::clone(&self.percepts));
        let samples = Shared::new(Arc::clone(&self.samples));
        for (chunk_index, chunk) in candidates.chunks(params.candidates_per_task).enumerate() {
            tasks.push(ScoreCandidates {
                stage,
                class: self.class,
                action: self.action,
                percepts: percepts.clone(),
                samples: samples.clone(),
                candidates: chunk.to_vec(),
                first_candidate: first + chunk_index * params.candidates_per_task,
                epsilon,
                min_samples: params.min_samples,
            });
            owners.push((self.class, self.pool));
        }
    }
}

/// Keeps in `best[class]` the best (score, candidate list) over the `scores` of tasks whose
/// (class, candidate list) are `owners`, the same whatever order the tasks ran in.
fn keep_best(
    best: &mut [Option<(CandidateScore, usize)>],
    owners: &[(usize, usize)],
    scores: Vec<Option<CandidateScore>>,
    stage: usize,
    test: super::SignificanceTest,
) {
    for ((c, pool), score) in owners.iter().zip(scores) {
        let Some(score) = score else { continue };
        tracing::trace!(
            stage,
            class = c,
            gain = score.gain,
            p = test.p_value(&score),
            present = score.present.n,
            present_mean = score.present.mean,
            absent = score.absent.n,
            absent_mean = score.absent.mean,
            "best candidate of a slice"
        );
        let keep = match &best[*c] {
            None => true,
            Some((b, b_pool)) => {
                better(&score, b)
                    || (score.gain == b.gain && score.candidate == b.candidate && pool < b_pool)
            }
        };
        if keep {
            best[*c] = Some((score, *pool));
        }
    }
}

/// Learns a percept classifier and Q over its classes on `env` (discrete actions).
pub fn learn(
    env: &mut dyn Environment,
    params: &RlvcParams,
    seed: Seed,
    executor: &impl Executor,
    on_stage: &mut dyn FnMut(&StageReport),
) -> Result<RlvcRun, LearnError> {
    learn_observed(env, params, seed, executor, &mut |report, _| {
        on_stage(report);
        Ok(())
    })
}

/// [`learn`], handing the observer each stage's model as well: the classifier C_k the stage
/// started from and Q_k over its classes (what the policy of stage k is). The observer may run
/// tasks of its own (an evaluation); it draws no randomness from learning, so the learned
/// model is the same with any observer. The last stage's model is the one returned.
pub fn learn_observed(
    env: &mut dyn Environment,
    params: &RlvcParams,
    seed: Seed,
    executor: &impl Executor,
    on_stage: &mut dyn FnMut(&StageReport, &RlvcModel) -> Result<(), ExecError>,
) -> Result<RlvcRun, LearnError> {
    params.checked()?;
    let Space::Discrete(n_actions) = env.action_space() else {
        return Err(LearnError::Environment(
            "RLVC needs a discrete action space".into(),
        ));
    };
    let started = Instant::now();
    let epsilon = params.features.epsilon();
    // `auto` features are resolved on the first database, below.
    let mut feature_config = params.features;
    let mut classifier = PerceptClassifier::single_class(epsilon);
    let mut cache: HashMap<[u8; 32], Arc<PerceptFeatures>> = HashMap::new();
    let mut refining = Refining::new(params.test, params.max_classes, params.max_stages);
    let mut collected = 0;
    let mut db = InteractionDatabase::default();
    let mut q = QTable::new(1, n_actions, 0.0);

    for stage in 0..=params.max_stages {
        // PLUMBING: the database of this stage, and the features of its percepts.
        if stage == 0 || params.refresh == Refresh::EachStage {
            db = InteractionDatabase::default();
            let policy_model = (stage > 0 && params.exploration == ExplorationKind::EpsilonGreedy)
                .then(|| RlvcModel {
                    classifier: classifier.clone(),
                    q: q.clone(),
                    features: feature_config,
                });
            let act = |o: &Observation| {
                policy_model.as_ref().map_or(0, |m| {
                    PerceptFeatures::of(o, &m.features).map_or(0, |f| m.act(&f))
                })
            };
            let explorer = match &policy_model {
                Some(_) => Explorer::EpsilonGreedy {
                    epsilon: params.epsilon,
                    policy: &act,
                },
                None if params.exploration == ExplorationKind::Balanced => Explorer::Balanced,
                None => Explorer::Uniform,
            };
            collect(
                env,
                params.interactions,
                params.max_episode_steps,
                &explorer,
                seed.child("collect").child(stage),
                &mut db,
            )?;
            collected += db.interactions.len();
            if stage == 0 {
                feature_config = calibrated_features(&params.features, &db, seed.child("features"));
            }
        }
        // A database collected once is read for its features only: its views go as they are
        // extracted (later stages find every percept in the cache).
        let features = if stage == 0 && params.refresh == Refresh::Once {
            features_taking_views(&mut db, &mut cache, &feature_config, executor)?
        } else {
            features_of(&db, &mut cache, &feature_config, executor)?
        };

        if params.composites
            && let Some(PerceptFeatures::Vector(_)) = features.first().map(|f| f.as_ref())
        {
            return Err(LearnError::parameter(
                "rlvc",
                crate::param_error::ParamError::new(
                    "composites",
                    "image percepts: this task's percepts are vectors, whose values have no \
                     positions to arrange",
                ),
            ));
        }

        // ALGORITHM: map the interactions through C_k, estimate M_k, solve it, take residuals.
        let mut mapped = map_interactions(&db, &features, &classifier);
        let classes_before_merge = classifier.n_classes;
        q = solve_mapped(&mapped, classifier.n_classes, n_actions, params.discount)?;
        // ALGORITHM: Algorithm 5.2, merging the classes whose Q agree, then M_k again.
        if params.compaction
            && let Some(groups) = equivalent_classes(&q, params.merge_tolerance)
        {
            classifier.merge(&groups);
            mapped = map_interactions(&db, &features, &classifier);
            q = solve_mapped(&mapped, classifier.n_classes, n_actions, params.discount)?;
        }
        let n_classes = classifier.n_classes;
        let residuals = bellman_residuals(&q, params.discount, &mapped)
            .map_err(|e| LearnError::Model(e.to_string()))?;

        // ALGORITHM: Algorithm 4.2 per (class, action), then candidate scoring (Algorithm 4.3).
        let mut by_pair: Vec<Vec<usize>> = vec![Vec::new(); n_classes * n_actions];
        for (t, it) in mapped.iter().enumerate() {
            by_pair[it.state * n_actions + it.action].push(t);
        }
        let aliased: Vec<usize> = (0..n_classes)
            .filter(|&c| {
                (0..n_actions).any(|a| {
                    let samples = &by_pair[c * n_actions + a];
                    samples.len() >= params.min_samples
                        && Moments::of(samples.iter().map(|&t| residuals[t])).variance
                            > params.alias_variance
                })
            })
            .collect();
        refining.testing(stage, n_classes, aliased.len());
        let mut tasks = Vec::new();
        let mut owners = Vec::new(); // (class, candidate list index) of each task
        let mut pools: Vec<Vec<Feature>> = Vec::new();
        let mut scored_units: Vec<ScoringUnit> = Vec::new();
        let refine = stage < params.max_stages && n_classes < params.max_classes;
        // The scoring units: one per (class, action) for the thesis's t-tests, one per class
        // (its actions as groups) for the F-test.
        let mut units: Vec<(usize, Option<usize>)> = Vec::new();
        for &c in aliased.iter().filter(|_| refine) {
            if params.test.per_class() {
                units.push((c, None));
            } else {
                units.extend((0..n_actions).map(|a| (c, Some(a))));
            }
        }
        for (c, action) in units {
            let samples: Vec<(usize, u32)> = match action {
                Some(a) => by_pair[c * n_actions + a].iter().map(|&t| (t, 0)).collect(),
                None => (0..n_actions)
                    .flat_map(|a| {
                        by_pair[c * n_actions + a]
                            .iter()
                            .map(move |&t| (t, a as u32))
                    })
                    .collect(),
            };
            if samples.len() < 2 * params.min_samples {
                continue;
            }
            let unit_samples = UnitSamples::of(samples, &db, &features, &residuals);
            let refs: Vec<&PerceptFeatures> =
                unit_samples.percepts.iter().map(|p| p.as_ref()).collect();
            let unit_seed = |name: &str| {
                let seed = seed.child(name).child(stage).child(c);
                match action {
                    Some(a) => seed.child(a),
                    None => seed,
                }
            };
            let pool = candidates(
                &refs,
                &unit_samples.weights,
                epsilon,
                params.candidate_budget,
                params.thresholds_per_value,
                unit_seed("candidates"),
            );
            let unit = ScoringUnit {
                class: c,
                action,
                percepts: Arc::new(PerceptSet::new(unit_samples.percepts)),
                samples: Arc::new(unit_samples.triples),
                pool: pools.len(),
                composite_seed: unit_seed("composites"),
            };
            unit.push_tasks(&pool, 0, stage, epsilon, params, &mut tasks, &mut owners);
            pools.push(pool);
            scored_units.push(unit);
        }
        let mut candidates_scored: usize = tasks.iter().map(|t| t.candidates.len()).sum();
        let mut composites_scored = 0;
        let mut best: Vec<Option<(CandidateScore, usize)>> = vec![None; n_classes];
        keep_best(&mut best, &owners, executor.run(tasks)?, stage, params.test);

        // ALGORITHM: Algorithm 5.4, composites for the aliased classes where no primitive
        // feature is significant, scored as the primitives were; each unit's composites
        // continue its candidate list, so a candidate's index names it in either round.
        if params.composites {
            let selected: Vec<&Feature> = classifier
                .features
                .iter()
                .filter(|f| matches!(f, Feature::Composite(_)))
                .collect();
            let (mut composite_tasks, mut composite_owners) = (Vec::new(), Vec::new());
            for unit in &scored_units {
                let significant = best[unit.class]
                    .as_ref()
                    .is_some_and(|(score, _)| params.test.p_value(score) < params.alpha);
                if significant {
                    continue;
                }
                let refs: Vec<&PerceptFeatures> =
                    unit.percepts.iter().map(|p| p.as_ref()).collect();
                // Where the selected composites are in the unit's percepts, to build on them.
                let index = match selected.is_empty() {
                    true => None,
                    false => unit.percepts.descriptor_index(),
                };
                let mut memo = super::OccurrenceMemo::new(&unit.percepts, index, epsilon);
                let found = selected
                    .iter()
                    .map(|&f| Ok(((*f).clone(), memo.occurrences(f)?)))
                    .collect::<Result<Vec<_>, TaskError>>()
                    .map_err(|e| LearnError::Model(e.to_string()))?;
                let drawn = super::draw_composites(
                    &refs,
                    &found,
                    params.composite_pairs,
                    params.composite_tolerance,
                    unit.composite_seed,
                );
                let first = pools[unit.pool].len();
                unit.push_tasks(
                    &drawn,
                    first,
                    stage,
                    epsilon,
                    params,
                    &mut composite_tasks,
                    &mut composite_owners,
                );
                pools[unit.pool].extend(drawn);
            }
            composites_scored = composite_tasks
                .iter()
                .map(|t| t.candidates.len())
                .sum::<usize>();
            candidates_scored += composites_scored;
            let mut composite_best = vec![None; n_classes];
            let scores = executor.run(composite_tasks)?;
            keep_best(
                &mut composite_best,
                &composite_owners,
                scores,
                stage,
                params.test,
            );
            // A significant composite splits its class, whatever gain the (not significant)
            // best primitive had.
            for (c, found) in composite_best.into_iter().enumerate() {
                let Some((score, pool)) = found else { continue };
                if best[c].is_none() || params.test.p_value(&score) < params.alpha {
                    best[c] = Some((score, pool));
                }
            }
        }

        let stage_model = RlvcModel {
            classifier: classifier.clone(),
            q: q.clone(),
            features: feature_config,
        };
        let mut splits = 0;
        for (c, found) in best.iter().enumerate() {
            let Some((score, pool)) = found else { continue };
            if classifier.n_classes >= params.max_classes {
                break;
            }
            let p = refining.p_value(score);
            tracing::debug!(
                stage,
                class = c,
                gain = score.gain,
                p,
                present = score.present.n,
                absent = score.absent.n,
                "best candidate"
            );
            if p < params.alpha {
                let feature = pools[*pool][score.candidate].clone();
                if params.compaction {
                    classifier.split_ordered(c, feature);
                    splits += 1;
                } else if classifier.split(c, feature).is_some() {
                    splits += 1;
                }
            }
        }
        let report = StageReport {
            stage,
            classes: n_classes,
            classes_before_merge,
            aliased: aliased.len(),
            splits,
            features: classifier.features.len(),
            interactions: db.interactions.len(),
            percepts: db.n_percepts(),
            candidates: candidates_scored,
            composites: composites_scored,
            elapsed_seconds: started.elapsed().as_secs_f64(),
        };
        if refining.end_stage(splits, report, &stage_model, on_stage)? {
            break;
        }
    }
    // The final Q must belong to the final classifier: re-solve if the last stage split.
    if classifier.n_classes != q.n_states() {
        let features = features_of(&db, &mut cache, &feature_config, executor)?;
        let mapped = map_interactions(&db, &features, &classifier);
        q = solve_mapped(&mapped, classifier.n_classes, n_actions, params.discount)?;
    }
    let model = RlvcModel {
        classifier,
        q,
        features: feature_config,
    };
    Ok(refining.finish(model, collected))
}
