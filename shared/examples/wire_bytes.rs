//! What a learner's batches put on the wire: `wire_bytes JOB.toml [selection_episodes=N]`.
//!
//! Runs a V-API job on local threads and, for every batch, encodes each task the way the
//! cluster executor does ([`EncodedTask::encode`]) and adds up the payloads and the distinct
//! blobs beside them. A blob goes to a worker once however many of its tasks that worker runs,
//! so the bytes a batch sends to `W` workers are its payloads plus at most `W ×` its blobs
//! (each worker that runs one of its tasks fetches each blob once). Batch sizes follow the
//! cluster's fixed parallelism of 16, so the tasks are the ones a cluster run builds.
//!
//! Prints one line per evaluation batch (V-API's selection passes; the final evaluation is the
//! driver's, not the loop's) and a total per task kind. Not a test: the figures are for
//! `docs/experiments.md`.
//!
//! ```text
//! cargo run --release -p vcp-core --example wire_bytes -- \
//!     examples/vapi-visual-gridworld.toml selection_episodes=50
//! ```

use std::collections::{BTreeMap, HashSet};
use std::path::Path;
use std::sync::Mutex;
use vcp_core::exec::{EncodedTask, ExecError, Executor, LocalExecutor, Task};
use vcp_core::job::{Job, load_job};

/// The cluster executor's batch sizing (`ClusterExecutor::parallelism`).
const CLUSTER_PARALLELISM: usize = 16;

/// Workers the "sent" column assumes.
const WORKERS: u64 = 4;

/// What one batch put on the wire.
#[derive(Debug, Default, Clone, Copy)]
struct BatchBytes {
    tasks: u64,
    payload: u64,
    blobs: u64,
}

impl BatchBytes {
    /// Payloads, plus every blob to each of `WORKERS` workers (at most: fewer when a batch has
    /// fewer tasks than workers).
    fn sent(&self) -> u64 {
        self.payload + self.blobs * WORKERS.min(self.tasks)
    }
}

/// Runs tasks on a [`LocalExecutor`], measuring their encoded form first.
struct Measuring {
    inner: LocalExecutor,
    batches: Mutex<Vec<(&'static str, BatchBytes)>>,
}

impl Executor for Measuring {
    fn run_in_order<T: Task>(
        &self,
        batch: Vec<T>,
        each: impl FnMut(usize, T::Output),
    ) -> Result<(), ExecError> {
        let mut bytes = BatchBytes::default();
        let mut seen = HashSet::new();
        for task in &batch {
            let encoded = EncodedTask::encode(task)?;
            bytes.tasks += 1;
            bytes.payload += encoded.payload.len() as u64;
            for blob in &encoded.blobs {
                if seen.insert(blob.id()) {
                    bytes.blobs += blob.bytes().len() as u64;
                }
            }
        }
        self.batches
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((T::KIND, bytes));
        self.inner.run_in_order(batch, each)
    }

    fn parallelism(&self) -> usize {
        CLUSTER_PARALLELISM
    }
}

fn mib(bytes: u64) -> String {
    format!("{:.2}", bytes as f64 / f64::from(1 << 20))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let usage = "usage: wire_bytes JOB.toml [selection_episodes=N]";
    let path = args.next().ok_or(usage)?;
    let Job::Vapi(job) = load_job(Path::new(&path))? else {
        return Err(format!("{path}: wire_bytes measures V-API jobs").into());
    };
    let mut params = job.vapi.clone();
    for arg in args {
        match arg.split_once('=') {
            Some(("selection_episodes", n)) => params.selection_episodes = n.parse()?,
            _ => return Err(format!("{arg:?}: {usage}").into()),
        }
    }
    let executor = Measuring {
        inner: LocalExecutor::new(0)?,
        batches: Mutex::new(Vec::new()),
    };
    let seed = vcp_core::seed::Seed::job(job.seed).child("vapi");
    vcp_core::vapi::learn_observed(&job.task, &params, seed, &executor, &mut |_, _| Ok(()))?;

    let batches = executor
        .batches
        .into_inner()
        .unwrap_or_else(|p| p.into_inner());
    println!("{path}, selection_episodes = {}", params.selection_episodes);
    println!(
        "{:<22} {:>6} {:>12} {:>10} {:>16}",
        "batch", "tasks", "payload_MiB", "blobs_MiB", "sent_to_4_MiB"
    );
    let mut totals: BTreeMap<&str, (u64, BatchBytes)> = BTreeMap::new();
    let mut pass = 0;
    for (kind, bytes) in &batches {
        if *kind == "eval-episodes" {
            println!(
                "{:<22} {:>6} {:>12} {:>10} {:>16}",
                format!("selection pass {pass}"),
                bytes.tasks,
                mib(bytes.payload),
                mib(bytes.blobs),
                mib(bytes.sent())
            );
            pass += 1;
        }
        let total = totals.entry(kind).or_default();
        total.0 += 1;
        total.1.tasks += bytes.tasks;
        total.1.payload += bytes.payload;
        total.1.blobs += bytes.blobs;
    }
    println!("per kind, all batches:");
    for (kind, (count, bytes)) in &totals {
        let sent: u64 = batches
            .iter()
            .filter(|(k, _)| k == kind)
            .map(|(_, b)| b.sent())
            .sum();
        println!(
            "{:<22} {:>6} {:>12} {:>10} {:>16}   ({count} batches)",
            kind,
            bytes.tasks,
            mib(bytes.payload),
            mib(bytes.blobs),
            mib(sent)
        );
    }
    Ok(())
}
