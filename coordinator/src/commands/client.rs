//! The cluster client: `vcp submit`, `status`, `watch`, `cancel`, `result`, `workers`.

use super::connect::{connect_options, runtime, status_error};
use crate::UsageError;
use crate::cluster_cli::{ConnectArgs, JobArgs, ResultArgs, StatusArgs, SubmitArgs, WorkersArgs};
use crate::job_spec::{LoadedJob, load_job_with_overrides};
use crate::run_dir::RunDir;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use vcp_proto::connect::{
    BearerToken, CONNECTIONS_CUT_OVER_TLS, ConnectError, connect, status_account, tls_problem,
};
use vcp_proto::v1::client_service_client::ClientServiceClient;
use vcp_proto::v1::{
    GetArtifactRequest, GetJobRequest, JobState, JobStatus, ListJobsRequest, ListWorkersRequest,
    SubmitJobRequest,
};
use vcp_proto::{MAX_MESSAGE_BYTES, PROTOCOL_VERSION};

type Client = ClientServiceClient<InterceptedService<Channel, BearerToken>>;

struct Connection {
    client: Client,
    url: String,
}

async fn open(args: &ConnectArgs) -> anyhow::Result<Connection> {
    let options = connect_options(args)?;
    let token =
        BearerToken::new(options.token.as_deref()).map_err(|e| UsageError(e.to_string()))?;
    let channel = connect(&options).await.map_err(|error| match error {
        ConnectError::Config(message) => anyhow::Error::new(UsageError(message)),
        other => anyhow::Error::new(other),
    })?;
    if options.url.trim().starts_with("https://") {
        check_tls(&channel, &options.url).await?;
    }
    let client = ClientServiceClient::with_interceptor(channel, token)
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    Ok(Connection {
        client,
        url: options.url,
    })
}

/// A coordinator that refuses this client's certificate (or its lack of one) says so only
/// once a call is made, and a call may just see the connection cut before the alert is read:
/// make calls that need no token (the health check) until one tells, so TLS problems are told
/// for what they are.
async fn check_tls(channel: &Channel, url: &str) -> anyhow::Result<()> {
    use tonic::Code;
    use tonic_health::pb::HealthCheckRequest;
    use tonic_health::pb::health_client::HealthClient;
    let mut last = None;
    for _ in 0..5 {
        match HealthClient::new(channel.clone())
            .check(HealthCheckRequest::default())
            .await
        {
            Ok(_) => return Ok(()),
            // A TLS problem is told as such.
            Err(status) if tls_problem(&status_account(&status)).is_some() => {
                return Err(status_error(status, url));
            }
            // The connection failed under the call: try again, it may tell why.
            Err(status)
                if matches!(
                    status.code(),
                    Code::Cancelled | Code::Unknown | Code::Unavailable
                ) =>
            {
                last = Some(status);
                tokio::time::sleep(std::time::Duration::from_millis(50)).await;
            }
            // An answer of the server's own: the session works.
            Err(_) => return Ok(()),
        }
    }
    match last {
        Some(status) if status.code() == Code::Unavailable => Err(status_error(status, url)),
        _ => Err(UsageError(format!("{url}: {CONNECTIONS_CUT_OVER_TLS}")).into()),
    }
}

fn state_name(status: &JobStatus) -> &'static str {
    match JobState::try_from(status.state) {
        Ok(JobState::Queued) => "queued",
        Ok(JobState::Running) => "running",
        Ok(JobState::Succeeded) => "succeeded",
        Ok(JobState::Failed) => "failed",
        Ok(JobState::Cancelled) => "cancelled",
        _ => "unknown",
    }
}

fn job_request(job_id: &str) -> GetJobRequest {
    GetJobRequest {
        protocol_version: PROTOCOL_VERSION,
        job_id: job_id.to_owned(),
    }
}

