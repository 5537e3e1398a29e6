//! The coordinator's gRPC services: thin handlers that validate the request at the edge,
//! call the scheduler or the job table, and convert back. No logic lives here.

use super::jobs::Jobs;
use super::requests;
use super::scheduler::{Completion, LeaseCheck, Scheduler, SessionError, UnknownWorker, Vote};
use super::store::{TaskHash, crash};
use super::tracker::Announcement;
use std::pin::Pin;
use std::sync::Arc;
use std::time::Duration;
use tokio_stream::Stream;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Response, Status};
use vcp_proto::v1::client_service_server::ClientService;
use vcp_proto::v1::task_result::Outcome;
use vcp_proto::v1::worker_service_server::WorkerService;
use vcp_proto::v1::{
    AnnouncePiecesReply, AnnouncePiecesRequest, ArtifactChunk, GetArtifactRequest, GetJobRequest,
    HeartbeatReply, HeartbeatRequest, JobState, JobStatus, LeaveWorkerReply, LeaveWorkerRequest,
    ListJobsReply, ListJobsRequest, ListWorkersReply, ListWorkersRequest, LocatePiecesReply,
    LocatePiecesRequest, PullTasksReply, PullTasksRequest, RegisterWorkerReply,
    RegisterWorkerRequest, ReportResultReply, ReportResultRequest, SubmitJobRequest, WorkerStatus,
};
use vcp_proto::{ErrorKind, PROTOCOL_VERSION, WireError};

fn unknown_worker(_: UnknownWorker) -> Status {
    SessionError::UnknownWorker.into_status()
}

/// A fresh, unguessable session secret for a registering worker.
fn session_secret() -> Result<Vec<u8>, Status> {
    let mut secret = vec![0u8; 32];
    getrandom::fill(&mut secret).map_err(|e| {
        ErrorKind::Unavailable.status(format!(
            "the system has no randomness for a session secret: {e}"
        ))
    })?;
    Ok(secret)
}

/// The worker service.
pub struct WorkerApi {
    /// The task queue.
    pub scheduler: Arc<Scheduler>,
    /// The jobs (and their store).
    pub jobs: Arc<Jobs>,
    /// Persists results, many per transaction.
    pub results: ResultWriter,
    /// Decodes each task kind's output, to check a result before it is stored.
    pub registry: Arc<vcp_worker::TaskRegistry>,
}

type PendingResult = (TaskHash, Arc<Vec<u8>>, tokio::sync::oneshot::Sender<()>);

/// Group commit of task results: whatever arrived while the previous transaction committed is
/// written in the next one, so concurrent reports share one fsync.
#[derive(Clone)]
pub struct ResultWriter {
    queue: tokio::sync::mpsc::UnboundedSender<PendingResult>,
}

impl ResultWriter {
    /// Starts the writer task over `jobs`' store.
    pub fn start(jobs: Arc<Jobs>) -> Self {
        let (queue, mut pending) = tokio::sync::mpsc::unbounded_channel::<PendingResult>();
        tokio::spawn(async move {
            while let Some(first) = pending.recv().await {
                let mut batch = vec![first];
                while let Ok(more) = pending.try_recv() {
                    batch.push(more);
                }
                let jobs = Arc::clone(&jobs);
                let batch = tokio::task::spawn_blocking(move || {
                    let rows: Vec<(TaskHash, &[u8])> =
                        batch.iter().map(|(h, o, _)| (*h, o.as_slice())).collect();
                    jobs.store().put_results(&rows).unwrap_or_else(|e| crash(e));
                    batch
                })
                .await;
                match batch {
                    Ok(batch) => {
                        for (_, _, done) in batch {
                            let _ = done.send(());
                        }
                    }
                    Err(error) => {
                        tracing::error!(%error, "result persistence task failed");
                        std::process::exit(1);
                    }
                }
            }
        });
        ResultWriter { queue }
    }

