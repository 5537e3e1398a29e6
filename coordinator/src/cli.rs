//! The command line, as clap parses it. Doc comments here are the `--help` texts.

use clap::{Parser, Subcommand};
use std::path::PathBuf;

/// vcp learns visual control policies: mappings from camera images straight to actions, by
/// reinforcement learning (RLVC, V-API, RLJC).
#[derive(Debug, Parser)]
#[command(name = "vcp", version, propagate_version = true)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run a job on this machine and write its model and report to a directory.
    Run(RunArgs),
    /// List the built-in tasks and their parameters.
    Tasks(TasksArgs),
}

/// `vcp run`.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The job file (TOML). See examples/ for one per kind.
    pub job: PathBuf,
    /// Output directory [default: runs/<job-name>-<UTC timestamp>]. Must be new or empty.
    #[arg(long, short)]
    pub out: Option<PathBuf>,
    /// Worker threads for the job's tasks (0: one per core).
    #[arg(long, default_value_t = 0)]
    pub threads: usize,
    /// Print no progress, only the final summary.
    #[arg(long, short)]
    pub quiet: bool,
}

/// `vcp tasks`.
#[derive(Debug, clap::Args)]
pub struct TasksArgs {
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}
