//! Jobs on the coordinator: submission, one blocking thread per running driver, progress,
//! cancellation, and resumption after a restart.
//!
//! A job's driver is the very code `vcp run` runs, given a [`ClusterExecutor`] and a scratch
//! run directory; when it returns, every file of that directory becomes an artefact. A
//! restarted coordinator runs each unfinished job's driver again from the start: the loops
//! are deterministic, so the replay asks for the same tasks, and their results come from the
//! result table instead of the workers.

use super::busy::BusyTime;
use super::executor::ClusterExecutor;
use super::requests::Submission;
use super::scheduler::Scheduler;
use super::store::{
    ArtifactRecord, JobRecord, JobState, MAX_INTERRUPTED_RUNS, Store, StoreError, crash,
};
use crate::drivers;
use crate::drivers::progress::{Counts, Observer, Plan, Reporting, Total};
use crate::run_dir::{FileSink, OutputFile, RunDir};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::watch;
use vcp_core::job::{Job, parse_submitted_job};
use vcp_core::limits::MemoryBudget;
use vcp_proto::v1::{self, JobStatus};
use vcp_proto::{ErrorKind, PROTOCOL_VERSION, WireError};

/// A job known to this coordinator process, with its live progress.
pub struct LiveJob {
    id: String,
    record: Mutex<JobRecord>,
    cancelled: AtomicBool,
    tasks_total: AtomicU64,
    tasks_done: AtomicU64,
    tasks_cached: AtomicU64,
    /// The driver's own count: the job's plan at first, then as the driver reports it.
    progress: Mutex<Option<(Plan, Counts)>>,
    /// When this process's tasks of the job were executing on workers.
    busy: Mutex<BusyTime>,
    changed: watch::Sender<()>,
}

impl LiveJob {
    /// `plan`: what the job's driver counts (`None` for a job whose file no longer parses).
    fn new(record: JobRecord, plan: Option<Plan>) -> Arc<Self> {
        Arc::new(LiveJob {
            progress: Mutex::new(plan.map(|plan| {
                let counts = Counts {
                    done: 0,
                    total: plan.total,
                };
                (plan, counts)
            })),
            id: record.id.clone(),
            cancelled: AtomicBool::new(record.state == JobState::Cancelled),
            record: Mutex::new(record),
            tasks_total: AtomicU64::new(0),
            tasks_done: AtomicU64::new(0),
            tasks_cached: AtomicU64::new(0),
            busy: Mutex::new(BusyTime::new(std::time::Instant::now())),
            changed: watch::channel(()).0,
        })
    }

    fn record(&self) -> std::sync::MutexGuard<'_, JobRecord> {
        self.record.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// `job-N`.
    pub fn id(&self) -> &str {
        &self.id
    }

    /// Whether a user cancelled the job.
    pub fn is_cancelled(&self) -> bool {
        self.cancelled.load(Ordering::SeqCst)
    }

    /// `n` more tasks were handed to the executor.
    pub fn add_tasks(&self, n: u64) {
        self.tasks_total.fetch_add(n, Ordering::SeqCst);
        self.changed.send_replace(());
    }

    /// `n` tasks got their result (`cached`: from the result table).
    pub fn add_done(&self, n: u64, cached: bool) {
        self.tasks_done.fetch_add(n, Ordering::SeqCst);
        if cached {
            self.tasks_cached.fetch_add(n, Ordering::SeqCst);
        }
        self.changed.send_replace(());
    }

    /// The driver's counts changed.
    fn set_counts(&self, counts: Counts) {
        if let Some((_, current)) = self
            .progress
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_mut()
        {
            *current = counts;
        }
        self.changed.send_replace(());
    }

    /// What [`Reporting`] tells the job's driver to report to: this job's status.
    fn observer(self: &Arc<Self>) -> Observer {
        let live = Arc::clone(self);
        Arc::new(move |counts| live.set_counts(counts))
    }

