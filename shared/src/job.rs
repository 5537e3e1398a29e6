//! Job files: TOML parsed into typed structs, with errors that name the file, the key and
//! what was expected.
//!
//! Every job file has a `name`, a `kind` and a `seed`; the rest depends on the kind
//! ([`JOB_KINDS`], one [`Job`] variant each). Unknown keys are refused (a misspelt key would
//! otherwise silently fall back to a default).
//!
//! A job crosses to a coordinator *resolved*: every file it names is read into it, so the
//! coordinator never opens a path of the client's machine. [`Job::to_resolved_toml`] writes
//! that form; [`parse_job_with_files`] with [`JobFiles::Embedded`] reads it back.

use crate::env::{EvaluationParams, TaskSpec};
use crate::files::JobFiles;
use crate::limits::{MemoryBudget, human_size};
use crate::param_error::ParamError;
use crate::rl::QLearningParams;
use crate::rljc::RljcParams;
use crate::rlvc::RlvcParams;
use crate::trees::{DataSpec, ForestSpec};
use crate::vapi::VapiParams;
use crate::vision::{DetectorKind, FeatureConfig};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The kinds of job vcp runs, as written in `kind = "..."`.
pub const JOB_KINDS: &[&str] = &["q-learning", "rlvc", "vapi", "rljc", "extra-trees"];

/// A job file that could not be used. Its `Display` names the file and the key.
#[derive(Debug, thiserror::Error)]
pub enum JobError {
    /// The file could not be read (or is larger than [`crate::limits::MAX_JOB_FILE_BYTES`]).
    #[error("cannot read job file {path}: {error}")]
    Read {
        /// The job file.
        path: PathBuf,
        /// Why. Not a `source`: the message already says it, and would say it twice.
        error: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key or a value of the wrong type.
    #[error("job file {path} is invalid: {message}")]
    Parse {
        /// The job file.
        path: PathBuf,
        /// The parser's account, naming the key and what was expected.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error("job file {path}: `{key}` is invalid: expected {expected}")]
    Invalid {
        /// The job file.
        path: PathBuf,
        /// The dotted key.
        key: String,
        /// What would have been accepted.
        expected: String,
    },
}

impl JobError {
    /// The key `error` names, in the job file at `path`, is invalid.
    pub fn invalid(path: &Path, error: ParamError) -> JobError {
        JobError::Invalid {
            path: path.to_owned(),
            key: error.key,
            expected: error.expected,
        }
    }
}

/// A tabular Q-learning job: `kind = "q-learning"`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QLearningJob {
    /// Name of the job (used for the output directory).
    pub name: String,
    /// Always `"q-learning"`.
    pub kind: String,
    /// The job's root seed: every random choice derives from it.
    pub seed: u64,
    /// The task to learn.
    pub task: TaskSpec,
    /// Learner parameters.
    #[serde(default)]
    pub q_learning: QLearningParams,
    /// Evaluation of the learned policy.
    #[serde(default)]
    pub evaluation: EvaluationParams,
}

/// An RLVC job: `kind = "rlvc"`, learning a percept classifier and a policy from images or
/// vector percepts.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RlvcJob {
    /// Name of the job (used for the output directory).
    pub name: String,
    /// Always `"rlvc"`.
    pub kind: String,
    /// The job's root seed: every random choice derives from it.
    pub seed: u64,
    /// The task to learn.
    pub task: TaskSpec,
    /// Learner parameters.
    #[serde(default)]
    pub rlvc: RlvcParams,
    /// Evaluation of the learned policy.
    #[serde(default)]
    pub evaluation: EvaluationParams,
}

/// A V-API job: `kind = "vapi"`, approximate policy iteration with Extra-Trees over the raw
/// features of images (or over state vectors).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VapiJob {
    /// Name of the job (used for the output directory).
    pub name: String,
    /// Always `"vapi"`.
    pub kind: String,
    /// The job's root seed: every random choice derives from it.
    pub seed: u64,
    /// The task to learn.
    pub task: TaskSpec,
    /// Learner parameters.
    #[serde(default)]
    pub vapi: VapiParams,
    /// Evaluation of the learned policy.
    #[serde(default)]
    pub evaluation: EvaluationParams,
}