pub fn submit(args: SubmitArgs) -> anyhow::Result<()> {
    // Refused here, with the file's name and the key, before anything is sent.
    let LoadedJob {
        spec,
        text: job_text,
    } = load_job_with_overrides(&args.job, &args.overrides.overrides())?;
    let resolved_job = spec.to_resolved_toml()?;
    let request = SubmitJobRequest {
        protocol_version: PROTOCOL_VERSION,
        job_text,
        resolved_job,
    };
    // The coordinator would cut a larger message off mid-stream (an HTTP/2 error): say why.
    let size = prost::Message::encoded_len(&request);
    if size > MAX_MESSAGE_BYTES {
        return Err(UsageError(format!(
            "job file {} with the files it names is {:.1} MiB, more than the {} MiB a \
             submission may carry; use a smaller data set",
            args.job.display(),
            size as f64 / f64::from(1 << 20),
            MAX_MESSAGE_BYTES >> 20
        ))
        .into());
    }
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        let status = connection
            .client
            .submit_job(request)
            .await
            .map_err(|s| status_error(s, &connection.url))?
            .into_inner();
        println!("{}", status.job_id);
        if args.watch {
            follow(&mut connection, &status.job_id).await
        } else {
            Ok(())
        }
    })
}

pub fn watch(args: JobArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        follow(&mut connection, &args.job).await
    })
}

/// Shows a job's progress until it finishes; an error unless it succeeded.
async fn follow(connection: &mut Connection, job_id: &str) -> anyhow::Result<()> {
    let mut stream = connection
        .client
        .watch_job(job_request(job_id))
        .await
        .map_err(|s| status_error(s, &connection.url))?
        .into_inner();
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{prefix:>10} [{elapsed_precise}] {bar:30} {pos}/{len} tasks {msg}",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    bar.set_prefix(job_id.to_owned());
    let mut last_state = "";
    let mut last = None;
    while let Some(status) = stream
        .message()
        .await
        .map_err(|s| status_error(s, &connection.url))?
    {
        bar.set_length(status.tasks_total);
        bar.set_position(status.tasks_done);
        bar.set_message(format!(
            "{} ({} from earlier runs)",
            state_name(&status),
            status.tasks_cached
        ));
        if state_name(&status) != last_state {
            last_state = state_name(&status);
            bar.suspend(|| eprintln!("{job_id}: {last_state}"));
        }
        last = Some(status);
    }
    bar.finish_and_clear();
    let Some(status) = last else {
        anyhow::bail!("the coordinator ended the watch of {job_id} without a status");
    };
    match JobState::try_from(status.state) {
        Ok(JobState::Succeeded) => {
            println!("{}", status.message);
            Ok(())
        }
        Ok(JobState::Failed) => anyhow::bail!("job {job_id} failed: {}", status.message),
        Ok(JobState::Cancelled) => anyhow::bail!("job {job_id} was cancelled"),
        _ => anyhow::bail!(
            "the watch of {job_id} ended while it is {} (the coordinator stopped?)",
            state_name(&status)
        ),
    }
}

/// A finished job's wall time (submission to end, on the coordinator's clock) and the fraction
/// of it during which none of its tasks executed on a worker.
fn outside_tasks(status: &JobStatus) -> (Option<f64>, Option<f64>) {
    if status.finished_unix_ms == 0 || status.finished_unix_ms < status.submitted_unix_ms {
        return (None, None);
    }
    let wall = (status.finished_unix_ms - status.submitted_unix_ms) as f64 / 1000.0;
    let fraction = (wall > 0.0).then(|| (1.0 - status.task_busy_seconds / wall).clamp(0.0, 1.0));
    (Some(wall), fraction)
}

