//! Leased tasks: the queue workers pull from, the leases heartbeats renew, retries, and who
//! waits for which result.
//!
//! Invariants ([`Scheduler::check_invariants`] states them; a property test checks them after
//! every event of random sequences of enqueues, pulls, results, failures, votes, heartbeats,
//! departures, lease expiries and cancellations):
//! - a task is in `entries` until it is finished, failed for good or dropped; meanwhile it is
//!   either in `queue` (once) or leased, never both and never neither;
//! - a leased task's worker is registered, not contradicted, and lists the task in its
//!   `leased` set; a worker's `leased` set holds only tasks leased to it;
//! - a task has spent fewer attempts than the retry budget, has someone waiting for it, and
//!   carries votes only if it is chosen for verification, at most one per worker and none from
//!   the worker that holds its lease;
//! - a task's waiters are told exactly once: done, failed or cancelled (the property test
//!   counts what each waiter hears).
//!
//! The state sits behind one `std::sync::Mutex` held for microseconds (no I/O under it); the
//! async handlers and the blocking job threads both use it.
//!
//! Placement ([`PlacementPolicy`]). A worker *has* a blob when the [`Tracker`] knows it holds
//! at least one of its pieces (so it holds it, or is fetching it). A pull takes:
//! 1. from the first [`LOCALITY_WINDOW`] queue entries, the tasks whose blobs the worker has
//!    (*storage affinity*);
//! 2. then tasks in queue order, but it leaves near the head, for at most [`LOCALITY_WAIT`],
//!    as many tasks as the other live workers that have their blobs have slots, busy or not
//!    (delay scheduling: a holder's slot frees sooner than a set travels; they take them at
//!    their next pull);
//! 3. and each task taken in queue order brings along the tasks near the head that read the
//!    same blobs (*temporal grouping*): a worker starting on a data set is given that data
//!    set's tasks, not a few of each queued one.
//!
//! Which worker runs a task never changes its result, so placement only saves transfers;
//! `placement_sim` measures how much.
//!
//! Verification (`--verify-fraction`): a task chosen by its hash ([`chosen_for_verification`])
//! collects votes. Its first output is held, not stored, and the task is queued again for a
//! worker that has not run it; as soon as two workers returned the same bytes, those are stored
//! and every worker whose output differed is *contradicted*: it gets no more tasks, and the
//! leases it holds go back to the queue. A verified task is never leased to a worker that has
//! voted on it, so with too few live workers it waits (logged once until a worker registers).

use super::store::TaskHash;
use super::tracker::{Placement, Tracker};
use std::collections::{HashMap, HashSet, VecDeque};
use std::sync::{Arc, Mutex, MutexGuard, mpsc};
use std::time::{Duration, Instant};
use tokio::sync::Notify;
use vcp_core::exec::BlobId;
use vcp_proto::v1::{TaskAssignment, TaskFailure};
use vcp_proto::{ErrorKind, WireError};

/// How far into the queue a pull looks for tasks whose data the worker has.
pub const LOCALITY_WINDOW: usize = 256;

/// How long a task is left for the workers that have its blobs before any worker may take it
/// (as Spark's `spark.locality.wait`): holders that stay busy, or do not pull (their memory
/// budget is spent), delay the task by this much at most.
pub const LOCALITY_WAIT: Duration = Duration::from_secs(3);

/// Where the scheduler places tasks. Both are on in the coordinator; benchmarks turn them off
/// to measure what they save (`placement_sim`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PlacementPolicy {
    /// Storage affinity: a pull takes first the tasks whose blobs the worker has, and leaves
    /// for up to [`LOCALITY_WAIT`] the tasks whose blobs other workers have.
    pub affinity: bool,
    /// Temporal grouping: a task a pull takes in queue order brings along the tasks near the
    /// head that read the same blobs, so one fetch serves them all.
    pub grouping: bool,
}

impl Default for PlacementPolicy {
    fn default() -> Self {
        PlacementPolicy {
            affinity: true,
            grouping: true,
        }
    }
}

/// What one look at the queue leased.
struct Leased {
    tasks: Vec<Arc<TaskAssignment>>,
    /// When a task left for another worker becomes this one's to take.
    recheck: Option<Instant>,
}

/// The tasks one pull takes, as it takes them.
struct Pull<'a> {
    worker_id: &'a str,
    max: usize,
    now: Instant,
    lease_time: Duration,
    /// Their keys, for the worker's `leased` set.
    taken: Vec<TaskKey>,
    tasks: Vec<Arc<TaskAssignment>>,
}

impl Pull<'_> {
    fn full(&self) -> bool {
        self.tasks.len() >= self.max
    }

    /// Leases the queued entry of `key` (already out of the queue).
    fn take(&mut self, entries: &mut HashMap<TaskKey, Entry>, key: TaskKey) {
        let Some(entry) = entries.get_mut(&key) else {
            return;
        };
        entry.lease = Some(Lease {
            worker_id: self.worker_id.to_owned(),
            expires: self.now + self.lease_time,
        });
        entry.deferred_since = None;
        self.tasks.push(Arc::clone(&entry.assignment));
        self.taken.push(key);
    }

    /// Takes, from the first [`LOCALITY_WINDOW`] queue entries, the open tasks that read only
    /// blobs in `blobs` (and at least one), but none this pull left for others, until the pull
    /// is full.
    fn take_reading(
        &mut self,
        queue: &mut VecDeque<TaskKey>,
        entries: &mut HashMap<TaskKey, Entry>,
        blobs: &HashSet<BlobId>,
        serial: u64,
    ) {
        let mut i = 0;
        let mut scanned = 0;
        while !blobs.is_empty() && !self.full() && i < queue.len() && scanned < LOCALITY_WINDOW {
            scanned += 1;
            let local = match entries.get(&queue[i]) {
                Some(entry) if entry.lease.is_none() => {
                    entry.open_to(self.worker_id)
                        && entry.left_by != serial
                        && !entry.blobs.is_empty()
                        && entry.blobs.iter().all(|b| blobs.contains(b))
                }
                // Dropped or leased: stale in the queue.
                _ => {
                    queue.remove(i);
                    continue;
                }
            };
            if !local {
                i += 1;
                continue;
            }
            let Some(key) = queue.remove(i) else { break };
            self.take(entries, key);
        }
    }
}

/// The task slots (busy or not) of the workers, from `others` (the tracker's), that have every
/// blob of `blobs`, may be given tasks and were heard from within half a lease (a live worker
/// heartbeats every third of one), as of `now`.
fn slots_having(
    workers: &HashMap<String, WorkerEntry>,
    others: &HashMap<BlobId, Vec<String>>,
    blobs: &[BlobId],
    now: Instant,
    lease_time: Duration,
) -> usize {
    let Some((first, rest)) = blobs.split_first() else {
        return 0;
    };
    let Some(candidates) = others.get(first) else {
        return 0;
    };
    candidates
        .iter()
        .filter(|id| {
            rest.iter()
                .all(|b| others.get(b).is_some_and(|ids| ids.contains(id)))
        })
        .filter_map(|id| workers.get(id))
        .filter(|w| {
            w.contradicted_on.is_none()
                && now.saturating_duration_since(w.last_seen) < lease_time / 2
        })
        .map(|w| w.threads as usize)
        .sum()
}

/// What a waiting executor is told about one of its tasks.
#[derive(Debug, Clone)]
pub enum TaskOutcome {
    /// The output bytes (already persisted).
    Done(Arc<Vec<u8>>),
    /// The task failed for good: a permanent failure, or its retry budget is spent. The
    /// message is the worker's (or why the lease was lost).
    Failed(TaskFailure),
    /// Its job was cancelled.
    Cancelled,
}

/// The channel an executor waits on: (task hash, outcome).
pub type Waiter = mpsc::Sender<(TaskHash, TaskOutcome)>;

/// A task is identified by its job and content hash.
type TaskKey = (String, TaskHash);

/// Whether the task of `hash` is run twice to check its output, for a verify fraction of
/// `fraction`: its hash's first 8 bytes, read as a fraction of 2^64, are below `fraction`. A
/// function of the task alone, so a replayed job verifies the same tasks.
pub fn chosen_for_verification(hash: &TaskHash, fraction: f64) -> bool {
    if fraction <= 0.0 {
        return false;
    }
    if fraction >= 1.0 {
        return true;
    }
    let mut head = [0u8; 8];
    head.copy_from_slice(&hash[..8]);
    // In integers, so that no hash is misplaced by rounding.
    u64::from_le_bytes(head) < (fraction * 2f64.powi(64)) as u64
}

/// The outputs returned so far for a task chosen for verification: (worker id, output), one per
/// worker, in arrival order. None of them is stored until two are equal.
type Votes = Vec<(String, Arc<Vec<u8>>)>;

struct Entry {
    assignment: Arc<TaskAssignment>,
    /// The blobs the task reads (for placement).
    blobs: Vec<BlobId>,
    lease: Option<Lease>,
    /// The serial number of the last pull that left it for the workers that have its blobs.
    left_by: u64,
    /// Since when pulls leave it for the workers that have its blobs (None: none did since
    /// it was last queued).
    deferred_since: Option<Instant>,
    failures: u32,
    waiters: Vec<Waiter>,
    /// Some for a task chosen for verification.
    votes: Option<Votes>,
}