    /// Returns once `output` is durably stored under `hash`.
    async fn persist(&self, hash: TaskHash, output: Arc<Vec<u8>>) -> Result<(), Status> {
        let (done, committed) = tokio::sync::oneshot::channel();
        self.queue
            .send((hash, output, done))
            .map_err(|_| ErrorKind::Unavailable.status("the coordinator is stopping"))?;
        committed
            .await
            .map_err(|_| ErrorKind::Unavailable.status("the coordinator is stopping"))
    }
}

#[tonic::async_trait]
impl WorkerService for WorkerApi {
    async fn register_worker(
        &self,
        request: Request<RegisterWorkerRequest>,
    ) -> Result<Response<RegisterWorkerReply>, Status> {
        let request = requests::register_worker(request.into_inner())?;
        let name = request.name;
        let session_secret = session_secret()?;
        let worker_id = self
            .scheduler
            .register(&name, request.threads, &session_secret);
        self.scheduler
            .tracker()
            .register(&worker_id, &request.piece_url);
        tracing::info!(%worker_id, %name, threads = request.threads, piece_url = %request.piece_url, "worker registered");
        let lease = self.scheduler.lease_time();
        Ok(Response::new(RegisterWorkerReply {
            protocol_version: PROTOCOL_VERSION,
            worker_id,
            lease_ms: lease.as_millis() as u64,
            heartbeat_interval_ms: (lease / 3).as_millis().max(1) as u64,
            session_secret,
        }))
    }

    async fn heartbeat(
        &self,
        request: Request<HeartbeatRequest>,
    ) -> Result<Response<HeartbeatReply>, Status> {
        let worker_id = self.authenticated(requests::heartbeat(request.into_inner())?)?;
        let revoked = self
            .scheduler
            .heartbeat(&worker_id)
            .map_err(unknown_worker)?;
        Ok(Response::new(HeartbeatReply {
            protocol_version: PROTOCOL_VERSION,
            revoked_task_hashes: revoked.iter().map(|h| h.to_vec()).collect(),
        }))
    }

    async fn leave_worker(
        &self,
        request: Request<LeaveWorkerRequest>,
    ) -> Result<Response<LeaveWorkerReply>, Status> {
        let worker_id = self.authenticated(requests::leave_worker(request.into_inner())?)?;
        let handed_back = self.scheduler.leave(&worker_id).map_err(unknown_worker)?;
        Ok(Response::new(LeaveWorkerReply {
            protocol_version: PROTOCOL_VERSION,
            handed_back: handed_back as u32,
        }))
    }

    async fn pull_tasks(
        &self,
        request: Request<PullTasksRequest>,
    ) -> Result<Response<PullTasksReply>, Status> {
        let pull = requests::pull_tasks(request.into_inner())?;
        let worker_id = self.authenticated(pull.session)?;
        let tasks = self
            .scheduler
            .pull(&worker_id, pull.max_tasks, pull.wait)
            .await
            .map_err(WireError::into_status)?;
        Ok(Response::new(PullTasksReply {
            protocol_version: PROTOCOL_VERSION,
            tasks: tasks.iter().map(|t| (**t).clone()).collect(),
        }))
    }