    /// A result of one of the job's tasks arrived at `arrived`, after the worker executed the
    /// task for `execution`. Ignored once the job has ended (its busy time is recorded).
    pub fn add_execution(&self, arrived: std::time::Instant, execution: std::time::Duration) {
        if self.record().state.is_final() {
            return;
        }
        self.busy
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .add_execution(arrived, execution);
    }

    /// Seconds during which at least one of the job's tasks executed on a worker: the value
    /// recorded at the end for a finished job, so far for a running one.
    fn task_busy_seconds(&self, record: &JobRecord) -> f64 {
        if record.state.is_final() {
            record.task_busy_seconds
        } else {
            self.live_busy_seconds()
        }
    }

    fn live_busy_seconds(&self) -> f64 {
        self.busy
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .total()
            .as_secs_f64()
    }

    /// Subscribes to changes (each change: call [`Jobs::status_of`] again).
    pub fn subscribe(&self) -> watch::Receiver<()> {
        self.changed.subscribe()
    }
}

/// A blob being stored; `None` when its writer abandoned it (see [`Store::put_blob_pieces`]).
type BlobWrite = std::thread::JoinHandle<Result<Option<ArtifactRecord>, StoreError>>;

/// A running driver's [`FileSink`]: each file becomes a durable artefact blob on a thread of
/// its own while the driver goes on (a model file is stored tree by tree as the trees come);
/// [`ArtifactWriter::finish`] waits for them. Nothing is indexed until the job succeeds, so a
/// failed or interrupted job leaves only unreferenced, content-addressed blobs.
struct ArtifactWriter {
    store: Arc<Store>,
    pending: Mutex<Vec<(String, BlobWrite)>>,
}

impl ArtifactWriter {
    fn new(store: Arc<Store>) -> Self {
        ArtifactWriter {
            store,
            pending: Mutex::new(Vec::new()),
        }
    }

    /// Waits for every blob write; the records by name (the last file of a name wins).
    fn finish(&self) -> BTreeMap<String, ArtifactRecord> {
        let pending = std::mem::take(&mut *self.pending.lock().unwrap_or_else(|p| p.into_inner()));
        let mut records = BTreeMap::new();
        for (name, write) in pending {
            let record = match write.join() {
                Ok(Ok(Some(record))) => record,
                Ok(Ok(None)) => continue,
                Ok(Err(error)) => crash(error),
                Err(_) => {
                    tracing::error!(artefact = %name, "the artefact writer panicked");
                    std::process::exit(1)
                }
            };
            records.insert(name, record);
        }
        records
    }

    /// Runs `store` on a thread of its own, to be waited for by [`ArtifactWriter::finish`].
    fn spawn(
        &self,
        name: &str,
        store: impl FnOnce(&Store, &str) -> Result<Option<ArtifactRecord>, StoreError> + Send + 'static,
    ) -> anyhow::Result<()> {
        let owned = name.to_owned();
        let target = Arc::clone(&self.store);
        let write = std::thread::Builder::new()
            .name("vcp-artefact".into())
            .spawn(move || {
                let stored = store(&target, &owned);
                if let Err(error) = &stored {
                    tracing::error!(artefact = %owned, %error, "cannot store an artefact");
                }
                stored
            })
            .map_err(|e| anyhow::anyhow!("cannot start a thread to store {name}: {e}"))?;
        self.pending
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((name.to_owned(), write));
        Ok(())
    }
}

impl FileSink for ArtifactWriter {
    fn put(&self, name: &str, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.spawn(name, move |store, name| {
            store.put_blob(name, &bytes).map(Some)
        })
    }

    fn create(&self, name: &str) -> anyhow::Result<Box<dyn OutputFile>> {
        // A few pieces in flight: the driver goes on while the disk catches up.
        let (pieces, received) = std::sync::mpsc::sync_channel(8);
        self.spawn(name, move |store, name| {
            store.put_blob_pieces(name, received)
        })?;
        Ok(Box::new(StoredFile {
            name: name.to_owned(),
            pieces,
        }))
    }
}

