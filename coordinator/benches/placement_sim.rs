//! Where the scheduler places tasks, simulated: the real [`Scheduler`] and [`Tracker`] with
//! simulated workers on a discrete-event clock, several jobs at once, each reading its own
//! learning set. Not a test: `cargo bench -p vcp-coordinator --bench placement_sim`
//! (`-- --quick`: the small scenario only).
//!
//! The model: every job queues its tasks in batches of 16 (as `ClusterExecutor` does), the
//! next batch once the previous one is done; the jobs start together, so their first batches
//! enter the queue task by task in turn, later ones whole as each previous one ends. A
//! worker has a few task slots and pulls as many tasks as it has free slots whenever a slot
//! frees, a batch is queued, or (every 0.25 s) while tasks wait. A task whose learning set the
//! worker lacks holds its slot while the worker fetches the set at the worker's rate (the
//! piece exchange spares the coordinator; `distribution_sim` measures that); tasks that need
//! a set already being fetched wait for that fetch. A worker keeps a few sets (its
//! `--cache-mb`), evicting the least recently used one that no running task reads. The
//! tracker hears of the first piece when a fetch starts, of every piece when it ends, and of
//! an eviction.
//!
//! Prints, per placement policy: the sets fetched, the bytes fetched per task, the share of
//! tasks whose set the worker already had (held or being fetched) when it was handed the
//! task, the time until every job is done, and the mean job time.

use rand::{RngExt, SeedableRng};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};
use vcp_coordinator::cluster::scheduler::{PlacementPolicy, Scheduler};
use vcp_coordinator::cluster::tracker::{Announcement, Publication};
use vcp_core::exec::{Blob, BlobId};
use vcp_core::seed::Rng;
use vcp_proto::PROTOCOL_VERSION;
use vcp_proto::v1::TaskAssignment;

/// Tasks a job queues at once (`ClusterExecutor::parallelism()`).
const BATCH: usize = 16;
/// How often idle workers look again while tasks wait (the real pull wakes at the end of a
/// task's locality wait; this bounds the simulation's lag behind it).
const TICK: f64 = 0.25;
/// Virtual piece size: the first piece announced this long after a fetch starts.
const PIECE_BYTES: f64 = (1 << 20) as f64;

struct Scenario {
    name: &'static str,
    workers: usize,
    slots: usize,
    jobs: usize,
    tasks_per_job: usize,
    /// Size of each job's learning set, bytes.
    set_bytes: f64,
    /// Sets a worker keeps.
    cache_sets: usize,
    /// A worker's download rate, bytes a second.
    rate: f64,
    /// Task run times are uniform in [mean / 2, 3 mean / 2].
    mean_task_seconds: f64,
}

#[derive(Default)]
struct SimWorker {
    id: String,
    free: usize,
    /// Sets held whole, with when each was last used.
    held: HashMap<usize, f64>,
    /// Sets being fetched: the tasks (job, task) waiting for each.
    fetching: HashMap<usize, Vec<(usize, usize)>>,
    /// Running or waiting tasks per set (a set in use is never evicted).
    in_use: HashMap<usize, usize>,
}

enum Event {
    FirstPiece {
        worker: usize,
        set: usize,
    },
    Fetched {
        worker: usize,
        set: usize,
    },
    Done {
        worker: usize,
        job: usize,
        task: usize,
    },
    Tick,
}

struct Totals {
    fetches: usize,
    bytes: f64,
    had: usize,
    assigned: usize,
    makespan: f64,
    mean_job: f64,
}

struct Sim<'a> {
    scenario: &'a Scenario,
    scheduler: Scheduler,
    blobs: Vec<Arc<Blob>>,
    _publications: Vec<Publication>,
    workers: Vec<SimWorker>,
    base: Instant,
    events: BinaryHeap<Reverse<(u64, u64)>>,
    payloads: HashMap<u64, Event>,
    seq: u64,
    rng: Rng,
    /// Per job: the next task to queue, tasks of the current batch still running, when done.
    next_task: Vec<usize>,
    outstanding: Vec<usize>,
    finished_at: Vec<Option<f64>>,
    durations: Vec<Vec<f64>>,
    queued: usize,
    ticking: bool,
    waiter: mpsc::Sender<([u8; 32], vcp_coordinator::cluster::scheduler::TaskOutcome)>,
    totals: Totals,
}