    async fn report_result(
        &self,
        request: Request<ReportResultRequest>,
    ) -> Result<Response<ReportResultReply>, Status> {
        let arrived = std::time::Instant::now();
        let result = requests::report_result(request.into_inner())?;
        let (job_id, hash, outcome) = (result.job_id, result.hash, result.outcome);
        let worker_id = result.session.worker_id.as_str();
        // Only the current lease holder speaks for a task.
        let lease = self
            .scheduler
            .check_lease(&job_id, &hash, worker_id, &result.session.secret)
            .map_err(WireError::into_status)?;
        tracing::debug!(task = %result.task_id, worker = %worker_id,
            execution_us = result.execution.as_micros() as u64, "result received");
        // The job's tasks were executing until now (whether this result is wanted or not).
        if let Ok(live) = self.jobs.get(&job_id) {
            live.add_execution(arrived, result.execution);
        }
        let accepted = match (outcome, lease) {
            (Outcome::Output(output), LeaseCheck::NotWanted) => {
                self.check_duplicate(&hash, &output, &result.task_id).await;
                false
            }
            (Outcome::Output(output), LeaseCheck::Holder { kind, verified }) => {
                // Checked before it is stored: a malformed output is this worker's failed
                // attempt, and the task goes to another worker.
                let registry = Arc::clone(&self.registry);
                let checked = tokio::task::spawn_blocking(move || {
                    registry.check_output(&kind, &output).map(|()| output)
                })
                .await
                .map_err(|e| ErrorKind::Internal.status(format!("output check failed: {e}")))?;
                let output = match checked {
                    Ok(output) => Arc::new(output),
                    Err(problem) => {
                        let message = format!(
                            "task {} on worker {worker_id} returned a malformed output: {problem}",
                            result.task_id
                        );
                        tracing::warn!(%message, "result refused");
                        self.scheduler
                            .fail(&job_id, &hash, worker_id, message.clone(), false);
                        return Err(ErrorKind::InvalidRequest.status(format!(
                            "{message}; not stored, counted as a failed attempt"
                        )));
                    }
                };
                self.take_output(&job_id, &hash, worker_id, output, verified)
                    .await?
            }
            (Outcome::Failure(failure), lease) => {
                tracing::warn!(task = %result.task_id, worker = %worker_id,
                    message = %failure.message, permanent = failure.permanent, "task failed");
                if lease != LeaseCheck::NotWanted {
                    let message = format!(
                        "task {} failed on worker {worker_id}: {}",
                        result.task_id, failure.message
                    );
                    self.scheduler
                        .fail(&job_id, &hash, worker_id, message, failure.permanent);
                }
                false
            }
        };
        Ok(Response::new(ReportResultReply {
            protocol_version: PROTOCOL_VERSION,
            accepted,
        }))
    }

    async fn locate_pieces(
        &self,
        request: Request<LocatePiecesRequest>,
    ) -> Result<Response<LocatePiecesReply>, Status> {
        let request = request.into_inner();
        let want = request.want_from_coordinator;
        let (session, blob) = requests::locate_pieces(request)?;
        let worker_id = self.tracked(session)?;
        let found = self
            .scheduler
            .tracker()
            .locate(&worker_id, &blob, want, std::time::Instant::now())
            .ok_or_else(|| ErrorKind::NotFound.status(format!("nobody holds blob {blob}")))?;
        Ok(Response::new(LocatePiecesReply::from(found)))
    }

    async fn announce_pieces(
        &self,
        request: Request<AnnouncePiecesRequest>,
    ) -> Result<Response<AnnouncePiecesReply>, Status> {
        let request = request.into_inner();
        let (session, blob) = requests::announce_pieces(&request)?;
        let worker_id = self.tracked(session)?;
        for corrupt in &request.corrupt {
            tracing::warn!(reporter = %worker_id, peer = %corrupt.worker_id, %blob,
                piece = corrupt.index, "a peer served a corrupt piece");
        }
        let news = Announcement {
            blob,
            held: request.held,
            dropped: request.dropped,
            from_peers: request.bytes_from_peers,
            from_coordinator: request.bytes_from_coordinator,
            corrupt: request
                .corrupt
                .into_iter()
                .map(|c| (c.worker_id, c.index))
                .collect(),
        };
        self.scheduler
            .tracker()
            .announce(&worker_id, news)
            .map_err(|why| ErrorKind::OutOfRange.status(why))?;
        Ok(Response::new(AnnouncePiecesReply {
            protocol_version: PROTOCOL_VERSION,
        }))
    }
}

impl WorkerApi {
    /// The id of the worker a call comes from, once its session secret checks out
    /// (PERMISSION_DENIED otherwise: worker ids are public).
    fn authenticated(&self, session: requests::WorkerSession) -> Result<String, Status> {
        self.scheduler
            .authenticate(&session.worker_id, &session.secret)
            .map_err(WireError::into_status)?;
        Ok(session.worker_id)
    }

    /// [`Self::authenticated`], for a worker the tracker knows (it forgets departed ones).
    fn tracked(&self, session: requests::WorkerSession) -> Result<String, Status> {
        let worker_id = self.authenticated(session)?;
        if !self.scheduler.tracker().knows(&worker_id) {
            return Err(unknown_worker(UnknownWorker));
        }
        Ok(worker_id)
    }

