//! The piece exchange simulated in-process, at more workers than one machine can run: the real
//! [`Tracker`] (grants, locations) and each worker's real [`PiecePlan`] (which piece from
//! where), driven by a discrete-event clock instead of the network. Not a test: run it with
//! `cargo bench -p vcp-coordinator --bench distribution_sim` (`-- --quick`: fewer scenarios).
//!
//! The model: every node (the coordinator and each worker) uploads at a fixed rate, one piece
//! at a time in the order asked (a FIFO link); downloads are not limited; each request costs a
//! round trip. A peer whose queue would keep a request past the fetcher's peer timeout, or that
//! has left, answers "unavailable" after that timeout. Churn: a share of the workers leaves at
//! random moments during the transfer, each replaced at once by a newcomer that starts from
//! nothing. Prints the coordinator's upload over the set's size, and the time until every
//! worker present at the end holds the set, beside plain download (N × set ÷ coordinator rate).

use rand::{RngExt, SeedableRng};
use std::cmp::Reverse;
use std::collections::{BinaryHeap, HashMap};
use std::sync::Arc;
use std::time::{Duration, Instant};
use vcp_coordinator::cluster::tracker::{Announcement, Tracker};
use vcp_core::exec::Blob;
use vcp_core::exec::blob::MIN_PIECE_BYTES;
use vcp_core::seed::Rng;
use vcp_worker::pieces::plan::{Outcome, PiecePlan, Source};

/// The worker's patience with a peer (`fetch.rs`' PEER_PIECE_TIMEOUT).
const PEER_TIMEOUT: f64 = 10.0;
/// How often an idle worker asks the tracker again (`fetch.rs`' LOCATE_AGAIN).
const LOCATE_AGAIN: f64 = 0.05;
/// One request's round trip on the simulated network.
const ROUND_TRIP: f64 = 0.001;
/// Virtual piece size for the clock (the tracker's blob uses small real pieces).
const PIECE_BYTES: f64 = (1 << 20) as f64;

struct Scenario {
    workers: usize,
    pieces: u32,
    /// Upload rate of every node, bytes a second.
    rate: f64,
    /// Share of the workers replaced during the transfer.
    churn: f64,
    /// Workers serve their pieces (peers) or not (plain download).
    serving: bool,
}

struct Worker {
    id: String,
    plan: PiecePlan,
    alive: bool,
    busy_until: f64,
    done_at: Option<f64>,
    /// A poll is already scheduled.
    polling: bool,
}

enum Event {
    Arrive {
        worker: usize,
        index: u32,
        outcome: Outcome,
        from_peer: bool,
    },
    Poll(usize),
    Leave(usize),
}

struct Sim {
    scenario: Scenario,
    tracker: Arc<Tracker>,
    blob: Arc<Blob>,
    base: Instant,
    workers: Vec<Worker>,
    by_id: HashMap<String, usize>,
    coordinator_busy_until: f64,
    coordinator_bytes: f64,
    events: BinaryHeap<Reverse<(u64, u64)>>,
    payloads: HashMap<u64, Event>,
    seq: u64,
    joined: usize,
}

impl Sim {
    fn new(scenario: Scenario) -> Sim {
        let bytes = (0..scenario.pieces as usize * MIN_PIECE_BYTES as usize)
            .map(|i| (i % 251) as u8)
            .collect();
        let blob = Arc::new(Blob::with_piece_len(bytes, MIN_PIECE_BYTES));
        let tracker = Arc::new(Tracker::default());
        Sim {
            scenario,
            tracker,
            blob,
            base: Instant::now(),
            workers: Vec::new(),
            by_id: HashMap::new(),
            coordinator_busy_until: 0.0,
            coordinator_bytes: 0.0,
            events: BinaryHeap::new(),
            payloads: HashMap::new(),
            seq: 0,
            joined: 0,
        }
    }

    fn at(&self, t: f64) -> Instant {
        self.base + Duration::from_secs_f64(t)
    }

