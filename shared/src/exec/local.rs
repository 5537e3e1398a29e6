//! The in-process executor: a rayon pool of its own.

use super::{ExecError, Executor, Task};
use rayon::prelude::*;

/// Runs tasks on a dedicated rayon pool in this process.
pub struct LocalExecutor {
    pool: rayon::ThreadPool,
}

impl LocalExecutor {
    /// A pool of `threads` threads (0 means one per core).
    pub fn new(threads: usize) -> Result<Self, ExecError> {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .thread_name(|i| format!("vcp-task-{i}"))
            .build()
            .map_err(|e| ExecError::Unavailable(format!("cannot start {threads} threads: {e}")))?;
        Ok(LocalExecutor { pool })
    }
}

impl Executor for LocalExecutor {
    /// Hands the outputs over once the whole batch is done.
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        mut each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError> {
        // Tasks may take very different times: one rayon job per task balances them.
        let results: Vec<_> = self
            .pool
            .install(|| batch.par_iter().map(|task| task.run()).collect());
        for (i, (result, task)) in results.into_iter().zip(&batch).enumerate() {
            let output = result.map_err(|source| ExecError::Task {
                id: task.id(),
                kind: T::KIND,
                source,
            })?;
            each(i, output);
        }
        Ok(())
    }

    fn parallelism(&self) -> usize {
        self.pool.current_num_threads()
    }
}