/// An [`OutputFile`] whose pieces an [`ArtifactWriter`] thread stores as they come.
struct StoredFile {
    name: String,
    pieces: std::sync::mpsc::SyncSender<Option<Vec<u8>>>,
}

impl OutputFile for StoredFile {
    fn append(&mut self, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.pieces.send(Some(bytes)).map_err(|_| {
            anyhow::anyhow!("the artefact writer of {} stopped (see the log)", self.name)
        })
    }

    fn finish(self: Box<Self>) -> anyhow::Result<()> {
        self.pieces.send(None).map_err(|_| {
            anyhow::anyhow!("the artefact writer of {} stopped (see the log)", self.name)
        })
    }
}

/// What can go wrong with a client's request about jobs.
#[derive(Debug, thiserror::Error)]
pub enum JobRequestError {
    /// No job has this id.
    #[error("no job {0:?} on this coordinator")]
    NotFound(String),
    /// The job cannot run here (it is beyond the coordinator's memory budget).
    #[error("{0}")]
    Refused(String),
}

impl WireError for JobRequestError {
    fn kind(&self) -> ErrorKind {
        match self {
            JobRequestError::NotFound(_) => ErrorKind::NotFound,
            JobRequestError::Refused(_) => ErrorKind::InvalidRequest,
        }
    }
}

/// What runs a job: it hands its tasks to the executor, writes its files to the run
/// directory, reports its count, and returns the run's summary. [`drivers::run_job`], the
/// code `vcp run` runs.
type Driver = fn(&Job, &ClusterExecutor, &RunDir, &Reporting) -> anyhow::Result<String>;

/// A stored job's plan, from its resolved file.
fn plan_of(record: &JobRecord) -> Option<Plan> {
    parse_submitted_job(&record.resolved_job, Path::new("stored job"))
        .ok()
        .map(|spec| drivers::plan(&spec))
}

/// Every job of this coordinator.
pub struct Jobs {
    store: Arc<Store>,
    scheduler: Arc<Scheduler>,
    jobs: Mutex<BTreeMap<String, Arc<LiveJob>>>,
    scratch: PathBuf,
    parallelism: usize,
    /// Jobs whose memory estimate exceeds it are refused at submission.
    memory: MemoryBudget,
    driver: Driver,
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_millis() as u64)
        .unwrap_or(0)
}

impl Jobs {
    /// Loads every stored job and resumes the unfinished ones. `parallelism` is the fixed batch
    /// sizing hint handed to every driver; `memory` the budget submitted jobs are checked
    /// against (stored jobs were checked when they were submitted).
    pub fn start(
        store: Arc<Store>,
        scheduler: Arc<Scheduler>,
        data_dir: &Path,
        parallelism: usize,
        memory: MemoryBudget,
    ) -> Arc<Jobs> {
        Self::start_with(
            store,
            scheduler,
            data_dir,
            parallelism,
            memory,
            drivers::run_job,
        )
    }

