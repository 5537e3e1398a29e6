//! The checks a client's or a worker's request passes before the coordinator acts on it, as
//! pure functions of the decoded message: each returns what the handler needs, or the `Status`
//! the caller gets, naming the field that was wrong. [`check_encoded`] is the whole edge (the
//! bytes off the wire, the protobuf decoding, the check) for the fuzz targets and the property
//! tests, every request message the coordinator accepts included, the piece RPCs' too.

use super::store::TaskHash;
use prost::Message;
use std::path::Path;
use std::time::Duration;
use tonic::Status;
use vcp_core::exec::BlobId;
use vcp_core::job::{Job, parse_submitted_job};
use vcp_proto::v1::task_result::Outcome;
use vcp_proto::v1::{
    AnnouncePiecesRequest, GetManifestRequest, GetPieceRequest, LocatePiecesRequest,
};
use vcp_proto::v1::{
    GetArtifactRequest, GetJobRequest, HeartbeatRequest, LeaveWorkerRequest, ListJobsRequest,
    ListWorkersRequest, PullTasksRequest, RegisterWorkerRequest, ReportResultRequest,
    SubmitJobRequest,
};
use vcp_proto::{ErrorKind, check_version, hash_field};
use vcp_worker::wire::blob_id_field;

/// The longest worker name (a host name has at most 253 bytes).
const MAX_WORKER_NAME_BYTES: usize = 255;
/// The most tasks a worker may run at once: the bound of `vcp worker --threads`.
const MAX_WORKER_THREADS: u32 = vcp_core::limits::MAX_THREADS as u32;
/// The longest a PullTasks call waits for work.
const MAX_PULL_WAIT: Duration = Duration::from_secs(30);
/// The most task kinds a worker may declare, and the longest kind name.
const MAX_TASK_KINDS: usize = 64;
const MAX_TASK_KIND_BYTES: usize = 128;
/// The longest job id and artefact name looked up (the coordinator's own are far shorter).
const MAX_JOB_ID_BYTES: usize = 128;
const MAX_ARTIFACT_NAME_BYTES: usize = 1024;
/// The longest error message echoed back. A message goes back in a gRPC header, and one that
/// quotes a huge input would exceed the client's header limit and arrive as a transport error
/// instead of the message.
const MAX_ECHOED_MESSAGE_BYTES: usize = 4096;

/// Refuses an empty `field`.
pub fn required<'a>(value: &'a str, field: &str) -> Result<&'a str, Status> {
    if value.is_empty() {
        Err(ErrorKind::InvalidRequest.status(format!("`{field}` is required")))
    } else {
        Ok(value)
    }
}

/// Refuses an empty `field`, or one longer than `max` bytes (without quoting it back).
fn bounded<'a>(value: &'a str, field: &str, max: usize) -> Result<&'a str, Status> {
    required(value, field)?;
    if value.len() > max {
        return Err(ErrorKind::InvalidRequest.status(format!(
            "`{field}` is {} bytes long, more than the {max} it may have",
            value.len()
        )));
    }
    Ok(value)
}

/// `message` cut to [`MAX_ECHOED_MESSAGE_BYTES`] at a character boundary, saying how much went.
fn shortened(message: String) -> String {
    if message.len() <= MAX_ECHOED_MESSAGE_BYTES {
        return message;
    }
    let mut end = MAX_ECHOED_MESSAGE_BYTES;
    while !message.is_char_boundary(end) {
        end -= 1;
    }
    format!(
        "{}… ({} more bytes cut)",
        &message[..end],
        message.len() - end
    )
}

/// Refuses a piece URL that is not one (empty: the worker serves no pieces).
fn check_piece_url(url: &str) -> Result<(), Status> {
    let scheme_ok = url.starts_with("http://") || url.starts_with("https://");
    if url.is_empty()
        || (scheme_ok
            && url.len() <= 512
            && tonic::transport::Endpoint::from_shared(url.to_owned()).is_ok())
    {
        Ok(())
    } else {
        Err(ErrorKind::InvalidRequest.status(format!(
            "`piece_url` {url:?} is not an http:// or https:// URL of at most 512 bytes"
        )))
    }
}

/// A registering worker.
#[derive(Debug)]
pub struct Registration {
    /// Its name, at most `MAX_WORKER_NAME_BYTES` (255) long.
    pub name: String,
    /// How many tasks it runs at once.
    pub threads: u32,
    /// Where it serves pieces (empty: nowhere).
    pub piece_url: String,
}