impl Entry {
    /// Whether `worker_id` may take this queued task: it is not leased, and (verified) the
    /// worker has not returned an output for it yet.
    fn open_to(&self, worker_id: &str) -> bool {
        self.lease.is_none() && !self.voted(worker_id)
    }

    fn voted(&self, worker_id: &str) -> bool {
        self.votes
            .as_ref()
            .is_some_and(|votes| votes.iter().any(|(voter, _)| voter == worker_id))
    }
}

struct Lease {
    worker_id: String,
    expires: Instant,
}

struct WorkerEntry {
    /// BLAKE3 of its session secret (`blake3::Hash` compares in constant time).
    secret: blake3::Hash,
    name: String,
    threads: u32,
    last_seen: Instant,
    leased: HashSet<TaskKey>,
    completed: u64,
    revoked: Vec<TaskHash>,
    /// Verified tasks on which two other workers agreed on an output different from its own.
    disagreements: u64,
    /// The first such task's id: set, the worker gets no more tasks.
    contradicted_on: Option<String>,
}

/// A worker as `vcp workers` shows it.
#[derive(Debug, Clone)]
pub struct WorkerSnapshot {
    /// Its id.
    pub worker_id: String,
    /// Its name.
    pub name: String,
    /// Its capacity.
    pub threads: u32,
    /// Tasks it holds now.
    pub leased: u32,
    /// Results it returned.
    pub completed: u64,
    /// Since its last call.
    pub last_seen: Duration,
    /// Verified tasks on which other workers contradicted its output.
    pub disagreements: u64,
}

#[derive(Default)]
struct State {
    queue: VecDeque<TaskKey>,
    entries: HashMap<TaskKey, Entry>,
    workers: HashMap<String, WorkerEntry>,
    registrations: u64,
    /// Looks at the queue so far (numbering them, from 1).
    pulls: u64,
    /// A verified task waits for a worker that has not run it (logged once, until the next
    /// registration).
    waiting_logged: bool,
}

/// The worker was not registered (or was forgotten): it must register again.
#[derive(Debug, PartialEq, Eq)]
pub struct UnknownWorker;

/// Why a worker's call about a task was refused.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
pub enum SessionError {
    /// No such worker (never registered, forgotten, or the coordinator restarted).
    #[error("unknown worker id (the coordinator restarted or forgot it); register again")]
    UnknownWorker,
    /// The worker id is known but the secret is not its own: someone else's call.
    #[error("wrong session secret for worker {0}")]
    WrongSecret(String),
    /// The task is queued or leased to another worker: this one's lease expired or never was.
    #[error(
        "task {task} is not leased to worker {worker} (its lease expired or went to another worker)"
    )]
    NotLeaseHolder {
        /// The task's id.
        task: String,
        /// The caller.
        worker: String,
    },
    /// Two other workers agreed on an output of a verified task that differs from this
    /// worker's: it gets no more tasks.
    #[error(
        "worker {worker} gets no more tasks: two other workers agreed on an output of task {task} \
         that differs from its own (is this build or machine not deterministic, or altered?)"
    )]
    Contradicted {
        /// The caller.
        worker: String,
        /// The first task it was contradicted on.
        task: String,
    },
}

impl WireError for SessionError {
    fn kind(&self) -> ErrorKind {
        match self {
            SessionError::UnknownWorker => ErrorKind::NotFound,
            SessionError::WrongSecret(_) | SessionError::Contradicted { .. } => {
                ErrorKind::Forbidden
            }
            SessionError::NotLeaseHolder { .. } => ErrorKind::NotLeaseHolder,
        }
    }
}

impl From<UnknownWorker> for SessionError {
    fn from(_: UnknownWorker) -> Self {
        SessionError::UnknownWorker
    }
}

/// Whom a task's result must come from.
#[derive(Debug, PartialEq, Eq)]
pub enum LeaseCheck {
    /// The caller holds the task's lease; the task's kind (to decode its output).
    Holder {
        /// `TaskAssignment::kind`.
        kind: String,
        /// The task is chosen for verification: its output goes to [`Scheduler::vote`].
        verified: bool,
    },
    /// Nobody waits for this task (done already, cancelled, or never known).
    NotWanted,
}

/// What became of a verified task's well-formed output ([`Scheduler::vote`]).
#[derive(Debug, PartialEq, Eq)]
pub enum Vote {
    /// No other worker returned these bytes yet: held (not stored), and the task is queued
    /// again for a worker that has not run it (or failed, when outputs disagreed more often
    /// than the retry budget allows).
    Held,
    /// Another worker returned the same bytes: store them, then [`Scheduler::complete`]. The
    /// workers whose outputs differed (now contradicted).
    Agreed {
        /// Their ids.
        dissenters: Vec<String>,
    },
    /// Nobody waits for this task from this worker (its lease is gone).
    NotWanted,
}

/// What became of a reported result.
#[derive(Debug, PartialEq, Eq)]
pub enum Completion {
    /// It finished its task; the waiters were told.
    Accepted,
    /// Nobody waits for this task (done already, cancelled, or never known).
    NotWanted,
}

/// The task queue and its leases.
pub struct Scheduler {
    state: Mutex<State>,
    tracker: Arc<Tracker>,
    work_available: Notify,
    lease_time: Duration,
    retry_budget: u32,
    verify_fraction: f64,
    placement: PlacementPolicy,
}

impl Scheduler {
    /// Leases last `lease_time` without a heartbeat; a task is tried `retry_budget` times.
    /// No task is verified (see [`Scheduler::verifying`]).
    pub fn new(lease_time: Duration, retry_budget: u32) -> Self {
        Scheduler {
            state: Mutex::new(State::default()),
            tracker: Arc::new(Tracker::default()),
            work_available: Notify::new(),
            lease_time,
            retry_budget: retry_budget.max(1),
            verify_fraction: 0.0,
            placement: PlacementPolicy::default(),
        }
    }

    /// Runs about `fraction` of the tasks (0 to 1, chosen by hash) on two distinct workers
    /// and stores an output only once two workers returned it.
    pub fn verifying(mut self, fraction: f64) -> Self {
        self.verify_fraction = fraction;
        self
    }

    /// Places tasks by `policy` (the default has storage affinity and grouping on).
    pub fn placing(mut self, policy: PlacementPolicy) -> Self {
        self.placement = policy;
        self
    }

    /// How long a lease lasts.
    pub fn lease_time(&self) -> Duration {
        self.lease_time
    }

    /// The piece tracker (its workers are this scheduler's).
    pub fn tracker(&self) -> &Arc<Tracker> {
        &self.tracker
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A panic while holding the lock leaves plain data; keep serving rather than cascade.
        self.state
            .lock()
            .unwrap_or_else(|poisoned| poisoned.into_inner())
    }

    /// Registers a worker with the session `secret` it must quote; returns its new id.
    pub fn register(&self, name: &str, threads: u32, secret: &[u8]) -> String {
        let mut state = self.lock();
        state.registrations += 1;
        // A newcomer may be the distinct worker a verified task waits for.
        state.waiting_logged = false;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap_or_default()
            .as_nanos();
        let digest = blake3::hash(format!("{now}/{}/{name}", state.registrations).as_bytes());
        let worker_id = format!("w-{}", &digest.to_hex()[..12]);
        state.workers.insert(
            worker_id.clone(),
            WorkerEntry {
                secret: blake3::hash(secret),
                name: name.to_owned(),
                threads,
                last_seen: Instant::now(),
                leased: HashSet::new(),
                completed: 0,
                revoked: Vec::new(),
                disagreements: 0,
                contradicted_on: None,
            },
        );
        worker_id
    }

    /// Queues `tasks` of `job_id` (hash, assignment); `waiter` hears about each one.
    pub fn enqueue(&self, job_id: &str, tasks: Vec<(TaskHash, TaskAssignment)>, waiter: &Waiter) {
        let mut state = self.lock();
        for (hash, assignment) in tasks {
            let key = (job_id.to_owned(), hash);
            match state.entries.get_mut(&key) {
                Some(entry) => entry.waiters.push(waiter.clone()),
                None => {
                    let blobs = assignment
                        .blobs
                        .iter()
                        .filter_map(|b| BlobId::from_slice(b))
                        .collect();
                    state.entries.insert(
                        key.clone(),
                        Entry {
                            blobs,
                            assignment: Arc::new(assignment),
                            lease: None,
                            left_by: 0,
                            deferred_since: None,
                            failures: 0,
                            waiters: vec![waiter.clone()],
                            votes: chosen_for_verification(&hash, self.verify_fraction)
                                .then(Votes::new),
                        },
                    );
                    state.queue.push_back(key);
                }
            }
        }
        drop(state);
        self.work_available.notify_waiters();
    }

    /// The distinct blobs the first [`LOCALITY_WINDOW`] queued tasks read.
    fn blobs_near_head(&self) -> Vec<BlobId> {
        let state = self.lock();
        let mut blobs = Vec::new();
        for key in state.queue.iter().take(LOCALITY_WINDOW) {
            let Some(entry) = state.entries.get(key) else {
                continue;
            };
            for blob in &entry.blobs {
                if !blobs.contains(blob) {
                    blobs.push(*blob);
                }
            }
        }
        blobs
    }