    /// [`Jobs::start`] with another driver (a test's).
    fn start_with(
        store: Arc<Store>,
        scheduler: Arc<Scheduler>,
        data_dir: &Path,
        parallelism: usize,
        memory: MemoryBudget,
        driver: Driver,
    ) -> Arc<Jobs> {
        let jobs = Arc::new(Jobs {
            store: Arc::clone(&store),
            scheduler,
            jobs: Mutex::new(BTreeMap::new()),
            scratch: data_dir.join("scratch"),
            parallelism,
            memory,
            driver,
        });
        // Scratch directories of drivers that died with the previous process: runs restart.
        if jobs.scratch.exists()
            && let Err(error) = std::fs::remove_dir_all(&jobs.scratch)
        {
            crash(super::store::StoreError::io(&jobs.scratch, error));
        }
        let records = store.jobs().unwrap_or_else(|e| crash(e));
        for mut record in records {
            if record.state == JobState::Running {
                // The previous coordinator died while this job ran.
                record.interrupted_runs += 1;
                if record.interrupted_runs >= MAX_INTERRUPTED_RUNS {
                    tracing::error!(job = %record.id, runs = record.interrupted_runs,
                        "job not resumed: the coordinator stopped while running it every time");
                    record.state = JobState::Failed;
                    record.message = format!(
                        "the coordinator stopped {} times in a row while running this job \
                         (it may be what stops it: see the coordinator's log), so it is not \
                         resumed again; fix the job and submit it again",
                        record.interrupted_runs
                    );
                    record.finished_unix_ms = unix_ms();
                }
                store.put_job(&record).unwrap_or_else(|e| crash(e));
            }
            let resume = !record.state.is_final();
            // A finished job's count is not kept: its status says how it ended.
            let plan = if resume { plan_of(&record) } else { None };
            let live = LiveJob::new(record, plan);
            jobs.lock().insert(live.id.clone(), Arc::clone(&live));
            if resume {
                tracing::info!(job = %live.id, "resuming unfinished job");
                Arc::clone(&jobs).spawn_driver(live);
            }
        }
        jobs
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, BTreeMap<String, Arc<LiveJob>>> {
        self.jobs.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stores a validated job, then starts it. The driver runs in this process: a job beyond
    /// the coordinator's memory budget is refused before it is stored.
    pub fn submit(self: &Arc<Self>, submission: Submission) -> Result<JobStatus, JobRequestError> {
        let Submission {
            job_text,
            resolved_job,
            spec,
        } = submission;
        spec.check_memory(&self.memory)
            .map_err(|refusal| JobRequestError::Refused(refusal.to_string()))?;
        let id = self.store.next_job_id().unwrap_or_else(|e| crash(e));
        let record = JobRecord {
            id: id.clone(),
            name: spec.name().to_owned(),
            kind: spec.kind().to_owned(),
            job_text,
            resolved_job,
            state: JobState::Queued,
            message: String::new(),
            submitted_unix_ms: unix_ms(),
            finished_unix_ms: 0,
            task_busy_seconds: 0.0,
            interrupted_runs: 0,
        };
        self.store.put_job(&record).unwrap_or_else(|e| crash(e));
        tracing::info!(job = %id, name = %record.name, kind = %record.kind, "job submitted");
        let live = LiveJob::new(record, Some(drivers::plan(&spec)));
        self.lock().insert(id.clone(), Arc::clone(&live));
        // The status before the driver starts: queued, its plan's count at 0.
        let status = self.status_of(&live);
        Arc::clone(self).spawn_driver(Arc::clone(&live));
        Ok(status)
    }

    fn spawn_driver(self: Arc<Self>, live: Arc<LiveJob>) {
        tokio::task::spawn_blocking(move || self.drive(&live));
    }

    /// Runs the job's driver to the end and records how it ended.
    fn drive(&self, live: &Arc<LiveJob>) {
        let (resolved, job_text) = {
            let record = live.record();
            (record.resolved_job.clone(), record.job_text.clone())
        };
        self.set_state(live, JobState::Running, String::new());
        let run = || -> anyhow::Result<String> {
            let spec = parse_submitted_job(&resolved, Path::new("stored job"))?;
            // A fresh scratch directory per attempt: the driver writes its files there.
            let scratch = self.scratch.join(format!("{}-{}", live.id, unix_ms()));
            // Files the driver writes are stored as artefact blobs at once, in the background.
            let writer = Arc::new(ArtifactWriter::new(Arc::clone(&self.store)));
            let run_dir = RunDir::create_with_sink(&scratch, Arc::clone(&writer) as _)?;
            run_dir.write("job.toml", job_text.as_bytes())?;
            let executor = ClusterExecutor::new(
                Arc::clone(live),
                Arc::clone(&self.scheduler),
                Arc::clone(&self.store),
                self.parallelism,
            );
            // No line on the coordinator's terminal: the count goes to the job's status.
            let reporting = Reporting {
                terminal: false,
                observer: Some(live.observer()),
            };
            let summary = (self.driver)(&spec, &executor, &run_dir, &reporting)?;
            tracing::debug!(job = %live.id, "driver done; storing artefacts");
            self.store_artifacts(&live.id, &scratch, &writer);
            // The files are in the store now; the scratch copy is not needed.
            if let Err(error) = std::fs::remove_dir_all(&scratch) {
                tracing::warn!(%error, dir = %scratch.display(), "cannot remove scratch directory");
            }
            Ok(summary)
        };
        // A driver that panics fails its job; the coordinator and its other jobs go on.
        let outcome =
            std::panic::catch_unwind(std::panic::AssertUnwindSafe(run)).unwrap_or_else(|panic| {
                let what = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_else(|| "no message".into());
                Err(anyhow::anyhow!(
                    "the job's driver stopped on an internal error (a bug in vcp): {what}"
                ))
            });
        match outcome {
            Ok(summary) => {
                tracing::info!(job = %live.id, "job succeeded");
                self.set_state(live, JobState::Succeeded, summary);
            }
            Err(_) if live.is_cancelled() => {
                tracing::info!(job = %live.id, "job cancelled");
            }
            Err(error) => {
                tracing::warn!(job = %live.id, error = %format!("{error:#}"), "job failed");
                self.scheduler.cancel_job(&live.id);
                self.set_state(live, JobState::Failed, format!("{error:#}"));
            }
        }
    }

    /// Stores a finished driver's files: those it wrote through the run directory (blobs
    /// stored by `writer`) and those renderers wrote into `dir` (images); then indexes them
    /// all in one transaction.
    fn store_artifacts(&self, job_id: &str, dir: &Path, writer: &ArtifactWriter) {
        let mut records = writer.finish();
        let files: Vec<PathBuf> = match std::fs::read_dir(dir) {
            Ok(entries) => entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_file())
                .collect(),
            Err(error) => crash(super::store::StoreError::io(dir, error)),
        };
        for path in files {
            let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
                continue;
            };
            if name.starts_with('.') || records.contains_key(name) {
                continue;
            }
            let bytes = std::fs::read(&path)
                .unwrap_or_else(|error| crash(super::store::StoreError::io(&path, error)));
            let record = self
                .store
                .put_blob(name, &bytes)
                .unwrap_or_else(|e| crash(e));
            records.insert(name.to_owned(), record);
        }
        let records: Vec<ArtifactRecord> = records.into_values().collect();
        self.store
            .put_artifact_records(job_id, &records)
            .unwrap_or_else(|e| crash(e));
    }