/// RegisterWorker.
pub fn register_worker(request: RegisterWorkerRequest) -> Result<Registration, Status> {
    check_version(request.protocol_version)?;
    if !(1..=MAX_WORKER_THREADS).contains(&request.threads) {
        return Err(ErrorKind::InvalidRequest.status(format!(
            "`threads` must be between 1 and {MAX_WORKER_THREADS}, got {}",
            request.threads
        )));
    }
    check_piece_url(&request.piece_url)?;
    if request.name.len() > MAX_WORKER_NAME_BYTES {
        return Err(ErrorKind::InvalidRequest.status(format!(
            "`name` is {} bytes long, more than the {MAX_WORKER_NAME_BYTES} a worker name may have",
            request.name.len()
        )));
    }
    // The worker's registry lists what it can run: none means it can run no task at all.
    if request.task_kinds.is_empty() {
        return Err(ErrorKind::InvalidRequest
            .status("`task_kinds` is empty: a worker must declare the task kinds it can run"));
    }
    if request.task_kinds.len() > MAX_TASK_KINDS {
        return Err(ErrorKind::InvalidRequest.status(format!(
            "`task_kinds` has {} entries, more than the {MAX_TASK_KINDS} a worker may declare",
            request.task_kinds.len()
        )));
    }
    for kind in &request.task_kinds {
        bounded(kind, "task_kinds", MAX_TASK_KIND_BYTES)?;
    }
    Ok(Registration {
        name: request.name,
        threads: request.threads,
        piece_url: request.piece_url,
    })
}

/// A registered worker's credentials, quoted in each of its calls (checked by the scheduler).
#[derive(Debug)]
pub struct WorkerSession {
    /// The id RegisterWorker gave it.
    pub worker_id: String,
    /// The session secret RegisterWorker gave it.
    pub secret: Vec<u8>,
}

fn session(worker_id: String, secret: Vec<u8>) -> Result<WorkerSession, Status> {
    required(&worker_id, "worker_id")?;
    Ok(WorkerSession { worker_id, secret })
}

/// Heartbeat.
pub fn heartbeat(request: HeartbeatRequest) -> Result<WorkerSession, Status> {
    check_version(request.protocol_version)?;
    session(request.worker_id, request.session_secret)
}

/// LeaveWorker.
pub fn leave_worker(request: LeaveWorkerRequest) -> Result<WorkerSession, Status> {
    check_version(request.protocol_version)?;
    session(request.worker_id, request.session_secret)
}

/// A worker asking for tasks.
#[derive(Debug)]
pub struct Pull {
    /// Who asks.
    pub session: WorkerSession,
    /// At most this many tasks (the request's count, brought into 1 to `MAX_WORKER_THREADS`).
    pub max_tasks: usize,
    /// How long to wait for work (at most `MAX_PULL_WAIT`, 30 s).
    pub wait: Duration,
}

/// PullTasks.
pub fn pull_tasks(request: PullTasksRequest) -> Result<Pull, Status> {
    check_version(request.protocol_version)?;
    Ok(Pull {
        session: session(request.worker_id, request.session_secret)?,
        max_tasks: request.max_tasks.clamp(1, MAX_WORKER_THREADS) as usize,
        wait: Duration::from_millis(request.wait_ms).min(MAX_PULL_WAIT),
    })
}

/// A worker's result of one task.
#[derive(Debug)]
pub struct Report {
    /// Who reports.
    pub session: WorkerSession,
    /// The task's job.
    pub job_id: String,
    /// The task's id, for messages.
    pub task_id: String,
    /// The task's hash, its identity.
    pub hash: TaskHash,
    /// How long the worker executed the task.
    pub execution: Duration,
    /// The output or the failure.
    pub outcome: Outcome,
}

/// ReportResult.
pub fn report_result(request: ReportResultRequest) -> Result<Report, Status> {
    check_version(request.protocol_version)?;
    let result = request
        .result
        .ok_or_else(|| ErrorKind::InvalidRequest.status("`result` is required"))?;
    check_version(result.protocol_version)?;
    let hash: TaskHash = hash_field(&result.task_hash, "result.task_hash")?;
    required(&result.job_id, "result.job_id")?;
    let outcome = result
        .outcome
        .ok_or_else(|| ErrorKind::InvalidRequest.status("`result.outcome` is required"))?;
    Ok(Report {
        session: session(request.worker_id, request.session_secret)?,
        job_id: result.job_id,
        task_id: result.task_id,
        hash,
        execution: Duration::from_micros(result.execution_us),
        outcome,
    })
}

/// A job to run, parsed and validated.
#[derive(Debug)]
pub struct Submission {
    /// The job file as its user wrote it (kept as the job's `job.toml`).
    pub job_text: String,
    /// The job with every file it names read into it: what is stored and run.
    pub resolved_job: String,
    /// `resolved_job`, parsed.
    pub spec: Job,
}

