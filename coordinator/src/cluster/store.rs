//! The coordinator's persistent state: a redb database (jobs, task results, artefact index)
//! plus a content-addressed blob directory (artefact bytes), both under `--data-dir`.
//!
//! Values are our own bytes (JSON for job records, raw bytes for results): redb 5 changed the
//! encoding of its typed values, so we never depend on it. Every write is one committed
//! (durable) transaction. The coordinator is crash-only: the callers treat any error here as
//! fatal ([`crash`]), and everything is rebuilt from this store on start.

use redb::{Database, ReadableDatabase, ReadableTable, TableDefinition};
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A task's content hash: BLAKE3 of its kind, format version and payload.
pub type TaskHash = [u8; 32];

const META: TableDefinition<&str, &[u8]> = TableDefinition::new("meta");
const JOBS: TableDefinition<&str, &[u8]> = TableDefinition::new("jobs");
const RESULTS: TableDefinition<&[u8], &[u8]> = TableDefinition::new("results");
const ARTIFACTS: TableDefinition<&str, &[u8]> = TableDefinition::new("artifacts");

/// The on-disk layout version, checked on open.
const STORE_VERSION: &[u8] = b"vcp-store-1";

/// What was wrong with the store.
#[derive(Debug, thiserror::Error)]
#[error("coordinator store {path}: {message}")]
pub struct StoreError {
    path: PathBuf,
    message: String,
}

impl StoreError {
    /// An I/O failure on `path`.
    pub fn io(path: &Path, error: std::io::Error) -> Self {
        StoreError {
            path: path.to_owned(),
            message: error.to_string(),
        }
    }
}

/// Where a job is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JobState {
    /// Stored, not started yet.
    Queued,
    /// Its driver runs.
    Running,
    /// Finished; its artefacts are stored.
    Succeeded,
    /// Finished with an error.
    Failed,
    /// Stopped by a user.
    Cancelled,
}

impl JobState {
    /// Finished one way or another: never resumed.
    pub fn is_final(self) -> bool {
        matches!(
            self,
            JobState::Succeeded | JobState::Failed | JobState::Cancelled
        )
    }
}

/// A job as stored.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct JobRecord {
    /// `job-N`.
    pub id: String,
    /// The job file's `name`.
    pub name: String,
    /// The job file's `kind`.
    pub kind: String,
    /// The job file as the user wrote it (its `job.toml` artefact).
    pub job_text: String,
    /// The resolved job the driver runs.
    pub resolved_job: String,
    /// Where it is.
    pub state: JobState,
    /// The failure or the summary.
    pub message: String,
    /// Unix milliseconds.
    pub submitted_unix_ms: u64,
    /// Unix milliseconds; 0 while unfinished.
    pub finished_unix_ms: u64,
    /// Seconds during which at least one of its tasks executed on a worker (set when it
    /// ends; counted by the coordinator process that ran it to the end). Absent in records
    /// written before it existed: 0.
    #[serde(default)]
    pub task_busy_seconds: f64,
    /// How many times in a row a coordinator started and found this job running: it died
    /// while the job ran. At [`MAX_INTERRUPTED_RUNS`] the job is failed rather than resumed,
    /// since the job itself may be what kills it. Absent in older records: 0.
    #[serde(default)]
    pub interrupted_runs: u32,
}

/// A job found running by this many coordinator starts in a row is failed, not resumed.
pub const MAX_INTERRUPTED_RUNS: u32 = 2;

/// One stored output file of a job.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ArtifactRecord {
    /// File name.
    pub name: String,
    /// Bytes.
    pub size: u64,
    /// BLAKE3 of the content (hex): the blob's name.
    pub blake3: String,
}

/// The coordinator's database and blob directory.
pub struct Store {
    db: Database,
    path: PathBuf,
    blobs: PathBuf,
}

