//! Starting a coordinator: the store, the scheduler, the resumed jobs, and the gRPC server
//! with health, the token check and TLS.

use super::jobs::Jobs;
use super::scheduler::Scheduler;
use super::service::{ClientApi, ResultWriter, WorkerApi};
use super::store::Store;
use anyhow::Context;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tonic::transport::server::TcpIncoming;
use tonic::transport::{Certificate, Identity, Server, ServerTlsConfig};
use vcp_proto::connect::{
    HTTP2_CONNECTION_WINDOW, HTTP2_MAX_FRAME, HTTP2_STREAM_WINDOW, TokenCheck,
};
use vcp_proto::v1::client_service_server::ClientServiceServer;
use vcp_proto::v1::piece_service_server::PieceServiceServer;
use vcp_proto::v1::worker_service_server::WorkerServiceServer;
use vcp_proto::{MAX_MESSAGE_BYTES, MAX_PIECE_REQUEST_BYTES};
use vcp_worker::pieces::{PieceApi, Throttle};

/// How a coordinator runs.
#[derive(Debug, Clone)]
pub struct CoordinatorOptions {
    /// Address to listen on (port 0: any free port, see `address_file`).
    pub listen: String,
    /// Where the database and blobs live.
    pub data_dir: PathBuf,
    /// A file to write the bound address to (`HOST:PORT`), once the server listens.
    pub address_file: Option<PathBuf>,
    /// The shared token every RPC must carry (none: no authentication).
    pub token: Option<String>,
    /// PEM certificate and key: serve TLS.
    pub tls_identity: Option<(PathBuf, PathBuf)>,
    /// PEM CA: require client certificates signed by it (mutual TLS).
    pub tls_client_ca: Option<PathBuf>,
    /// Lease time of a task without a heartbeat.
    pub lease_time: Duration,
    /// Attempts per task before its job fails.
    pub retry_budget: u32,
    /// Submitted jobs whose memory estimate exceeds it are refused (their drivers run here).
    pub memory: vcp_core::limits::MemoryBudget,
    /// The fixed batch-sizing hint of every job (see `ClusterExecutor::new`).
    pub parallelism: usize,
    /// The fraction of tasks (0 to 1, chosen by hash) run on two distinct workers before their
    /// output is stored.
    pub verify_fraction: f64,
}

fn read_pem(what: &str, path: &PathBuf) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read {what} {}", path.display()))
}

