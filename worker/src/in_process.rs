//! An executor that runs tasks the way a remote worker does, on local threads.

use super::Executor;
use crate::registry::{TaskRegistry, run_assignment};
use crate::wire::{task_assignment, task_error};
use prost::Message;
use vcp_core::exec::{EncodedTask, ExecError, InOrder, Task, decode_output};
use vcp_proto::v1::{TaskAssignment, TaskResult, task_result::Outcome};

/// Encodes each task as a [`TaskAssignment`], passes it as bytes through the registry and
/// decodes the [`TaskResult`]: every serialisation a cluster run does, minus the network and
/// the piece transfer of blobs. A job run this way proves that each of its tasks survives the
/// wire.
pub struct InProcessExecutor {
    registry: TaskRegistry,
    job_id: String,
    pool: rayon::ThreadPool,
}

impl InProcessExecutor {
    /// `threads` worker threads (0: one per core) running tasks of `job_id`.
    pub fn new(job_id: impl Into<String>, threads: usize) -> Result<Self, ExecError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("vcp-worker-{i}"))
            .build()
            .map_err(|e| ExecError::Unavailable(format!("cannot start {threads} threads: {e}")))?;
        Ok(InProcessExecutor {
            registry: TaskRegistry::with_builtin_tasks(),
            job_id: job_id.into(),
            pool,
        })
    }

    /// Runs `task`, already encoded as `encoded`, through the registry.
    fn run_one<T: Task>(&self, task: &T, encoded: EncodedTask) -> Result<T::Output, ExecError> {
        // Results are not looked up by hash in process, so none is computed.
        let (assignment, blobs) = task_assignment(&self.job_id, Vec::new(), encoded);
        let codec = |message: String| ExecError::Codec {
            kind: T::KIND.to_owned(),
            message,
        };
        // Each form is dropped once the next is made: one copy of the payload at a time.
        let on_the_wire = assignment.encode_to_vec();
        drop(assignment);
        let received = TaskAssignment::decode(on_the_wire.as_slice())
            .map_err(|e| codec(format!("assignment does not decode: {e}")))?;
        drop(on_the_wire);
        // The blobs are handed over as they are (no pieces to move within one process): each is
        // shared by the batch's tasks and decoded once.
        let reply = run_assignment(&self.registry, &received, blobs).encode_to_vec();
        let result = TaskResult::decode(reply.as_slice())
            .map_err(|e| codec(format!("result does not decode: {e}")))?;
        match result.outcome {
            Some(Outcome::Output(bytes)) => decode_output::<T>(&bytes),
            Some(Outcome::Failure(failure)) => Err(ExecError::Task {
                id: task.id(),
                kind: T::KIND,
                source: task_error(failure),
            }),
            None => Err(codec("result has no outcome".into())),
        }
    }
}

impl Executor for InProcessExecutor {
    /// Each task is a job of the pool, started in batch order; outputs are handed over from
    /// this thread as soon as the ones before them are in (so `vcp run` writes a forest's
    /// model while its last trees grow, as a coordinator does).
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        mut each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError> {
        let mut outputs = InOrder::new(batch.len());
        // The failure of lowest index: outputs are handed over up to it, and it is returned.
        let mut first_failure: Option<(usize, ExecError)> = None;
        let mut keep = |i: usize, result: Result<T::Output, ExecError>| match result {
            Ok(output) => outputs.put(i, output, &mut each),
            Err(error) => {
                if first_failure.as_ref().is_none_or(|(first, _)| i < *first) {
                    first_failure = Some((i, error));
                }
            }
        };
        // A task is encoded just before a pool thread is free for it, and dropped with its
        // encoded form once it has run: a batch's encoded inputs (and the values decoded from
        // them) are alive for the tasks in flight only, not for the whole batch. Encoding runs
        // here, off the pool: a batch's shared inputs are encoded (and their pieces hashed, in
        // parallel) once, inside a `OnceLock`. A pool thread doing that would steal another
        // task of the batch while it waits for the hashing, block on the same lock, and
        // deadlock the pool.
        let ahead = 2 * self.parallelism();
        self.pool.in_place_scope_fifo(|scope| {
            let (sender, received) = std::sync::mpsc::channel();
            let mut in_flight = 0;
            for (i, task) in batch.into_iter().enumerate() {
                if in_flight == ahead
                    && let Ok((done, result)) = received.recv()
                {
                    in_flight -= 1;
                    keep(done, result);
                }
                let encoded = match EncodedTask::encode(&task) {
                    Ok(encoded) => encoded,
                    Err(error) => {
                        keep(i, Err(error));
                        break;
                    }
                };
                let sender = sender.clone();
                in_flight += 1;
                scope.spawn_fifo(move |_| {
                    let result = self.run_one(&task, encoded);
                    drop(task);
                    let _ = sender.send((i, result));
                });
            }
            drop(sender);
            for (i, result) in received {
                keep(i, result);
            }
        });
        match first_failure {
            Some((_, error)) => Err(error),
            None if !outputs.is_complete() => {
                Err(ExecError::Unavailable("a task has no result".into()))
            }
            None => Ok(()),
        }
    }

    fn parallelism(&self) -> usize {
        self.pool.current_num_threads()
    }
}