fn status_json(status: &JobStatus) -> serde_json::Value {
    let (wall_seconds, outside_tasks_fraction) = outside_tasks(status);
    serde_json::json!({
        "job_id": status.job_id,
        "name": status.name,
        "kind": status.kind,
        "state": state_name(status),
        "message": status.message,
        "tasks_total": status.tasks_total,
        "tasks_done": status.tasks_done,
        "tasks_cached": status.tasks_cached,
        "submitted_unix_ms": status.submitted_unix_ms,
        "finished_unix_ms": status.finished_unix_ms,
        "wall_seconds": wall_seconds,
        "task_busy_seconds": status.task_busy_seconds,
        "outside_tasks_fraction": outside_tasks_fraction,
        "artifacts": status.artifacts.iter().map(|a| serde_json::json!({
            "name": a.name, "size": a.size, "blake3": a.blake3,
        })).collect::<Vec<_>>(),
    })
}

pub fn status(args: StatusArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        let url = connection.url.clone();
        let jobs = match &args.job {
            Some(job) => vec![
                connection
                    .client
                    .get_job(job_request(job))
                    .await
                    .map_err(|s| status_error(s, &url))?
                    .into_inner(),
            ],
            None => {
                connection
                    .client
                    .list_jobs(ListJobsRequest {
                        protocol_version: PROTOCOL_VERSION,
                    })
                    .await
                    .map_err(|s| status_error(s, &url))?
                    .into_inner()
                    .jobs
            }
        };
        if args.json {
            let value: Vec<_> = jobs.iter().map(status_json).collect();
            let value = match &args.job {
                Some(_) => value.into_iter().next().unwrap_or_default(),
                None => serde_json::Value::Array(value),
            };
            println!("{}", serde_json::to_string_pretty(&value)?);
            return Ok(());
        }
        println!(
            "{:<10} {:<28} {:<12} {:<10} {:>15}  MESSAGE",
            "JOB", "NAME", "KIND", "STATE", "TASKS (CACHED)"
        );
        for job in &jobs {
            let first_line = job.message.lines().next().unwrap_or_default();
            println!(
                "{:<10} {:<28} {:<12} {:<10} {:>15}  {first_line}",
                job.job_id,
                job.name,
                job.kind,
                state_name(job),
                format!(
                    "{}/{} ({})",
                    job.tasks_done, job.tasks_total, job.tasks_cached
                ),
            );
        }
        Ok(())
    })
}

pub fn cancel(args: JobArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        let status = connection
            .client
            .cancel_job(job_request(&args.job))
            .await
            .map_err(|s| status_error(s, &connection.url))?
            .into_inner();
        println!("{}: {}", status.job_id, state_name(&status));
        Ok(())
    })
}

pub fn result(args: ResultArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        let url = connection.url.clone();
        let status = connection
            .client
            .get_job(job_request(&args.job))
            .await
            .map_err(|s| status_error(s, &url))?
            .into_inner();
        if JobState::try_from(status.state) != Ok(JobState::Succeeded) {
            return Err(UsageError(format!(
                "job {} has no result: it is {}{}",
                args.job,
                state_name(&status),
                if status.message.is_empty() {
                    String::new()
                } else {
                    format!(" ({})", status.message)
                }
            ))
            .into());
        }
        // Names and sizes come from the coordinator: check them all before asking for bytes.
        let mut names = std::collections::HashSet::new();
        for artifact in &status.artifacts {
            if artifact.name.is_empty()
                || artifact.name.contains(['/', '\\'])
                || artifact.name.starts_with('.')
            {
                anyhow::bail!(
                    "the coordinator sent an unsafe artefact name {:?}",
                    artifact.name
                );
            }
            if artifact.size > MAX_ARTIFACT_BYTES {
                anyhow::bail!(
                    "the coordinator declares artefact {} of {} to be {} bytes, more than the \
                     {} GiB a result may have",
                    artifact.name,
                    args.job,
                    artifact.size,
                    MAX_ARTIFACT_BYTES >> 30
                );
            }
            if !names.insert(artifact.name.as_str()) {
                anyhow::bail!(
                    "the coordinator lists artefact {} twice for {}",
                    artifact.name,
                    args.job
                );
            }
        }
        let dir = RunDir::create(&args.out).map_err(|e| UsageError(e.to_string()))?;
        for artifact in &status.artifacts {
            let stream = connection
                .client
                .get_artifact(GetArtifactRequest {
                    protocol_version: PROTOCOL_VERSION,
                    job_id: args.job.clone(),
                    name: artifact.name.clone(),
                })
                .await
                .map_err(|s| status_error(s, &url))?
                .into_inner();
            download(stream, artifact, &args.job, &dir, &url).await?;
        }
        println!(
            "{} files of {} in {}",
            status.artifacts.len(),
            args.job,
            dir.path().display()
        );
        Ok(())
    })
}

