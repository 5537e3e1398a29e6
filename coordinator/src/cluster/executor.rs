//! The cluster executor: the same [`Executor`] contract as `vcp run`'s, with tasks run by
//! remote workers.
//!
//! `run` encodes every task (its large shared inputs become blobs, published on the tracker
//! for the batch's lifetime, so the coordinator serves their pieces), hashes it, takes the outputs already in the result table (so a
//! restarted coordinator replaying a job redoes no finished task), queues the rest as leased
//! tasks and blocks until every result is in. Outputs come back in task order, so the learning
//! loop cannot tell it from the local executors; `run_in_order` hands each over as soon as the
//! ones before it are in.

use super::jobs::LiveJob;
use super::scheduler::{Scheduler, TaskOutcome};
use super::store::{Store, TaskHash, crash};
use std::collections::HashMap;
use std::sync::{Arc, mpsc};
use vcp_core::exec::{EncodedTask, ExecError, Executor, InOrder, Task, decode_output};
use vcp_worker::wire::{task_assignment, task_error};

/// The content hash of a task: BLAKE3 over its kind, format version and payload. Equal hashes
/// mean equal tasks, hence (tasks being pure) equal outputs.
pub fn task_hash(task: &EncodedTask) -> TaskHash {
    let mut hasher = blake3::Hasher::new_derive_key("vcp task v1");
    hasher.update(&(task.kind.len() as u64).to_le_bytes());
    hasher.update(task.kind.as_bytes());
    hasher.update(&task.format_version.to_le_bytes());
    hasher.update(&task.payload);
    *hasher.finalize().as_bytes()
}

/// Runs one job's batches on the cluster.
pub struct ClusterExecutor {
    job: Arc<LiveJob>,
    scheduler: Arc<Scheduler>,
    store: Arc<Store>,
    parallelism: usize,
}

impl ClusterExecutor {
    /// An executor for `job`. `parallelism` is what the loop sizes its batches by: a fixed
    /// number, never the current worker count, so that a replay after a restart builds exactly
    /// the same tasks (and finds their results).
    pub fn new(
        job: Arc<LiveJob>,
        scheduler: Arc<Scheduler>,
        store: Arc<Store>,
        parallelism: usize,
    ) -> Self {
        ClusterExecutor {
            job,
            scheduler,
            store,
            parallelism: parallelism.max(1),
        }
    }
}

impl Executor for ClusterExecutor {
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        mut each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError> {
        let cancelled = || ExecError::Unavailable("the job was cancelled".into());
        if self.job.is_cancelled() {
            return Err(cancelled());
        }
        self.job.add_tasks(batch.len() as u64);
        // Identical tasks in one batch (e.g. two policies that agree) run once.
        let mut positions: HashMap<TaskHash, Vec<usize>> = HashMap::new();
        // Outputs are decoded as their results arrive, while workers still run the others,
        // and handed over in order as soon as the ones before are.
        let mut outputs = InOrder::new(batch.len());
        // The stored bytes of tasks found in the result table, for their copies in the batch.
        let mut stored: HashMap<TaskHash, Vec<u8>> = HashMap::new();
        let decode_failed = |error: ExecError| {
            self.scheduler.cancel_job(self.job.id());
            error
        };
        let (waiter, results) = mpsc::channel();
        let mut remaining = 0;
        // The coordinator serves the batch's blobs until the batch ends (this is dropped).
        let mut publication = self.scheduler.tracker().publication();
        // Encode, look up and queue task by task: workers start on the first task while the
        // coordinator still encodes the others.
        for (i, task) in batch.iter().enumerate() {
            let encoded = match EncodedTask::encode(task) {
                Ok(encoded) => encoded,
                Err(error) => {
                    self.scheduler.cancel_job(self.job.id());
                    return Err(error);
                }
            };
            let hash = task_hash(&encoded);
            let seen = positions.entry(hash).or_default();
            seen.push(i);
            if seen.len() > 1 {
                continue;
            }
            let reusable = match self.store.result(&hash).unwrap_or_else(|e| crash(e)) {
                Some(bytes) => match decode_output::<T>(&bytes) {
                    Ok(output) => Some((output, bytes)),
                    Err(error) => {
                        // Stored by an older build or damaged: run the task again.
                        tracing::warn!(task = %encoded.id, %error,
                            "a stored result does not decode; dropped, the task runs again");
                        self.store.remove_result(&hash).unwrap_or_else(|e| crash(e));
                        None
                    }
                },
                None => None,
            };
            match reusable {
                Some((output, bytes)) => {
                    outputs.put(i, output, &mut each);
                    stored.insert(hash, bytes);
                    self.job.add_done(1, true);
                }
                None => {
                    let (assignment, blobs) =
                        task_assignment(self.job.id(), hash.to_vec(), encoded);
                    for blob in &blobs {
                        publication.add(blob);
                    }
                    self.scheduler
                        .enqueue(self.job.id(), vec![(hash, assignment)], &waiter);
                    remaining += 1;
                }
            }
        }
        drop(waiter);
        // Copies of a task whose result was stored already.
        for (hash, indices) in positions.iter().filter(|(_, p)| p.len() > 1) {
            if let Some(bytes) = stored.get(hash) {
                for &p in &indices[1..] {
                    outputs.put(
                        p,
                        decode_output::<T>(bytes).map_err(decode_failed)?,
                        &mut each,
                    );
                }
                self.job.add_done(indices.len() as u64 - 1, true);
            }
        }
        drop(stored);

        if remaining > 0 {
            // A cancellation that raced with the enqueue: its scheduler sweep may have run
            // before our tasks were queued, so sweep again.
            if self.job.is_cancelled() {
                self.scheduler.cancel_job(self.job.id());
                return Err(cancelled());
            }
            while remaining > 0 {
                let Ok((hash, outcome)) = results.recv() else {
                    return Err(ExecError::Unavailable(
                        "the scheduler dropped this batch".into(),
                    ));
                };
                let Some(indices) = positions.get(&hash) else {
                    continue;
                };
                match outcome {
                    TaskOutcome::Done(bytes) => {
                        for &p in indices {
                            let output = decode_output::<T>(&bytes).map_err(decode_failed)?;
                            outputs.put(p, output, &mut each);
                        }
                        self.job.add_done(indices.len() as u64, false);
                        remaining -= 1;
                    }
                    TaskOutcome::Failed(failure) => {
                        // The batch is lost: stop its other tasks everywhere.
                        self.scheduler.cancel_job(self.job.id());
                        return Err(ExecError::Task {
                            id: batch[indices[0]].id(),
                            kind: T::KIND,
                            source: task_error(failure),
                        });
                    }
                    TaskOutcome::Cancelled => return Err(cancelled()),
                }
            }
        }

        if !outputs.is_complete() {
            return Err(ExecError::Unavailable("a task has no result".into()));
        }
        Ok(())
    }

    fn parallelism(&self) -> usize {
        self.parallelism
    }
}
