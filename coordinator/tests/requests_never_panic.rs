//! Property tests: the bytes of every request the coordinator checks at its edge, arbitrary or
//! mutated at random from valid messages, are decoded and checked without a panic (an answer,
//! `Ok` or a refusal saying why, always comes back). The case counts are bounded so the suite
//! stays fast; `VCP_FUZZ_CASES` runs more (`bench/fuzz.sh` sets it), and the `requests` fuzz
//! target goes further.

#[path = "../../shared/tests/seeds/mod.rs"]
mod seeds;

use proptest::prelude::*;
use prost::Message;
use std::path::Path;
use vcp_coordinator::cluster::requests::{Rpc, check_encoded};
use vcp_core::job::load_job;
use vcp_proto::PROTOCOL_VERSION as V;
use vcp_proto::v1::task_result::Outcome;
use vcp_proto::v1::{
    AnnouncePiecesRequest, CorruptPiece, GetArtifactRequest, GetJobRequest, GetManifestRequest,
    GetPieceRequest, HeartbeatRequest, LeaveWorkerRequest, ListJobsRequest, ListWorkersRequest,
    LocatePiecesRequest, PullTasksRequest, RegisterWorkerRequest, ReportResultRequest,
    SubmitJobRequest, TaskFailure, TaskResult,
};

fn submit(job_text: String) -> Vec<u8> {
    SubmitJobRequest {
        protocol_version: V,
        job_text: job_text.clone(),
        resolved_job: job_text,
    }
    .encode_to_vec()
}

fn report(outcome: Outcome) -> Vec<u8> {
    ReportResultRequest {
        protocol_version: V,
        worker_id: "worker-1".into(),
        session_secret: vec![7; 32],
        result: Some(TaskResult {
            protocol_version: V,
            job_id: "job-1".into(),
            task_id: "episode-3".into(),
            outcome: Some(outcome),
            task_hash: vec![1; 32],
            execution_us: 1500,
        }),
    }
    .encode_to_vec()
}

/// Valid requests, as workers and clients send them.
fn valid_requests() -> Vec<(Rpc, Vec<u8>)> {
    let example =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/gridworld-q-learning.toml");
    let resolved = load_job(&example).unwrap().to_resolved_toml().unwrap();
    let forest = "name = \"forest\"\nkind = \"extra-trees\"\nseed = 3\n\n\
                  [data.synthetic]\ngenerator = \"friedman1\"\nrows = 50\n";
    let job = |job_id: &str| {
        GetJobRequest {
            protocol_version: V,
            job_id: job_id.into(),
        }
        .encode_to_vec()
    };
    vec![
        (
            Rpc::RegisterWorker,
            RegisterWorkerRequest {
                protocol_version: V,
                name: "node-7".into(),
                threads: 4,
                task_kinds: vec!["q-learning-episode".into()],
                piece_url: "http://10.0.0.7:7879".into(),
            }
            .encode_to_vec(),
        ),
        (
            Rpc::Heartbeat,
            HeartbeatRequest {
                protocol_version: V,
                worker_id: "worker-1".into(),
                running: 2,
                session_secret: vec![7; 32],
            }
            .encode_to_vec(),
        ),
        (
            Rpc::LeaveWorker,
            LeaveWorkerRequest {
                protocol_version: V,
                worker_id: "worker-1".into(),
                session_secret: vec![7; 32],
            }
            .encode_to_vec(),
        ),
        (
            Rpc::PullTasks,
            PullTasksRequest {
                protocol_version: V,
                worker_id: "worker-1".into(),
                max_tasks: 4,
                wait_ms: 500,
                session_secret: vec![7; 32],
            }
            .encode_to_vec(),
        ),
        (
            Rpc::ReportResult,
            report(Outcome::Output(vec![3, 1, 4, 1, 5])),
        ),
        (
            Rpc::ReportResult,
            report(Outcome::Failure(TaskFailure {
                message: "invalid task input".into(),
                permanent: true,
            })),
        ),
        (Rpc::SubmitJob, submit(resolved)),
        (Rpc::SubmitJob, submit(forest.into())),
        (Rpc::GetJob, job("job-1")),
        (Rpc::WatchJob, job("job-2")),
        (Rpc::CancelJob, job("job-3")),
        (
            Rpc::ListJobs,
            ListJobsRequest {
                protocol_version: V,
            }
            .encode_to_vec(),
        ),
        (
            Rpc::GetArtifact,
            GetArtifactRequest {
                protocol_version: V,
                job_id: "job-1".into(),
                name: "model.json".into(),
            }
            .encode_to_vec(),
        ),
        (
            Rpc::ListWorkers,
            ListWorkersRequest {
                protocol_version: V,
            }
            .encode_to_vec(),
        ),
        (
            Rpc::LocatePieces,
            LocatePiecesRequest {
                protocol_version: V,
                worker_id: "worker-1".into(),
                blob: vec![9; 32],
                session_secret: vec![7; 32],
                want_from_coordinator: 0,
            }
            .encode_to_vec(),
        ),
        (
            Rpc::AnnouncePieces,
            AnnouncePiecesRequest {
                protocol_version: V,
                worker_id: "worker-1".into(),
                blob: vec![9; 32],
                held: vec![0, 1, 2],
                corrupt: vec![CorruptPiece {
                    worker_id: "worker-2".into(),
                    index: 3,
                }],
                session_secret: vec![7; 32],
                ..Default::default()
            }
            .encode_to_vec(),
        ),
        (
            Rpc::GetManifest,
            GetManifestRequest {
                protocol_version: V,
                blob: vec![9; 32],
            }
            .encode_to_vec(),
        ),
        (
            Rpc::GetPiece,
            GetPieceRequest {
                protocol_version: V,
                blob: vec![9; 32],
                index: 4,
            }
            .encode_to_vec(),
        ),
    ]
}