/// An RLJC job: `kind = "rljc"`, learning a joint classifier of percepts and continuous
/// actions, and a policy that outputs continuous actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RljcJob {
    /// Name of the job (used for the output directory).
    pub name: String,
    /// Always `"rljc"`.
    pub kind: String,
    /// The job's root seed: every random choice derives from it.
    pub seed: u64,
    /// The task to learn (a box action space).
    pub task: TaskSpec,
    /// Learner parameters.
    #[serde(default)]
    pub rljc: RljcParams,
    /// Evaluation of the learned policy.
    #[serde(default)]
    pub evaluation: EvaluationParams,
}

/// An Extra-Trees job: `kind = "extra-trees"`, fitting a forest on a dataset (a CSV file or
/// generated data) and writing the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtraTreesJob {
    /// Name of the job (used for the output directory).
    pub name: String,
    /// Always `"extra-trees"`.
    pub kind: String,
    /// The job's root seed: the forest and any synthetic data derive from it.
    pub seed: u64,
    /// Where the learning set comes from.
    pub data: DataSpec,
    /// The forest's parameters.
    #[serde(default)]
    pub forest: ForestSpec,
}

/// A parsed and validated job: one variant per kind of [`JOB_KINDS`].
// One per run, matched on by value in many places: a box would buy nothing but indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Job {
    /// Tabular Q-learning.
    QLearning(QLearningJob),
    /// RLVC.
    Rlvc(RlvcJob),
    /// V-API.
    Vapi(VapiJob),
    /// RLJC.
    Rljc(RljcJob),
    /// Extra-Trees on a dataset.
    ExtraTrees(ExtraTreesJob),
}

impl Job {
    /// The job's name.
    pub fn name(&self) -> &str {
        match self {
            Job::QLearning(j) => &j.name,
            Job::Rlvc(j) => &j.name,
            Job::Vapi(j) => &j.name,
            Job::Rljc(j) => &j.name,
            Job::ExtraTrees(j) => &j.name,
        }
    }

    /// The job's kind.
    pub fn kind(&self) -> &'static str {
        match self {
            Job::QLearning(_) => "q-learning",
            Job::Rlvc(_) => "rlvc",
            Job::Vapi(_) => "vapi",
            Job::Rljc(_) => "rljc",
            Job::ExtraTrees(_) => "extra-trees",
        }
    }

    /// The visual features the job's learner perceives images through (none for tabular
    /// learners and forests on datasets).
    pub fn feature_config(&self) -> Option<&crate::vision::FeatureConfig> {
        match self {
            Job::QLearning(_) | Job::ExtraTrees(_) => None,
            Job::Rlvc(j) => Some(&j.rlvc.features),
            Job::Vapi(j) => Some(&j.vapi.features),
            Job::Rljc(j) => Some(&j.rljc.features),
        }
    }

    /// The job with every file it names read into it, as TOML: what a client sends a
    /// coordinator, and what a run directory's defaults are read from.
    pub fn to_resolved_toml(&self) -> Result<String, toml::ser::Error> {
        match self {
            Job::QLearning(job) => toml::to_string(job),
            Job::Rlvc(job) => toml::to_string(job),
            Job::Vapi(job) => toml::to_string(job),
            Job::Rljc(job) => toml::to_string(job),
            Job::ExtraTrees(job) => toml::to_string(job),
        }
    }

    /// Refuses a job whose [`Job::memory_estimate`] exceeds `budget`: the one check of
    /// `vcp run` and of a coordinator's `SubmitJob`. Jobs without an estimate pass.
    pub fn check_memory(&self, budget: &MemoryBudget) -> Result<(), OverBudget> {
        match self.memory_estimate() {
            Some(estimate) if estimate.bytes > budget.bytes => Err(OverBudget {
                job: self.name().to_owned(),
                estimate,
                budget: *budget,
            }),
            _ => Ok(()),
        }
    }
}

/// A job refused before it starts: its estimate is beyond the machine's budget. The message
/// names the estimate, what drives it, the budget, the keys that lower it and the flag that
/// raises the budget.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "job {job} needs about {} MiB by its counts ({}), more than {}: lower {}, or raise {}",
    estimate.bytes >> 20,
    estimate.drivers,
    budget.describe(),
    estimate.keys,
    budget.flag
)]
pub struct OverBudget {
    /// The job's name.
    pub job: String,
    /// What it would need.
    pub estimate: MemoryEstimate,
    /// What the machine allows.
    pub budget: MemoryBudget,
}

