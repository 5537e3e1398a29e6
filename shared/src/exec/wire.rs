//! The encoded form of tasks and outputs, as they cross a process boundary.
//!
//! Payloads are postcard (compact, not self-describing), so every encoded task carries its kind
//! and [`TASK_FORMAT_VERSION`]; a worker refuses what it cannot read instead of misreading it.

use super::{ExecError, Task, TaskId};
use serde::{Deserialize, Serialize};

/// Version of the payload encoding; bumped whenever a task's or output's fields change.
pub const TASK_FORMAT_VERSION: u32 = 1;

/// A task as bytes: what the coordinator sends and a worker decodes by `kind`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EncodedTask {
    /// [`Task::KIND`] of the encoded task.
    pub kind: String,
    /// The task's identity.
    pub id: TaskId,
    /// [`TASK_FORMAT_VERSION`] at encoding time.
    pub format_version: u32,
    /// The postcard encoding of the task.
    pub payload: Vec<u8>,
}

impl EncodedTask {
    /// Encodes `task`.
    pub fn encode<T: Task>(task: &T) -> Result<Self, ExecError> {
        let payload = postcard::to_stdvec(task).map_err(|e| ExecError::Codec {
            kind: T::KIND.to_owned(),
            message: format!("cannot encode task: {e}"),
        })?;
        Ok(EncodedTask {
            kind: T::KIND.to_owned(),
            id: task.id(),
            format_version: TASK_FORMAT_VERSION,
            payload,
        })
    }
}

/// Decodes the payload of `encoded` as a `T`, checking kind and version first.
pub fn decode_task<T: Task>(encoded: &EncodedTask) -> Result<T, ExecError> {
    let codec = |message: String| ExecError::Codec {
        kind: encoded.kind.clone(),
        message,
    };
    if encoded.kind != T::KIND {
        return Err(codec(format!("expected a task of kind {}", T::KIND)));
    }
    if encoded.format_version != TASK_FORMAT_VERSION {
        return Err(codec(format!(
            "task format version {} is not supported (this build reads version {TASK_FORMAT_VERSION})",
            encoded.format_version
        )));
    }
    postcard::from_bytes(&encoded.payload)
        .map_err(|e| codec(format!("malformed payload of task {}: {e}", encoded.id)))
}

/// Encodes a task's output.
pub fn encode_output<T: Task>(output: &T::Output) -> Result<Vec<u8>, ExecError> {
    postcard::to_stdvec(output).map_err(|e| ExecError::Codec {
        kind: T::KIND.to_owned(),
        message: format!("cannot encode output: {e}"),
    })
}

/// Decodes a task's output.
pub fn decode_output<T: Task>(bytes: &[u8]) -> Result<T::Output, ExecError> {
    postcard::from_bytes(bytes).map_err(|e| ExecError::Codec {
        kind: T::KIND.to_owned(),
        message: format!("malformed output: {e}"),
    })
}
