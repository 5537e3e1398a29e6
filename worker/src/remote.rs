//! The remote worker: registers with a coordinator, pulls leased tasks up to its thread count,
//! runs them with the [`TaskRegistry`] and reports their results.
//!
//! Large task inputs (blobs) come through [`crate::fetch`] into the worker's [`PieceCache`];
//! with `listen` set, the worker serves its pieces to the other workers.
//!
//! It survives the coordinator going away: every call is retried with a capped exponential
//! backoff, and when the coordinator no longer knows it (it restarted) it registers again. On
//! shutdown it stops pulling, finishes the tasks it is running and reports them; tasks it had not
//! started go back to the queue when their lease expires.

use crate::fetch::Fetcher;
use crate::memory::{MemoryGate, task_memory_estimate};
use crate::pieces::{PieceApi, PieceCache, Throttle};
use crate::registry::{TaskRegistry, run_assignment};
use crate::wire::task_result;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::{Semaphore, watch};
use tonic::Status;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::{Certificate, Channel, Identity, Server, ServerTlsConfig};
use vcp_core::exec::TaskError;
use vcp_core::limits::MemoryBudget;
use vcp_proto::connect::CONNECTIONS_CUT_OVER_TLS;
use vcp_proto::connect::{
    BearerToken, ConnectOptions, HTTP2_CONNECTION_WINDOW, HTTP2_MAX_FRAME, HTTP2_STREAM_WINDOW,
    TokenCheck, endpoint, status_account, tls_problem,
};
use vcp_proto::v1::piece_service_server::PieceServiceServer;
use vcp_proto::v1::worker_service_client::WorkerServiceClient;
use vcp_proto::v1::{
    HeartbeatRequest, LeaveWorkerRequest, PullTasksRequest, RegisterWorkerRequest,
    ReportResultRequest, TaskAssignment,
};
use vcp_proto::{ErrorKind, MAX_MESSAGE_BYTES, MAX_PIECE_REQUEST_BYTES, PROTOCOL_VERSION};

/// How a worker runs.
#[derive(Debug, Clone)]
pub struct WorkerOptions {
    /// Where the coordinator is and how to authenticate.
    pub connect: ConnectOptions,
    /// Tasks run at once (at least 1).
    pub threads: usize,
    /// The name shown by `vcp workers`.
    pub name: String,
    /// Serve this worker's pieces to other workers on this address (`HOST:PORT`; port 0: any
    /// free port). None: it only fetches.
    pub listen: Option<String>,
    /// The URL other workers reach the piece service at (default: `http://` or, with a TLS
    /// identity, `https://` and the bound address).
    pub advertise: Option<String>,
    /// Bytes of blobs the cache keeps in memory.
    pub cache_bytes: u64,
    /// A directory that keeps whole blobs across restarts.
    pub cache_dir: Option<PathBuf>,
    /// Memory for running tasks (see [`crate::memory`]).
    pub memory: MemoryBudget,
}

/// Why a worker stopped.
#[derive(Debug, thiserror::Error)]
pub enum WorkerError {
    /// The options are unusable (URL, TLS files, token).
    #[error("{0}")]
    Config(String),
    /// The coordinator refused this worker for good (wrong token, wrong version, bad request).
    #[error("the coordinator refused this worker: {0}")]
    Refused(String),
}

/// More than can ever be in flight: shutdown takes them all to wait for every report.
const IN_FLIGHT_PERMITS: u32 = 1 << 20;

type Client = WorkerServiceClient<InterceptedService<Channel, BearerToken>>;

