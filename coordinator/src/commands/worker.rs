//! `vcp worker`: pull tasks from a coordinator and run them, until SIGINT/SIGTERM.

use super::connect::{ConfigFile, connect_options_with, runtime};
use crate::UsageError;
use crate::cluster::server::shutdown_signal;
use crate::cluster_cli::WorkerArgs;
use vcp_worker::{WorkerError, WorkerOptions, run_worker};

pub fn worker(args: WorkerArgs) -> anyhow::Result<()> {
    let config = ConfigFile::load(args.connect.config.as_deref())?;
    let connect = connect_options_with(&args.connect, &config)?;
    let threads = match args.threads.or(config.threads).unwrap_or(0) {
        0 => std::thread::available_parallelism().map_or(1, |n| n.get()),
        n => n,
    };
    crate::cli::check_threads(threads)
        .map_err(|e| UsageError(format!("--threads (or the config's threads): expected {e}")))?;
    let name = args
        .name
        .or(config.name.clone())
        .or_else(|| std::env::var("HOSTNAME").ok())
        .or_else(|| {
            std::fs::read_to_string("/etc/hostname")
                .ok()
                .map(|s| s.trim().to_owned())
        })
        .filter(|n| !n.is_empty())
        .unwrap_or_else(|| "worker".into());
    let cache_mb = args.cache_mb.or(config.cache_mb).unwrap_or(1024);
    if cache_mb == 0 {
        return Err(UsageError("--cache-mb must be at least 1".into()).into());
    }
    let memory = vcp_core::limits::MemoryBudget::from_flag(
        args.memory_mb.or(config.memory_mb),
        "vcp worker --memory-mb",
    )
    .map_err(|e| UsageError(e.to_string()))?;
    let options = WorkerOptions {
        connect,
        threads,
        name,
        listen: args.listen.or(config.piece_listen.clone()),
        advertise: args.advertise.or(config.advertise.clone()),
        cache_bytes: cache_mb.saturating_mul(1 << 20),
        cache_dir: args.cache_dir.or(config.cache_dir.clone()),
        memory,
    };
    runtime()?.block_on(async move {
        let (stop, stopped) = tokio::sync::watch::channel(false);
        tokio::spawn(async move {
            shutdown_signal().await;
            tracing::info!("stop requested");
            let _ = stop.send(true);
        });
        run_worker(options, stopped)
            .await
            .map_err(|error| match error {
                // A bad flag or a refusal (wrong token, version) is the user's to fix.
                WorkerError::Config(_) | WorkerError::Refused(_) => {
                    anyhow::Error::new(UsageError(error.to_string()))
                }
            })
    })
}