    fn set_state(&self, live: &LiveJob, state: JobState, message: String) {
        {
            let mut record = live.record();
            // A cancellation is final: a driver ending afterwards does not overwrite it.
            if record.state.is_final() {
                return;
            }
            record.state = state;
            record.message = message;
            if state.is_final() {
                record.finished_unix_ms = unix_ms();
                record.task_busy_seconds = live.live_busy_seconds();
            }
            self.store.put_job(&record).unwrap_or_else(|e| crash(e));
        }
        live.changed.send_replace(());
    }

    /// On a clean stop: running jobs are recorded as queued, so the next start resumes them
    /// without counting an interrupted run (those count only deaths: see
    /// [`MAX_INTERRUPTED_RUNS`]).
    pub fn requeue_running(&self) {
        let jobs: Vec<Arc<LiveJob>> = self.lock().values().cloned().collect();
        for live in jobs {
            let mut record = live.record();
            if record.state == JobState::Running {
                record.state = JobState::Queued;
                self.store.put_job(&record).unwrap_or_else(|e| crash(e));
            }
        }
    }

    /// Stops a job's tasks everywhere and marks it cancelled (a finished job is left alone).
    pub fn cancel(&self, job_id: &str) -> Result<JobStatus, JobRequestError> {
        let live = self.get(job_id)?;
        if !live.record().state.is_final() {
            live.cancelled.store(true, Ordering::SeqCst);
            self.set_state(&live, JobState::Cancelled, "cancelled by a user".into());
            self.scheduler.cancel_job(job_id);
            tracing::info!(job = %job_id, "job cancelled");
        }
        Ok(self.status_of(&live))
    }

