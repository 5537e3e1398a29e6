//! Job drivers: run one kind of job's learning loop with an executor and write its outputs.

pub mod evaluation;
pub mod extra_trees;
pub mod maps;
pub mod perception;
pub mod pictures;
pub mod progress;
pub mod q_learning;
pub mod refinement;
pub mod rljc;
pub mod rlvc;
pub mod vapi;

use crate::run_dir::RunDir;
use anyhow::Context;
use progress::{Plan, Reporting};
use serde::Serialize;
use vcp_core::env::TaskSpec;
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

/// The task a learner explores: `task`, from every state when `exploring_starts` (the
/// evaluation keeps the task's own starts).
fn training_task(task: &TaskSpec, exploring_starts: bool) -> TaskSpec {
    if exploring_starts {
        task.with_exploring_starts()
    } else {
        task.clone()
    }
}

/// The environment of `task`, built for learning.
fn training_env(task: &TaskSpec) -> anyhow::Result<Box<dyn vcp_core::env::Evaluable>> {
    task.build().context("cannot build the task")
}

/// Peak resident memory of this process (Linux `VmHWM`), in MiB; `None` elsewhere.
pub fn peak_memory_mib() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find_map(|l| l.strip_prefix("VmHWM:"))?;
    let kib: f64 = line.trim().trim_end_matches("kB").trim().parse().ok()?;
    Some(kib / 1024.0)
}

/// What the report of every learner opens with (`report.json`'s first keys).
#[derive(Serialize)]
pub struct ReportHeader<'a> {
    /// The job's name.
    pub job: &'a str,
    /// A learner of images: the features learned with, `detector = "auto"` resolved to its
    /// calibrated threshold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub feature_config: Option<&'a FeatureConfig>,
    /// The job's kind.
    pub kind: &'static str,
    /// The job's root seed.
    pub seed: u64,
    /// The task's name.
    pub task: &'static str,
}

impl<'a> ReportHeader<'a> {
    /// The header of a learner of percepts' report: `features` are those it learned with.
    pub fn of_learner(
        job: &'a str,
        kind: &'static str,
        seed: u64,
        task: &TaskSpec,
        features: &'a FeatureConfig,
    ) -> Self {
        ReportHeader {
            job,
            feature_config: Some(features),
            kind,
            seed,
            task: task.name(),
        }
    }
}
