//! A worker's memory budget (`vcp worker --memory-mb`): tasks run at once only while their
//! estimates fit in it together, and a task whose estimate alone exceeds it is refused with a
//! failure saying so — the coordinator retries it on any worker, and fails its job with that
//! message once its attempts are spent — rather than run until the process is killed.

use std::sync::Arc;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use vcp_core::exec::Blob;
use vcp_core::limits::{MemoryBudget, human_size};

/// What a task holds while it runs, estimated from its inputs before they are decoded: the
/// encoded payload and blobs (already in memory once fetched) and their decoded values, which
/// are of the same size (postcard writes floats and bytes as they are). A task's working memory
/// beyond its inputs is of their order for vcp's tasks (a tree's sample indices, an image's
/// pyramid): counted as one more copy.
pub fn task_memory_estimate(payload_bytes: usize, blobs: &[Arc<Blob>]) -> u64 {
    let inputs = payload_bytes as u64
        + blobs
            .iter()
            .map(|blob| blob.bytes().len() as u64)
            .sum::<u64>();
    inputs.saturating_mul(3)
}

/// The budget, in whole MiB as semaphore permits.
pub struct MemoryGate {
    budget: MemoryBudget,
    permits: Arc<Semaphore>,
    total: u32,
}

/// MiB of `bytes`, rounded up, at least 1: every task holds something.
fn mib(bytes: u64) -> u64 {
    bytes.div_ceil(1 << 20).max(1)
}

impl MemoryGate {
    /// A gate over `budget` (at most 4 PiB: more than any machine).
    pub fn new(budget: MemoryBudget) -> Self {
        let total = u32::try_from(mib(budget.bytes)).unwrap_or(u32::MAX);
        MemoryGate {
            budget,
            permits: Arc::new(Semaphore::new(total as usize)),
            total,
        }
    }

    /// Reserves `bytes` for task `task_id` until the permit is dropped, waiting while other
    /// tasks hold the budget; refuses at once a task that could never fit.
    pub async fn reserve(&self, task_id: &str, bytes: u64) -> Result<OwnedSemaphorePermit, String> {
        let needed = mib(bytes);
        if needed > u64::from(self.total) {
            return Err(format!(
                "task {task_id} needs about {} (its inputs, held encoded and decoded, and its \
                 working memory), more than this worker's {}: raise {} or run it on a larger \
                 worker",
                human_size(bytes),
                self.budget.describe(),
                self.budget.flag
            ));
        }
        Arc::clone(&self.permits)
            .acquire_many_owned(needed as u32)
            .await
            .map_err(|_| "the worker is stopping".to_owned())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use futures_util::FutureExt;

    fn gate(mb: u64) -> MemoryGate {
        MemoryGate::new(MemoryBudget {
            bytes: mb << 20,
            flag: "vcp worker --memory-mb",
        })
    }

    #[test]
    fn the_estimate_counts_the_payload_and_every_blob() {
        let blob = Arc::new(Blob::new(vec![7; 1 << 20]));
        assert_eq!(task_memory_estimate(1000, &[]), 3000);
        assert_eq!(
            task_memory_estimate(1000, &[Arc::clone(&blob), blob]),
            3 * (1000 + 2 * (1 << 20))
        );
    }

    #[tokio::test]
    async fn a_task_beyond_the_budget_is_refused_with_the_budget_and_the_flag() {
        let gate = gate(2);
        let message = gate.reserve("trees/tree-3", 3 << 20).await.unwrap_err();
        assert!(message.contains("trees/tree-3"), "{message}");
        assert!(message.contains("3 MiB"), "{message}");
        assert!(message.contains("2 MiB"), "{message}");
        assert!(message.contains("vcp worker --memory-mb"), "{message}");
    }

    #[tokio::test]
    async fn tasks_that_fit_together_run_together_and_the_others_wait() {
        let gate = gate(4);
        let first = gate.reserve("a", 3 << 20).await.unwrap();
        // 3 + 2 MiB do not fit in 4: the second waits for the first.
        let waiting = gate.reserve("b", 2 << 20);
        tokio::pin!(waiting);
        assert!(
            waiting.as_mut().now_or_never().is_none(),
            "the second task must wait while the first holds the budget"
        );
        drop(first);
        assert!(waiting.await.is_ok());
        // A task of exactly the budget fits on its own.
        assert!(gate.reserve("c", 4 << 20).await.is_ok());
    }
}
