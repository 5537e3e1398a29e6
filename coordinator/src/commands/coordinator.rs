//! `vcp coordinator`: run the cluster's coordinator until SIGINT/SIGTERM.

use super::connect::{ConfigFile, resolve_token, runtime};
use crate::UsageError;
use crate::cluster::server::{CoordinatorOptions, serve};
use crate::cluster_cli::CoordinatorArgs;
use std::time::Duration;

/// Batches are sized for this many parallel tasks, whatever the cluster (see ClusterExecutor).
const BATCH_PARALLELISM: usize = 16;

pub fn coordinator(args: CoordinatorArgs) -> anyhow::Result<()> {
    let config = ConfigFile::load(args.config.as_deref())?;
    let data_dir = args.data_dir.or(config.data_dir.clone()).ok_or_else(|| {
        UsageError(
            "--data-dir (or VCP_DATA_DIR, or data_dir in the config file) is required".into(),
        )
    })?;
    let cert = args.tls_cert.or(config.tls_cert.clone());
    let key = args.tls_key.or(config.tls_key.clone());
    let tls_identity = match (cert, key) {
        (Some(cert), Some(key)) => Some((cert, key)),
        (None, None) => None,
        _ => return Err(UsageError("--tls-cert and --tls-key go together".into()).into()),
    };
    let lease_ms = args.lease_ms.or(config.lease_ms).unwrap_or(15_000);
    if !(50..=3_600_000).contains(&lease_ms) {
        return Err(UsageError(format!(
            "--lease-ms must be between 50 and 3600000, got {lease_ms}"
        ))
        .into());
    }
    let retry_budget = args.retry_budget.or(config.retry_budget).unwrap_or(4);
    if retry_budget == 0 {
        return Err(UsageError("--retry-budget must be at least 1".into()).into());
    }
    let memory = vcp_core::limits::MemoryBudget::from_flag(
        args.memory_mb.or(config.memory_mb),
        "vcp coordinator --memory-mb",
    )
    .map_err(|e| UsageError(e.to_string()))?;
    let verify_fraction = args
        .verify_fraction
        .or(config.verify_fraction)
        .unwrap_or(0.0);
    if !(0.0..=1.0).contains(&verify_fraction) {
        return Err(UsageError(format!(
            "--verify-fraction must be between 0 and 1 (the fraction of tasks run on a second \
             worker), got {verify_fraction}"
        ))
        .into());
    }
    let options = CoordinatorOptions {
        listen: args
            .listen
            .or(config.listen.clone())
            .unwrap_or_else(|| "127.0.0.1:7878".into()),
        data_dir,
        address_file: args.address_file,
        token: resolve_token(args.token.as_deref(), args.token_file.as_deref(), &config)?,
        tls_identity,
        tls_client_ca: args.tls_client_ca.or(config.tls_client_ca.clone()),
        lease_time: Duration::from_millis(lease_ms),
        retry_budget,
        memory,
        parallelism: BATCH_PARALLELISM,
        verify_fraction,
    };
    runtime()?.block_on(serve(options))
}
