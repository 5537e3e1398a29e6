//! Task kinds known to this worker, and the execution of one assignment.

use std::collections::BTreeMap;
use std::sync::Arc;
use vcp_proto::PROTOCOL_VERSION;
use vcp_proto::v1::{TaskAssignment, TaskFailure, TaskResult, task_result::Outcome};
use vcp_shared::exec::{
    Blob, EncodedTask, ExecError, Task, TaskError, TaskId, decode_output, decode_task,
    encode_output,
};

/// Why a task failed on a worker: the message, and whether a retry could help.
#[derive(Debug, Clone, PartialEq)]
pub struct Failure {
    /// What went wrong.
    pub message: String,
    /// The input itself is unusable: retrying elsewhere gives the same failure.
    pub permanent: bool,
}

type Runner = fn(&EncodedTask) -> Result<Vec<u8>, Failure>;
/// Decodes an output of one kind, to check it: the coordinator's gate before storing a result.
type OutputCheck = fn(&[u8]) -> Result<(), String>;

fn check_typed<T: Task>(output: &[u8]) -> Result<(), String> {
    decode_output::<T>(output)
        .map(drop)
        .map_err(|e| e.to_string())
}

fn run_typed<T: Task>(encoded: &EncodedTask) -> Result<Vec<u8>, Failure> {
    let task: T = decode_task(encoded).map_err(|e| Failure {
        message: e.to_string(),
        permanent: true,
    })?;
    let output = task.run().map_err(|e| Failure {
        permanent: matches!(e, TaskError::InvalidInput(_)),
        message: e.to_string(),
    })?;
    encode_output::<T>(&output).map_err(|e: ExecError| Failure {
        message: e.to_string(),
        permanent: true,
    })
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

    /// Every task kind defined by `vcp-shared`.
    pub fn with_builtin_tasks() -> Self {
        let mut registry = Self::empty();
        registry.register::<vcp_shared::env::EvalEpisodes>();
        registry.register::<vcp_shared::rlvc::ScoreCandidates>();
        registry.register::<vcp_shared::rlvc::ExtractFeatures>();
        registry.register::<vcp_shared::trees::TreeTask>();
        registry.register::<vcp_shared::trees::TreeTopTask>();
        registry.register::<vcp_shared::trees::SubtreeTask>();
        registry.register::<vcp_shared::trees::ScoredTreeTask>();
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
    pub fn run(&self, task: &EncodedTask) -> Result<Vec<u8>, Failure> {
        match self.runners.get(task.kind.as_str()) {
            Some((runner, _)) => runner(task),
            None => Err(Failure {
                message: format!(
                    "unknown task kind {:?} (this worker runs {:?})",
                    task.kind,
                    self.kinds().collect::<Vec<_>>()
                ),
                permanent: true,
            }),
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
    let outcome = if assignment.protocol_version != PROTOCOL_VERSION {
        Outcome::Failure(TaskFailure {
            message: format!(
                "protocol version {} is not supported (this worker speaks {PROTOCOL_VERSION})",
                assignment.protocol_version
            ),
            permanent: true,
        })
    } else {
        let encoded = EncodedTask {
            kind: assignment.kind.clone(),
            id: TaskId(assignment.task_id.clone()),
            format_version: assignment.format_version,
            payload: assignment.payload.clone(),
            blobs,
        };
        match registry.run(&encoded) {
            Ok(output) => Outcome::Output(output),
            Err(failure) => Outcome::Failure(TaskFailure {
                message: failure.message,
                permanent: failure.permanent,
            }),
        }
    };
    TaskResult {
        protocol_version: PROTOCOL_VERSION,
        job_id: assignment.job_id.clone(),
        task_id: assignment.task_id.clone(),
        outcome: Some(outcome),
        task_hash: assignment.task_hash.clone(),
        execution_us: u64::try_from(started.elapsed().as_micros()).unwrap_or(u64::MAX),
    }
}