/// SubmitJob: the resolved job is parsed and validated as `vcp run` does a job file, except
/// that it must carry every file it needs (it names no path of the coordinator's machine).
/// Parsing takes a while for a large job: call it off the async threads.
pub fn submit_job(request: SubmitJobRequest) -> Result<Submission, Status> {
    check_version(request.protocol_version)?;
    required(&request.resolved_job, "resolved_job")?;
    // The resolved form carries every file's content; a path in it reads nothing here.
    let spec = parse_submitted_job(&request.resolved_job, Path::new("submitted job"))
        .map_err(|e| ErrorKind::InvalidRequest.status(shortened(e.to_string())))?;
    Ok(Submission {
        job_text: request.job_text,
        resolved_job: request.resolved_job,
        spec,
    })
}

/// GetJob, WatchJob and CancelJob: the job's id.
pub fn job_id(request: GetJobRequest) -> Result<String, Status> {
    check_version(request.protocol_version)?;
    bounded(&request.job_id, "job_id", MAX_JOB_ID_BYTES)?;
    Ok(request.job_id)
}

/// ListJobs.
pub fn list_jobs(request: ListJobsRequest) -> Result<(), Status> {
    check_version(request.protocol_version)
}

/// ListWorkers.
pub fn list_workers(request: ListWorkersRequest) -> Result<(), Status> {
    check_version(request.protocol_version)
}

/// Which artefact of which job a client wants.
#[derive(Debug)]
pub struct ArtifactName {
    /// The job.
    pub job_id: String,
    /// The artefact's file name.
    pub name: String,
}

/// GetArtifact.
pub fn get_artifact(request: GetArtifactRequest) -> Result<ArtifactName, Status> {
    check_version(request.protocol_version)?;
    bounded(&request.job_id, "job_id", MAX_JOB_ID_BYTES)?;
    bounded(&request.name, "name", MAX_ARTIFACT_NAME_BYTES)?;
    Ok(ArtifactName {
        job_id: request.job_id,
        name: request.name,
    })
}

/// LocatePieces: who asks, and for which blob.
pub fn locate_pieces(request: LocatePiecesRequest) -> Result<(WorkerSession, BlobId), Status> {
    check_version(request.protocol_version)?;
    let session = session(request.worker_id, request.session_secret)?;
    let blob = blob_id_field(&request.blob, "blob")?;
    Ok((session, blob))
}

/// AnnouncePieces: who announces, for which blob; the pieces stay in the request.
pub fn announce_pieces(request: &AnnouncePiecesRequest) -> Result<(WorkerSession, BlobId), Status> {
    let max_pieces = super::tracker::MAX_PIECES as usize;
    check_version(request.protocol_version)?;
    let session = session(request.worker_id.clone(), request.session_secret.clone())?;
    let blob = blob_id_field(&request.blob, "blob")?;
    if request.held.len() > max_pieces || request.corrupt.len() > max_pieces {
        return Err(
            ErrorKind::OutOfRange.status(format!("at most {max_pieces} pieces per announcement"))
        );
    }
    Ok((session, blob))
}

/// GetManifest and GetPiece of the coordinator's piece service: the blob asked for.
fn piece_service_blob(protocol_version: u32, blob: &[u8]) -> Result<BlobId, Status> {
    check_version(protocol_version)?;
    blob_id_field(blob, "blob")
}

/// The RPCs whose requests [`check_encoded`] decodes and checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rpc {
    /// A worker joins (WorkerService).
    RegisterWorker,
    /// A worker renews its leases (WorkerService).
    Heartbeat,
    /// A stopping worker hands its tasks back (WorkerService).
    LeaveWorker,
    /// A worker long-polls for tasks (WorkerService).
    PullTasks,
    /// A worker reports a task's output or failure (WorkerService).
    ReportResult,
    /// A client submits a job (ClientService).
    SubmitJob,
    /// A client asks for a job's status (ClientService).
    GetJob,
    /// A client follows a job's status (ClientService).
    WatchJob,
    /// A client cancels a job (ClientService).
    CancelJob,
    /// A client lists the jobs (ClientService).
    ListJobs,
    /// A client downloads one of a job's files (ClientService).
    GetArtifact,
    /// A client lists the workers (ClientService).
    ListWorkers,
    /// A worker asks who holds a blob's pieces (the tracker).
    LocatePieces,
    /// A worker says which pieces it holds (the tracker).
    AnnouncePieces,
    /// A worker asks for a blob's manifest (the piece service).
    GetManifest,
    /// A worker fetches one piece of a blob (the piece service).
    GetPiece,
}