/// The address this machine reaches the coordinator at `url` from: on the network it shares
/// with the coordinator (a compose network, a cluster's LAN), the one other workers reach it
/// at. A UDP socket "connected" to the coordinator asks the kernel for the route; no packet is
/// sent. Errors say why there is none.
async fn address_towards(url: &str) -> Result<std::net::IpAddr, String> {
    let authority = url
        .split_once("://")
        .map_or(url, |(_, rest)| rest)
        .split('/')
        .next()
        .unwrap_or_default();
    let coordinator = tokio::net::lookup_host(authority)
        .await
        .map_err(|e| format!("the coordinator's address {authority} does not resolve ({e})"))?
        .next()
        .ok_or_else(|| format!("the coordinator's address {authority} resolves to nothing"))?;
    let unspecified: std::net::SocketAddr = if coordinator.is_ipv4() {
        (std::net::Ipv4Addr::UNSPECIFIED, 0).into()
    } else {
        (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let route = std::net::UdpSocket::bind(unspecified)
        .and_then(|socket| {
            socket.connect(coordinator)?;
            socket.local_addr()
        })
        .map_err(|e| format!("no route to the coordinator at {coordinator} ({e})"))?;
    Ok(route.ip())
}

/// Starts the piece service on `listen`; returns the URL to advertise.
async fn serve_pieces(
    options: &WorkerOptions,
    cache: Arc<PieceCache>,
) -> Result<(String, tokio::task::JoinHandle<()>), WorkerError> {
    let listen = options.listen.as_deref().unwrap_or_default();
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .map_err(|e| WorkerError::Config(format!("cannot listen on {listen}: {e}")))?;
    let address = listener
        .local_addr()
        .map_err(|e| WorkerError::Config(format!("cannot listen on {listen}: {e}")))?;
    let tls = options.connect.tls_identity.is_some();
    let scheme = if tls { "https" } else { "http" };
    let url = match &options.advertise {
        Some(url) => url.clone(),
        None if address.ip().is_unspecified() => {
            let ip = address_towards(&options.connect.url).await.map_err(|why| {
                WorkerError::Config(format!(
                    "--listen {listen} binds every interface, and {why}: give --advertise URL, \
                     the address other workers reach this one at"
                ))
            })?;
            let url = format!(
                "{scheme}://{}",
                std::net::SocketAddr::new(ip, address.port())
            );
            tracing::info!(%url, "advertising the piece service at this worker's address towards the coordinator");
            url
        }
        None => format!("{scheme}://{address}"),
    };
    let mut server = Server::builder()
        .initial_stream_window_size(HTTP2_STREAM_WINDOW)
        .initial_connection_window_size(HTTP2_CONNECTION_WINDOW)
        .max_frame_size(HTTP2_MAX_FRAME);
    if let Some((cert, key)) = &options.connect.tls_identity {
        // The worker's client identity serves TLS too; with a CA, peers need certificates
        // signed by it (mutual TLS), as the coordinator does.
        let read = |path: &PathBuf| {
            std::fs::read(path)
                .map_err(|e| WorkerError::Config(format!("cannot read {}: {e}", path.display())))
        };
        let mut config =
            ServerTlsConfig::new().identity(Identity::from_pem(read(cert)?, read(key)?));
        if let Some(ca) = &options.connect.tls_ca {
            config = config.client_ca_root(Certificate::from_pem(read(ca)?));
        }
        server = server
            .tls_config(config)
            .map_err(|e| WorkerError::Config(format!("TLS configuration is unusable: {e}")))?;
    }
    let throttle = Throttle::from_env().map_err(WorkerError::Config)?;
    let service = PieceServiceServer::new(PieceApi::new(cache, throttle))
        .max_decoding_message_size(MAX_PIECE_REQUEST_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let check = TokenCheck::new(options.connect.token.as_deref());
    let router = server.add_service(InterceptedService::new(service, check));
    let handle = tokio::spawn(async move {
        // As on the coordinator: `tcp_nodelay` does not reach connections from our listener.
        let incoming =
            tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
        if let Err(error) = router.serve_with_incoming(incoming).await {
            tracing::error!(%error, "the piece service stopped");
        }
    });
    tracing::info!(%url, "serving pieces");
    Ok((url, handle))
}

/// Statuses that no retry can fix: the worker exits with the coordinator's message. A TLS
/// set-up the coordinator refuses (or that refuses the coordinator) is one of them.
fn is_fatal(status: &Status) -> bool {
    matches!(
        ErrorKind::of(status),
        Some(
            ErrorKind::BadToken
                | ErrorKind::Forbidden
                | ErrorKind::InvalidRequest
                | ErrorKind::OtherVersion
                | ErrorKind::Unsupported
        )
    ) || tls_problem(&status_account(status)).is_some()
}

fn describe(status: &Status) -> String {
    let account = status_account(status);
    match tls_problem(&account) {
        Some(problem) => format!("{problem} ({account})"),
        None => format!("{:?}: {account}", status.code()),
    }
}

/// Capped exponential backoff between attempts to reach the coordinator.
struct Backoff {
    next: Duration,
}

impl Backoff {
    const FIRST: Duration = Duration::from_millis(50);
    const MAX: Duration = Duration::from_secs(5);

    fn new() -> Self {
        Backoff { next: Self::FIRST }
    }
    fn reset(&mut self) {
        self.next = Self::FIRST;
    }
    async fn wait(&mut self) {
        tokio::time::sleep(self.next).await;
        self.next = (self.next * 2).min(Self::MAX);
    }
}

/// One registration: the id and secret every call quotes.
#[derive(Clone)]
pub(crate) struct Session {
    pub(crate) worker_id: String,
    pub(crate) secret: Vec<u8>,
    heartbeat_interval: Duration,
}

/// Runs the worker until `shutdown` turns true (then finishes its running tasks) or the
/// coordinator refuses it.
pub async fn run_worker(
    options: WorkerOptions,
    mut shutdown: watch::Receiver<bool>,
) -> Result<(), WorkerError> {
    let threads = options.threads.clamp(1, vcp_core::limits::MAX_THREADS);
    let registry = Arc::new(TaskRegistry::with_builtin_tasks());
    let token = BearerToken::new(options.connect.token.as_deref())
        .map_err(|e| WorkerError::Config(e.to_string()))?;
    // A lazy channel reconnects by itself; calls fail with UNAVAILABLE while nobody answers.
    let channel = endpoint(&options.connect)
        .map_err(|e| WorkerError::Config(e.to_string()))?
        .connect_lazy();
    let client: Client = WorkerServiceClient::with_interceptor(channel.clone(), token.clone())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let cache = Arc::new(
        PieceCache::new(options.cache_bytes, options.cache_dir.clone()).map_err(|e| {
            WorkerError::Config(format!(
                "cannot use the cache directory {}: {e}",
                options
                    .cache_dir
                    .as_deref()
                    .unwrap_or(std::path::Path::new(""))
                    .display()
            ))
        })?,
    );
    let fetcher = Arc::new(Fetcher::new(
        Arc::clone(&cache),
        client.clone(),
        channel,
        options.connect.clone(),
        token,
    ));
    let (piece_url, piece_server) = match options.listen {
        Some(_) => {
            let (url, handle) = serve_pieces(&options, Arc::clone(&cache)).await?;
            (url, Some(handle))
        }
        None => (String::new(), None),
    };
    let memory = Arc::new(MemoryGate::new(options.memory));
    let slots = Arc::new(Semaphore::new(threads));
    let in_flight = Arc::new(Semaphore::new(IN_FLIGHT_PERMITS as usize));
    let mut backoff = Backoff::new();
    tracing::info!(coordinator = %options.connect.url, threads, "worker starting");
    // The id of the session a shutdown ended, to leave the coordinator with.
    let mut leaving = None;
    'sessions: while !*shutdown.borrow() {
        let session = tokio::select! {
            session = register(&client, &options, threads, &registry, &piece_url, &mut backoff) => session?,
            _ = shutdown.changed() => break 'sessions,
        };
        tracing::info!(worker_id = %session.worker_id, "registered with the coordinator");
        // A new registration starts with no holdings on the tracker: tell it what we have.
        fetcher.announce_all(&session).await;
        let heartbeats = heartbeat_loop(client.clone(), &session, threads, Arc::clone(&slots));
        let pulls = pull_loop(
            client.clone(),
            &session,
            Arc::new(Runner {
                registry: Arc::clone(&registry),
                fetcher: Arc::clone(&fetcher),
                memory: Arc::clone(&memory),
            }),
            Arc::clone(&slots),
            threads,
            Arc::clone(&in_flight),
            shutdown.clone(),
        );
        // Either loop ends the session: NOT_FOUND (register again), shutdown, or a refusal.
        let ended = tokio::select! {
            ended = heartbeats => ended,
            ended = pulls => ended,
        };
        match ended {
            SessionEnd::Reregister => {
                tracing::warn!("the coordinator no longer knows this worker; registering again");
            }
            SessionEnd::Shutdown => {
                leaving = Some(session);
                break 'sessions;
            }
            SessionEnd::Refused(message) => return Err(WorkerError::Refused(message)),
        }
    }
    // Finish what is running: every slot comes back once its task is reported.
    tracing::info!("shutting down: finishing the running tasks");
    let _all = slots.acquire_many(threads as u32).await;
    let _reported = in_flight.acquire_many(IN_FLIGHT_PERMITS).await;
    if let Some(session) = leaving {
        leave(&client, session).await;
    }
    if let Some(server) = piece_server {
        server.abort();
    }
    tracing::info!(piece_bytes_served = cache.served_bytes(), "worker stopped");
    Ok(())
}

/// Tells the coordinator this worker leaves, so that a task it was handed in a pull the
/// shutdown interrupted goes back to the queue now rather than when its lease expires.
async fn leave(client: &Client, session: Session) {
    let request = LeaveWorkerRequest {
        protocol_version: PROTOCOL_VERSION,
        worker_id: session.worker_id,
        session_secret: session.secret,
    };
    let left = tokio::time::timeout(LEAVE_TIMEOUT, client.clone().leave_worker(request)).await;
    match left {
        Ok(Ok(reply)) => {
            let handed_back = reply.into_inner().handed_back;
            tracing::info!(handed_back, "left the coordinator");
        }
        Ok(Err(status)) => {
            tracing::warn!(error = %describe(&status), "cannot leave the coordinator; the leases this worker holds expire instead");
        }
        Err(_) => {
            tracing::warn!(
                "the coordinator did not answer within {LEAVE_TIMEOUT:?}; the leases this worker holds expire instead"
            );
        }
    }
}

/// A call whose connection failed under it without an answer (not one refused outright).
fn cut_off(status: &Status) -> bool {
    ErrorKind::of(status) == Some(ErrorKind::CutOff)
}

/// Registrations in a row cut off over https before a worker gives up (see
/// [`CONNECTIONS_CUT_OVER_TLS`]).
const MAX_CUT: u32 = 5;

/// How long a stopping worker waits for the coordinator to acknowledge that it leaves.
const LEAVE_TIMEOUT: Duration = Duration::from_secs(5);

async fn register(
    client: &Client,
    options: &WorkerOptions,
    threads: usize,
    registry: &TaskRegistry,
    piece_url: &str,
    backoff: &mut Backoff,
) -> Result<Session, WorkerError> {
    let https = options.connect.url.trim().starts_with("https://");
    // Registrations in a row whose connection was cut before any answer.
    let mut cut = 0;
    loop {
        let request = RegisterWorkerRequest {
            protocol_version: PROTOCOL_VERSION,
            name: options.name.clone(),
            threads: threads as u32,
            task_kinds: registry.kinds().map(str::to_owned).collect(),
            piece_url: piece_url.to_owned(),
        };
        match client.clone().register_worker(request).await {
            Ok(reply) => {
                backoff.reset();
                let reply = reply.into_inner();
                let heartbeat_interval =
                    Duration::from_millis(reply.heartbeat_interval_ms.clamp(10, 60_000));
                return Ok(Session {
                    worker_id: reply.worker_id,
                    secret: reply.session_secret,
                    heartbeat_interval,
                });
            }
            Err(status) if is_fatal(&status) => {
                return Err(WorkerError::Refused(describe(&status)));
            }
            Err(status) if https && cut_off(&status) && cut + 1 >= MAX_CUT => {
                return Err(WorkerError::Refused(format!(
                    "{CONNECTIONS_CUT_OVER_TLS} ({})",
                    describe(&status)
                )));
            }
            Err(status) => {
                if cut_off(&status) {
                    cut += 1;
                } else {
                    cut = 0;
                }
                tracing::warn!(error = %describe(&status), "cannot register; retrying");
                backoff.wait().await;
            }
        }
    }
}

enum SessionEnd {
    Reregister,
    Shutdown,
    Refused(String),
}

async fn heartbeat_loop(
    client: Client,
    session: &Session,
    threads: usize,
    slots: Arc<Semaphore>,
) -> SessionEnd {
    let mut ticker = tokio::time::interval(session.heartbeat_interval);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    loop {
        ticker.tick().await;
        let running = threads.saturating_sub(slots.available_permits()) as u32;
        let request = HeartbeatRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: session.worker_id.clone(),
            running,
            session_secret: session.secret.clone(),
        };
        match client.clone().heartbeat(request).await {
            Ok(reply) => {
                let revoked = reply.into_inner().revoked_task_hashes.len();
                if revoked > 0 {
                    // Running tasks cannot be interrupted (they are pure computations); their
                    // results will simply be dropped.
                    tracing::debug!(revoked, "the coordinator revoked tasks of this worker");
                }
            }
            Err(status) if ErrorKind::of(&status) == Some(ErrorKind::NotFound) => {
                return SessionEnd::Reregister;
            }
            Err(status) if is_fatal(&status) => return SessionEnd::Refused(describe(&status)),
            Err(status) => tracing::warn!(error = %describe(&status), "heartbeat failed"),
        }
    }
}

async fn pull_loop(
    client: Client,
    session: &Session,
    runner: Arc<Runner>,
    slots: Arc<Semaphore>,
    threads: usize,
    in_flight: Arc<Semaphore>,
    mut shutdown: watch::Receiver<bool>,
) -> SessionEnd {
    let mut backoff = Backoff::new();
    loop {
        if *shutdown.borrow() {
            return SessionEnd::Shutdown;
        }
        // Wait for a free slot, then take every other free one: pull as many tasks as we can run.
        let first = tokio::select! {
            permit = Arc::clone(&slots).acquire_owned() => match permit {
                Ok(permit) => permit,
                Err(_) => return SessionEnd::Shutdown,
            },
            _ = shutdown.changed() => return SessionEnd::Shutdown,
        };
        let mut permits = vec![first];
        while permits.len() < threads {
            match Arc::clone(&slots).try_acquire_owned() {
                Ok(permit) => permits.push(permit),
                Err(_) => break,
            }
        }
        let request = PullTasksRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: session.worker_id.clone(),
            max_tasks: permits.len() as u32,
            wait_ms: 10_000,
            session_secret: session.secret.clone(),
        };
        let mut puller = client.clone();
        let reply = tokio::select! {
            reply = puller.pull_tasks(request) => reply,
            _ = shutdown.changed() => return SessionEnd::Shutdown,
        };
        let tasks = match reply {
            Ok(reply) => {
                backoff.reset();
                reply.into_inner().tasks
            }
            Err(status) if ErrorKind::of(&status) == Some(ErrorKind::NotFound) => {
                return SessionEnd::Reregister;
            }
            Err(status) if is_fatal(&status) => return SessionEnd::Refused(describe(&status)),
            Err(status) => {
                tracing::warn!(error = %describe(&status), "cannot pull tasks; retrying");
                drop(permits);
                backoff.wait().await;
                continue;
            }
        };
        for (assignment, permit) in tasks.into_iter().zip(permits.drain(..)) {
            let client = client.clone();
            let runner = Arc::clone(&runner);
            let session = session.clone();
            let in_flight = Arc::clone(&in_flight);
            tokio::spawn(async move {
                // Held until the result is reported, so shutdown waits for the report too.
                let _reporting = in_flight.acquire_owned().await;
                run_and_report(client, runner, session, assignment, permit).await;
            });
        }
        // Permits left over (fewer tasks than slots) are released here.
    }
}