fn task_hash(job: usize, task: usize) -> [u8; 32] {
    *blake3::hash(format!("{job}/{task}").as_bytes()).as_bytes()
}

impl<'a> Sim<'a> {
    fn new(scenario: &'a Scenario, policy: PlacementPolicy) -> Sim<'a> {
        let scheduler = Scheduler::new(Duration::from_secs(3600), 4).placing(policy);
        let mut publications = Vec::new();
        let blobs: Vec<Arc<Blob>> = (0..scenario.jobs)
            .map(|j| {
                let bytes = (0..64 * 1024).map(|i| (i * 7 + j * 13) as u8).collect();
                let blob = Arc::new(Blob::with_piece_len(bytes, 16 * 1024));
                let mut publication = scheduler.tracker().publication();
                publication.add(&blob);
                publications.push(publication);
                blob
            })
            .collect();
        let mut rng = Rng::seed_from_u64(scenario.workers as u64 * 1_000 + scenario.jobs as u64);
        let durations = (0..scenario.jobs)
            .map(|_| {
                (0..scenario.tasks_per_job)
                    .map(|_| scenario.mean_task_seconds * (0.5 + rng.random::<f64>()))
                    .collect()
            })
            .collect();
        let mut workers = Vec::new();
        for n in 0..scenario.workers {
            let id = scheduler.register(&format!("sim-{n:04}"), scenario.slots as u32, &[1; 32]);
            scheduler
                .tracker()
                .register(&id, &format!("http://sim-{n}"));
            workers.push(SimWorker {
                id,
                free: scenario.slots,
                ..SimWorker::default()
            });
        }
        let (waiter, _outcomes) = mpsc::channel();
        Sim {
            scenario,
            scheduler,
            blobs,
            _publications: publications,
            workers,
            base: Instant::now(),
            events: BinaryHeap::new(),
            payloads: HashMap::new(),
            seq: 0,
            rng,
            next_task: vec![0; scenario.jobs],
            outstanding: vec![0; scenario.jobs],
            finished_at: vec![None; scenario.jobs],
            durations,
            queued: 0,
            ticking: false,
            waiter,
            totals: Totals {
                fetches: 0,
                bytes: 0.0,
                had: 0,
                assigned: 0,
                makespan: 0.0,
                mean_job: 0.0,
            },
        }
    }

    fn schedule(&mut self, t: f64, event: Event) {
        self.seq += 1;
        self.events.push(Reverse(((t * 1e9) as u64, self.seq)));
        self.payloads.insert(self.seq, event);
    }

    fn blob(&self, set: usize) -> BlobId {
        self.blobs[set].id()
    }

    fn announce(&self, worker: usize, set: usize, held: Vec<u32>, dropped: bool) {
        let announced = self.scheduler.tracker().announce(
            &self.workers[worker].id,
            Announcement {
                blob: self.blob(set),
                held,
                dropped,
                from_peers: 0,
                from_coordinator: 0,
                corrupt: Vec::new(),
            },
        );
        if let Err(error) = announced {
            panic!("the tracker refused an announcement: {error}");
        }
    }

    /// The next batch of each of `jobs`, queued task by task in turn, as drivers that queue
    /// at the same moment do (`ClusterExecutor` queues each task as soon as it is encoded).
    fn queue_batches(&mut self, jobs: &[usize]) {
        let mut batches: Vec<Vec<_>> = Vec::new();
        for &job in jobs {
            let from = self.next_task[job];
            let to = (from + BATCH).min(self.scenario.tasks_per_job);
            let blob = self.blob(job);
            batches.push(
                (from..to)
                    .map(|task| {
                        let hash = task_hash(job, task);
                        let assignment = TaskAssignment {
                            protocol_version: PROTOCOL_VERSION,
                            job_id: format!("job-{job}"),
                            task_id: format!("{job}/{task}"),
                            kind: "sim".into(),
                            format_version: 1,
                            payload: Vec::new(),
                            task_hash: hash.to_vec(),
                            blobs: vec![blob.0.to_vec()],
                        };
                        (job, hash, assignment)
                    })
                    .collect(),
            );
            self.next_task[job] = to;
            self.outstanding[job] = to - from;
            self.queued += to - from;
        }
        let longest = batches.iter().map(Vec::len).max().unwrap_or(0);
        let mut batches: Vec<_> = batches.into_iter().map(Vec::into_iter).collect();
        for _ in 0..longest {
            for batch in &mut batches {
                if let Some((job, hash, assignment)) = batch.next() {
                    self.scheduler.enqueue(
                        &format!("job-{job}"),
                        vec![(hash, assignment)],
                        &self.waiter,
                    );
                }
            }
        }
    }

    /// Every worker with a free slot pulls, in a fresh random order.
    fn pull_round(&mut self, now: f64) {
        let mut order: Vec<usize> = (0..self.workers.len()).collect();
        for i in (1..order.len()).rev() {
            let j = self.rng.random_range(0..=i);
            order.swap(i, j);
        }
        let at = self.base + Duration::from_secs_f64(now);
        for w in order {
            if self.queued == 0 {
                break;
            }
            let free = self.workers[w].free;
            if free == 0 {
                continue;
            }
            let pulled = match self.scheduler.try_pull_at(&self.workers[w].id, free, at) {
                Ok(pulled) => pulled,
                Err(error) => panic!("a registered worker's pull was refused: {error}"),
            };
            for task in pulled {
                let Some((job, index)) = task.task_id.split_once('/') else {
                    panic!("task id {}", task.task_id);
                };
                let (Ok(job), Ok(index)) = (job.parse::<usize>(), index.parse::<usize>()) else {
                    panic!("task id {}", task.task_id);
                };
                self.start(w, job, index, now);
            }
        }
        if self.queued > 0 && !self.ticking && self.workers.iter().any(|w| w.free > 0) {
            self.ticking = true;
            self.schedule(now + TICK, Event::Tick);
        }
    }

    /// Worker `w` was handed task `task` of `job` (which reads set `job`).
    fn start(&mut self, w: usize, job: usize, task: usize, now: f64) {
        self.queued -= 1;
        self.totals.assigned += 1;
        let set = job;
        let worker = &mut self.workers[w];
        worker.free -= 1;
        *worker.in_use.entry(set).or_default() += 1;
        if let Some(last_used) = worker.held.get_mut(&set) {
            *last_used = now;
            self.totals.had += 1;
            self.execute(w, job, task, now);
        } else if let Some(waiting) = worker.fetching.get_mut(&set) {
            self.totals.had += 1;
            waiting.push((job, task));
        } else {
            worker.fetching.insert(set, vec![(job, task)]);
            self.totals.fetches += 1;
            self.totals.bytes += self.scenario.set_bytes;
            let first = now + PIECE_BYTES / self.scenario.rate;
            let fetched = now + self.scenario.set_bytes / self.scenario.rate;
            self.schedule(first, Event::FirstPiece { worker: w, set });
            self.schedule(fetched, Event::Fetched { worker: w, set });
        }
    }

    fn fetched(&mut self, w: usize, set: usize, now: f64) {
        let pieces = (0..self.blobs[set].manifest().piece_count()).collect();
        self.announce(w, set, pieces, false);
        let waiting = self.workers[w].fetching.remove(&set).unwrap_or_default();
        self.workers[w].held.insert(set, now);
        // Evict the least recently used sets no task reads, down to the cache's size.
        while self.workers[w].held.len() > self.scenario.cache_sets {
            let worker = &self.workers[w];
            let victim = worker
                .held
                .iter()
                .filter(|(s, _)| worker.in_use.get(s).copied().unwrap_or(0) == 0)
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(&s, _)| s);
            let Some(victim) = victim else { break };
            self.workers[w].held.remove(&victim);
            self.announce(w, victim, Vec::new(), true);
        }
        for (job, task) in waiting {
            self.execute(w, job, task, now);
        }
    }

