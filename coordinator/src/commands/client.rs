//! The cluster client: `vcp submit`, `status`, `watch`, `cancel`, `result`, `workers`.

use super::connect::{connect_options, runtime, status_error};
use crate::UsageError;
use crate::cluster_cli::{
    ConnectArgs, JobArgs, ResultArgs, StatusArgs, SubmitArgs, WatchArgs, WorkersArgs,
};
use crate::job_overrides::{LoadedJob, load_job_with_overrides};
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
use vcp_proto::{ErrorKind, MAX_MESSAGE_BYTES, PROTOCOL_VERSION};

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
                    ErrorKind::of(&status),
                    Some(ErrorKind::CutOff | ErrorKind::Unavailable)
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
        Some(status) if ErrorKind::of(&status) == Some(ErrorKind::Unavailable) => {
            Err(status_error(status, url))
        }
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
            follow(&mut connection, &status.job_id, false).await
        } else {
            Ok(())
        }
    })
}

pub fn watch(args: WatchArgs) -> anyhow::Result<()> {
    runtime()?.block_on(async {
        let mut connection = open(&args.connect).await?;
        follow(&mut connection, &args.job, args.json).await
    })
}

/// What `vcp watch`'s bar shows of a status.
#[derive(Debug, Clone, PartialEq)]
struct BarShape {
    position: u64,
    /// `None`: no total known, a count.
    length: Option<u64>,
    /// The counts part of the bar's template (`{msg}` names what is counted).
    counts: &'static str,
    message: String,
}

/// The driver's count against the job's planned total, as `vcp run` shows it (a total that
/// stays put, which only an early stop lowers); from a coordinator that reports no plan, the
/// tasks handed out so far.
fn bar_shape(status: &JobStatus) -> BarShape {
    let tasks = format!(
        "{}/{} tasks, {} from earlier runs",
        status.tasks_done, status.tasks_total, status.tasks_cached
    );
    let state = state_name(status);
    if status.progress_unit.is_empty() {
        return BarShape {
            position: status.tasks_done,
            length: Some(status.tasks_total),
            counts: "{bar:30} {pos}/{len} {msg}",
            message: format!("tasks, {state} ({} from earlier runs)", status.tasks_cached),
        };
    }
    let message = format!("{}, {state} ({tasks})", status.progress_unit);
    let (length, counts) = match (status.progress_total, status.progress_at_most) {
        (0, _) => (None, "{spinner} {pos} {msg}"),
        (total, false) => (Some(total), "{bar:30} {pos}/{len} {msg}"),
        (total, true) => (Some(total), "{bar:30} {pos} of at most {len} {msg}"),
    };
    BarShape {
        position: status.progress_done,
        length,
        counts,
        message,
    }
}

/// Shows a job's progress until it finishes (`json`: one line of JSON per status); an error
/// unless it succeeded.
async fn follow(connection: &mut Connection, job_id: &str, json: bool) -> anyhow::Result<()> {
    let mut stream = connection
        .client
        .watch_job(job_request(job_id))
        .await
        .map_err(|s| status_error(s, &connection.url))?
        .into_inner();
    let bar = indicatif::ProgressBar::no_length();
    if json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.set_prefix(job_id.to_owned());
    let mut counts = "";
    let mut last_state = "";
    let mut last = None;
    while let Some(status) = stream
        .message()
        .await
        .map_err(|s| status_error(s, &connection.url))?
    {
        if json {
            println!("{}", serde_json::to_string(&status_json(&status))?);
        }
        let shape = bar_shape(&status);
        if shape.counts != counts {
            counts = shape.counts;
            // The templates are ours and fixed; indicatif's default style is only a fallback.
            bar.set_style(
                indicatif::ProgressStyle::with_template(&format!(
                    "{{prefix:>10}} [{{elapsed_precise}}] {counts}"
                ))
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
        }
        match shape.length {
            Some(length) => bar.set_length(length),
            None => bar.unset_length(),
        }
        bar.set_position(shape.position);
        bar.set_message(shape.message);
        if !json && state_name(&status) != last_state {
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
            // With --json, the last line already carries the summary.
            if !json {
                println!("{}", status.message);
            }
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
        "progress": (!status.progress_unit.is_empty()).then(|| serde_json::json!({
            "done": status.progress_done,
            "total": (status.progress_total > 0).then_some(status.progress_total),
            "at_most": status.progress_at_most,
            "unit": status.progress_unit,
        })),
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A V-API job's statuses as a coordinator sends them: 10 iterations planned, the tasks
    /// queued so far growing with every iteration, and a stop after 4.
    fn vapi_status(done: u64, total: u64, tasks_total: u64, state: JobState) -> JobStatus {
        JobStatus {
            state: state as i32,
            progress_unit: "iterations".into(),
            progress_done: done,
            progress_total: total,
            progress_at_most: true,
            tasks_total,
            tasks_done: tasks_total,
            ..JobStatus::default()
        }
    }

    #[test]
    fn the_watch_bar_counts_the_planned_work_not_the_tasks_queued_so_far() {
        let statuses = [
            vapi_status(0, 10, 0, JobState::Queued),
            vapi_status(0, 10, 12, JobState::Running),
            vapi_status(1, 10, 40, JobState::Running),
            vapi_status(3, 10, 95, JobState::Running),
            // Stopped early: the total becomes the count reached.
            vapi_status(4, 4, 130, JobState::Succeeded),
        ];
        let shapes: Vec<BarShape> = statuses.iter().map(bar_shape).collect();
        let lengths: Vec<Option<u64>> = shapes.iter().map(|s| s.length).collect();
        assert_eq!(lengths, [Some(10), Some(10), Some(10), Some(10), Some(4)]);
        let positions: Vec<u64> = shapes.iter().map(|s| s.position).collect();
        assert_eq!(positions, [0, 0, 1, 3, 4]);
        assert!(shapes.iter().all(|s| s.counts.contains("of at most")));
        assert_eq!(
            shapes[2].message,
            "iterations, running (40/40 tasks, 0 from earlier runs)"
        );
    }

    #[test]
    fn a_count_without_a_planned_total_has_no_length() {
        let status = JobStatus {
            state: JobState::Running as i32,
            progress_unit: "tasks (tree tops, then subtrees)".into(),
            progress_done: 7,
            ..JobStatus::default()
        };
        let shape = bar_shape(&status);
        assert_eq!((shape.position, shape.length), (7, None));
        // A coordinator that reports no plan: the tasks, as before.
        let old = JobStatus {
            tasks_done: 3,
            tasks_total: 5,
            ..JobStatus::default()
        };
        assert_eq!(
            (bar_shape(&old).position, bar_shape(&old).length),
            (3, Some(5))
        );
    }
}
