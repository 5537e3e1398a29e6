//! The scheduler's assignment at cluster sizes one machine cannot run: the real [`Scheduler`]
//! (and its tracker, for data locality) with 1,000 or 10,000 simulated workers and 1,000,000
//! queued tasks, each simulated worker pulling one task, then reporting it done, or failed
//! (5 %, retried), or leaving the cluster with it (0.1 %, its task requeued; it registers anew).
//! Every task names one learning set that half of the workers hold, so each pull also looks
//! for local tasks. Not a test: `cargo bench -p vcp-coordinator --bench assignment_sim`
//! (`-- --quick`: 100,000 tasks).
//!
//! Prints the time per assignment (a `pull` of one task, mean and 99th percentile), the time to
//! queue the tasks, one lease-expiry sweep (the reaper runs every quarter lease), and the
//! process's resident memory with the queue full.

use rand::{RngExt, SeedableRng};
use std::sync::{Arc, mpsc};
use std::time::{Duration, Instant};
use vcp_coordinator::cluster::scheduler::Scheduler;
use vcp_coordinator::cluster::tracker::Announcement;
use vcp_core::exec::Blob;
use vcp_core::seed::Rng;
use vcp_proto::PROTOCOL_VERSION;
use vcp_proto::v1::TaskAssignment;

/// Resident memory of this process, MiB (Linux).
fn resident_mib() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn simulate(workers: usize, tasks: usize, assignments: usize) {
    let runtime = match tokio::runtime::Builder::new_current_thread()
        .enable_time()
        .build()
    {
        Ok(runtime) => runtime,
        Err(error) => panic!("no runtime: {error}"),
    };
    let scheduler = Scheduler::new(Duration::from_secs(60), 4);
    let blob = Arc::new(Blob::with_piece_len(vec![7; 64 * 1024], 16 * 1024));
    let mut publication = scheduler.tracker().publication();
    publication.add(&blob);
    let mut rng = Rng::seed_from_u64(workers as u64);
    let secret = [1u8; 32];
    let mut ids: Vec<String> = Vec::with_capacity(workers);
    let register = |n: usize, ids: &mut Vec<String>| {
        let id = scheduler.register(&format!("sim-{n}"), 1, &secret);
        scheduler.tracker().register(&id, "http://sim");
        if n.is_multiple_of(2) {
            let held = (0..blob.manifest().piece_count()).collect();
            let announced = scheduler.tracker().announce(
                &id,
                Announcement {
                    blob: blob.id(),
                    held,
                    dropped: false,
                    from_peers: 0,
                    from_coordinator: 0,
                    corrupt: Vec::new(),
                },
            );
            if let Err(error) = announced {
                panic!("the tracker refused an announcement: {error}");
            }
        }
        ids.push(id);
    };
    for n in 0..workers {
        register(n, &mut ids);
    }
    let before = resident_mib();
    let (waiter, outcomes) = mpsc::channel();
    let queued = Instant::now();
    let batch: Vec<_> = (0..tasks)
        .map(|i| {
            let hash = *blake3::hash(&(i as u64).to_le_bytes()).as_bytes();
            let assignment = TaskAssignment {
                protocol_version: PROTOCOL_VERSION,
                job_id: "sim".into(),
                task_id: format!("trees/{i}"),
                kind: "sim".into(),
                format_version: 1,
                payload: vec![0; 64],
                task_hash: hash.to_vec(),
                blobs: vec![blob.id().0.to_vec()],
            };
            (hash, assignment)
        })
        .collect();
    scheduler.enqueue("sim", batch, &waiter);
    let queue_seconds = queued.elapsed().as_secs_f64();
    let full = resident_mib();
    let swept = Instant::now();
    scheduler.expire_leases();
    let sweep_ms = swept.elapsed().as_secs_f64() * 1e3;

    let mut times = Vec::with_capacity(assignments);
    let output = Arc::new(vec![0u8; 16]);
    let mut registered = workers;
    for _ in 0..assignments {
        let w = rng.random_range(0..ids.len());
        let started = Instant::now();
        let pulled = runtime.block_on(scheduler.pull(&ids[w], 1, Duration::ZERO));
        times.push(started.elapsed().as_secs_f64());
        let Ok(pulled) = pulled else {
            panic!("a registered worker's pull was refused");
        };
        let Some(task) = pulled.first() else { break };
        let Some(hash) = <[u8; 32]>::try_from(task.task_hash.as_slice()).ok() else {
            panic!("a task hash of {} bytes", task.task_hash.len());
        };
        let roll = rng.random::<f64>();
        if roll < 0.001 {
            // The worker leaves with its task; a new one takes its place.
            let _ = scheduler.leave(&ids[w]);
            scheduler.tracker().forget(&[ids[w].clone()]);
            ids.swap_remove(w);
            register(registered, &mut ids);
            registered += 1;
        } else if roll < 0.051 {
            scheduler.fail("sim", &hash, &ids[w], "simulated failure".into(), false);
        } else {
            scheduler.complete("sim", &hash, &ids[w], Arc::clone(&output));
        }
    }
    let heard = outcomes.try_iter().count();
    times.sort_by(f64::total_cmp);
    let mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    let p99 = times
        .get(times.len() * 99 / 100)
        .copied()
        .unwrap_or(f64::NAN);
    let max = times.last().copied().unwrap_or(f64::NAN);
    println!(
        "{workers:>7} {tasks:>9} {:>8} {:>8.1} {:>7.1} {:>9.0} {:>8.2} {sweep_ms:>9.1} {:>10.0} {full:>8.0}",
        times.len(),
        mean * 1e6,
        p99 * 1e6,
        max * 1e6,
        queue_seconds,
        full - before,
    );
    assert!(heard > 0, "the waiter heard the outcomes");
    drop(publication);
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    // One scenario per process, so each one's memory is its own.
    if let Some(at) = args.iter().position(|a| a == "--scenario") {
        let number = |k: usize| -> usize {
            match args.get(at + k).map(|v| v.parse()) {
                Some(Ok(n)) => n,
                _ => panic!("--scenario WORKERS TASKS"),
            }
        };
        simulate(number(1), number(2), 100_000);
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    let tasks = if quick { 100_000 } else { 1_000_000 };
    println!("vcp scheduler assignment, simulated: one pull of one task per assignment");
    println!(
        "{:>7} {:>9} {:>8} {:>8} {:>7} {:>9} {:>8} {:>9} {:>10} {:>8}",
        "workers",
        "tasks",
        "pulls",
        "mean µs",
        "p99 µs",
        "max µs",
        "queue s",
        "sweep ms",
        "queue MiB",
        "RSS MiB"
    );
    let me = match std::env::current_exe() {
        Ok(path) => path,
        Err(error) => panic!("cannot find this program: {error}"),
    };
    for workers in [1_000, 10_000] {
        let status = std::process::Command::new(&me)
            .args(["--scenario", &workers.to_string(), &tasks.to_string()])
            .status();
        if !status.as_ref().is_ok_and(|s| s.success()) {
            panic!("the scenario of {workers} workers failed: {status:?}");
        }
    }
    println!("pulls: assignments timed (5 % fail and are retried, 0.1 % leave with their task)");
    println!("queue s: enqueueing every task; sweep ms: one lease-expiry pass over the full queue");
    println!(
        "queue MiB: resident memory the queued tasks added; RSS MiB: the process's, queue full"
    );
}