    /// The job with this id.
    pub fn get(&self, job_id: &str) -> Result<Arc<LiveJob>, JobRequestError> {
        self.lock()
            .get(job_id)
            .cloned()
            .ok_or_else(|| JobRequestError::NotFound(job_id.to_owned()))
    }

    /// Every job, oldest first.
    pub fn all(&self) -> Vec<JobStatus> {
        let jobs: Vec<Arc<LiveJob>> = self.lock().values().cloned().collect();
        let mut statuses: Vec<JobStatus> = jobs.iter().map(|j| self.status_of(j)).collect();
        statuses.sort_by_key(|s| {
            s.job_id
                .strip_prefix("job-")
                .and_then(|n| n.parse::<u64>().ok())
                .unwrap_or(u64::MAX)
        });
        statuses
    }

    /// A job's status as the client service reports it.
    pub fn status_of(&self, live: &LiveJob) -> JobStatus {
        let record = live.record().clone();
        let artifacts = if record.state == JobState::Succeeded {
            self.store
                .artifacts(&record.id)
                .unwrap_or_else(|e| crash(e))
                .into_iter()
                .map(|a| v1::Artifact {
                    name: a.name,
                    size: a.size,
                    blake3: a.blake3,
                })
                .collect()
        } else {
            Vec::new()
        };
        let state = match record.state {
            JobState::Queued => v1::JobState::Queued,
            JobState::Running => v1::JobState::Running,
            JobState::Succeeded => v1::JobState::Succeeded,
            JobState::Failed => v1::JobState::Failed,
            JobState::Cancelled => v1::JobState::Cancelled,
        };
        let progress = *live.progress.lock().unwrap_or_else(|p| p.into_inner());
        let (progress_unit, progress_done, progress_total, progress_at_most) = match progress {
            Some((plan, counts)) => {
                let (total, at_most) = match counts.total {
                    Total::Exact(n) => (n, false),
                    Total::AtMost(n) => (n, true),
                    Total::Unknown => (0, false),
                };
                (plan.unit.to_owned(), counts.done, total, at_most)
            }
            None => (String::new(), 0, 0, false),
        };
        JobStatus {
            progress_unit,
            progress_done,
            progress_total,
            progress_at_most,
            task_busy_seconds: live.task_busy_seconds(&record),
            protocol_version: PROTOCOL_VERSION,
            job_id: record.id,
            name: record.name,
            kind: record.kind,
            state: state as i32,
            message: record.message,
            tasks_total: live.tasks_total.load(Ordering::SeqCst),
            tasks_done: live.tasks_done.load(Ordering::SeqCst),
            tasks_cached: live.tasks_cached.load(Ordering::SeqCst),
            submitted_unix_ms: record.submitted_unix_ms,
            finished_unix_ms: record.finished_unix_ms,
            artifacts,
        }
    }

    /// The store, for artefact downloads.
    pub fn store(&self) -> &Store {
        &self.store
    }
}

#[cfg(test)]
mod tests {
    use super::super::service::ClientApi;
    use super::*;
    use vcp_proto::v1::client_service_server::ClientService;