impl Store {
    /// Opens (or creates) the store in `data_dir`.
    pub fn open(data_dir: &Path) -> Result<Store, StoreError> {
        let error = |message: String| StoreError {
            path: data_dir.to_owned(),
            message,
        };
        std::fs::create_dir_all(data_dir.join("blobs"))
            .map_err(|e| error(format!("cannot create the data directory: {e}")))?;
        let path = data_dir.join("coordinator.redb");
        let db = Database::create(&path)
            .map_err(|e| error(format!("cannot open {}: {e}", path.display())))?;
        let store = Store {
            db,
            path: data_dir.to_owned(),
            blobs: data_dir.join("blobs"),
        };
        // Create every table and check the layout version in one transaction.
        let txn = store.db.begin_write().map_err(|e| store.error(e))?;
        {
            let mut meta = txn.open_table(META).map_err(|e| store.error(e))?;
            let found = meta
                .get("store_version")
                .map_err(|e| store.error(e))?
                .map(|v| v.value().to_vec());
            match found {
                None => {
                    meta.insert("store_version", STORE_VERSION)
                        .map_err(|e| store.error(e))?;
                }
                Some(version) if version == STORE_VERSION => {}
                Some(version) => {
                    return Err(error(format!(
                        "layout {:?} is not one this build reads ({:?})",
                        String::from_utf8_lossy(&version),
                        String::from_utf8_lossy(STORE_VERSION)
                    )));
                }
            }
            txn.open_table(JOBS).map_err(|e| store.error(e))?;
            txn.open_table(RESULTS).map_err(|e| store.error(e))?;
            txn.open_table(ARTIFACTS).map_err(|e| store.error(e))?;
        }
        txn.commit().map_err(|e| store.error(e))?;
        store.remove_partial_blobs();
        Ok(store)
    }