/// A job's estimated peak memory, with what in the job drives it: what a machine's budget
/// ([`crate::limits::MemoryBudget`]) is checked against before the job starts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MemoryEstimate {
    /// Bytes at the peak.
    pub bytes: u64,
    /// The counts that make it up, e.g. "20000 interactions of 20000 distinct percepts, each
    /// 48 KiB of pixels and up to 60 descriptors of 128 floats (30 KiB)".
    pub drivers: String,
    /// The keys that lower it.
    pub keys: String,
}

/// What every job's process holds whatever its counts: the binary, thread stacks, the
/// allocator's arenas, the task's photograph and the evaluation (measured: 14 MiB for the
/// smallest jobs, 25–27 MiB for the small visual gridworld, whose 16 percepts weigh nothing).
const PROCESS_BYTES: u64 = 32 << 20;
/// Memory per interaction beyond its percept: the transition, its class, residual and
/// sample entry, and their copies in scoring and fitting tasks.
const INTERACTION_BYTES: u64 = 1024;
/// Copies of a distinct percept's descriptors at RLVC's peak: the feature cache, and in the
/// scoring tasks in flight the decoded percept sets and the presence index each builds once
/// (at stage 0 a (class, action) holds a quarter of the percepts, and two are in flight at a
/// boundary); the blobs' bytes go once decoded.
const RLVC_DESCRIPTOR_COPIES: u64 = 2;
/// Copies of a distinct percept's descriptors at V-API's peak: the feature cache and the raw
/// features.
const VAPI_PERCEPT_COPIES: u64 = 2;
/// Copies per (percept, action) pair: each action's training matrix (column-major), its
/// learning-set blob, the blob's decoded copy and the rows the trees predict.
const VAPI_PAIR_COPIES: u64 = 4;
/// Percepts whose pixels are in flight to extraction tasks at once (`EXTRACTION_WAVE` of
/// `rlvc::learn`), each held encoded and decoded.
const EXTRACTION_WAVE_PERCEPTS: u64 = 2048 * 2;
/// The most actions a task with finite views has (a gridworld's four moves): a percept is in
/// at most this many of V-API's per-action training sets.
const MAX_FINITE_ACTIONS: u64 = 4;
/// Memory per node of a V-API forest: the node and its leaf value, in the forest being fitted
/// and in the one it replaces, and in the tree tasks' encoded and decoded outputs (fitted on
/// `car-on-the-hill-state.toml`, whose 5.5 million nodes dominate its 688 MiB).
const FOREST_NODE_BYTES: u64 = 112;

impl Job {
    /// An estimate of the memory the job needs at its peak, from its counts alone, and what
    /// drives it. Q-learning keeps an episode summary per training episode; RLVC and V-API keep
    /// every distinct percept of their database (at most the interactions, at most the task's
    /// distinct views: [`TaskSpec::distinct_percepts`]) with its descriptors, which their tasks
    /// hold several times more; V-API also holds forests whose nodes grow with its training
    /// rows (each percept's descriptors, per action it was seen with) and `trees` / `n_min`.
    /// Calibrated against the peak resident memory of `vcp run` on the examples
    /// (`bench/memory/run.sh`). `None` when the counts do not bound it (`max_keypoints = 0`
    /// keeps every keypoint an image has), and for an `extra-trees` job, whose learning set is
    /// bounded by [`crate::limits::MAX_LEARNING_SET_CELLS`] instead.
    pub fn memory_estimate(&self) -> Option<MemoryEstimate> {
        match self {
            // EpisodeSummary, and its line of learning_curve.csv.
            Job::QLearning(j) => Some(MemoryEstimate {
                bytes: PROCESS_BYTES.saturating_add(j.q_learning.episodes.saturating_mul(64)),
                drivers: format!(
                    "q_learning.episodes = {}, each with its summary",
                    j.q_learning.episodes
                ),
                keys: "q_learning.episodes".into(),
            }),
            Job::Rlvc(j) => {
                let db = Database::of(&j.task, j.rlvc.interactions, &j.rlvc.features)?;
                // Views collected once go into their extraction tasks: the pixels are gone
                // before the scoring copies of the descriptors are made.
                let views = match j.rlvc.refresh {
                    crate::rlvc::Refresh::Once => Views::FreedBeforeLearning,
                    crate::rlvc::Refresh::EachStage => Views::Kept,
                };
                Some(db.estimate("rlvc", views, RLVC_DESCRIPTOR_COPIES, 0, String::new()))
            }
            Job::Vapi(j) => {
                let db = Database::of(&j.task, j.vapi.interactions, &j.vapi.features)?;
                // Nodes per tree: about 4 × rows / n_min (leaves of n_min / 2 rows on average),
                // but a (percept, action) pair's rows share their target, so a leaf need not
                // split them: at most about 4 nodes per pair (the small visual gridworld's 64
                // pairs: 59 nodes a tree).
                let pairs = match j.task.distinct_percepts() {
                    Some(views) => db.interactions.min(views * MAX_FINITE_ACTIONS),
                    None => db.interactions,
                };
                let n_min = j.vapi.n_min.max(1) as u64;
                let per_tree = pairs.saturating_mul(4) * db.rows_per_percept.min(n_min) / n_min;
                let nodes = (j.vapi.trees as u64).saturating_mul(per_tree);
                let training = pairs.saturating_mul(VAPI_PAIR_COPIES * db.features);
                let forests = format!(
                    ", {pairs} (percept, action) pairs to fit, and vapi.trees = {} of about {} \
                     nodes each (n_min = {})",
                    j.vapi.trees, per_tree, j.vapi.n_min
                );
                Some(db.estimate(
                    "vapi",
                    Views::Kept,
                    VAPI_PERCEPT_COPIES,
                    training.saturating_add(nodes.saturating_mul(FOREST_NODE_BYTES)),
                    forests,
                ))
            }
            // RLVC's database and scoring tasks, a class's samples carrying their actions.
            Job::Rljc(j) => {
                let db = Database::of(&j.task, j.rljc.interactions, &j.rljc.features)?;
                Some(db.estimate(
                    "rljc",
                    Views::Kept,
                    RLVC_DESCRIPTOR_COPIES,
                    0,
                    String::new(),
                ))
            }
            Job::ExtraTrees(_) => None,
        }
    }
}