    fn schedule(&mut self, t: f64, event: Event) {
        self.seq += 1;
        self.events.push(Reverse(((t * 1e9) as u64, self.seq)));
        self.payloads.insert(self.seq, event);
    }

    fn join(&mut self, t: f64) -> usize {
        self.joined += 1;
        let id = format!("w{:05}", self.joined);
        let url = if self.scenario.serving {
            format!("http://{id}")
        } else {
            String::new()
        };
        self.tracker.register(&id, &url);
        let missing: Vec<u32> = (0..self.scenario.pieces).collect();
        let plan = PiecePlan::new(self.scenario.pieces, &missing, &id, self.at(t));
        let index = self.workers.len();
        self.by_id.insert(id.clone(), index);
        self.workers.push(Worker {
            id,
            plan,
            alive: true,
            busy_until: 0.0,
            done_at: None,
            polling: false,
        });
        index
    }

    /// Asks the tracker, then sends what the plan chooses.
    fn step(&mut self, w: usize, t: f64) {
        if !self.workers[w].alive || self.workers[w].plan.is_complete() {
            return;
        }
        let now = self.at(t);
        let want = self.workers[w].plan.want_from_coordinator();
        let located = self
            .tracker
            .locate(&self.workers[w].id, &self.blob.id(), want, now)
            .map(Into::into);
        self.workers[w].plan.located(located);
        let requests = self.workers[w].plan.next_requests(now);
        let sent = !requests.is_empty();
        for (index, source) in requests {
            self.send(w, index, source, t);
        }
        if !sent && !self.workers[w].polling {
            self.workers[w].polling = true;
            self.schedule(t + LOCATE_AGAIN, Event::Poll(w));
        }
    }

    fn send(&mut self, w: usize, index: u32, source: Source, t: f64) {
        let transfer = PIECE_BYTES / self.scenario.rate;
        match source {
            Source::Coordinator => {
                let start = self.coordinator_busy_until.max(t);
                self.coordinator_busy_until = start + transfer;
                self.coordinator_bytes += PIECE_BYTES;
                let arrive = self.coordinator_busy_until + ROUND_TRIP;
                self.schedule(
                    arrive,
                    Event::Arrive {
                        worker: w,
                        index,
                        outcome: Outcome::Stored,
                        from_peer: false,
                    },
                );
            }
            Source::Peer { worker_id, .. } => {
                let peer = self.by_id.get(&worker_id).copied();
                let usable = peer.filter(|&p| self.workers[p].alive);
                let finish = usable.map(|p| self.workers[p].busy_until.max(t) + transfer);
                let (outcome, arrive) = match (usable, finish) {
                    (Some(p), Some(finish)) if finish - t <= PEER_TIMEOUT => {
                        self.workers[p].busy_until = finish;
                        (Outcome::Stored, finish + ROUND_TRIP)
                    }
                    _ => (Outcome::Unavailable, t + PEER_TIMEOUT),
                };
                self.schedule(
                    arrive,
                    Event::Arrive {
                        worker: w,
                        index,
                        outcome,
                        from_peer: true,
                    },
                );
            }
        }
    }