    /// Deletes the temporary files of blob writes a killed coordinator left behind (the open
    /// database is this process's alone, so no other writer has any in flight).
    fn remove_partial_blobs(&self) {
        let folders = std::iter::once(self.blobs.clone()).chain(
            std::fs::read_dir(&self.blobs)
                .into_iter()
                .flatten()
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir()),
        );
        for folder in folders {
            for entry in std::fs::read_dir(&folder).into_iter().flatten().flatten() {
                let path = entry.path();
                let name = entry.file_name();
                let name = name.to_string_lossy();
                if name.starts_with('.')
                    && name.ends_with(".partial")
                    && let Err(error) = std::fs::remove_file(&path)
                {
                    tracing::warn!(%error, path = %path.display(), "cannot remove a partial blob");
                }
            }
        }
    }

    fn error(&self, e: impl std::fmt::Display) -> StoreError {
        StoreError {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    /// The next job id (`job-1`, `job-2`, ...), never reused.
    pub fn next_job_id(&self) -> Result<String, StoreError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        let next = {
            let mut meta = txn.open_table(META).map_err(|e| self.error(e))?;
            let current = meta
                .get("next_job")
                .map_err(|e| self.error(e))?
                .and_then(|v| <[u8; 8]>::try_from(v.value()).ok())
                .map_or(1, u64::from_le_bytes);
            meta.insert("next_job", current.wrapping_add(1).to_le_bytes().as_slice())
                .map_err(|e| self.error(e))?;
            current
        };
        txn.commit().map_err(|e| self.error(e))?;
        Ok(format!("job-{next}"))
    }

    /// Stores (or replaces) a job record.
    pub fn put_job(&self, job: &JobRecord) -> Result<(), StoreError> {
        let bytes = serde_json::to_vec(job).map_err(|e| self.error(e))?;
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        txn.open_table(JOBS)
            .map_err(|e| self.error(e))?
            .insert(job.id.as_str(), bytes.as_slice())
            .map_err(|e| self.error(e))?;
        txn.commit().map_err(|e| self.error(e))
    }

    /// Every job, in id order.
    pub fn jobs(&self) -> Result<Vec<JobRecord>, StoreError> {
        let txn = self.db.begin_read().map_err(|e| self.error(e))?;
        let table = txn.open_table(JOBS).map_err(|e| self.error(e))?;
        let mut jobs = Vec::new();
        for entry in table.iter().map_err(|e| self.error(e))? {
            let (key, value) = entry.map_err(|e| self.error(e))?;
            let job: JobRecord = serde_json::from_slice(value.value()).map_err(|e| {
                self.error(format!("job record {} is unreadable: {e}", key.value()))
            })?;
            jobs.push(job);
        }
        // job-2 before job-10.
        jobs.sort_by_key(|job| {
            job.id
                .strip_prefix("job-")
                .and_then(|n| n.parse::<u64>().ok())
                .unwrap_or(u64::MAX)
        });
        Ok(jobs)
    }

    /// The stored output of the task with this hash, if any run finished it.
    pub fn result(&self, hash: &TaskHash) -> Result<Option<Vec<u8>>, StoreError> {
        let txn = self.db.begin_read().map_err(|e| self.error(e))?;
        let table = txn.open_table(RESULTS).map_err(|e| self.error(e))?;
        let value = table.get(hash.as_slice()).map_err(|e| self.error(e))?;
        Ok(value.map(|v| v.value().to_vec()))
    }

    /// Stores task outputs in one durable transaction (group commit: one fsync for all the
    /// results that arrived together), before anyone is told they are done.
    pub fn put_results(&self, results: &[(TaskHash, &[u8])]) -> Result<(), StoreError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        {
            let mut table = txn.open_table(RESULTS).map_err(|e| self.error(e))?;
            for (hash, output) in results {
                table
                    .insert(hash.as_slice(), *output)
                    .map_err(|e| self.error(e))?;
            }
        }
        txn.commit().map_err(|e| self.error(e))
    }

    /// Forgets a stored output (one that no longer decodes), so that its task runs again.
    pub fn remove_result(&self, hash: &TaskHash) -> Result<(), StoreError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        {
            let mut table = txn.open_table(RESULTS).map_err(|e| self.error(e))?;
            table.remove(hash.as_slice()).map_err(|e| self.error(e))?;
        }
        txn.commit().map_err(|e| self.error(e))
    }

    fn blob_path(&self, hex: &str) -> PathBuf {
        self.blobs.join(&hex[..2]).join(hex)
    }

    /// Stores output files of a job: each as a durable blob named by its hash, then all
    /// their index entries in one transaction.
    #[cfg(test)]
    pub fn put_artifacts(
        &self,
        job_id: &str,
        files: &[(&str, &[u8])],
    ) -> Result<Vec<ArtifactRecord>, StoreError> {
        let records = files
            .iter()
            .map(|(name, bytes)| self.put_blob(name, bytes))
            .collect::<Result<Vec<_>, _>>()?;
        self.put_artifact_records(job_id, &records)?;
        Ok(records)
    }

    /// Indexes output files of a job whose blobs are stored ([`Store::put_blob`]), in one
    /// transaction.
    pub fn put_artifact_records(
        &self,
        job_id: &str,
        records: &[ArtifactRecord],
    ) -> Result<(), StoreError> {
        let txn = self.db.begin_write().map_err(|e| self.error(e))?;
        {
            let mut table = txn.open_table(ARTIFACTS).map_err(|e| self.error(e))?;
            for record in records {
                let value = serde_json::to_vec(record).map_err(|e| self.error(e))?;
                table
                    .insert(
                        artifact_key(job_id, &record.name).as_str(),
                        value.as_slice(),
                    )
                    .map_err(|e| self.error(e))?;
            }
        }
        txn.commit().map_err(|e| self.error(e))
    }

    /// Writes `bytes` as the blob named by their hash (fsynced, then renamed into place),
    /// unless it exists; returns the record of `name` for them. Safe to call from several
    /// threads at once, for the same bytes too.
    pub fn put_blob(&self, name: &str, bytes: &[u8]) -> Result<ArtifactRecord, StoreError> {
        let hex = blake3::hash(bytes).to_hex().to_string();
        let path = self.blob_path(&hex);
        if !path.exists() {
            let write = || -> std::io::Result<()> {
                let folder = path.parent().unwrap_or(&self.blobs);
                std::fs::create_dir_all(folder)?;
                let partial = self.partial_path(folder, &hex);
                let mut file = std::fs::File::create(&partial)?;
                file.write_all(bytes)?;
                file.sync_all()?;
                std::fs::rename(&partial, &path)
            };
            write()
                .map_err(|e| self.error(format!("cannot write blob {}: {e}", path.display())))?;
        }
        Ok(ArtifactRecord {
            name: name.to_owned(),
            size: bytes.len() as u64,
            blake3: hex,
        })
    }

    /// Writes the pieces received from `pieces` as one blob named by their hash, hashing and
    /// writing each as it comes; `None` ends the blob. Returns `Ok(None)`, and keeps nothing,
    /// if the sender goes away before sending `None` (a file its writer abandoned).
    ///
    /// The data is synced every `SYNC_EVERY` (32 MiB) on the way, so the final fsync (before
    /// the rename that makes the blob exist) has little left to flush.
    pub fn put_blob_pieces(
        &self,
        name: &str,
        pieces: std::sync::mpsc::Receiver<Option<Vec<u8>>>,
    ) -> Result<Option<ArtifactRecord>, StoreError> {
        let partial = self.partial_path(&self.blobs, "streamed");
        let failed = |e: std::io::Error| {
            let _ = std::fs::remove_file(&partial);
            self.error(format!("cannot write blob {}: {e}", partial.display()))
        };
        std::fs::create_dir_all(&self.blobs).map_err(failed)?;
        let mut file = std::fs::File::create(&partial).map_err(failed)?;
        let mut hasher = blake3::Hasher::new();
        let (mut size, mut unsynced) = (0u64, 0u64);
        loop {
            match pieces.recv() {
                Ok(Some(piece)) => {
                    hasher.update(&piece);
                    file.write_all(&piece).map_err(failed)?;
                    size += piece.len() as u64;
                    unsynced += piece.len() as u64;
                    if unsynced >= SYNC_EVERY {
                        file.sync_data().map_err(failed)?;
                        unsynced = 0;
                    }
                }
                Ok(None) => break,
                Err(_) => {
                    drop(file);
                    let _ = std::fs::remove_file(&partial);
                    return Ok(None);
                }
            }
        }
        file.sync_all().map_err(failed)?;
        drop(file);
        let hex = hasher.finalize().to_hex().to_string();
        let path = self.blob_path(&hex);
        let place = || -> std::io::Result<()> {
            if path.exists() {
                return std::fs::remove_file(&partial);
            }
            std::fs::create_dir_all(path.parent().unwrap_or(&self.blobs))?;
            std::fs::rename(&partial, &path)
        };
        place().map_err(failed)?;
        Ok(Some(ArtifactRecord {
            name: name.to_owned(),
            size,
            blake3: hex,
        }))
    }

    /// A temporary file in `folder` no other writer uses (two writers of the same bytes
    /// must not share one).
    fn partial_path(&self, folder: &Path, stem: &str) -> PathBuf {
        static WRITES: AtomicU64 = AtomicU64::new(0);
        let n = WRITES.fetch_add(1, Ordering::Relaxed);
        folder.join(format!(".{stem}.{}-{n}.partial", std::process::id()))
    }

    /// The output files of a job, by name.
    pub fn artifacts(&self, job_id: &str) -> Result<Vec<ArtifactRecord>, StoreError> {
        let txn = self.db.begin_read().map_err(|e| self.error(e))?;
        let table = txn.open_table(ARTIFACTS).map_err(|e| self.error(e))?;
        let prefix = artifact_key(job_id, "");
        let mut found = Vec::new();
        for entry in table.range(prefix.as_str()..).map_err(|e| self.error(e))? {
            let (key, value) = entry.map_err(|e| self.error(e))?;
            if !key.value().starts_with(&prefix) {
                break;
            }
            found.push(serde_json::from_slice(value.value()).map_err(|e| self.error(e))?);
        }
        Ok(found)
    }

    /// The bytes of a stored artefact, checked against its hash.
    pub fn artifact_bytes(&self, record: &ArtifactRecord) -> Result<Vec<u8>, StoreError> {
        let path = self.blob_path(&record.blake3);
        let bytes = std::fs::read(&path)
            .map_err(|e| self.error(format!("cannot read blob {}: {e}", path.display())))?;
        if blake3::hash(&bytes).to_hex().as_str() != record.blake3 {
            return Err(self.error(format!("blob {} is corrupt", path.display())));
        }
        Ok(bytes)
    }
}