    /// Worker `w` runs `task` of `job` from `now`, its data at hand.
    fn execute(&mut self, w: usize, job: usize, task: usize, now: f64) {
        let done = now + self.durations[job][task];
        self.schedule(
            done,
            Event::Done {
                worker: w,
                job,
                task,
            },
        );
    }

    fn done(&mut self, w: usize, job: usize, task: usize, now: f64) {
        let accepted = self.scheduler.complete(
            &format!("job-{job}"),
            &task_hash(job, task),
            &self.workers[w].id,
            Arc::new(Vec::new()),
        );
        if accepted != vcp_coordinator::cluster::scheduler::Completion::Accepted {
            panic!("the scheduler refused the result of {job}/{task}");
        }
        let worker = &mut self.workers[w];
        worker.free += 1;
        if let Some(count) = worker.in_use.get_mut(&job) {
            *count -= 1;
        }
        worker.held.insert(job, now);
        self.outstanding[job] -= 1;
        if self.outstanding[job] == 0 {
            if self.next_task[job] < self.scenario.tasks_per_job {
                self.queue_batches(&[job]);
            } else {
                self.finished_at[job] = Some(now);
            }
        }
    }

    fn run(mut self) -> Totals {
        let jobs: Vec<usize> = (0..self.scenario.jobs).collect();
        self.queue_batches(&jobs);
        self.pull_round(0.0);
        while let Some(Reverse((nanos, seq))) = self.events.pop() {
            let now = nanos as f64 / 1e9;
            let Some(event) = self.payloads.remove(&seq) else {
                continue;
            };
            match event {
                Event::FirstPiece { worker, set } => {
                    // Only while the fetch is on (never after an eviction of a finished one).
                    if self.workers[worker].fetching.contains_key(&set) {
                        self.announce(worker, set, vec![0], false);
                    }
                    continue;
                }
                Event::Fetched { worker, set } => self.fetched(worker, set, now),
                Event::Done { worker, job, task } => self.done(worker, job, task, now),
                Event::Tick => self.ticking = false,
            }
            self.pull_round(now);
            if self.finished_at.iter().all(Option::is_some) {
                break;
            }
        }
        let finished: Vec<f64> = self
            .finished_at
            .iter()
            .map(|t| t.unwrap_or(f64::NAN))
            .collect();
        self.totals.makespan = finished.iter().copied().fold(0.0, f64::max);
        self.totals.mean_job = finished.iter().sum::<f64>() / finished.len() as f64;
        self.totals
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let scenarios = [
        Scenario {
            name: "small",
            workers: 16,
            slots: 2,
            jobs: 4,
            tasks_per_job: 96,
            set_bytes: 256.0 * PIECE_BYTES,
            cache_sets: 2,
            rate: 125e6,
            mean_task_seconds: 2.0,
        },
        Scenario {
            name: "large",
            workers: 256,
            slots: 4,
            jobs: 16,
            tasks_per_job: 512,
            set_bytes: 1024.0 * PIECE_BYTES,
            cache_sets: 2,
            rate: 125e6,
            mean_task_seconds: 4.0,
        },
    ];
    let policies = [
        ("queue order", false, false),
        ("grouping", false, true),
        ("affinity", true, false),
        ("both", true, true),
    ];
    println!("vcp task placement, simulated: jobs at once, each reading its own learning set");
    for scenario in scenarios.iter().take(if quick { 1 } else { 2 }) {
        println!(
            "{}: {} workers x {} slots, {} jobs x {} tasks (batches of {BATCH}), sets of {:.0} MiB, \
             a worker keeps {} sets, fetches at {:.0} MB/s, tasks {:.0} s on average",
            scenario.name,
            scenario.workers,
            scenario.slots,
            scenario.jobs,
            scenario.tasks_per_job,
            scenario.set_bytes / PIECE_BYTES,
            scenario.cache_sets,
            scenario.rate / 1e6,
            scenario.mean_task_seconds
        );
        println!(
            "{:>12} {:>8} {:>13} {:>7} {:>10} {:>11} {:>7}",
            "placement", "fetches", "MiB per task", "had %", "all done s", "mean job s", "sim s"
        );
        for (name, affinity, grouping) in policies {
            let started = Instant::now();
            let totals = Sim::new(scenario, PlacementPolicy { affinity, grouping }).run();
            let tasks = (scenario.jobs * scenario.tasks_per_job) as f64;
            println!(
                "{name:>12} {:>8} {:>13.1} {:>7.1} {:>10.1} {:>11.1} {:>7.1}",
                totals.fetches,
                totals.bytes / PIECE_BYTES / tasks,
                100.0 * totals.had as f64 / totals.assigned.max(1) as f64,
                totals.makespan,
                totals.mean_job,
                started.elapsed().as_secs_f64()
            );
        }
    }
    println!(
        "fetches: learning sets downloaded by workers (one per worker and set, again after an eviction)"
    );
    println!("had %: tasks handed to a worker that held or was fetching their set");
    println!("all done s, mean job s: simulated; sim s: real time the simulation took");
}