    /// Stores a task's checked output, then tells its waiters. The output of a task chosen for
    /// verification is held instead until a second worker returns the same bytes. Whether the
    /// output was taken (held, or completing the task).
    async fn take_output(
        &self,
        job_id: &str,
        hash: &TaskHash,
        worker_id: &str,
        output: Arc<Vec<u8>>,
        verified: bool,
    ) -> Result<bool, Status> {
        if verified {
            match self
                .scheduler
                .vote(job_id, hash, worker_id, Arc::clone(&output))
            {
                Vote::Held => return Ok(true),
                Vote::NotWanted => return Ok(false),
                Vote::Agreed { .. } => {}
            }
        }
        // Persist first: a result the waiters saw must survive a crash.
        self.results.persist(*hash, Arc::clone(&output)).await?;
        Ok(self.scheduler.complete(job_id, hash, worker_id, output) == Completion::Accepted)
    }

    /// A second result for a finished task: it must equal the first (tasks are pure), else a
    /// worker is broken, which is logged loudly; either way it is dropped.
    async fn check_duplicate(&self, hash: &TaskHash, output: &[u8], task_id: &str) {
        let jobs = Arc::clone(&self.jobs);
        let hash = *hash;
        let stored = tokio::task::spawn_blocking(move || jobs.store().result(&hash)).await;
        match stored {
            Ok(Ok(Some(stored))) if stored == output => {
                tracing::debug!(task = %task_id, "duplicate result, identical; dropped");
            }
            Ok(Ok(Some(_))) => {
                tracing::error!(task = %task_id, "duplicate result DIFFERS from the stored one; dropped (a worker is not deterministic)");
            }
            Ok(Ok(None)) => {
                tracing::debug!(task = %task_id, "result for an unwanted task; dropped")
            }
            Ok(Err(error)) => crash(error),
            Err(error) => tracing::warn!(%error, "duplicate check failed"),
        }
    }
}

/// The client service.
pub struct ClientApi {
    /// The jobs.
    pub jobs: Arc<Jobs>,
    /// The workers (for ListWorkers).
    pub scheduler: Arc<Scheduler>,
}

type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send + 'static>>;

const CHUNK_BYTES: usize = 1024 * 1024;

#[tonic::async_trait]
impl ClientService for ClientApi {
    async fn submit_job(
        &self,
        request: Request<SubmitJobRequest>,
    ) -> Result<Response<JobStatus>, Status> {
        let request = request.into_inner();
        let jobs = Arc::clone(&self.jobs);
        // Parsing and persisting block: keep them off the async threads.
        let status = tokio::task::spawn_blocking(move || {
            requests::submit_job(request)
                .and_then(|submission| jobs.submit(submission).map_err(WireError::into_status))
        })
        .await
        .map_err(|e| ErrorKind::Internal.status(format!("submission task failed: {e}")))??;
        Ok(Response::new(status))
    }

    async fn get_job(
        &self,
        request: Request<GetJobRequest>,
    ) -> Result<Response<JobStatus>, Status> {
        let job_id = requests::job_id(request.into_inner())?;
        let live = self.jobs.get(&job_id).map_err(WireError::into_status)?;
        Ok(Response::new(self.jobs.status_of(&live)))
    }

    async fn list_jobs(
        &self,
        request: Request<ListJobsRequest>,
    ) -> Result<Response<ListJobsReply>, Status> {
        requests::list_jobs(request.into_inner())?;
        Ok(Response::new(ListJobsReply {
            protocol_version: PROTOCOL_VERSION,
            jobs: self.jobs.all(),
        }))
    }

    type WatchJobStream = BoxStream<JobStatus>;

