//! `vcp`: learn visual control policies from the command line.
//!
//! `main` parses the command line, runs the command and maps failures to exit codes: 2 for a
//! user's bad input (job files, flags, paths), 1 for anything else.

use clap::Parser;
use std::process::ExitCode;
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

/// Colour on stderr only where a person reads it: a terminal, and no `NO_COLOR` (no-color.org).
fn colour_on_stderr() -> bool {
    use std::io::IsTerminal;
    wants_colour(
        std::io::stderr().is_terminal(),
        std::env::var_os("NO_COLOR"),
    )
}

fn wants_colour(terminal: bool, no_color: Option<std::ffi::OsString>) -> bool {
    terminal && no_color.is_none_or(|value| value.is_empty())
}

/// `error:`, in bold red when `colour`.
fn error_label(colour: bool) -> &'static str {
    if colour {
        "\x1b[1;31merror:\x1b[0m"
    } else {
        "error:"
    }
}

fn is_usage_error(error: &anyhow::Error) -> bool {
    error
        .chain()
        .any(|cause| cause.is::<UsageError>() || cause.is::<vcp_shared::job::JobError>())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_are_coloured_on_a_terminal_unless_no_color_is_set() {
        assert!(wants_colour(true, None));
        // NO_COLOR set to anything but the empty string turns colour off.
        assert!(!wants_colour(true, Some("1".into())));
        assert!(wants_colour(true, Some("".into())));
        assert!(!wants_colour(false, None));
        assert_eq!(error_label(false), "error:");
        assert!(error_label(true).starts_with('\x1b') && error_label(true).contains("error:"));
    }
}