/// What running an assignment needs: the task kinds, the blobs' fetcher and the memory budget.
struct Runner {
    registry: Arc<TaskRegistry>,
    fetcher: Arc<Fetcher>,
    memory: Arc<MemoryGate>,
}

async fn run_and_report(
    client: Client,
    runner: Arc<Runner>,
    session: Session,
    assignment: TaskAssignment,
    slot: tokio::sync::OwnedSemaphorePermit,
) {
    let worker_id = &session.worker_id;
    let task_id = assignment.task_id.clone();
    tracing::debug!(task = %task_id, kind = %assignment.kind, "running task");
    let assignment = Arc::new(assignment);
    // This worker's failure, not the task's (nothing was executed).
    let failure =
        |message: String| task_result(&assignment, Err(TaskError::Failed(message)), Duration::ZERO);
    let result = match runner.fetcher.blobs(&session, &assignment.blobs).await {
        // Not permanent: another worker (or a later try) may reach the pieces.
        Err(message) => {
            tracing::warn!(task = %task_id, %message, "cannot get the task's inputs");
            failure(format!("worker {worker_id}: {message}"))
        }
        Ok(blobs) => {
            let needed = task_memory_estimate(assignment.payload.len(), &blobs);
            match runner.memory.reserve(&task_id, needed).await {
                // Not permanent either: a worker with a larger budget can run it.
                Err(message) => {
                    tracing::warn!(task = %task_id, %message, "task refused");
                    failure(format!("worker {worker_id}: {message}"))
                }
                // Tasks are CPU-bound: never on the async runtime's threads.
                Ok(reserved) => {
                    let registry = Arc::clone(&runner.registry);
                    let assignment = Arc::clone(&assignment);
                    let ran = tokio::task::spawn_blocking(move || {
                        run_assignment(&registry, &assignment, blobs)
                    })
                    .await;
                    drop(reserved);
                    match ran {
                        Ok(result) => result,
                        Err(panic) => {
                            tracing::error!(task = %task_id, error = %panic, "task panicked");
                            failure(format!("the task panicked on worker {worker_id}: {panic}"))
                        }
                    }
                }
            }
        }
    };
    // The slot is free once the computation is: the next pull overlaps this report. The
    // payload is not kept while the report is retried.
    drop(slot);
    drop(assignment);
    let mut backoff = Backoff::new();
    loop {
        let request = ReportResultRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: worker_id.clone(),
            result: Some(result.clone()),
            session_secret: session.secret.clone(),
        };
        match client.clone().report_result(request).await {
            Ok(_) => return,
            // The lease expired and the task went elsewhere: this result is not needed.
            Err(status) if ErrorKind::of(&status) == Some(ErrorKind::NotLeaseHolder) => {
                tracing::warn!(task = %task_id, error = %describe(&status), "result not taken");
                return;
            }
            Err(status)
                if is_fatal(&status) || ErrorKind::of(&status) == Some(ErrorKind::OutOfRange) =>
            {
                tracing::error!(task = %task_id, error = %describe(&status), "result refused");
                return;
            }
            Err(status) => {
                tracing::warn!(task = %task_id, error = %describe(&status), "cannot report; retrying");
                backoff.wait().await;
            }
        }
    }
}

#[cfg(test)]
mod address_tests {
    use super::address_towards;

    #[tokio::test]
    async fn the_advertised_address_is_the_one_towards_the_coordinator() {
        let loopback = address_towards("http://127.0.0.1:7878").await.unwrap();
        assert_eq!(loopback, std::net::Ipv4Addr::LOCALHOST);
        let error = address_towards("http://no-such-host.invalid:7878")
            .await
            .unwrap_err();
        assert!(error.contains("no-such-host.invalid:7878"), "{error}");
    }
}
