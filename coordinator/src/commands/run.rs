//! `vcp run JOB.toml`: run a job on this machine.

use crate::UsageError;
use crate::cli::RunArgs;
use crate::drivers;
use crate::job_spec::{LoadedJob, load_job_with_overrides};
use crate::run_dir::RunDir;
use vcp_worker::InProcessExecutor;

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let LoadedJob {
        spec: job,
        text: job_text,
    } = load_job_with_overrides(&args.job, &args.overrides.overrides())?;
    check_memory(&job, args.memory_mb)?;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => RunDir::default_path(job.name()),
    };
    let run_dir = RunDir::create(&out).map_err(|e| UsageError(e.to_string()))?;
    run_dir.write("job.toml", job_text.as_bytes())?;
    // In-process workers: every task goes through the same encoding a cluster worker decodes.
    let executor = InProcessExecutor::new(job.name(), args.threads)?;
    let progress = !args.quiet;
    let summary = drivers::run_job(&job, &executor, &run_dir, progress)?;
    println!("{summary}");
    println!("outputs in {}", run_dir.path().display());
    Ok(())
}

/// Refuses a job whose estimate ([`vcp_shared::job::Job::memory_estimate`]) exceeds the budget.
fn check_memory(job: &crate::job_spec::JobSpec, budget_mb: Option<u64>) -> Result<(), UsageError> {
    let crate::job_spec::JobSpec::Shared(shared) = job else {
        return Ok(());
    };
    let Some(estimate) = shared.memory_estimate() else {
        return Ok(());
    };
    let budget = budget_mb.map_or_else(vcp_shared::limits::default_memory_budget, |mb| {
        mb.saturating_mul(1 << 20)
    });
    if estimate <= budget {
        return Ok(());
    }
    Err(UsageError(format!(
        "job {} needs about {} MiB by its counts (interactions × each percept with its \
         descriptors, or one summary per episode), more than the budget of {} MiB (--memory-mb, \
         by default three quarters of this machine's memory): lower the interactions, episodes \
         or max_keypoints, or raise --memory-mb",
        job.name(),
        estimate >> 20,
        budget >> 20
    )))
}