/// How many bytes a streamed blob is written between two syncs.
const SYNC_EVERY: u64 = 32 << 20;

fn artifact_key(job_id: &str, name: &str) -> String {
    // '\u{1}' sorts before every character a file name has, so one job's keys are contiguous.
    format!("{job_id}\u{1}{name}")
}

/// Crash-only: a coordinator that cannot persist stops at once, and a restart resumes from
/// what was committed.
pub fn crash(error: StoreError) -> ! {
    tracing::error!(%error, "persistence failed; stopping the coordinator");
    let label = crate::terminal::error_label(crate::terminal::colour_on_stderr());
    eprintln!("{label} {error}; the coordinator stops (restart it to resume)");
    std::process::exit(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_results_and_artifacts_survive_a_reopen() {
        let dir = tempfile::tempdir().unwrap();
        let hash = [7u8; 32];
        {
            let store = Store::open(dir.path()).unwrap();
            assert_eq!(store.next_job_id().unwrap(), "job-1");
            assert_eq!(store.next_job_id().unwrap(), "job-2");
            store
                .put_job(&JobRecord {
                    id: "job-2".into(),
                    name: "n".into(),
                    kind: "q-learning".into(),
                    job_text: "text".into(),
                    resolved_job: "resolved".into(),
                    state: JobState::Running,
                    message: String::new(),
                    submitted_unix_ms: 1,
                    finished_unix_ms: 0,
                    task_busy_seconds: 0.0,
                    interrupted_runs: 0,
                })
                .unwrap();
            store.put_results(&[(hash, b"output".as_slice())]).unwrap();
            store
                .put_artifacts(
                    "job-2",
                    &[("model.bin", b"model".as_slice()), ("report.json", b"{}")],
                )
                .unwrap();
            store
                .put_artifacts("job-20", &[("model.bin", b"other".as_slice())])
                .unwrap();
        }
        let store = Store::open(dir.path()).unwrap();
        assert_eq!(store.next_job_id().unwrap(), "job-3");
        assert_eq!(store.jobs().unwrap()[0].state, JobState::Running);
        assert_eq!(store.result(&hash).unwrap().unwrap(), b"output");
        assert_eq!(store.result(&[0; 32]).unwrap(), None);
        let artifacts = store.artifacts("job-2").unwrap();
        assert_eq!(artifacts.len(), 2, "job-20's artefacts are not job-2's");
        assert_eq!(store.artifact_bytes(&artifacts[0]).unwrap(), b"model");
        assert_eq!(store.artifact_bytes(&artifacts[1]).unwrap(), b"{}");
    }

    #[test]
    fn streamed_blobs_are_the_blobs_of_their_bytes_and_abandoned_ones_leave_nothing() {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(dir.path()).unwrap();
        let (pieces, received) = std::sync::mpsc::sync_channel(2);
        let sender = std::thread::spawn(move || {
            for piece in [b"model ".to_vec(), vec![7; 100_000], b"end".to_vec()] {
                pieces.send(Some(piece)).unwrap();
            }
            pieces.send(None).unwrap();
        });
        let streamed = store
            .put_blob_pieces("model.bin", received)
            .unwrap()
            .unwrap();
        sender.join().unwrap();
        let mut whole = b"model ".to_vec();
        whole.extend(vec![7; 100_000]);
        whole.extend(b"end");
        assert_eq!(streamed, store.put_blob("model.bin", &whole).unwrap());
        assert_eq!(store.artifact_bytes(&streamed).unwrap(), whole);
        // A writer that goes away before the end leaves no blob and no temporary file.
        let (pieces, received) = std::sync::mpsc::sync_channel(2);
        pieces.send(Some(b"half".to_vec())).unwrap();
        drop(pieces);
        assert_eq!(store.put_blob_pieces("model.bin", received).unwrap(), None);
        let leftovers = |folder: &Path| {
            std::fs::read_dir(folder)
                .unwrap()
                .filter(|e| {
                    let name = e.as_ref().unwrap().file_name();
                    name.to_string_lossy().ends_with(".partial")
                })
                .count()
        };
        assert_eq!(leftovers(&dir.path().join("blobs")), 0);
        // The temporary files of a killed coordinator are deleted when the store reopens.
        drop(store);
        let killed = dir.path().join("blobs").join(".streamed.1-0.partial");
        std::fs::write(&killed, b"half a model").unwrap();
        let store = Store::open(dir.path()).unwrap();
        assert!(!killed.exists());
        assert_eq!(store.artifact_bytes(&streamed).unwrap(), whole);
    }
}
