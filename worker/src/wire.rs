//! Where the core library's tasks meet the wire's messages, both ways: an [`EncodedTask`]
//! becomes a [`TaskAssignment`] and back, a run's output or [`TaskError`] becomes a
//! [`TaskResult`], and a [`TaskFailure`] becomes a [`TaskError`] again. The coordinator's
//! executor, the in-process executor and the remote worker all go through here, so a task
//! changes shape the same way whoever runs it.

use std::sync::Arc;
use std::time::Duration;
use tonic::Status;
use vcp_core::exec::{Blob, BlobId, EncodedTask, TaskError, TaskId};
use vcp_proto::v1::{TaskAssignment, TaskFailure, TaskResult, task_result::Outcome};
use vcp_proto::{PROTOCOL_VERSION, hash_field};

/// The assignment of `encoded`, a task of job `job_id` known by `task_hash` (empty where
/// results are not looked up by hash). The task's blobs are handed back beside it: the
/// assignment names them by id only.
pub fn task_assignment(
    job_id: &str,
    task_hash: Vec<u8>,
    encoded: EncodedTask,
) -> (TaskAssignment, Vec<Arc<Blob>>) {
    let assignment = TaskAssignment {
        protocol_version: PROTOCOL_VERSION,
        job_id: job_id.to_owned(),
        task_id: encoded.id.0,
        kind: encoded.kind,
        format_version: encoded.format_version,
        payload: encoded.payload,
        task_hash,
        blobs: encoded.blobs.iter().map(|b| b.id().0.to_vec()).collect(),
    };
    (assignment, encoded.blobs)
}

/// The encoded task `assignment` carries, with the `blobs` it names (fetched and verified).
pub(crate) fn encoded_task(assignment: &TaskAssignment, blobs: Vec<Arc<Blob>>) -> EncodedTask {
    EncodedTask {
        kind: assignment.kind.clone(),
        id: TaskId(assignment.task_id.clone()),
        format_version: assignment.format_version,
        payload: assignment.payload.clone(),
        blobs,
    }
}

/// The result of `assignment`: its output or why it failed, and how long it executed.
pub fn task_result(
    assignment: &TaskAssignment,
    ran: Result<Vec<u8>, TaskError>,
    execution: Duration,
) -> TaskResult {
    TaskResult {
        protocol_version: PROTOCOL_VERSION,
        job_id: assignment.job_id.clone(),
        task_id: assignment.task_id.clone(),
        outcome: Some(match ran {
            Ok(output) => Outcome::Output(output),
            Err(error) => Outcome::Failure(task_failure(error)),
        }),
        task_hash: assignment.task_hash.clone(),
        execution_us: u64::try_from(execution.as_micros()).unwrap_or(u64::MAX),
    }
}

/// A task's error as the wire carries it. An invalid input is the one permanent failure: the
/// task is pure, so it fails the same way on every worker and no retry is made.
pub fn task_failure(error: TaskError) -> TaskFailure {
    match error {
        TaskError::InvalidInput(message) => TaskFailure {
            message,
            permanent: true,
        },
        TaskError::Failed(message) => TaskFailure {
            message,
            permanent: false,
        },
    }
}

/// [`task_failure`] read back, for the executor whose task it was.
pub fn task_error(failure: TaskFailure) -> TaskError {
    if failure.permanent {
        TaskError::InvalidInput(failure.message)
    } else {
        TaskError::Failed(failure.message)
    }
}

/// A blob id field of a request: exactly 32 bytes, else INVALID_ARGUMENT naming the field.
pub fn blob_id_field(bytes: &[u8], field: &str) -> Result<BlobId, Status> {
    hash_field(bytes, field).map(BlobId)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_failure_crosses_the_wire_and_comes_back_the_same_error() {
        for error in [
            TaskError::InvalidInput("the layout has no goal".into()),
            TaskError::Failed("out of memory".into()),
        ] {
            let failure = task_failure(error.clone());
            // Only an invalid input is not retried.
            assert_eq!(
                failure.permanent,
                matches!(error, TaskError::InvalidInput(_))
            );
            assert_eq!(task_error(failure), error);
        }
    }

    #[test]
    fn an_assignment_names_its_blobs_and_gives_back_the_encoded_task() {
        let blob = Arc::new(Blob::with_piece_len(vec![3; 40_000], 16 * 1024));
        let encoded = EncodedTask {
            kind: "eval-episodes".into(),
            id: TaskId("eval/episodes-0-9".into()),
            format_version: 2,
            payload: vec![1, 2, 3],
            blobs: vec![Arc::clone(&blob)],
        };
        let (assignment, blobs) = task_assignment("job-1", vec![9; 32], encoded);
        assert_eq!(assignment.protocol_version, PROTOCOL_VERSION);
        assert_eq!(assignment.job_id, "job-1");
        assert_eq!(assignment.task_hash, vec![9; 32]);
        assert_eq!(assignment.blobs, vec![blob.id().0.to_vec()]);
        let back = encoded_task(&assignment, blobs);
        assert_eq!(
            (back.kind.as_str(), back.id.0.as_str(), back.format_version),
            ("eval-episodes", "eval/episodes-0-9", 2)
        );
        assert_eq!(back.payload, vec![1, 2, 3]);
        assert_eq!(back.blobs[0].id(), blob.id());

        let result = task_result(
            &assignment,
            Err(TaskError::Failed("no".into())),
            Duration::from_millis(3),
        );
        assert_eq!(
            (result.job_id.as_str(), result.task_id.as_str()),
            ("job-1", "eval/episodes-0-9")
        );
        assert_eq!(result.task_hash, vec![9; 32]);
        assert_eq!(result.execution_us, 3000);
        assert!(matches!(
            result.outcome,
            Some(Outcome::Failure(TaskFailure {
                permanent: false,
                ..
            }))
        ));
    }
}
