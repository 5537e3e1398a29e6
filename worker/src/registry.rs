//! Task kinds known to this worker, and the execution of one assignment.

use crate::wire::{encoded_task, task_result};
use std::collections::BTreeMap;
use std::sync::Arc;
use vcp_core::exec::{
    Blob, EncodedTask, ExecError, Task, TaskError, decode_output, decode_task, encode_output,
};
use vcp_proto::check_version;
use vcp_proto::v1::{TaskAssignment, TaskResult};

/// Runs one encoded task. Bytes that do not decode, or an output that does not encode, are an
/// invalid input: the same bytes fail the same way everywhere.
type Runner = fn(&EncodedTask) -> Result<Vec<u8>, TaskError>;
/// Decodes an output of one kind, to check it: the coordinator's gate before storing a result.
type OutputCheck = fn(&[u8]) -> Result<(), String>;

fn check_typed<T: Task>(output: &[u8]) -> Result<(), String> {
    decode_output::<T>(output)
        .map(drop)
        .map_err(|e| e.to_string())
}

fn run_typed<T: Task>(encoded: &EncodedTask) -> Result<Vec<u8>, TaskError> {
    let invalid = |e: ExecError| TaskError::InvalidInput(e.to_string());
    let task: T = decode_task(encoded).map_err(invalid)?;
    let output = task.run()?;
    encode_output::<T>(&output).map_err(invalid)
}

/// Task kind → runner and output check.
#[derive(Clone)]
pub struct TaskRegistry {
    runners: BTreeMap<&'static str, (Runner, OutputCheck)>,
}

impl TaskRegistry {
    /// An empty registry.
    pub fn empty() -> Self {
        TaskRegistry {
            runners: BTreeMap::new(),
        }
    }

    /// Every task kind defined by `vcp-core`.
    pub fn with_builtin_tasks() -> Self {
        let mut registry = Self::empty();
        registry.register::<vcp_core::env::EvalEpisodes>();
        registry.register::<vcp_core::rlvc::ScoreCandidates>();
        registry.register::<vcp_core::rlvc::ExtractFeatures>();
        registry.register::<vcp_core::rljc::ScoreJointCandidates>();
        registry.register::<vcp_core::trees::TreeTask>();
        registry.register::<vcp_core::trees::TreeTopTask>();
        registry.register::<vcp_core::trees::SubtreeTask>();
        registry.register::<vcp_core::trees::ScoredTreeTask>();
        registry
    }

    /// Adds (or replaces) the runner of `T::KIND`.
    pub fn register<T: Task>(&mut self) {
        self.runners
            .insert(T::KIND, (run_typed::<T>, check_typed::<T>));
    }

    /// The kinds this registry runs.
    pub fn kinds(&self) -> impl Iterator<Item = &'static str> + '_ {
        self.runners.keys().copied()
    }

    /// Runs one encoded task.
    pub fn run(&self, task: &EncodedTask) -> Result<Vec<u8>, TaskError> {
        match self.runners.get(task.kind.as_str()) {
            Some((runner, _)) => runner(task),
            None => Err(TaskError::InvalidInput(format!(
                "unknown task kind {:?} (this worker runs {:?})",
                task.kind,
                self.kinds().collect::<Vec<_>>()
            ))),
        }
    }

    /// Checks that `output` is a well-formed output of a task of `kind` (it decodes, whole).
    pub fn check_output(&self, kind: &str, output: &[u8]) -> Result<(), String> {
        match self.runners.get(kind) {
            Some((_, check)) => check(output),
            None => Err(format!("unknown task kind {kind:?}")),
        }
    }
}

/// Runs one assignment and packages its outcome (with how long it took: `execution_us`); a
/// wrong protocol version is a failure.
/// `blobs` are the blobs the assignment names (`TaskAssignment::blobs`), already verified.
pub fn run_assignment(
    registry: &TaskRegistry,
    assignment: &TaskAssignment,
    blobs: Vec<Arc<Blob>>,
) -> TaskResult {
    let started = std::time::Instant::now();
    let ran = match check_version(assignment.protocol_version) {
        Err(refused) => Err(TaskError::InvalidInput(refused.message().to_owned())),
        Ok(()) => registry.run(&encoded_task(assignment, blobs)),
    };
    task_result(assignment, ran, started.elapsed())
}