    fn run(mut self, rng: &mut Rng) -> (f64, f64) {
        for _ in 0..self.scenario.workers {
            self.join(0.0);
        }
        let mut publication = self.tracker.publication();
        publication.add(&self.blob);
        let set_bytes = PIECE_BYTES * f64::from(self.scenario.pieces);
        // Churn over the time one copy takes to leave the coordinator, times a few.
        let horizon = 3.0 * set_bytes / self.scenario.rate;
        let leaving = (self.scenario.churn * self.scenario.workers as f64).round() as usize;
        for _ in 0..leaving {
            let who = rng.random_range(0..self.scenario.workers);
            let when = rng.random::<f64>() * horizon;
            self.schedule(when, Event::Leave(who));
        }
        for w in 0..self.workers.len() {
            self.step(w, 0.0);
        }
        let mut now = 0.0;
        while let Some(Reverse((nanos, seq))) = self.events.pop() {
            now = nanos as f64 / 1e9;
            let Some(event) = self.payloads.remove(&seq) else {
                continue;
            };
            match event {
                Event::Arrive {
                    worker,
                    index,
                    outcome,
                    from_peer,
                } => {
                    if !self.workers[worker].alive {
                        continue;
                    }
                    let at = self.at(now);
                    self.workers[worker].plan.done(index, outcome, at);
                    if outcome == Outcome::Stored {
                        let bytes = PIECE_BYTES as u64;
                        let announced = self.tracker.announce(
                            &self.workers[worker].id,
                            Announcement {
                                blob: self.blob.id(),
                                held: vec![index],
                                dropped: false,
                                from_peers: if from_peer { bytes } else { 0 },
                                from_coordinator: if from_peer { 0 } else { bytes },
                                corrupt: Vec::new(),
                            },
                        );
                        if let Err(error) = announced {
                            panic!("the tracker refused an announcement: {error}");
                        }
                        if self.workers[worker].plan.is_complete() {
                            self.workers[worker].done_at = Some(now);
                        }
                    }
                    self.step(worker, now);
                }
                Event::Poll(worker) => {
                    self.workers[worker].polling = false;
                    self.step(worker, now);
                }
                Event::Leave(worker) => {
                    if !self.workers[worker].alive {
                        continue;
                    }
                    self.workers[worker].alive = false;
                    self.tracker.forget(&[self.workers[worker].id.clone()]);
                    let newcomer = self.join(now);
                    self.step(newcomer, now);
                }
            }
            if self.workers.iter().all(|w| !w.alive || w.done_at.is_some()) {
                break;
            }
        }
        let completion = self
            .workers
            .iter()
            .filter(|w| w.alive)
            .map(|w| w.done_at.unwrap_or(f64::NAN))
            .fold(0.0, f64::max);
        let _ = now;
        drop(publication);
        (self.coordinator_bytes / set_bytes, completion)
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let rate = 125e6; // 1 Gbit/s for every node
    let pieces = 64; // a 64 MiB learning set (the clock's cost grows with pieces × workers)
    let sizes: &[usize] = if quick {
        &[16, 64]
    } else {
        &[16, 64, 256, 1000]
    };
    println!(
        "vcp piece exchange, simulated: a {pieces} MiB set in 1 MiB pieces, every node uploading at {:.0} MB/s",
        rate / 1e6
    );
    println!(
        "{:>7} {:>6} {:>6} {:>13} {:>13} {:>14} {:>9}",
        "workers", "mode", "churn", "upload ÷ set", "all hold s", "plain model s", "sim s"
    );
    for &workers in sizes {
        for (serving, churn) in [(true, 0.0), (true, 0.1), (false, 0.0)] {
            if !serving && workers > 256 {
                continue; // plain download is N × set ÷ rate; no need to simulate it there
            }
            let mut rng = Rng::seed_from_u64(workers as u64);
            let started = Instant::now();
            let sim = Sim::new(Scenario {
                workers,
                pieces,
                rate,
                churn,
                serving,
            });
            let (ratio, completion) = sim.run(&mut rng);
            let plain = workers as f64 * f64::from(pieces) * PIECE_BYTES / rate;
            println!(
                "{workers:>7} {:>6} {:>5.0}% {ratio:>13.2} {completion:>13.2} {plain:>14.2} {:>9.1}",
                if serving { "peers" } else { "plain" },
                churn * 100.0,
                started.elapsed().as_secs_f64()
            );
        }
    }
    println!("upload ÷ set: piece bytes the coordinator uploaded over the set's size");
    println!("all hold s: simulated seconds until every worker present at the end holds the set");
    println!("plain model s: workers × set ÷ the coordinator's rate (everyone downloads from it)");
}
