//! The encoded form of tasks and outputs, as they cross a process boundary.
//!
//! Payloads are postcard (compact, not self-describing), so every encoded task carries its kind
//! and [`TASK_FORMAT_VERSION`]; a worker refuses what it cannot read instead of misreading it.
//! Large shared inputs are not in the payload but beside it, as [`Blob`]s (see [`super::blob`]).

use super::blob::{Blob, decode_with_blobs, encode_with_blobs};
use super::{ExecError, Task, TaskId};
use std::sync::Arc;

/// Version of the payload encoding; bumped whenever a task's or output's fields change.
/// Version 2: large [`super::Shared`] fields are blob references. Version 3: feature
/// configurations carry colour, dense and appearance settings, and percepts their colour layout.
/// Version 4: evaluation tasks share their policy and task ([`super::Shared`] fields).
/// Version 5: a campus task carries its views' counts, variations and the set shown.
/// Version 6: image percepts carry their keypoints' positions, and features can be composites.
pub const TASK_FORMAT_VERSION: u32 = 6;

/// A task as bytes: what the coordinator sends and a worker decodes by `kind`.
#[derive(Debug, Clone)]
pub struct EncodedTask {
    /// [`Task::KIND`] of the encoded task.
    pub kind: String,
    /// The task's identity.
    pub id: TaskId,
    /// [`TASK_FORMAT_VERSION`] at encoding time.
    pub format_version: u32,
    /// The postcard encoding of the task.
    pub payload: Vec<u8>,
    /// The blobs the payload refers to, each once: built by [`EncodedTask::encode`] (and
    /// shared by every task of the batch that holds the same [`super::Shared`] value); on a
    /// worker, fetched by id before decoding.
    pub blobs: Vec<Arc<Blob>>,
}

impl EncodedTask {
    /// Encodes `task`; its large shared inputs become blobs.
    pub fn encode<T: Task>(task: &T) -> Result<Self, ExecError> {
        let (payload, blobs) = encode_with_blobs(task);
        let payload = payload.map_err(|e| ExecError::Codec {
            kind: T::KIND.to_owned(),
            message: format!("cannot encode task: {e}"),
        })?;
        Ok(EncodedTask {
            kind: T::KIND.to_owned(),
            id: task.id(),
            format_version: TASK_FORMAT_VERSION,
            payload,
            blobs,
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
    decode_with_blobs(&encoded.payload, &encoded.blobs).map_err(|e| {
        codec(format!(
            "malformed payload of task {} (or a blob it refers to): {e}",
            encoded.id
        ))
    })
}

/// Encodes a task's output.
pub fn encode_output<T: Task>(output: &T::Output) -> Result<Vec<u8>, ExecError> {
    postcard::to_stdvec(output).map_err(|e| ExecError::Codec {
        kind: T::KIND.to_owned(),
        message: format!("cannot encode output: {e}"),
    })
}

/// Decodes a task's output: all of `bytes`, so an output with anything after it is malformed.
pub fn decode_output<T: Task>(bytes: &[u8]) -> Result<T::Output, ExecError> {
    let malformed = |message: String| ExecError::Codec {
        kind: T::KIND.to_owned(),
        message: format!("malformed output: {message}"),
    };
    let (output, rest) = postcard::take_from_bytes(bytes).map_err(|e| malformed(e.to_string()))?;
    if !rest.is_empty() {
        return Err(malformed(format!(
            "{} bytes follow the output's {}",
            rest.len(),
            bytes.len() - rest.len()
        )));
    }
    Ok(output)
}