    /// One pull that does not wait, as if the time were `now`: what [`Scheduler::pull`] does
    /// at each look (benchmarks drive it with a simulated clock).
    pub fn try_pull_at(
        &self,
        worker_id: &str,
        max: usize,
        now: Instant,
    ) -> Result<Vec<Arc<TaskAssignment>>, SessionError> {
        Ok(self.try_lease(worker_id, max, now)?.tasks)
    }

    /// Leases up to `max` queued tasks to `worker_id` at once, placed as the module's
    /// documentation says.
    fn try_lease(&self, worker_id: &str, max: usize, now: Instant) -> Result<Leased, SessionError> {
        // Asked before taking our lock for the lease: the two locks are never held together.
        let placement = if self.placement.affinity {
            let candidates = self.blobs_near_head();
            // Every worker has a slot, and no pull leaves more than the window's tasks: more
            // holders would change nothing.
            self.tracker
                .placement(worker_id, &candidates, LOCALITY_WINDOW)
        } else {
            Placement::default()
        };
        let mut state = self.lock();
        state.pulls += 1;
        let serial = state.pulls;
        let State {
            queue,
            entries,
            workers,
            waiting_logged,
            ..
        } = &mut *state;
        let worker = workers
            .get_mut(worker_id)
            .ok_or(SessionError::UnknownWorker)?;
        worker.last_seen = now;
        if let Some(task) = &worker.contradicted_on {
            return Err(SessionError::Contradicted {
                worker: worker_id.to_owned(),
                task: task.clone(),
            });
        }
        let mut pull = Pull {
            worker_id,
            max,
            now,
            lease_time: self.lease_time,
            taken: Vec::new(),
            tasks: Vec::new(),
        };
        // First the tasks near the head whose blobs this worker has.
        pull.take_reading(queue, entries, &placement.has, serial);
        // Then queue order, past the verified tasks this worker has already run and the tasks
        // left a while for the workers that have their blobs; each task taken from there
        // brings the tasks near the head that read the same blobs (grouping).
        let mut adopted: HashSet<BlobId> = HashSet::new();
        let mut spare: HashMap<Vec<BlobId>, usize> = HashMap::new();
        let mut recheck: Option<Instant> = None;
        let mut ran_already = Vec::new();
        while !pull.full() {
            let mut next = None;
            let mut i = 0;
            while i < queue.len() {
                let key = &queue[i];
                match entries.get(key) {
                    // Dropped (cancelled) or leased entries may linger in the queue: skip them.
                    None => {
                        queue.remove(i);
                        continue;
                    }
                    Some(entry) if entry.lease.is_some() => {
                        queue.remove(i);
                        continue;
                    }
                    Some(entry) if !entry.open_to(worker_id) => {
                        if !*waiting_logged && !ran_already.contains(key) {
                            ran_already.push(key.clone());
                        }
                    }
                    Some(entry) if entry.left_by == serial => {}
                    Some(entry) => {
                        let until = entry.deferred_since.unwrap_or(now) + LOCALITY_WAIT;
                        // Only near the head, where the holders' own pulls look.
                        let may_wait = i < LOCALITY_WINDOW
                            && entry.votes.is_none()
                            && !entry.blobs.is_empty()
                            && !entry.blobs.iter().all(|b| placement.has.contains(b))
                            && now < until;
                        if may_wait && !spare.contains_key(entry.blobs.as_slice()) {
                            let slots = slots_having(
                                workers,
                                &placement.others,
                                &entry.blobs,
                                now,
                                self.lease_time,
                            );
                            spare.insert(entry.blobs.clone(), slots);
                        }
                        let room = spare.get_mut(entry.blobs.as_slice()).filter(|_| may_wait);
                        let Some(room) = room.filter(|room| **room > 0) else {
                            next = Some(i);
                            break;
                        };
                        // A worker that has its blobs will take it: leave it there.
                        *room -= 1;
                        recheck = Some(recheck.map_or(until, |r| r.min(until)));
                        if let Some(entry) = entries.get_mut(key) {
                            entry.deferred_since.get_or_insert(now);
                            entry.left_by = serial;
                        }
                    }
                }
                i += 1;
            }
            let Some(i) = next else { break };
            let Some(key) = queue.remove(i) else { break };
            if self.placement.grouping
                && let Some(entry) = entries.get(&key)
            {
                adopted.extend(entry.blobs.iter().copied());
            }
            pull.take(entries, key);
            if self.placement.grouping && !adopted.is_empty() {
                pull.take_reading(queue, entries, &adopted, serial);
            }
        }
        if let Some(worker) = workers.get_mut(worker_id) {
            worker.leased.extend(pull.taken);
        }
        // A verified task no live worker may take waits for a newcomer: say so once.
        let stuck = ran_already.iter().find_map(|key| {
            let entry = entries.get(key)?;
            let open = workers
                .iter()
                .any(|(id, w)| w.contradicted_on.is_none() && !entry.voted(id));
            (!open).then_some(entry)
        });
        if let Some(entry) = stuck {
            *waiting_logged = true;
            tracing::warn!(task = %entry.assignment.task_id, job = %entry.assignment.job_id,
                "a task chosen for verification waits for another worker: every live worker has \
                 run it already (verification needs distinct workers; start one more)");
        }
        Ok(Leased {
            tasks: pull.tasks,
            recheck,
        })
    }

    /// Long poll: up to `max` tasks as soon as there is one, or none after `wait`.
    pub async fn pull(
        &self,
        worker_id: &str,
        max: usize,
        wait: Duration,
    ) -> Result<Vec<Arc<TaskAssignment>>, SessionError> {
        let deadline = tokio::time::Instant::now() + wait;
        loop {
            // Register interest before looking, so an enqueue in between is not missed.
            let notified = self.work_available.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            let leased = self.try_lease(worker_id, max, Instant::now())?;
            if !leased.tasks.is_empty() {
                return Ok(leased.tasks);
            }
            // Tasks left for the workers that have their blobs are this one's to take once
            // the wait is over: look again then.
            let look_again = leased.recheck.map_or(deadline, |at| {
                deadline.min(tokio::time::Instant::from_std(at))
            });
            tokio::select! {
                _ = notified => {}
                _ = tokio::time::sleep_until(look_again) => {
                    if look_again == deadline {
                        return Ok(Vec::new());
                    }
                }
            }
        }
    }

    /// Renews every lease `worker_id` holds; returns the hashes of tasks it holds in vain.
    pub fn heartbeat(&self, worker_id: &str) -> Result<Vec<TaskHash>, UnknownWorker> {
        let mut state = self.lock();
        let State {
            entries, workers, ..
        } = &mut *state;
        let worker = workers.get_mut(worker_id).ok_or(UnknownWorker)?;
        let now = Instant::now();
        worker.last_seen = now;
        for key in &worker.leased {
            if let Some(lease) = entries.get_mut(key).and_then(|e| e.lease.as_mut()) {
                lease.expires = now + self.lease_time;
            }
        }
        Ok(std::mem::take(&mut worker.revoked))
    }

    /// Checks that `secret` is `worker_id`'s own.
    pub fn authenticate(&self, worker_id: &str, secret: &[u8]) -> Result<(), SessionError> {
        Self::check_secret(&self.lock(), worker_id, secret)
    }

    fn check_secret(state: &State, worker_id: &str, secret: &[u8]) -> Result<(), SessionError> {
        let worker = state
            .workers
            .get(worker_id)
            .ok_or(SessionError::UnknownWorker)?;
        if blake3::hash(secret) == worker.secret {
            Ok(())
        } else {
            Err(SessionError::WrongSecret(worker_id.to_owned()))
        }
    }

    /// Whether `worker_id` (with its `secret`) may report this task's result: only the
    /// holder of its current lease may.
    pub fn check_lease(
        &self,
        job_id: &str,
        hash: &TaskHash,
        worker_id: &str,
        secret: &[u8],
    ) -> Result<LeaseCheck, SessionError> {
        let state = self.lock();
        Self::check_secret(&state, worker_id, secret)?;
        let Some(entry) = state.entries.get(&(job_id.to_owned(), *hash)) else {
            return Ok(LeaseCheck::NotWanted);
        };
        match &entry.lease {
            Some(lease) if lease.worker_id == worker_id => Ok(LeaseCheck::Holder {
                kind: entry.assignment.kind.clone(),
                verified: entry.votes.is_some(),
            }),
            _ => Err(SessionError::NotLeaseHolder {
                task: entry.assignment.task_id.clone(),
                worker: worker_id.to_owned(),
            }),
        }
    }

    /// Removes the entry of a task leased to `worker_id`, releasing its lease; None (and
    /// nothing changes) when the task is not outstanding or its lease is someone else's.
    fn take_leased(state: &mut State, key: &TaskKey, worker_id: &str) -> Option<Entry> {
        let holder = state.entries.get(key)?.lease.as_ref()?.worker_id == worker_id;
        if !holder {
            return None;
        }
        let mut entry = state.entries.remove(key)?;
        Self::release_lease(state, key, &mut entry);
        Some(entry)
    }