/// The mutations start from valid requests: each passes its checks, and is a seed of the
/// `requests` fuzz target (its first byte picks the RPC).
#[test]
fn valid_requests_pass_their_checks_the_fuzz_seeds() {
    let requests = valid_requests();
    for rpc in Rpc::ALL {
        assert!(requests.iter().any(|(r, _)| *r == rpc), "no valid {rpc:?}");
    }
    for (i, (rpc, bytes)) in requests.iter().enumerate() {
        if let Err(status) = check_encoded(*rpc, bytes) {
            panic!("a valid {rpc:?} was refused: {}", status.message());
        }
        let pick = Rpc::ALL.iter().position(|r| r == rpc).unwrap() as u8;
        let seed = [&[pick][..], bytes].concat();
        seeds::write("requests", &format!("{i:02}-{rpc:?}"), &seed);
    }
}

/// A refused request is told why.
fn answered(rpc: Rpc, bytes: &[u8]) -> Result<(), TestCaseError> {
    if let Err(status) = check_encoded(rpc, bytes) {
        prop_assert!(!status.message().is_empty(), "{rpc:?}: {status:?}");
    }
    Ok(())
}

/// One random edit of an encoded message.
#[derive(Debug, Clone)]
enum ByteEdit {
    /// Flips one bit.
    Flip(usize, u8),
    /// Inserts bytes (a run of 0xFF makes a varint longer than any).
    Insert(usize, Vec<u8>),
    /// Removes up to `len` bytes.
    Cut(usize, usize),
    /// Keeps only a prefix.
    Truncate(usize),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        (any::<usize>(), 0..8u8).prop_map(|(at, bit)| ByteEdit::Flip(at, bit)),
        (
            any::<usize>(),
            prop_oneof![
                prop::collection::vec(any::<u8>(), 1..6),
                (1..12usize).prop_map(|n| vec![0xFF; n]),
            ]
        )
            .prop_map(|(at, bytes)| ByteEdit::Insert(at, bytes)),
        (any::<usize>(), 1..16usize).prop_map(|(at, len)| ByteEdit::Cut(at, len)),
        any::<usize>().prop_map(ByteEdit::Truncate),
    ]
}

fn mutate(mut bytes: Vec<u8>, edits: &[ByteEdit]) -> Vec<u8> {
    for edit in edits {
        let at = |i: usize| i % (bytes.len() + 1);
        match edit {
            ByteEdit::Flip(i, bit) => {
                if !bytes.is_empty() {
                    let i = i % bytes.len();
                    bytes[i] ^= 1 << bit;
                }
            }
            ByteEdit::Insert(i, new) => {
                let i = at(*i);
                bytes.splice(i..i, new.iter().copied());
            }
            ByteEdit::Cut(i, len) => {
                let start = at(*i);
                let end = (start + len).min(bytes.len());
                bytes.drain(start..end);
            }
            ByteEdit::Truncate(i) => bytes.truncate(at(*i)),
        }
    }
    bytes
}

/// 256 cases from a fixed seed, so that a run is reproducible; `VCP_FUZZ_CASES` and
/// `VCP_FUZZ_SEED` run more, or others.
fn config() -> ProptestConfig {
    fn var<T: std::str::FromStr>(name: &str) -> Option<T> {
        std::env::var(name).ok().and_then(|v| v.parse().ok())
    }
    ProptestConfig {
        cases: var("VCP_FUZZ_CASES").unwrap_or(256),
        rng_seed: proptest::test_runner::RngSeed::Fixed(var("VCP_FUZZ_SEED").unwrap_or(17)),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn arbitrary_request_bytes_are_answered_without_a_panic(
        pick in any::<usize>(),
        bytes in prop::collection::vec(any::<u8>(), 0..256),
    ) {
        answered(Rpc::ALL[pick % Rpc::ALL.len()], &bytes)?;
    }

    #[test]
    fn mutated_requests_are_answered_without_a_panic(
        pick in any::<usize>(),
        edits in prop::collection::vec(byte_edit(), 1..6),
        // The mutated bytes are also read as another RPC's request.
        other in any::<usize>(),
    ) {
        let requests = valid_requests();
        let (rpc, bytes) = &requests[pick % requests.len()];
        let mutated = mutate(bytes.clone(), &edits);
        answered(*rpc, &mutated)?;
        answered(Rpc::ALL[other % Rpc::ALL.len()], &mutated)?;
    }
}
