//! `vcp`: learn visual control policies from the command line.
//!
//! `main` parses the command line, runs the command and maps failures to exit codes: 2 for a
//! user's bad input (job files, flags, paths), 1 for anything else.

use clap::Parser;
use std::process::ExitCode;
use vcp_coordinator::terminal::{colour_on_stderr, error_label};
use vcp_coordinator::{UsageError, cli, commands};

fn main() -> ExitCode {
    let args = cli::Cli::parse();
    if args.command.is_local() {
        end_quietly_on_closed_stdout();
    }
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("warn")),
        )
        .with_writer(std::io::stderr)
        // Log lines (the coordinator's and workers' warnings) are coloured as errors are.
        .with_ansi(colour_on_stderr())
        .init();
    match commands::dispatch(args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("{} {error:#}", error_label(colour_on_stderr()));
            if is_usage_error(&error) {
                ExitCode::from(2)
            } else {
                ExitCode::FAILURE
            }
        }
    }
}

/// `vcp tasks | head -1`: when the reader of stdout goes away, end as Unix tools do (killed by
/// SIGPIPE, no message) instead of panicking in `println!`. Rust ignores SIGPIPE by default.
/// Only the commands that open no connection take the Unix default: a TLS peer that cuts a
/// connection during its handshake (mutual TLS refusing a certificate) would otherwise kill the
/// client before it can say why, and the long-running coordinator and worker must not stop
/// with a closed terminal.
fn end_quietly_on_closed_stdout() {
    #[cfg(unix)]
    // SAFETY: called first thing in `main`, before any thread exists; SIG_DFL is a valid
    // disposition for SIGPIPE.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

/// Bad input: a usage error, a job file refused, or a learner's parameter or task refused at
/// learning time (a task's reward that is not a number shows only once it is collected).
fn is_usage_error(error: &anyhow::Error) -> bool {
    error.chain().any(|cause| {
        cause.is::<UsageError>()
            || cause.is::<vcp_core::job::JobError>()
            || cause
                .downcast_ref::<vcp_core::learn_error::LearnError>()
                .is_some_and(|learn| learn.is_bad_input())
    })
}