    async fn watch_job(
        &self,
        request: Request<GetJobRequest>,
    ) -> Result<Response<Self::WatchJobStream>, Status> {
        let job_id = requests::job_id(request.into_inner())?;
        let live = self.jobs.get(&job_id).map_err(WireError::into_status)?;
        let mut changes = live.subscribe();
        let jobs = Arc::clone(&self.jobs);
        let (tx, rx) = tokio::sync::mpsc::channel(16);
        tokio::spawn(async move {
            loop {
                changes.mark_unchanged();
                let status = jobs.status_of(&live);
                let finished = matches!(
                    JobState::try_from(status.state),
                    Ok(JobState::Succeeded | JobState::Failed | JobState::Cancelled)
                );
                if tx.send(Ok(status)).await.is_err() || finished {
                    break; // the client left, or there is nothing more to say
                }
                if changes.changed().await.is_err() {
                    break;
                }
                // Progress can change thousands of times a second: at most ten updates a second,
                // but the final state without delay.
                let state = JobState::try_from(jobs.status_of(&live).state);
                if !matches!(
                    state,
                    Ok(JobState::Succeeded | JobState::Failed | JobState::Cancelled)
                ) {
                    tokio::time::sleep(Duration::from_millis(100)).await;
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn cancel_job(
        &self,
        request: Request<GetJobRequest>,
    ) -> Result<Response<JobStatus>, Status> {
        let job_id = requests::job_id(request.into_inner())?;
        let status = self.jobs.cancel(&job_id).map_err(WireError::into_status)?;
        Ok(Response::new(status))
    }

    type GetArtifactStream = BoxStream<ArtifactChunk>;

    async fn get_artifact(
        &self,
        request: Request<GetArtifactRequest>,
    ) -> Result<Response<Self::GetArtifactStream>, Status> {
        let requests::ArtifactName { job_id, name } = requests::get_artifact(request.into_inner())?;
        let jobs = Arc::clone(&self.jobs);
        let bytes = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, Status> {
            jobs.get(&job_id).map_err(WireError::into_status)?;
            let artifacts = jobs.store().artifacts(&job_id).unwrap_or_else(|e| crash(e));
            let record = artifacts
                .into_iter()
                .find(|a| a.name == name)
                .ok_or_else(|| {
                    ErrorKind::NotFound.status(format!("job {job_id} has no artefact {name:?}"))
                })?;
            jobs.store()
                .artifact_bytes(&record)
                .map_err(|e| ErrorKind::DataLoss.status(e.to_string()))
        })
        .await
        .map_err(|e| ErrorKind::Internal.status(format!("artefact task failed: {e}")))??;
        let (tx, rx) = tokio::sync::mpsc::channel(4);
        tokio::spawn(async move {
            for chunk in bytes.chunks(CHUNK_BYTES) {
                let message = ArtifactChunk {
                    protocol_version: PROTOCOL_VERSION,
                    data: chunk.to_vec(),
                };
                if tx.send(Ok(message)).await.is_err() {
                    break; // the client left
                }
            }
        });
        Ok(Response::new(Box::pin(ReceiverStream::new(rx))))
    }

    async fn list_workers(
        &self,
        request: Request<ListWorkersRequest>,
    ) -> Result<Response<ListWorkersReply>, Status> {
        requests::list_workers(request.into_inner())?;
        let tracker = self.scheduler.tracker();
        let workers = self
            .scheduler
            .workers()
            .into_iter()
            .map(|w| {
                let pieces = tracker.stats(&w.worker_id);
                WorkerStatus {
                    worker_id: w.worker_id,
                    name: w.name,
                    threads: w.threads,
                    leased: w.leased,
                    completed: w.completed,
                    last_seen_ms_ago: w.last_seen.as_millis() as u64,
                    piece_url: pieces.url,
                    blobs_held: pieces.blobs_held,
                    piece_bytes_from_peers: pieces.from_peers,
                    piece_bytes_from_coordinator: pieces.from_coordinator,
                    corrupt_pieces_served: pieces.corrupt_served,
                    disagreements: w.disagreements,
                }
            })
            .collect();
        Ok(Response::new(ListWorkersReply {
            protocol_version: PROTOCOL_VERSION,
            workers,
            piece_bytes_served: tracker.served_bytes(),
        }))
    }
}