/// The largest artefact `vcp result` accepts (a declared size beyond it is refused unread).
const MAX_ARTIFACT_BYTES: u64 = 64 << 30;

/// Streams one artefact into `dir` through a file that exists only once finished
/// ([`RunDir::create_file`]), cut off as soon as more bytes than declared arrive, and checked
/// against the declared size and BLAKE3 before it is finished.
async fn download(
    mut stream: tonic::Streaming<vcp_proto::v1::ArtifactChunk>,
    artifact: &vcp_proto::v1::Artifact,
    job_id: &str,
    dir: &RunDir,
    url: &str,
) -> anyhow::Result<()> {
    let mut file = dir.create_file(&artifact.name)?;
    let mut hasher = blake3::Hasher::new();
    let mut length: u64 = 0;
    while let Some(chunk) = stream.message().await.map_err(|s| status_error(s, url))? {
        length += chunk.data.len() as u64;
        if length > artifact.size {
            anyhow::bail!(
                "the coordinator sent more than the {} bytes it declared for artefact {} of \
                 {job_id}; download stopped",
                artifact.size,
                artifact.name
            );
        }
        hasher.update(&chunk.data);
        file.append(chunk.data)?;
    }
    if length != artifact.size || hasher.finalize().to_hex().as_str() != artifact.blake3 {
        anyhow::bail!(
            "artefact {} of {job_id} arrived corrupt ({length} bytes of {} declared, or its \
             BLAKE3 differs)",
            artifact.name,
            artifact.size
        );
    }
    file.finish()
}

pub fn workers(args: WorkersArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        let reply = connection
            .client
            .list_workers(ListWorkersRequest {
                protocol_version: PROTOCOL_VERSION,
            })
            .await
            .map_err(|s| status_error(s, &connection.url))?
            .into_inner();
        let workers = reply.workers;
        if args.json {
            let value: Vec<_> = workers
                .iter()
                .map(|w| {
                    serde_json::json!({
                        "worker_id": w.worker_id, "name": w.name, "threads": w.threads,
                        "leased": w.leased, "completed": w.completed,
                        "last_seen_ms_ago": w.last_seen_ms_ago,
                        "piece_url": w.piece_url, "blobs_held": w.blobs_held,
                        "piece_bytes_from_peers": w.piece_bytes_from_peers,
                        "piece_bytes_from_coordinator": w.piece_bytes_from_coordinator,
                        "corrupt_pieces_served": w.corrupt_pieces_served,
                        "disagreements": w.disagreements,
                    })
                })
                .collect();
            println!("{}", serde_json::to_string_pretty(&value)?);
            return Ok(());
        }
        println!(
            "{:<16} {:<24} {:>7} {:>6} {:>9} {:>9} {:>10}",
            "WORKER", "NAME", "THREADS", "LEASED", "COMPLETED", "DISAGREED", "LAST SEEN"
        );
        for w in &workers {
            println!(
                "{:<16} {:<24} {:>7} {:>6} {:>9} {:>9} {:>8.1} s",
                w.worker_id,
                w.name,
                w.threads,
                w.leased,
                w.completed,
                w.disagreements,
                w.last_seen_ms_ago as f64 / 1000.0
            );
        }
        let from_peers: u64 = workers.iter().map(|w| w.piece_bytes_from_peers).sum();
        println!(
            "piece bytes: {} served by the coordinator, {from_peers} fetched from peers",
            reply.piece_bytes_served
        );
        Ok(())
    })
}