    fn release_lease(state: &mut State, key: &TaskKey, entry: &mut Entry) {
        if let Some(lease) = entry.lease.take()
            && let Some(worker) = state.workers.get_mut(&lease.worker_id)
        {
            worker.leased.remove(key);
        }
    }

    /// A successful, persisted result of the lease holder `worker_id`: tells the waiters and
    /// forgets the task. A task not (or no longer) leased to it is left alone.
    pub fn complete(
        &self,
        job_id: &str,
        hash: &TaskHash,
        worker_id: &str,
        output: Arc<Vec<u8>>,
    ) -> Completion {
        let key = (job_id.to_owned(), *hash);
        let mut state = self.lock();
        let Some(entry) = Self::take_leased(&mut state, &key, worker_id) else {
            return Completion::NotWanted;
        };
        if let Some(worker) = state.workers.get_mut(worker_id) {
            worker.completed += 1;
        }
        for waiter in entry.waiters {
            // A waiter that is gone (its job ended) needs nothing.
            let _ = waiter.send((*hash, TaskOutcome::Done(Arc::clone(&output))));
        }
        Completion::Accepted
    }

    /// A well-formed output of the lease holder `worker_id` for a task chosen for
    /// verification. Held until another worker returns the same bytes; then
    /// [`Vote::Agreed`], and the task stays leased to `worker_id` until the caller has stored
    /// the output and called [`Scheduler::complete`]. Every outvoted worker is contradicted.
    pub fn vote(
        &self,
        job_id: &str,
        hash: &TaskHash,
        worker_id: &str,
        output: Arc<Vec<u8>>,
    ) -> Vote {
        let key = (job_id.to_owned(), *hash);
        let mut state = self.lock();
        let Some(entry) = state.entries.get(&key) else {
            return Vote::NotWanted;
        };
        if entry
            .lease
            .as_ref()
            .is_none_or(|lease| lease.worker_id != worker_id)
        {
            return Vote::NotWanted;
        }
        let Some(votes) = &entry.votes else {
            // Not a verified task: nobody to agree with.
            return Vote::Agreed {
                dissenters: Vec::new(),
            };
        };
        if votes.iter().any(|(_, earlier)| *earlier == output) {
            let dissenters: Vec<String> = votes
                .iter()
                .filter(|(_, earlier)| *earlier != output)
                .map(|(voter, _)| voter.clone())
                .collect();
            let task = entry.assignment.task_id.clone();
            for dissenter in &dissenters {
                Self::contradict(&mut state, dissenter, &task);
            }
            drop(state);
            if !dissenters.is_empty() {
                // Their leases went back to the queue.
                self.work_available.notify_waiters();
            }
            return Vote::Agreed { dissenters };
        }
        let Some(mut entry) = Self::take_leased(&mut state, &key, worker_id) else {
            return Vote::NotWanted;
        };
        if let Some(worker) = state.workers.get_mut(worker_id) {
            worker.completed += 1;
        }
        let votes = entry.votes.get_or_insert_with(Votes::new);
        votes.push((worker_id.to_owned(), output));
        if votes.len() == 1 {
            tracing::debug!(task = %entry.assignment.task_id, worker = %worker_id,
                "output held until another worker returns the same bytes");
            // First in the queue: the batch waits for it.
            state.queue.push_front(key.clone());
            state.entries.insert(key, entry);
            drop(state);
            self.work_available.notify_waiters();
            return Vote::Held;
        }
        let voters: Vec<&str> = votes.iter().map(|(voter, _)| voter.as_str()).collect();
        let message = format!(
            "workers {} returned {} different outputs for task {}; none is stored",
            voters.join(", "),
            voters.len(),
            entry.assignment.task_id
        );
        // Another worker decides (counted against the retry budget, so that workers that all
        // disagree cannot keep a task going forever).
        self.count_failure(&mut state, key, entry, message, false);
        Vote::Held
    }

    /// Two workers outvoted `worker_id` on `task`: it gets no more tasks, and the tasks it
    /// holds go back to the queue (its results for them will be refused).
    fn contradict(state: &mut State, worker_id: &str, task: &str) {
        let State {
            queue,
            entries,
            workers,
            ..
        } = state;
        let Some(worker) = workers.get_mut(worker_id) else {
            tracing::warn!(%worker_id, %task, "a worker that has gone returned a wrong output");
            return;
        };
        worker.disagreements += 1;
        tracing::warn!(%worker_id, name = %worker.name, %task, disagreements = worker.disagreements,
            "two other workers agreed on an output that differs from this worker's; it gets no more tasks");
        worker
            .contradicted_on
            .get_or_insert_with(|| task.to_owned());
        for key in std::mem::take(&mut worker.leased) {
            if let Some(entry) = entries.get_mut(&key)
                && entry
                    .lease
                    .as_ref()
                    .is_some_and(|lease| lease.worker_id == worker_id)
            {
                entry.lease = None;
                worker.revoked.push(key.1);
                queue.push_front(key);
            }
        }
    }

    /// A failed attempt of the lease holder `worker_id`: retried while the budget lasts
    /// (never when `permanent`). A task not (or no longer) leased to it is left alone.
    pub fn fail(
        &self,
        job_id: &str,
        hash: &TaskHash,
        worker_id: &str,
        message: String,
        permanent: bool,
    ) {
        let key = (job_id.to_owned(), *hash);
        let mut state = self.lock();
        let Some(entry) = Self::take_leased(&mut state, &key, worker_id) else {
            return;
        };
        self.count_failure(&mut state, key, entry, message, permanent);
    }

    fn count_failure(
        &self,
        state: &mut State,
        key: TaskKey,
        mut entry: Entry,
        message: String,
        permanent: bool,
    ) {
        entry.failures += 1;
        if permanent || entry.failures >= self.retry_budget {
            let message = if permanent {
                message
            } else {
                format!("{message} (failed {} times)", entry.failures)
            };
            for waiter in entry.waiters {
                let _ = waiter.send((
                    key.1,
                    TaskOutcome::Failed(TaskFailure {
                        message: message.clone(),
                        permanent,
                    }),
                ));
            }
            return;
        }
        tracing::warn!(task = %entry.assignment.task_id, attempt = entry.failures, %message, "retrying task");
        // Retried first: the batch waits for it.
        state.queue.push_front(key.clone());
        state.entries.insert(key, entry);
        self.work_available.notify_waiters();
    }

    /// Sends tasks whose lease expired back to the queue (counting an attempt), and forgets
    /// workers silent for three lease times. Called every quarter lease, so a task is back in
    /// the queue within 1.25 lease times of its worker's last heartbeat.
    pub fn expire_leases(&self) {
        self.expire_leases_at(Instant::now());
    }

    /// [`Scheduler::expire_leases`] as if the time were `now`.
    fn expire_leases_at(&self, now: Instant) {
        let mut state = self.lock();
        let expired: Vec<TaskKey> = state
            .entries
            .iter()
            .filter(|(_, e)| e.lease.as_ref().is_some_and(|l| l.expires <= now))
            .map(|(k, _)| k.clone())
            .collect();
        for key in expired {
            let Some(mut entry) = state.entries.remove(&key) else {
                continue;
            };
            let worker = entry
                .lease
                .as_ref()
                .map(|l| l.worker_id.clone())
                .unwrap_or_default();
            Self::release_lease(&mut state, &key, &mut entry);
            let message = format!(
                "task {} lost its lease on worker {worker} (no heartbeat for {:?})",
                entry.assignment.task_id, self.lease_time
            );
            self.count_failure(&mut state, key, entry, message, false);
        }
        let forget_after = self.lease_time * 3;
        let mut forgotten = Vec::new();
        state.workers.retain(|id, worker| {
            let keep = now.duration_since(worker.last_seen) < forget_after;
            if !keep {
                tracing::warn!(worker_id = %id, name = %worker.name, "worker silent; forgotten");
                forgotten.push(id.clone());
            }
            keep
        });
        drop(state);
        if !forgotten.is_empty() {
            self.tracker.forget(&forgotten);
        }
    }

    /// A stopping worker leaves: its leased tasks go back to the head of the queue without
    /// counting an attempt (it hands them back; it did not fail them), and it is forgotten.
    /// Returns how many tasks went back.
    pub fn leave(&self, worker_id: &str) -> Result<usize, UnknownWorker> {
        let mut state = self.lock();
        let worker = state.workers.remove(worker_id).ok_or(UnknownWorker)?;
        let mut handed_back = 0;
        for key in worker.leased {
            let Some(entry) = state.entries.get_mut(&key) else {
                continue;
            };
            if entry
                .lease
                .as_ref()
                .is_some_and(|lease| lease.worker_id == worker_id)
            {
                entry.lease = None;
                state.queue.push_front(key);
                handed_back += 1;
            }
        }
        drop(state);
        self.tracker.forget(&[worker_id.to_owned()]);
        if handed_back > 0 {
            self.work_available.notify_waiters();
        }
        tracing::info!(%worker_id, handed_back, "worker left");
        Ok(handed_back)
    }