/// Whether a learner's views are alive while it learns.
enum Views {
    /// The pixels live beside the features.
    Kept,
    /// The pixels are freed as they are extracted, before learning makes its copies of the
    /// features: the peak is the larger of the two.
    FreedBeforeLearning,
}

/// The counts of a learner's database that its memory grows with.
struct Database {
    interactions: u64,
    /// Distinct percepts: at most the interactions, and at most the task's views.
    distinct: u64,
    /// Pixels of an image percept (0 for vectors).
    pixels: u64,
    /// Bytes of a percept's features: its descriptors, or the vector itself.
    features: u64,
    /// Rows a percept adds to a training set: its descriptors, or 1 for a vector.
    rows_per_percept: u64,
    /// What one percept is, for messages.
    what: String,
    /// The feature key (below `[SECTION.features]`) that bounds a percept's features, beside the
    /// interactions: none for a vector percept.
    per_percept_key: Option<&'static str>,
}

impl Database {
    /// `None` when the descriptors are not bounded (`max_keypoints = 0`).
    fn of(task: &TaskSpec, interactions: usize, features: &FeatureConfig) -> Option<Database> {
        let interactions = interactions as u64;
        let distinct = task
            .distinct_percepts()
            .map_or(interactions, |views| views.min(interactions));
        let (bytes, image) = task.percept_bytes();
        if !image {
            return Some(Database {
                interactions,
                distinct,
                pixels: 0,
                features: bytes,
                rows_per_percept: 1,
                what: human_size(bytes),
                per_percept_key: None,
            });
        }
        if features.detector == DetectorKind::None {
            // No local feature: a view is its colour layout alone, one row per percept.
            let layout = features.appearance.dim() as u64 * 4;
            return Some(Database {
                interactions,
                distinct,
                pixels: bytes,
                features: layout,
                rows_per_percept: 1,
                what: format!(
                    "{} of pixels and a colour layout of {} floats",
                    human_size(bytes),
                    features.appearance.dim()
                ),
                per_percept_key: Some("appearance.grid"),
            });
        }
        let keypoints = match features.max_keypoints {
            0 => return None,
            n => n as u64,
        };
        let dim = features.feature_dim() as u64;
        let descriptors = keypoints * dim * 4;
        Some(Database {
            interactions,
            distinct,
            pixels: bytes,
            features: descriptors,
            rows_per_percept: keypoints,
            what: format!(
                "{} of pixels and up to {keypoints} descriptors of {dim} floats ({})",
                human_size(bytes),
                human_size(descriptors)
            ),
            per_percept_key: Some("max_keypoints"),
        })
    }