/// Runs a coordinator until SIGINT/SIGTERM.
pub async fn serve(options: CoordinatorOptions) -> anyhow::Result<()> {
    let store = Arc::new(
        tokio::task::spawn_blocking({
            let dir = options.data_dir.clone();
            move || Store::open(&dir)
        })
        .await??,
    );
    let scheduler = Arc::new(
        Scheduler::new(options.lease_time, options.retry_budget).verifying(options.verify_fraction),
    );
    let listener = tokio::net::TcpListener::bind(&options.listen)
        .await
        .map_err(|e| crate::UsageError(format!("cannot listen on {}: {e}", options.listen)))?;
    let address = listener.local_addr()?;

    let mut server = Server::builder()
        .http2_keepalive_interval(Some(Duration::from_secs(10)))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME);
    let tls = options.tls_identity.is_some();
    if let Some((cert, key)) = &options.tls_identity {
        let mut config = ServerTlsConfig::new().identity(Identity::from_pem(
            read_pem("TLS certificate", cert)?,
            read_pem("TLS key", key)?,
        ));
        if let Some(ca) = &options.tls_client_ca {
            config = config.client_ca_root(Certificate::from_pem(read_pem("client CA", ca)?));
        }
        server = server
            .tls_config(config)
            .map_err(|e| crate::UsageError(format!("TLS configuration is unusable: {e}")))?;
    } else if options.tls_client_ca.is_some() {
        return Err(crate::UsageError(
            "--tls-client-ca needs --tls-cert and --tls-key (mutual TLS is TLS first)".into(),
        )
        .into());
    }
    if options.token.is_none() {
        tracing::warn!("no token configured: any client that reaches this port can use it");
    }

    // Only now that the store is open and the port bound: resume the unfinished jobs.
    let jobs = Jobs::start(
        Arc::clone(&store),
        Arc::clone(&scheduler),
        &options.data_dir,
        options.parallelism,
        options.memory,
    );

    let (health, health_service) = tonic_health::server::health_reporter();
    health.set_serving::<ClientServiceServer<ClientApi>>().await;
    health.set_serving::<WorkerServiceServer<WorkerApi>>().await;
    // The coordinator seeds every blob of its running batches.
    let throttle = Throttle::from_env().map_err(anyhow::Error::msg)?;
    let piece_api =
        PieceServiceServer::new(PieceApi::new(Arc::clone(scheduler.tracker()), throttle))
            .max_decoding_message_size(MAX_PIECE_REQUEST_BYTES)
            .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let check = TokenCheck::new(options.token.as_deref());
    let client_api = ClientServiceServer::new(ClientApi {
        jobs: Arc::clone(&jobs),
        scheduler: Arc::clone(&scheduler),
    })
    .max_decoding_message_size(MAX_MESSAGE_BYTES)
    .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let worker_api = WorkerServiceServer::new(WorkerApi {
        scheduler: Arc::clone(&scheduler),
        jobs: Arc::clone(&jobs),
        results: ResultWriter::start(Arc::clone(&jobs)),
        registry: Arc::new(vcp_worker::TaskRegistry::with_builtin_tasks()),
    })
    .max_decoding_message_size(MAX_MESSAGE_BYTES)
    .max_encoding_message_size(MAX_MESSAGE_BYTES);

    // Expired leases go back to the queue: checked every quarter lease.
    let reaper = {
        let scheduler = Arc::clone(&scheduler);
        let period = (options.lease_time / 4).max(Duration::from_millis(10));
        tokio::spawn(async move {
            let mut ticker = tokio::time::interval(period);
            loop {
                ticker.tick().await;
                scheduler.expire_leases();
            }
        })
    };

    if let Some(file) = &options.address_file {
        // Written atomically, so a reader never sees half an address.
        let partial = file.with_extension("partial");
        std::fs::write(&partial, address.to_string())
            .and_then(|()| std::fs::rename(&partial, file))
            .with_context(|| format!("cannot write the address file {}", file.display()))?;
    }
    tracing::info!(%address, tls, data_dir = %options.data_dir.display(),
        verify_fraction = options.verify_fraction, "coordinator listening");
    eprintln!(
        "vcp coordinator listening on {}://{address}",
        if tls { "https" } else { "http" }
    );

    // Health stays outside the token check, so probes need no secret.
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = server
        .add_service(health_service)
        .add_service(tonic::service::interceptor::InterceptedService::new(
            client_api,
            check.clone(),
        ))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            worker_api,
            check.clone(),
        ))
        .add_service(tonic::service::interceptor::InterceptedService::new(
            piece_api, check,
        ))
        // `Server::tcp_nodelay` does not reach connections from a listener of ours: without
        // this, a small reply can wait ~40 ms for a delayed ACK (Nagle).
        .serve_with_incoming_shutdown(
            TcpIncoming::from(listener).with_nodelay(Some(true)),
            async {
                let _ = stopped.await;
            },
        );
    tokio::pin!(server);
    tokio::select! {
        served = &mut server => served.context("the gRPC server failed")?,
        () = shutdown_signal() => {
            tracing::info!("stopping: finishing the calls in flight");
            let _ = stop.send(());
            // Watch streams and long polls would hold a graceful stop forever: bound it.
            tokio::select! {
                served = &mut server => served.context("the gRPC server failed")?,
                () = tokio::time::sleep(Duration::from_secs(5)) => {
                    tracing::warn!("calls still open after 5 s; stopping anyway");
                }
            }
        }
    }
    reaper.abort();
    jobs.requeue_running();
    tracing::info!("coordinator stopped; unfinished jobs resume at the next start");
    Ok(())
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut terminate =
            match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
                Ok(signal) => signal,
                Err(error) => {
                    tracing::warn!(%error, "cannot listen for SIGTERM");
                    let _ = interrupt.await;
                    return;
                }
            };
        tokio::select! {
            _ = interrupt => {}
            _ = terminate.recv() => {}
        }
    }
    #[cfg(not(unix))]
    {
        let _ = interrupt.await;
    }
}