    /// Drops every task of `job_id` and tells its waiters it was cancelled; workers holding
    /// them are told at their next heartbeat.
    pub fn cancel_job(&self, job_id: &str) {
        let mut state = self.lock();
        let keys: Vec<TaskKey> = state
            .entries
            .keys()
            .filter(|(job, _)| job == job_id)
            .cloned()
            .collect();
        for key in keys {
            let Some(mut entry) = state.entries.remove(&key) else {
                continue;
            };
            if let Some(lease) = &entry.lease
                && let Some(worker) = state.workers.get_mut(&lease.worker_id)
            {
                worker.revoked.push(key.1);
            }
            Self::release_lease(&mut state, &key, &mut entry);
            for waiter in entry.waiters {
                let _ = waiter.send((key.1, TaskOutcome::Cancelled));
            }
        }
        state.queue.retain(|(job, _)| job != job_id);
    }

    /// The registered workers, by name then id.
    pub fn workers(&self) -> Vec<WorkerSnapshot> {
        let state = self.lock();
        let now = Instant::now();
        let mut workers: Vec<WorkerSnapshot> = state
            .workers
            .iter()
            .map(|(id, w)| WorkerSnapshot {
                worker_id: id.clone(),
                name: w.name.clone(),
                threads: w.threads,
                leased: w.leased.len() as u32,
                completed: w.completed,
                last_seen: now.duration_since(w.last_seen),
                disagreements: w.disagreements,
            })
            .collect();
        workers.sort_by(|a, b| (&a.name, &a.worker_id).cmp(&(&b.name, &b.worker_id)));
        workers
    }

    /// Tasks queued or leased.
    #[cfg(test)]
    pub fn outstanding(&self) -> usize {
        self.lock().entries.len()
    }

    /// Whether the task of `hash` in `job_id` is queued or leased.
    #[cfg(test)]
    fn is_outstanding(&self, job_id: &str, hash: &TaskHash) -> bool {
        self.lock()
            .entries
            .contains_key(&(job_id.to_owned(), *hash))
    }

    /// Checks the invariants listed at the top of this module (all but the waiters' being
    /// told once, which only their channels show); the first one broken is the error.
    pub fn check_invariants(&self) -> Result<(), BrokenInvariant> {
        let state = self.lock();
        let broken = |what: String| Err(BrokenInvariant(what));
        let name = |key: &TaskKey| match state.entries.get(key) {
            Some(entry) => format!("task {} of job {}", entry.assignment.task_id, key.0),
            None => format!("a task of job {}", key.0),
        };
        let mut queued = HashSet::with_capacity(state.queue.len());
        for key in &state.queue {
            if !queued.insert(key) {
                return broken(format!("{} is queued twice", name(key)));
            }
            match state.entries.get(key) {
                None => return broken(format!("{} is queued but not outstanding", name(key))),
                Some(entry) if entry.lease.is_some() => {
                    return broken(format!("{} is queued and leased", name(key)));
                }
                Some(_) => {}
            }
        }
        for (key, entry) in &state.entries {
            match &entry.lease {
                None if !queued.contains(key) => {
                    return broken(format!("{} is neither queued nor leased", name(key)));
                }
                None => {}
                Some(lease) => {
                    let Some(worker) = state.workers.get(&lease.worker_id) else {
                        return broken(format!(
                            "{} is leased to {}, which is not registered",
                            name(key),
                            lease.worker_id
                        ));
                    };
                    if !worker.leased.contains(key) {
                        return broken(format!(
                            "{} is leased to {}, whose leased set lacks it",
                            name(key),
                            lease.worker_id
                        ));
                    }
                    if worker.contradicted_on.is_some() {
                        return broken(format!(
                            "{} is leased to {}, which was contradicted",
                            name(key),
                            lease.worker_id
                        ));
                    }
                    if entry.voted(&lease.worker_id) {
                        return broken(format!(
                            "{} is leased to {}, which has voted on it already",
                            name(key),
                            lease.worker_id
                        ));
                    }
                }
            }
            if entry.failures >= self.retry_budget {
                return broken(format!(
                    "{} is outstanding after {} attempts, with a budget of {}",
                    name(key),
                    entry.failures,
                    self.retry_budget
                ));
            }
            if entry.waiters.is_empty() {
                return broken(format!("nobody waits for {}", name(key)));
            }
            if let Some(votes) = &entry.votes {
                if !chosen_for_verification(&key.1, self.verify_fraction) {
                    return broken(format!(
                        "{} carries votes but is not chosen for verification",
                        name(key)
                    ));
                }
                let voters: HashSet<&str> = votes.iter().map(|(voter, _)| voter.as_str()).collect();
                if voters.len() != votes.len() {
                    return broken(format!("a worker voted twice on {}", name(key)));
                }
            } else if chosen_for_verification(&key.1, self.verify_fraction) {
                return broken(format!(
                    "{} is chosen for verification but carries no votes",
                    name(key)
                ));
            }
        }
        for (worker_id, worker) in &state.workers {
            for key in &worker.leased {
                let holder = state
                    .entries
                    .get(key)
                    .and_then(|entry| entry.lease.as_ref())
                    .map(|lease| lease.worker_id.as_str());
                if holder != Some(worker_id.as_str()) {
                    return broken(format!(
                        "worker {worker_id} lists {} as leased, but it is not leased to it",
                        name(key)
                    ));
                }
            }
        }
        Ok(())
    }
}

/// A scheduler invariant that does not hold: what is wrong, naming the task or worker.
#[derive(Debug, PartialEq, Eq, thiserror::Error)]
#[error("scheduler invariant broken: {0}")]
pub struct BrokenInvariant(pub String);

#[cfg(test)]
mod tests {
    use super::*;

    fn task(n: u8) -> (TaskHash, TaskAssignment) {
        (
            [n; 32],
            TaskAssignment {
                task_id: format!("t{n}"),
                ..Default::default()
            },
        )
    }