    /// The estimate with `copies` of every percept's features and `extra` bytes (described by
    /// `extra_drivers`) for the learner's own structures.
    fn estimate(
        &self,
        section: &str,
        views: Views,
        copies: u64,
        extra: u64,
        extra_drivers: String,
    ) -> MemoryEstimate {
        // The views, and the wire copies of an extraction wave's.
        let collected = self
            .distinct
            .saturating_add(self.distinct.min(EXTRACTION_WAVE_PERCEPTS))
            .saturating_mul(self.pixels);
        let features = self.distinct.saturating_mul(copies * self.features);
        let percepts = match views {
            Views::Kept => collected.saturating_add(features),
            Views::FreedBeforeLearning => collected.max(features),
        };
        let bytes = PROCESS_BYTES
            .saturating_add(percepts)
            .saturating_add(self.interactions.saturating_mul(INTERACTION_BYTES))
            .saturating_add(extra);
        let keys = match self.per_percept_key {
            Some(key) => format!("{section}.interactions or {section}.features.{key}"),
            None => format!("{section}.interactions"),
        };
        MemoryEstimate {
            bytes,
            drivers: format!(
                "{section}.interactions = {} of {} distinct percepts, each {}{extra_drivers}",
                self.interactions, self.distinct, self.what
            ),
            keys,
        }
    }
}

/// Reads, parses and validates a job file; files it names are read relative to its folder.
pub fn load_job(path: &Path) -> Result<Job, JobError> {
    let text = read_job_text(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    parse_job(&text, path, base)
}

/// Reads a job file's text, at most [`crate::limits::MAX_JOB_FILE_BYTES`] of it.
pub fn read_job_text(path: &Path) -> Result<String, JobError> {
    crate::limits::read_text_bounded(path, crate::limits::MAX_JOB_FILE_BYTES).map_err(|error| {
        JobError::Read {
            path: path.to_owned(),
            error,
        }
    })
}

/// Parses and validates job text; `path` is only used in messages, `base` to resolve files.
pub fn parse_job(text: &str, path: &Path, base: &Path) -> Result<Job, JobError> {
    parse_job_with_files(text, path, JobFiles::Dir(base))
}

/// Parses and validates job text read from `files`: [`JobFiles::Embedded`] for a job that
/// came over the network, which must carry every file's content and names no path.
pub fn parse_job_with_files(text: &str, path: &Path, files: JobFiles) -> Result<Job, JobError> {
    let invalid = |error: ParamError| JobError::invalid(path, error);
    let job = match job_kind(text, path)?.as_str() {
        "q-learning" => {
            let mut job: QLearningJob = from_toml(text, path)?;
            check_task_and_evaluation(&mut job.task, &job.evaluation, files).map_err(invalid)?;
            job.q_learning
                .validate()
                .map_err(|e| invalid(e.within("q_learning")))?;
            if !matches!(job.task, TaskSpec::Gridworld(_)) {
                return Err(invalid(ParamError::new(
                    "task",
                    format!(
                        "a task with discrete observations (gridworld) for tabular Q-learning; \
                         {} perceives images or vectors",
                        job.task.name()
                    ),
                )));
            }
            Job::QLearning(job)
        }
        "rlvc" => {
            let mut job: RlvcJob = from_toml(text, path)?;
            check_task_and_evaluation(&mut job.task, &job.evaluation, files).map_err(invalid)?;
            job.rlvc.validate().map_err(|e| invalid(e.within("rlvc")))?;
            check_visual_task(&job.task, "RLVC").map_err(invalid)?;
            Job::Rlvc(job)
        }
        "vapi" => {
            let mut job: VapiJob = from_toml(text, path)?;
            check_task_and_evaluation(&mut job.task, &job.evaluation, files).map_err(invalid)?;
            job.vapi.validate().map_err(|e| invalid(e.within("vapi")))?;
            check_visual_task(&job.task, "V-API").map_err(invalid)?;
            Job::Vapi(job)
        }
        "rljc" => {
            let mut job: RljcJob = from_toml(text, path)?;
            check_task_and_evaluation(&mut job.task, &job.evaluation, files).map_err(invalid)?;
            job.rljc.validate().map_err(|e| invalid(e.within("rljc")))?;
            check_continuous_task(&job.task).map_err(invalid)?;
            Job::Rljc(job)
        }
        "extra-trees" => {
            let mut job: ExtraTreesJob = from_toml(text, path)?;
            let n_features = job.data.resolve_and_validate(files).map_err(invalid)?;
            job.forest.validate(n_features).map_err(invalid)?;
            Job::ExtraTrees(job)
        }
        other => {
            return Err(invalid(ParamError::new(
                "kind",
                format!("one of {JOB_KINDS:?}, but found {other:?}"),
            )));
        }
    };
    validate_name(job.name()).map_err(invalid)?;
    Ok(job)
}

/// The `kind` of job text, read before the rest: it says which keys the file may have.
fn job_kind(text: &str, path: &Path) -> Result<String, JobError> {
    #[derive(Deserialize)]
    struct Header {
        kind: Option<toml::Value>,
    }
    let header: Header = from_toml(text, path)?;
    match header.kind {
        Some(toml::Value::String(kind)) => Ok(kind),
        None => Err(JobError::invalid(
            path,
            ParamError::new("kind", format!("one of {JOB_KINDS:?}")),
        )),
        Some(other) => Err(JobError::invalid(
            path,
            ParamError::new(
                "kind",
                format!(
                    "a string, one of {JOB_KINDS:?}, but found {}",
                    other.type_str()
                ),
            ),
        )),
    }
}

/// Job text as the struct of its kind (or of its header); the parser's message names the key.
fn from_toml<T: serde::de::DeserializeOwned>(text: &str, path: &Path) -> Result<T, JobError> {
    toml::from_str(text).map_err(|e| JobError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })
}

