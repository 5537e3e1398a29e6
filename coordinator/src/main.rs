//! `vcp`: learn visual control policies from the command line.
//!
//! `main` parses the command line, runs the command and maps failures to exit codes: 2 for a
//! user's bad input (job files, flags, paths), 1 for anything else.

mod cli;
mod cluster;
mod cluster_cli;
mod commands;
mod drivers;
mod job_spec;
mod run_dir;

use clap::Parser;
use std::process::ExitCode;

/// A failure caused by what the user gave us (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        .init();
    match commands::dispatch(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error:#}");
            if is_usage_error(&error) {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

fn is_usage_error(error: &anyhow::Error) -> bool {
    error
        .chain()
        .any(|cause| cause.is::<UsageError>() || cause.is::<vcp_shared::job::JobError>())
}
