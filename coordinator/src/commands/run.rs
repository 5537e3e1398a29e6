//! `vcp run JOB.toml`: run a job on this machine.

use crate::UsageError;
use crate::cli::RunArgs;
use crate::drivers;
use crate::job_overrides::{LoadedJob, load_job_with_overrides};
use crate::run_dir::RunDir;
use vcp_worker::InProcessExecutor;

pub fn run(args: RunArgs) -> anyhow::Result<()> {
    let LoadedJob {
        spec: job,
        text: job_text,
    } = load_job_with_overrides(&args.job, &args.overrides.overrides())?;
    let budget = vcp_core::limits::MemoryBudget::from_flag(args.memory_mb, "vcp run --memory-mb")
        .map_err(|e| UsageError(e.to_string()))?;
    job.check_memory(&budget)
        .map_err(|refusal| UsageError(refusal.to_string()))?;
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => RunDir::default_path(job.name()),
    };
    let run_dir = RunDir::create(&out).map_err(|e| UsageError(e.to_string()))?;
    run_dir.write("job.toml", job_text.as_bytes())?;
    // In-process workers: every task goes through the same encoding a cluster worker decodes.
    let executor = InProcessExecutor::new(job.name(), args.threads)?;
    let reporting = drivers::progress::Reporting::terminal(!args.quiet);
    let summary = drivers::run_job(&job, &executor, &run_dir, &reporting)?;
    println!("{summary}");
    println!("outputs in {}", run_dir.path().display());
    Ok(())
}