    #[tokio::test]
    async fn a_task_is_leased_once_completed_once_and_duplicates_are_not_wanted() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1), task(2)], &tx);
        let w = scheduler.register("a", 2, b"secret");
        let got = scheduler.pull(&w, 5, Duration::ZERO).await.unwrap();
        assert_eq!(got.len(), 2);
        assert!(
            scheduler
                .pull(&w, 5, Duration::ZERO)
                .await
                .unwrap()
                .is_empty()
        );
        let out = Arc::new(vec![9]);
        assert_eq!(
            scheduler.complete("j", &[1; 32], &w, Arc::clone(&out)),
            Completion::Accepted
        );
        assert_eq!(
            scheduler.complete("j", &[1; 32], &w, out),
            Completion::NotWanted
        );
        assert!(matches!(rx.try_recv().unwrap(), (h, TaskOutcome::Done(_)) if h == [1; 32]));
        assert!(rx.try_recv().is_err());
        assert_eq!(scheduler.workers()[0].leased, 1);
        assert_eq!(
            scheduler.pull("nobody", 1, Duration::ZERO).await,
            Err(SessionError::UnknownWorker)
        );
    }

    #[tokio::test]
    async fn only_the_lease_holder_with_its_own_secret_speaks_for_a_task() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        let holder = scheduler.register("holder", 1, b"holder's");
        let other = scheduler.register("other", 1, b"other's");
        scheduler.pull(&holder, 1, Duration::ZERO).await.unwrap();
        assert_eq!(
            scheduler.check_lease("j", &[1; 32], &holder, b"holder's"),
            Ok(LeaseCheck::Holder {
                kind: String::new(),
                verified: false,
            })
        );
        assert_eq!(
            scheduler.check_lease("j", &[1; 32], &holder, b"other's"),
            Err(SessionError::WrongSecret(holder.clone()))
        );
        assert!(matches!(
            scheduler.check_lease("j", &[1; 32], &other, b"other's"),
            Err(SessionError::NotLeaseHolder { .. })
        ));
        assert_eq!(
            scheduler.check_lease("j", &[1; 32], "w-nobody", b""),
            Err(SessionError::UnknownWorker)
        );
        assert_eq!(
            scheduler.check_lease("j", &[2; 32], &other, b"other's"),
            Ok(LeaseCheck::NotWanted)
        );
        // Neither a result nor a failure of another worker touches the task.
        assert_eq!(
            scheduler.complete("j", &[1; 32], &other, Arc::new(vec![0])),
            Completion::NotWanted
        );
        scheduler.fail("j", &[1; 32], &other, "forged".into(), true);
        assert!(rx.try_recv().is_err());
        assert_eq!(scheduler.outstanding(), 1);
        // The holder's failure counts an attempt and frees the task for another worker.
        scheduler.fail("j", &[1; 32], &holder, "malformed output".into(), false);
        assert!(rx.try_recv().is_err(), "retried, not failed");
        let again = scheduler.pull(&other, 1, Duration::ZERO).await.unwrap();
        assert_eq!(again[0].task_id, "t1");
        assert_eq!(
            scheduler.complete("j", &[1; 32], &other, Arc::new(vec![7])),
            Completion::Accepted
        );
    }

    #[tokio::test]
    async fn a_leaving_worker_hands_its_leases_back_without_spending_an_attempt() {
        // A retry budget of 1: a lease counted as lost would fail the task.
        let scheduler = Scheduler::new(Duration::from_secs(60), 1);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1), task(2), task(3)], &tx);
        let leaving = scheduler.register("a", 2, b"secret");
        let stays = scheduler.register("b", 1, b"secret");
        let held = scheduler.pull(&leaving, 2, Duration::ZERO).await.unwrap();
        assert_eq!(held.len(), 2);
        let third = scheduler.pull(&stays, 1, Duration::ZERO).await.unwrap();
        assert_eq!(third[0].task_id, "t3");
        assert_eq!(scheduler.leave(&leaving), Ok(2));
        assert_eq!(
            scheduler.leave(&leaving),
            Err(UnknownWorker),
            "it is forgotten"
        );
        assert_eq!(scheduler.workers().len(), 1);
        // Back in the queue at once, for another worker to take.
        let again = scheduler.pull(&stays, 2, Duration::ZERO).await.unwrap();
        let mut ids: Vec<&str> = again.iter().map(|t| t.task_id.as_str()).collect();
        ids.sort_unstable();
        assert_eq!(ids, ["t1", "t2"]);
        assert!(rx.try_recv().is_err(), "nothing failed");
        assert_eq!(
            scheduler.complete("j", &[1; 32], &stays, Arc::new(vec![1])),
            Completion::Accepted
        );
    }

    #[tokio::test]
    async fn an_expired_lease_requeues_until_the_budget_is_spent() {
        let scheduler = Scheduler::new(Duration::ZERO, 2);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        let w = scheduler.register("a", 1, b"secret");
        assert_eq!(
            scheduler.pull(&w, 1, Duration::ZERO).await.unwrap().len(),
            1
        );
        scheduler.expire_leases();
        assert!(rx.try_recv().is_err(), "one lost lease is retried");
        let w = scheduler.register("b", 1, b"secret");
        assert_eq!(
            scheduler.pull(&w, 1, Duration::ZERO).await.unwrap().len(),
            1
        );
        scheduler.expire_leases();
        match rx.try_recv().unwrap().1 {
            TaskOutcome::Failed(TaskFailure { message, permanent }) => {
                assert!(!permanent);
                assert!(message.contains("lost its lease"), "{message}");
            }
            other => panic!("expected a failure, got {other:?}"),
        }
        assert_eq!(scheduler.outstanding(), 0);
    }

    #[tokio::test]
    async fn a_permanent_failure_is_not_retried_and_cancel_tells_everyone() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1), task(2)], &tx);
        let w = scheduler.register("a", 1, b"secret");
        scheduler.pull(&w, 1, Duration::ZERO).await.unwrap();
        scheduler.fail("j", &[1; 32], &w, "bad input".into(), true);
        assert!(matches!(
            rx.try_recv().unwrap().1,
            TaskOutcome::Failed(TaskFailure {
                permanent: true,
                ..
            })
        ));
        scheduler.cancel_job("j");
        assert!(matches!(rx.try_recv().unwrap().1, TaskOutcome::Cancelled));
        assert_eq!(scheduler.outstanding(), 0);
        assert!(
            scheduler
                .pull(&w, 1, Duration::ZERO)
                .await
                .unwrap()
                .is_empty()
        );
    }

    #[test]
    fn the_verified_tasks_are_chosen_by_hash_alone() {
        let low = [0u8; 32];
        let mut high = [0xff; 32];
        assert!(!chosen_for_verification(&low, 0.0));
        assert!(chosen_for_verification(&high, 1.0));
        assert!(chosen_for_verification(&low, 0.5));
        assert!(!chosen_for_verification(&high, 0.5));
        high[7] = 0x7f; // just under a half
        assert!(chosen_for_verification(&high, 0.5));
        // About the fraction asked for, over many hashes.
        let chosen = (0u32..4000)
            .filter(|n| chosen_for_verification(blake3::hash(&n.to_le_bytes()).as_bytes(), 0.25))
            .count();
        assert!((800..1200).contains(&chosen), "{chosen} of 4000");
    }

    /// Pulls one task for `worker` and returns its id, or None when it gets nothing.
    /// `worker` tells the tracker it holds every piece of `blob`.
    fn holds_whole(
        scheduler: &Scheduler,
        worker: &str,
        blob: &vcp_core::exec::Blob,
    ) -> Result<(), String> {
        scheduler.tracker().announce(
            worker,
            super::super::tracker::Announcement {
                blob: blob.id(),
                held: (0..blob.manifest().piece_count()).collect(),
                dropped: false,
                from_peers: 0,
                from_coordinator: 0,
                corrupt: Vec::new(),
            },
        )
    }

    async fn pull_one(scheduler: &Scheduler, worker: &str) -> Option<String> {
        let tasks = scheduler.pull(worker, 1, Duration::ZERO).await.unwrap();
        tasks.first().map(|t| t.task_id.clone())
    }

    #[tokio::test]
    async fn a_verified_output_is_held_until_a_second_worker_returns_the_same_bytes() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4).verifying(1.0);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        let a = scheduler.register("a", 1, b"a");
        let b = scheduler.register("b", 1, b"b");
        assert_eq!(pull_one(&scheduler, &a).await.as_deref(), Some("t1"));
        assert!(matches!(
            scheduler.check_lease("j", &[1; 32], &a, b"a"),
            Ok(LeaseCheck::Holder { verified: true, .. })
        ));
        let output = Arc::new(vec![4, 2]);
        assert_eq!(
            scheduler.vote("j", &[1; 32], &a, Arc::clone(&output)),
            Vote::Held
        );
        assert!(rx.try_recv().is_err(), "held, not done");
        // Never to the same worker twice; to another one at once.
        assert_eq!(pull_one(&scheduler, &a).await, None);
        assert_eq!(pull_one(&scheduler, &b).await.as_deref(), Some("t1"));
        assert_eq!(
            scheduler.vote("j", &[1; 32], &b, Arc::new(vec![4, 2])),
            Vote::Agreed {
                dissenters: Vec::new()
            }
        );
        assert_eq!(
            scheduler.complete("j", &[1; 32], &b, output),
            Completion::Accepted
        );
        assert!(matches!(rx.try_recv().unwrap().1, TaskOutcome::Done(o) if *o == [4, 2]));
        let completed: Vec<u64> = scheduler.workers().iter().map(|w| w.completed).collect();
        assert_eq!(completed, [1, 1], "both ran it");
    }

    #[tokio::test]
    async fn a_third_worker_settles_a_disagreement_and_the_outvoted_worker_gets_no_more_tasks() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4).verifying(1.0);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1), task(2)], &tx);
        let liar = scheduler.register("liar", 2, b"l");
        let honest = scheduler.register("honest", 1, b"h");
        let late = scheduler.register("late", 1, b"x");
        // The liar holds both tasks; its forged output of t1 is held.
        assert_eq!(
            scheduler
                .pull(&liar, 2, Duration::ZERO)
                .await
                .unwrap()
                .len(),
            2
        );
        assert_eq!(
            scheduler.vote("j", &[1; 32], &liar, Arc::new(vec![6])),
            Vote::Held
        );
        assert_eq!(pull_one(&scheduler, &honest).await.as_deref(), Some("t1"));
        assert_eq!(
            scheduler.vote("j", &[1; 32], &honest, Arc::new(vec![7])),
            Vote::Held,
            "two different outputs: neither is stored"
        );
        assert!(rx.try_recv().is_err());
        assert_eq!(
            pull_one(&scheduler, &honest).await,
            None,
            "t1 waits for a third"
        );
        assert_eq!(pull_one(&scheduler, &late).await.as_deref(), Some("t1"));
        assert_eq!(
            scheduler.vote("j", &[1; 32], &late, Arc::new(vec![7])),
            Vote::Agreed {
                dissenters: vec![liar.clone()]
            }
        );
        assert_eq!(
            scheduler.complete("j", &[1; 32], &late, Arc::new(vec![7])),
            Completion::Accepted
        );
        assert!(matches!(rx.try_recv().unwrap().1, TaskOutcome::Done(o) if *o == [7]));
        // Outvoted: no more tasks, and t2, which it held, went back for the others.
        assert!(matches!(
            scheduler.pull(&liar, 1, Duration::ZERO).await,
            Err(SessionError::Contradicted { task, .. }) if task == "t1"
        ));
        assert!(matches!(
            scheduler.check_lease("j", &[2; 32], &liar, b"l"),
            Err(SessionError::NotLeaseHolder { .. })
        ));
        assert_eq!(scheduler.heartbeat(&liar).unwrap(), vec![[2; 32]]);
        assert_eq!(pull_one(&scheduler, &honest).await.as_deref(), Some("t2"));
        let liar_row = scheduler
            .workers()
            .into_iter()
            .find(|w| w.worker_id == liar)
            .unwrap();
        assert_eq!(liar_row.disagreements, 1);
    }

    #[tokio::test]
    async fn a_verifier_that_leaves_hands_the_task_on_without_losing_the_held_output() {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4).verifying(1.0);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        let first = scheduler.register("first", 1, b"1");
        let leaving = scheduler.register("leaving", 1, b"2");
        let last = scheduler.register("last", 1, b"3");
        pull_one(&scheduler, &first).await;
        assert_eq!(
            scheduler.vote("j", &[1; 32], &first, Arc::new(vec![1])),
            Vote::Held
        );
        assert_eq!(pull_one(&scheduler, &leaving).await.as_deref(), Some("t1"));
        assert_eq!(scheduler.leave(&leaving), Ok(1));
        assert_eq!(pull_one(&scheduler, &first).await, None);
        assert_eq!(pull_one(&scheduler, &last).await.as_deref(), Some("t1"));
        assert_eq!(
            scheduler.vote("j", &[1; 32], &last, Arc::new(vec![1])),
            Vote::Agreed {
                dissenters: Vec::new()
            }
        );
        assert_eq!(
            scheduler.complete("j", &[1; 32], &last, Arc::new(vec![1])),
            Completion::Accepted
        );
        assert!(matches!(rx.try_recv().unwrap().1, TaskOutcome::Done(_)));
    }

    #[tokio::test]
    async fn a_verifier_whose_lease_expires_hands_the_task_on_without_losing_the_held_output() {
        let scheduler = Scheduler::new(Duration::ZERO, 4).verifying(1.0);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        let first = scheduler.register("first", 1, b"1");
        let dies = scheduler.register("dies", 1, b"2");
        pull_one(&scheduler, &first).await;
        assert_eq!(
            scheduler.vote("j", &[1; 32], &first, Arc::new(vec![1])),
            Vote::Held
        );
        assert_eq!(pull_one(&scheduler, &dies).await.as_deref(), Some("t1"));
        scheduler.expire_leases();
        assert!(rx.try_recv().is_err(), "retried");
        let next = scheduler.register("next", 1, b"3");
        assert_eq!(pull_one(&scheduler, &next).await.as_deref(), Some("t1"));
        assert_eq!(
            scheduler.vote("j", &[1; 32], &next, Arc::new(vec![1])),
            Vote::Agreed {
                dissenters: Vec::new()
            }
        );
    }

    #[tokio::test]
    async fn workers_that_never_agree_fail_the_task_when_the_budget_is_spent() {
        let scheduler = Scheduler::new(Duration::ZERO, 2).verifying(1.0);
        let (tx, rx) = mpsc::channel();
        scheduler.enqueue("j", vec![task(1)], &tx);
        for n in 0..3u8 {
            let worker = scheduler.register("w", 1, b"s");
            assert_eq!(pull_one(&scheduler, &worker).await.as_deref(), Some("t1"));
            assert_eq!(
                scheduler.vote("j", &[1; 32], &worker, Arc::new(vec![n])),
                Vote::Held
            );
        }
        match rx.try_recv().unwrap().1 {
            TaskOutcome::Failed(TaskFailure { message, permanent }) => {
                assert!(!permanent);
                assert!(message.contains("3 different outputs"), "{message}");
            }
            other => panic!("expected a failure, got {other:?}"),
        }
        assert_eq!(scheduler.outstanding(), 0);
    }

    #[tokio::test]
    async fn a_worker_is_handed_the_tasks_whose_blobs_it_holds_first() {
        let other = BlobId([9; 32]);
        let held = held_blob(PlacementPolicy::default(), [1, 1], |blob| {
            vec![
                reading(1, Some(other)),
                reading(2, None),
                reading(3, Some(blob)),
                reading(4, Some(blob)),
            ]
        });
        let HeldBlob {
            scheduler,
            holder,
            newcomer,
            ..
        } = &held;
        assert_eq!(
            ids(scheduler.pull(holder, 1, Duration::ZERO).await.unwrap()),
            vec!["t3"]
        );
        // Without holdings, queue order.
        assert_eq!(
            ids(scheduler.pull(newcomer, 2, Duration::ZERO).await.unwrap()),
            vec!["t1", "t2"]
        );
        assert_eq!(
            ids(scheduler.pull(holder, 5, Duration::ZERO).await.unwrap()),
            vec!["t4"]
        );
    }

    /// A task reading `blob` (none: no blob).
    fn reading(n: u8, blob: Option<BlobId>) -> (TaskHash, TaskAssignment) {
        let (hash, mut assignment) = task(n);
        assignment.blobs = blob.iter().map(|b| b.0.to_vec()).collect();
        (hash, assignment)
    }

    fn ids(tasks: Vec<Arc<TaskAssignment>>) -> Vec<String> {
        tasks.iter().map(|t| t.task_id.clone()).collect()
    }

    /// A scheduler that published one blob and queued `tasks(blob)`, with a registered
    /// `holder` that holds the whole blob and a `newcomer` that holds none of it. Keep it whole
    /// while the test runs: dropping it unpublishes the blob.
    struct HeldBlob {
        scheduler: Scheduler,
        _blob: Arc<vcp_core::exec::Blob>,
        holder: String,
        newcomer: String,
        _publication: super::super::tracker::Publication,
        _results: mpsc::Receiver<(TaskHash, TaskOutcome)>,
    }

    fn held_blob(
        policy: PlacementPolicy,
        [holder_slots, newcomer_slots]: [u32; 2],
        tasks: impl FnOnce(BlobId) -> Vec<(TaskHash, TaskAssignment)>,
    ) -> HeldBlob {
        let scheduler = Scheduler::new(Duration::from_secs(60), 4).placing(policy);
        let blob = Arc::new(vcp_core::exec::Blob::new(vec![5; 100_000]));
        let mut publication = scheduler.tracker().publication();
        publication.add(&blob);
        let (tx, results) = mpsc::channel();
        scheduler.enqueue("j", tasks(blob.id()), &tx);
        let holder = scheduler.register("holder", holder_slots, b"secret");
        let newcomer = scheduler.register("newcomer", newcomer_slots, b"secret");
        for id in [&holder, &newcomer] {
            scheduler.tracker().register(id, "http://x");
        }
        holds_whole(&scheduler, &holder, &blob).unwrap();
        HeldBlob {
            scheduler,
            _blob: blob,
            holder,
            newcomer,
            _publication: publication,
            _results: results,
        }
    }

    #[test]
    fn a_task_whose_blob_another_worker_holds_is_left_for_it_for_the_locality_wait() {
        let run = |policy: PlacementPolicy| {
            // The holder has one slot; the newcomer asks first, for two tasks.
            let held = held_blob(policy, [1, 2], |blob| {
                vec![
                    reading(1, Some(blob)),
                    reading(2, Some(blob)),
                    reading(3, None),
                ]
            });
            let HeldBlob {
                scheduler,
                holder,
                newcomer,
                ..
            } = &held;
            let now = Instant::now();
            let newcomer_got = ids(scheduler.try_pull_at(newcomer, 2, now).unwrap());
            let holder_got = ids(scheduler.try_pull_at(holder, 1, now).unwrap());
            (newcomer_got, holder_got)
        };
        // One task for each slot of the holder is left for it: t1; the newcomer takes
        // the next one that reads the blob and the one that reads none.
        assert_eq!(
            run(PlacementPolicy::default()),
            (vec!["t2".into(), "t3".into()], vec!["t1".into()])
        );
        // Without affinity, queue order.
        let off = PlacementPolicy {
            affinity: false,
            grouping: false,
        };
        assert_eq!(
            run(off),
            (vec!["t1".into(), "t2".into()], vec!["t3".into()])
        );
    }

    #[test]
    fn a_task_left_for_a_holder_that_does_not_pull_goes_to_another_worker_after_the_wait() {
        let held = held_blob(PlacementPolicy::default(), [1, 1], |blob| {
            vec![reading(1, Some(blob))]
        });
        let HeldBlob {
            scheduler,
            newcomer,
            ..
        } = &held;
        let now = Instant::now();
        assert!(scheduler.try_pull_at(newcomer, 1, now).unwrap().is_empty());
        // The wait counts from the first pull that left it.
        let later = now + LOCALITY_WAIT / 2;
        assert!(
            scheduler
                .try_pull_at(newcomer, 1, later)
                .unwrap()
                .is_empty()
        );
        assert_eq!(
            ids(scheduler
                .try_pull_at(newcomer, 1, now + LOCALITY_WAIT)
                .unwrap()),
            vec!["t1"]
        );
    }

    #[test]
    fn a_holder_not_heard_from_for_half_a_lease_holds_no_task_back() {
        let held = held_blob(PlacementPolicy::default(), [4, 1], |blob| {
            vec![reading(1, Some(blob))]
        });
        let HeldBlob {
            scheduler,
            newcomer,
            ..
        } = &held;
        // Heartbeats come every third of a lease: past half of one, the holder is taken for gone.
        let later = Instant::now() + Duration::from_secs(31);
        assert_eq!(
            ids(scheduler.try_pull_at(newcomer, 1, later).unwrap()),
            vec!["t1"]
        );
    }

    #[test]
    fn a_worker_starting_on_a_data_set_is_given_that_sets_tasks_together() {
        use vcp_core::exec::Blob;
        let run = |grouping: bool| {
            let scheduler = Scheduler::new(Duration::from_secs(60), 4).placing(PlacementPolicy {
                affinity: true,
                grouping,
            });
            let a = Arc::new(Blob::new(vec![1; 100_000]));
            let b = Arc::new(Blob::new(vec![2; 100_000]));
            let mut publication = scheduler.tracker().publication();
            publication.add(&a);
            publication.add(&b);
            let (tx, _rx) = mpsc::channel();
            // Two jobs' tasks interleaved in the queue.
            let (a, b) = (Some(a.id()), Some(b.id()));
            scheduler.enqueue(
                "j",
                vec![reading(1, a), reading(2, b), reading(3, a), reading(4, b)],
                &tx,
            );
            let worker = scheduler.register("w", 2, b"secret");
            scheduler.tracker().register(&worker, "http://x");
            ids(scheduler.try_pull_at(&worker, 2, Instant::now()).unwrap())
        };
        assert_eq!(run(true), vec!["t1", "t3"], "one data set, one fetch");
        assert_eq!(run(false), vec!["t1", "t2"], "queue order: both sets");
    }

    /// Random event sequences against the scheduler: after every event its invariants hold,
    /// and every waiter has heard at most once about each of its tasks, and nothing about a
    /// task still outstanding.
    mod invariants {
        use super::*;
        use proptest::prelude::*;
        use vcp_core::exec::Blob;

        const LEASE: Duration = Duration::from_secs(60);
        const JOBS: [&str; 2] = ["j0", "j1"];
        /// Spread out, so that a verify fraction of 0.5 chooses some tasks and not others.
        const HASH_BYTES: [u8; 6] = [0, 40, 80, 120, 160, 200];

        #[derive(Debug, Clone)]
        enum Event {
            Enqueue {
                job: usize,
                tasks: Vec<usize>,
            },
            Register,
            Pull {
                worker: usize,
                max: usize,
            },
            Heartbeat {
                worker: usize,
            },
            Complete {
                job: usize,
                task: usize,
                worker: usize,
            },
            Fail {
                job: usize,
                task: usize,
                worker: usize,
                permanent: bool,
            },
            Vote {
                job: usize,
                task: usize,
                worker: usize,
                output: u8,
            },
            Leave {
                worker: usize,
            },
            /// Holds the blob of the tasks with this parity whole (for locality).
            Hold {
                worker: usize,
                blob: usize,
            },
            /// Expires leases as if this many quarter leases had passed.
            Expire {
                quarters: u32,
            },
            Cancel {
                job: usize,
            },
        }

        fn event() -> impl Strategy<Value = Event> {
            let job = 0..JOBS.len();
            let task = 0..HASH_BYTES.len();
            let worker = 0..6usize;
            prop_oneof![
                (job.clone(), prop::collection::btree_set(task.clone(), 1..4)).prop_map(
                    |(job, tasks)| Event::Enqueue {
                        job,
                        tasks: tasks.into_iter().collect()
                    }
                ),
                Just(Event::Register),
                (worker.clone(), 1..4usize).prop_map(|(worker, max)| Event::Pull { worker, max }),
                worker
                    .clone()
                    .prop_map(|worker| Event::Heartbeat { worker }),
                (job.clone(), task.clone(), worker.clone())
                    .prop_map(|(job, task, worker)| Event::Complete { job, task, worker }),
                (job.clone(), task.clone(), worker.clone(), any::<bool>()).prop_map(
                    |(job, task, worker, permanent)| Event::Fail {
                        job,
                        task,
                        worker,
                        permanent
                    }
                ),
                (job.clone(), task.clone(), worker.clone(), 0..2u8).prop_map(
                    |(job, task, worker, output)| Event::Vote {
                        job,
                        task,
                        worker,
                        output
                    }
                ),
                worker.clone().prop_map(|worker| Event::Leave { worker }),
                (worker, 0..2usize).prop_map(|(worker, blob)| Event::Hold { worker, blob }),
                prop_oneof![Just(0u32), Just(2), Just(6), Just(16)]
                    .prop_map(|quarters| Event::Expire { quarters }),
                job.prop_map(|job| Event::Cancel { job }),
            ]
        }

        fn hash(task: usize) -> TaskHash {
            [HASH_BYTES[task]; 32]
        }

        /// One enqueue's channel and what it has heard, per task.
        struct Listener {
            job: usize,
            tasks: Vec<TaskHash>,
            rx: mpsc::Receiver<(TaskHash, TaskOutcome)>,
            heard: HashMap<TaskHash, usize>,
        }

        fn run(
            events: Vec<Event>,
            verify_fraction: f64,
            budget: u32,
            placement: PlacementPolicy,
        ) -> Result<(), TestCaseError> {
            let scheduler = Scheduler::new(LEASE, budget)
                .verifying(verify_fraction)
                .placing(placement);
            let blobs: Vec<Arc<Blob>> = (1..=2u8)
                .map(|n| Arc::new(Blob::with_piece_len(vec![n; 40_000], 16 * 1024)))
                .collect();
            let mut publication = scheduler.tracker().publication();
            for blob in &blobs {
                publication.add(blob);
            }
            // Every id ever registered: calls of departed or forgotten workers are events too.
            let mut workers: Vec<String> = Vec::new();
            let mut listeners: Vec<Listener> = Vec::new();
            let worker_at =
                |workers: &[String], i: usize| workers.get(i % workers.len().max(1)).cloned();
            for (step, event) in events.into_iter().enumerate() {
                match event.clone() {
                    Event::Enqueue { job, tasks } => {
                        let (tx, rx) = mpsc::channel();
                        let hashes = tasks.iter().map(|&t| hash(t)).collect();
                        let tasks = tasks
                            .iter()
                            .map(|&t| {
                                let assignment = TaskAssignment {
                                    task_id: format!("t{t}"),
                                    job_id: JOBS[job].to_owned(),
                                    blobs: vec![blobs[t % 2].id().0.to_vec()],
                                    ..Default::default()
                                };
                                (hash(t), assignment)
                            })
                            .collect();
                        scheduler.enqueue(JOBS[job], tasks, &tx);
                        listeners.push(Listener {
                            job,
                            tasks: hashes,
                            rx,
                            heard: HashMap::new(),
                        });
                    }
                    Event::Register => {
                        let id = scheduler.register("w", 2, b"secret");
                        scheduler.tracker().register(&id, "");
                        workers.push(id);
                    }
                    Event::Pull { worker, max } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            let _ = scheduler.try_lease(&id, max, Instant::now());
                        }
                    }
                    Event::Heartbeat { worker } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            let _ = scheduler.heartbeat(&id);
                        }
                    }
                    Event::Complete { job, task, worker } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            scheduler.complete(JOBS[job], &hash(task), &id, Arc::new(vec![9]));
                        }
                    }
                    Event::Fail {
                        job,
                        task,
                        worker,
                        permanent,
                    } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            scheduler.fail(JOBS[job], &hash(task), &id, "failed".into(), permanent);
                        }
                    }
                    Event::Vote {
                        job,
                        task,
                        worker,
                        output,
                    } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            let vote =
                                scheduler.vote(JOBS[job], &hash(task), &id, Arc::new(vec![output]));
                            // As the service does: an agreed output is stored, then completes.
                            if let Vote::Agreed { .. } = vote {
                                scheduler.complete(
                                    JOBS[job],
                                    &hash(task),
                                    &id,
                                    Arc::new(vec![output]),
                                );
                            }
                        }
                    }
                    Event::Leave { worker } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            let _ = scheduler.leave(&id);
                        }
                    }
                    Event::Hold { worker, blob } => {
                        if let Some(id) = worker_at(&workers, worker) {
                            // A forgotten worker's announcement is refused: an event too.
                            let _ = holds_whole(&scheduler, &id, &blobs[blob]);
                        }
                    }
                    Event::Expire { quarters } => {
                        scheduler.expire_leases_at(Instant::now() + LEASE * quarters / 4);
                    }
                    Event::Cancel { job } => scheduler.cancel_job(JOBS[job]),
                }
                if let Err(broken) = scheduler.check_invariants() {
                    return Err(TestCaseError::fail(format!(
                        "after event {step} ({event:?}): {broken}"
                    )));
                }
                for listener in &mut listeners {
                    while let Ok((hash, _)) = listener.rx.try_recv() {
                        *listener.heard.entry(hash).or_default() += 1;
                    }
                    let job = JOBS[listener.job];
                    for task in &listener.tasks {
                        match listener.heard.get(task).copied().unwrap_or(0) {
                            // Not told yet: the task must still be outstanding, not lost.
                            0 => prop_assert!(
                                scheduler.is_outstanding(job, task),
                                "after event {step} ({event:?}): task {} of {job} is gone, but \
                                 its waiter was never told",
                                task[0]
                            ),
                            1 => {}
                            times => prop_assert!(
                                false,
                                "after event {step} ({event:?}): the waiter of task {} of {job} \
                                 was told {times} times",
                                task[0]
                            ),
                        }
                    }
                    prop_assert!(
                        listener
                            .heard
                            .keys()
                            .all(|hash| listener.tasks.contains(hash)),
                        "after event {step} ({event:?}): a waiter heard of a task it never queued"
                    );
                }
            }
            Ok(())
        }

        proptest! {
            #![proptest_config(ProptestConfig {
                cases: 128,
                rng_seed: proptest::test_runner::RngSeed::Fixed(21),
                failure_persistence: None,
                ..ProptestConfig::default()
            })]

            #[test]
            fn every_event_keeps_the_scheduler_invariants(
                events in prop::collection::vec(event(), 1..60),
                verify_fraction in prop_oneof![Just(0.0), Just(0.5), Just(1.0)],
                budget in 1..4u32,
                (affinity, grouping) in any::<(bool, bool)>(),
            ) {
                run(events, verify_fraction, budget, PlacementPolicy { affinity, grouping })?;
            }
        }
    }
}
