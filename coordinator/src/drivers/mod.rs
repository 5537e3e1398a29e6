//! Job drivers: run one kind of job's learning loop with an executor and write its outputs.

pub mod evaluation;
pub mod extra_trees;
pub mod maps;
pub mod perception;
pub mod pictures;
pub mod progress;
pub mod q_learning;
pub mod rljc;
pub mod rlvc;
pub mod vapi;

use crate::run_dir::RunDir;
use progress::{Plan, Reporting};
use serde::Serialize;
use vcp_core::exec::Executor;
use vcp_core::job::Job;
use vcp_core::vision::FeatureConfig;

/// Runs `job`'s driver with `executor`, writing its outputs to `dir`; returns the summary.
/// `vcp run` and the coordinator both come through here; `reporting` says where its
/// progress goes.
pub fn run_job(
    job: &Job,
    executor: &impl Executor,
    dir: &RunDir,
    reporting: &Reporting,
) -> anyhow::Result<String> {
    match job {
        Job::QLearning(q) => q_learning::run(q, executor, dir, reporting),
        Job::Rlvc(job) => rlvc::run(job, executor, dir, reporting),
        Job::Vapi(job) => vapi::run(job, executor, dir, reporting),
        Job::Rljc(job) => rljc::run(job, executor, dir, reporting),
        Job::ExtraTrees(job) => extra_trees::run(job, executor, dir, reporting),
    }
}

/// What `job`'s driver counts and how many there will be: known before it starts.
pub fn plan(job: &Job) -> Plan {
    match job {
        Job::QLearning(q) => q_learning::plan(q),
        Job::Rlvc(job) => rlvc::plan(job),
        Job::Vapi(job) => vapi::plan(job),
        Job::Rljc(job) => rljc::plan(job),
        Job::ExtraTrees(job) => extra_trees::plan(job),
    }
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB; `None` elsewhere.
pub fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find_map(|l| l.strip_prefix("VmHWM:"))?;
    let kib: f64 = line.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib / 1024.0)
}

/// What the report of every learner of images opens with (`report.json`'s first keys).
#[derive(Serialize)]
pub struct ReportHeader<'a> {
    /// The job's name.
    pub job: &'a str,
    /// The features learned with, `detector = "auto"` resolved to its calibrated threshold.
    pub feature_config: &'a FeatureConfig,
    /// The job's kind.
    pub kind: &'static str,
    /// The job's root seed.
    pub seed: u64,
    /// The task's name.
    pub task: &'static str,
}