/// RLVC and V-API learn from images or vectors with discrete actions.
fn check_visual_task(task: &TaskSpec, learner: &str) -> Result<(), ParamError> {
    if matches!(task, TaskSpec::Gridworld(_)) || task.has_continuous_actions() {
        return Err(ParamError::new(
            "task",
            format!(
                "a task with discrete actions and image or vector percepts for {learner}; {} is \
                 not one (gridworld: use q-learning; continuous actions: use rljc)",
                task.name()
            ),
        ));
    }
    Ok(())
}

/// RLJC learns continuous actions: the task's action space must be a box.
fn check_continuous_task(task: &TaskSpec) -> Result<(), ParamError> {
    if !task.has_continuous_actions() {
        return Err(ParamError::new(
            "task",
            format!(
                "a task with continuous actions for RLJC (continuous-navigation, or \
                 car-on-the-hill with forces = \"continuous\"); {} has discrete actions \
                 (use rlvc)",
                task.name()
            ),
        ));
    }
    Ok(())
}

/// Parses and validates a job that came over the network: it must carry the content of every
/// file it needs, and a path in it (absolute, relative or `..`) is refused, naming the key.
pub fn parse_submitted_job(text: &str, path: &Path) -> Result<Job, JobError> {
    parse_job_with_files(text, path, JobFiles::Embedded)
}

/// What every learner's job shares: read the task's files, check the task and `[evaluation]`.
fn check_task_and_evaluation(
    task: &mut TaskSpec,
    evaluation: &EvaluationParams,
    files: JobFiles,
) -> Result<(), ParamError> {
    task.resolve_files(files)?;
    task.validate()?;
    evaluation.validate().map_err(|e| e.within("evaluation"))
}

#[derive(Deserialize)]
struct TaskOnly {
    task: Option<TaskSpec>,
}

/// Reads only the `[task.*]` section of a job file (any kind), resolved and validated: what
/// `vcp render` needs to show a task.
pub fn load_task(path: &Path) -> Result<TaskSpec, JobError> {
    let text = read_job_text(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    let invalid = |error| JobError::invalid(path, error);
    let only: TaskOnly = from_toml(&text, path)?;
    let mut task = only.task.ok_or_else(|| {
        JobError::invalid(
            path,
            ParamError::new(
                "task",
                "a [task.<name>] section (`vcp tasks` lists the names)",
            ),
        )
    })?;
    task.resolve_files(base).map_err(invalid)?;
    task.validate().map_err(invalid)?;
    Ok(task)
}

/// Job names become directory names: keep them portable. Every job kind checks its name here.
pub fn validate_name(name: &str) -> Result<(), ParamError> {
    let ok = !name.is_empty()
        && name.len() <= 100
        && name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.'))
        && !name.starts_with('.');
    if ok {
        Ok(())
    } else {
        Err(ParamError::new(
            "name",
            "1 to 100 characters among letters, digits, '-', '_' and '.', not starting with '.'",
        ))
    }
}