    fn record(id: &str, state: JobState, interrupted_runs: u32) -> JobRecord {
        JobRecord {
            id: id.into(),
            name: "forest".into(),
            kind: "extra-trees".into(),
            job_text: String::new(),
            resolved_job: String::new(),
            state,
            message: String::new(),
            submitted_unix_ms: 1,
            finished_unix_ms: 0,
            task_busy_seconds: 0.0,
            interrupted_runs,
        }
    }

    #[test]
    fn a_job_running_at_two_deaths_in_a_row_is_failed_not_resumed() {
        let dir = tempfile::tempdir().unwrap();
        let store = Arc::new(Store::open(dir.path()).unwrap());
        // Found running once before: this start is its second interrupted run.
        store
            .put_job(&record("job-1", JobState::Running, 1))
            .unwrap();
        let scheduler = Arc::new(Scheduler::new(std::time::Duration::from_secs(60), 4));
        let memory = MemoryBudget {
            bytes: 1 << 30,
            flag: "--memory-mb",
        };
        let jobs = Jobs::start(Arc::clone(&store), scheduler, dir.path(), 16, memory);
        let status = jobs.status_of(&jobs.get("job-1").unwrap());
        assert_eq!(status.state, v1::JobState::Failed as i32);
        assert!(
            status.message.contains("stopped 2 times in a row"),
            "{}",
            status.message
        );
        let stored = store.jobs().unwrap().remove(0);
        assert_eq!(
            (stored.state, stored.interrupted_runs),
            (JobState::Failed, 2)
        );
        // A clean stop records running jobs as queued, so that start counts nothing.
        let live = jobs.get("job-1").unwrap();
        live.record().state = JobState::Running;
        jobs.requeue_running();
        assert_eq!(store.jobs().unwrap()[0].state, JobState::Queued);
    }

    /// A driver with a bug for the job named `boom`: it indexes past the end of a table (a
    /// genuine out-of-bounds panic, not an error it returns). Any other job writes a file and
    /// succeeds.
    fn buggy_on_boom(
        spec: &Job,
        _: &ClusterExecutor,
        run_dir: &RunDir,
        _: &Reporting,
    ) -> anyhow::Result<String> {
        let q_values = [0.0f64; 3];
        let action = std::hint::black_box(spec.name().len() + 3);
        if spec.name() == "boom" {
            return Ok(format!("value {}", q_values[action]));
        }
        run_dir.write("summary.txt", spec.name().as_bytes())?;
        Ok(format!("{} ran", spec.name()))
    }

    /// A coordinator's client API over a fresh store in `dir`, whose jobs run `driver`.
    fn client_with(dir: &std::path::Path, driver: Driver) -> ClientApi {
        let store = Arc::new(Store::open(dir).unwrap());
        let scheduler = Arc::new(Scheduler::new(std::time::Duration::from_secs(60), 4));
        let memory = MemoryBudget {
            bytes: 1 << 30,
            flag: "--memory-mb",
        };
        let jobs = Jobs::start_with(store, Arc::clone(&scheduler), dir, 16, memory, driver);
        ClientApi { jobs, scheduler }
    }

    fn extra_trees_job(name: &str) -> v1::SubmitJobRequest {
        let text = format!(
            "name = \"{name}\"\nkind = \"extra-trees\"\nseed = 3\n\n\
             [data.synthetic]\ngenerator = \"friedman1\"\nrows = 50\n"
        );
        v1::SubmitJobRequest {
            protocol_version: PROTOCOL_VERSION,
            job_text: text.clone(),
            resolved_job: text,
        }
    }

    /// Submits `request` through the client service and waits for the job to end. A job whose
    /// driver's panic went uncaught would never end: the wait gives up after two minutes (a
    /// guard against a hung suite, not a timing check).
    async fn run_to_the_end(client: &ClientApi, request: v1::SubmitJobRequest) -> JobStatus {
        tokio::time::timeout(
            std::time::Duration::from_secs(120),
            wait_for_the_end(client, request),
        )
        .await
        .expect("the job never ended: was its driver's panic caught?")
    }