impl Rpc {
    /// Every one of them.
    pub const ALL: [Rpc; 16] = [
        Rpc::RegisterWorker,
        Rpc::Heartbeat,
        Rpc::LeaveWorker,
        Rpc::PullTasks,
        Rpc::ReportResult,
        Rpc::SubmitJob,
        Rpc::GetJob,
        Rpc::WatchJob,
        Rpc::CancelJob,
        Rpc::ListJobs,
        Rpc::GetArtifact,
        Rpc::ListWorkers,
        Rpc::LocatePieces,
        Rpc::AnnouncePieces,
        Rpc::GetManifest,
        Rpc::GetPiece,
    ];
}

fn decode<M: Message + Default>(rpc: Rpc, bytes: &[u8]) -> Result<M, Status> {
    M::decode(bytes)
        .map_err(|e| ErrorKind::InvalidRequest.status(format!("not a {rpc:?} request: {e}")))
}

/// Decodes `bytes` as `rpc`'s request message and checks it as its handler does before acting;
/// nothing is looked up or changed.
pub fn check_encoded(rpc: Rpc, bytes: &[u8]) -> Result<(), Status> {
    match rpc {
        Rpc::RegisterWorker => register_worker(decode(rpc, bytes)?).map(drop),
        Rpc::Heartbeat => heartbeat(decode(rpc, bytes)?).map(drop),
        Rpc::LeaveWorker => leave_worker(decode(rpc, bytes)?).map(drop),
        Rpc::PullTasks => pull_tasks(decode(rpc, bytes)?).map(drop),
        Rpc::ReportResult => report_result(decode(rpc, bytes)?).map(drop),
        Rpc::SubmitJob => submit_job(decode(rpc, bytes)?).map(drop),
        Rpc::GetJob | Rpc::WatchJob | Rpc::CancelJob => job_id(decode(rpc, bytes)?).map(drop),
        Rpc::ListJobs => list_jobs(decode(rpc, bytes)?),
        Rpc::GetArtifact => get_artifact(decode(rpc, bytes)?).map(drop),
        Rpc::ListWorkers => list_workers(decode(rpc, bytes)?),
        Rpc::LocatePieces => locate_pieces(decode(rpc, bytes)?).map(drop),
        Rpc::AnnouncePieces => {
            let request: AnnouncePiecesRequest = decode(rpc, bytes)?;
            announce_pieces(&request).map(drop)
        }
        Rpc::GetManifest => {
            let request: GetManifestRequest = decode(rpc, bytes)?;
            piece_service_blob(request.protocol_version, &request.blob).map(drop)
        }
        Rpc::GetPiece => {
            let request: GetPieceRequest = decode(rpc, bytes)?;
            piece_service_blob(request.protocol_version, &request.blob).map(drop)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_proto::PROTOCOL_VERSION;

    fn registration(name: String, task_kinds: Vec<String>) -> RegisterWorkerRequest {
        RegisterWorkerRequest {
            protocol_version: PROTOCOL_VERSION,
            name,
            threads: 1,
            task_kinds,
            piece_url: String::new(),
        }
    }

    #[test]
    fn a_worker_that_declares_no_task_kind_or_a_huge_name_is_refused() {
        let kinds = vec!["extra-trees-tree".to_owned()];
        assert!(register_worker(registration("host".into(), kinds.clone())).is_ok());
        let none = register_worker(registration("host".into(), Vec::new())).unwrap_err();
        assert!(none.message().contains("`task_kinds` is empty"), "{none:?}");
        let huge = register_worker(registration("n".repeat(1 << 20), kinds)).unwrap_err();
        assert!(
            huge.message().contains("`name` is 1048576 bytes"),
            "{huge:?}"
        );
    }

    #[test]
    fn a_huge_job_id_or_job_file_is_refused_without_quoting_it_back() {
        let id = "j".repeat(100_000);
        let refused = job_id(GetJobRequest {
            protocol_version: PROTOCOL_VERSION,
            job_id: id,
        })
        .unwrap_err();
        assert!(refused.message().contains("`job_id` is 100000 bytes long"));
        assert!(refused.message().len() < 200, "{}", refused.message());

        // A parse error quoting a 30 KB line stays short enough for a gRPC header.
        let text = format!(
            "name = \"x\"\nkind = \"rlvc\"\nseed = {}\n",
            "9".repeat(30_000)
        );
        let refused = submit_job(SubmitJobRequest {
            protocol_version: PROTOCOL_VERSION,
            job_text: text.clone(),
            resolved_job: text,
        })
        .unwrap_err();
        assert!(
            refused.message().len() <= MAX_ECHOED_MESSAGE_BYTES + 64,
            "{} bytes",
            refused.message().len()
        );
    }
}
