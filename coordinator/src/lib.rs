//! The `vcp` command as a library: the binary (`main.rs`) only parses the command line and maps
//! failures to exit codes. The fuzz targets reach the same job parser, model loaders and
//! request checks through it.

pub mod cli;
pub mod cluster;
pub mod cluster_cli;
pub mod commands;
pub mod drivers;
pub mod job_keys;
pub mod job_overrides;
pub mod run_dir;
pub mod terminal;

/// A failure caused by what the user gave us (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);