    async fn wait_for_the_end(client: &ClientApi, request: v1::SubmitJobRequest) -> JobStatus {
        let submitted = client
            .submit_job(tonic::Request::new(request))
            .await
            .unwrap()
            .into_inner();
        let live = client.jobs.get(&submitted.job_id).unwrap();
        let mut changes = live.subscribe();
        loop {
            let status = client
                .get_job(tonic::Request::new(v1::GetJobRequest {
                    protocol_version: PROTOCOL_VERSION,
                    job_id: submitted.job_id.clone(),
                }))
                .await
                .unwrap()
                .into_inner();
            if live.record().state.is_final() {
                return status;
            }
            changes.changed().await.unwrap();
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_submitted_job_reports_its_plan_before_its_driver_starts() {
        let dir = tempfile::tempdir().unwrap();
        let client = client_with(dir.path(), buggy_on_boom);
        // The forest's 50 trees (the default), before any tree task is queued.
        let status = client
            .submit_job(tonic::Request::new(extra_trees_job("fine")))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(status.state, v1::JobState::Queued as i32);
        assert_eq!(status.tasks_total, 0);
        assert_eq!(
            (
                status.progress_unit.as_str(),
                status.progress_done,
                status.progress_total,
                status.progress_at_most
            ),
            ("trees", 0, 50, false)
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_job_whose_learner_refuses_fails_with_the_learners_message() {
        let dir = tempfile::tempdir().unwrap();
        // Job files are checked before a driver runs, so this driver hands the real RLVC loop
        // a parameter the file would have refused: the loop's own error must reach the job.
        fn refused_by_the_learner(
            _: &Job,
            executor: &ClusterExecutor,
            _: &RunDir,
            _: &Reporting,
        ) -> anyhow::Result<String> {
            let params = vcp_core::rlvc::RlvcParams {
                discount: 1.5,
                ..Default::default()
            };
            let mut env = vcp_core::env::BinaryGridworldParams::default().build()?;
            vcp_core::rlvc::learn(
                &mut env,
                &params,
                vcp_core::seed::Seed(1),
                executor,
                &mut |_| {},
            )?;
            Ok("learned".into())
        }
        let client = client_with(dir.path(), refused_by_the_learner);
        let failed = run_to_the_end(&client, extra_trees_job("refused")).await;
        assert_eq!(failed.state, v1::JobState::Failed as i32, "{failed:?}");
        assert!(
            failed.message.contains("`rlvc.discount` is invalid")
                && !failed.message.contains("unavailable"),
            "{}",
            failed.message
        );
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_driver_that_panics_fails_its_job_and_the_coordinator_runs_the_next() {
        let dir = tempfile::tempdir().unwrap();
        let client = client_with(dir.path(), buggy_on_boom);

        let failed = run_to_the_end(&client, extra_trees_job("boom")).await;
        assert_eq!(failed.state, v1::JobState::Failed as i32, "{failed:?}");
        assert!(
            failed.message.contains("a bug in vcp")
                && failed
                    .message
                    .contains("index out of bounds: the len is 3 but the index is 7"),
            "{}",
            failed.message
        );
        assert!(failed.artifacts.is_empty());

        let next = run_to_the_end(&client, extra_trees_job("fine")).await;
        assert_eq!(next.state, v1::JobState::Succeeded as i32, "{next:?}");
        assert_eq!(next.message, "fine ran");
        let names: Vec<&str> = next.artifacts.iter().map(|a| a.name.as_str()).collect();
        assert_eq!(names, ["job.toml", "summary.txt"]);
        // The failed job is still there, failed, for whoever asks.
        let listed = client.jobs.all();
        assert_eq!(listed.len(), 2);
        assert_eq!(listed[0].state, v1::JobState::Failed as i32);
    }
}
