//! Tasks and executors: how the learning loops hand out their heavy steps.
//!
//! A [`Task`] is a pure function of its inputs, its parameters and a seed derived from its
//! identity (see [`crate::seed`]): running it twice, anywhere, gives the same output. The learning
//! loops never call rayon or the network: they build a batch of tasks, give it to an
//! [`Executor`], and read the outputs back **in task order**.
//!
//! Two executors share this contract: [`LocalExecutor`] (a rayon pool in this process) and the
//! cluster executor of the coordinator, which sends the [`EncodedTask`] form of each task to
//! workers. Same loop code, same results, whatever ran the tasks.

pub mod blob;
mod local;
mod wire;

pub use blob::{Blob, BlobId, Manifest, Shared};
pub use local::LocalExecutor;
pub use wire::{EncodedTask, TASK_FORMAT_VERSION, decode_output, decode_task, encode_output};

use serde::Serialize;
use serde::de::DeserializeOwned;
use std::fmt;

/// A unit of heavy work: pure, seeded, serialisable.
///
/// Implementations carry everything they read and the seed they draw from; a large input that
/// many tasks share is a [`Shared`] field, which travels as a content-addressed blob. `run`
/// must not read clocks, globals or shared random state.
pub trait Task: Serialize + DeserializeOwned + Send + Sync {
    /// The stable name of this kind of task on the wire, e.g. `"eval-episodes"`.
    const KIND: &'static str;
    /// What the task computes.
    type Output: Serialize + DeserializeOwned + Send;
    /// The task's identity within its job, e.g. `eval/episodes-0-49`; used in errors and logs.
    fn id(&self) -> TaskId;
    /// Computes the output.
    fn run(&self) -> Result<Self::Output, TaskError>;
}

/// Runs batches of tasks and returns their outputs in task order.
pub trait Executor: Send + Sync {
    /// Runs every task of `batch` and hands output `i` to `each(i, output)` in batch order, as
    /// soon as it and every output before it are done where the executor can (so a caller can
    /// use the first outputs — write them out, add them up — while later tasks still run), or
    /// all at the end. If any task fails, the error of the first failing task (in batch order)
    /// is returned, and the outputs handed over before it are all there will be.
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError>;

    /// Runs every task of `batch`; output `i` belongs to task `i`. If any task fails, the error
    /// of the first failing task (in batch order) is returned.
    fn run<T: Task>(&self, batch: Vec<T>) -> Result<Vec<T::Output>, ExecError> {
        let mut outputs = Vec::with_capacity(batch.len());
        self.run_in_order(batch, |_, output| outputs.push(output))?;
        Ok(outputs)
    }

    /// How many tasks this executor runs at once (used to size batches).
    fn parallelism(&self) -> usize;
}

/// The outputs of a batch, completing in any order and handed over in batch order as soon as
/// every one before them is in: the bookkeeping of [`Executor::run_in_order`].
#[derive(Debug)]
pub struct InOrder<O> {
    slots: Vec<Option<O>>,
    handed: usize,
}

impl<O> InOrder<O> {
    /// Nothing in yet, for a batch of `len` tasks.
    pub fn new(len: usize) -> Self {
        InOrder {
            slots: (0..len).map(|_| None).collect(),
            handed: 0,
        }
    }

    /// Takes output `i`, then hands every output that is now next in order to `each`.
    pub fn put(&mut self, i: usize, output: O, each: &mut impl FnMut(usize, O)) {
        if let Some(slot) = self.slots.get_mut(i) {
            *slot = Some(output);
        }
        while let Some(output) = self.slots.get_mut(self.handed).and_then(Option::take) {
            each(self.handed, output);
            self.handed += 1;
        }
    }

    /// Whether every output of the batch was handed over.
    pub fn is_complete(&self) -> bool {
        self.handed == self.slots.len()
    }
}

/// A task's identity within its job, as a `/`-separated path.
#[derive(Debug, Clone, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, serde::Deserialize)]
pub struct TaskId(pub String);

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// Why one task could not produce its output.
#[derive(Debug, Clone, PartialEq, thiserror::Error, Serialize, serde::Deserialize)]
pub enum TaskError {
    /// The task's parameters or inputs are unusable (a user or caller error).
    #[error("invalid task input: {0}")]
    InvalidInput(String),
    /// The computation itself failed.
    #[error("{0}")]
    Failed(String),
}

/// Why a batch could not be run.
#[derive(Debug, thiserror::Error)]
pub enum ExecError {
    /// A task of the batch failed.
    #[error("task {id} ({kind}) failed: {source}")]
    Task {
        /// The failing task's identity.
        id: TaskId,
        /// Its kind.
        kind: &'static str,
        /// What went wrong.
        source: TaskError,
    },
    /// A task or output could not be encoded or decoded.
    #[error("task {kind}: {message}")]
    Codec {
        /// The task kind.
        kind: String,
        /// What was wrong with the bytes.
        message: String,
    },
    /// The executor itself could not be set up or reached.
    #[error("executor unavailable: {0}")]
    Unavailable(String),
}

#[cfg(test)]
mod tests;
