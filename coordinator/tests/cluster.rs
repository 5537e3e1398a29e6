//! The cluster with real processes on 127.0.0.1: a coordinator, workers and the CLI client,
//! all the `vcp` binary. Ports are chosen by the kernel (`--listen 127.0.0.1:0`) and read from
//! `--address-file`; every wait polls with a bounded timeout; every child is killed on drop.

mod common;

use assert_cmd::Command;
use common::example;
use predicates::prelude::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

const TIMEOUT: Duration = Duration::from_secs(60);

fn vcp_path() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_vcp"))
}

/// A client command with a bounded run time.
fn vcp() -> Command {
    let mut command = common::vcp();
    command
        .timeout(TIMEOUT)
        .env_remove("VCP_TOKEN")
        .env_remove("VCP_COORDINATOR");
    command
}

/// A child process killed (SIGKILL) and reaped when dropped.
struct Proc(Child);

impl Proc {
    fn spawn(args: &[&str], log: &Path) -> Proc {
        let log = std::fs::File::create(log).unwrap();
        let child = std::process::Command::new(vcp_path())
            .args(args)
            .env_remove("VCP_TOKEN")
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap();
        Proc(child)
    }

    /// `kill -9`.
    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }

    /// Waits (bounded) for the process to exit on its own; its exit code.
    fn wait_exit(&mut self) -> Option<i32> {
        let deadline = Instant::now() + TIMEOUT;
        while Instant::now() < deadline {
            if let Some(status) = self.0.try_wait().unwrap() {
                return status.code();
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        panic!("process did not exit within {TIMEOUT:?}");
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `condition` every 20 ms until it holds; panics after [`TIMEOUT`].
fn wait_until(what: &str, mut condition: impl FnMut() -> bool) {
    let deadline = Instant::now() + TIMEOUT;
    while Instant::now() < deadline {
        if condition() {
            return;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    panic!("timed out waiting for {what}");
}

struct Coordinator {
    proc: Proc,
    url: String,
    address: String,
    /// Its stderr (RUST_LOG=info).
    log: PathBuf,
}

/// Starts a coordinator on `listen` (port 0: any) over `data_dir`; waits for its address.
/// A coordinator on a free loopback port, keeping its data in `dir/data`.
fn coordinator_in(dir: &Path, extra: &[&str]) -> Coordinator {
    start_coordinator(dir, &dir.join("data"), "127.0.0.1:0", extra)
}

fn start_coordinator(dir: &Path, data_dir: &Path, listen: &str, extra: &[&str]) -> Coordinator {
    let address_file = dir.join(format!("address-{}", rand_suffix()));
    let mut args = vec![
        "coordinator",
        "--listen",
        listen,
        "--data-dir",
        data_dir.to_str().unwrap(),
        "--address-file",
        address_file.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let log = dir.join(format!("coordinator-{}.log", rand_suffix()));
    let mut proc = Proc::spawn(&args, &log);
    wait_until("the coordinator's address file", || {
        if let Ok(Some(status)) = proc.0.try_wait() {
            panic!(
                "the coordinator exited ({status}): {}",
                std::fs::read_to_string(&log).unwrap_or_default()
            );
        }
        address_file.exists()
    });
    let address = std::fs::read_to_string(&address_file).unwrap();
    Coordinator {
        proc,
        url: format!("http://{address}"),
        address,
        log,
    }
}

fn rand_suffix() -> String {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    format!(
        "{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    )
}

fn start_worker(dir: &Path, url: &str, threads: &str, extra: &[&str]) -> Proc {
    let mut args = vec!["worker", "--coordinator", url, "--threads", threads];
    args.extend_from_slice(extra);
    Proc::spawn(&args, &dir.join(format!("worker-{}.log", rand_suffix())))
}

/// A small extra-trees job whose model bytes come entirely from tasks.
/// A forest job of tree tops and subtrees (`split_depth = 2`): many small tasks.
fn forest_job(dir: &Path, rows: usize, trees: usize) -> PathBuf {
    forest_job_with(dir, rows, trees, "split_depth = 2")
}

/// A forest job with these `[forest]` keys (one task per tree without `split_depth`).
fn forest_job_with(dir: &Path, rows: usize, trees: usize, forest_keys: &str) -> PathBuf {
    let path = dir.join(format!(
        "forest-{rows}-{trees}-{}.toml",
        blake3::hash(forest_keys.as_bytes()).to_hex()[..8].to_owned()
    ));
    std::fs::write(
        &path,
        format!(
            r#"
name = "forest"
kind = "extra-trees"
seed = 11

[data.synthetic]
generator = "friedman1"
rows = {rows}
test_rows = 100

[forest]
n_trees = {trees}
{forest_keys}
"#
        ),
    )
    .unwrap();
    path
}

fn run_locally(job: &Path, out: &Path) {
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(out)
        .arg(job)
        .assert()
        .success();
}

fn submit(url: &str, job: &Path, extra: &[&str]) -> String {
    let output = vcp()
        .args(["submit", "--coordinator", url])
        .args(extra)
        .arg(job)
        .assert()
        .success();
    String::from_utf8(output.get_output().stdout.clone())
        .unwrap()
        .lines()
        .next()
        .unwrap()
        .to_owned()
}

/// `vcp submit` of `job` must fail with exit code 2, an error that says every one of `says`
/// (and no panic), and nothing submitted.
fn refused_at_submit(url: &str, job: &Path, says: &[&str]) {
    let refused = vcp()
        .args(["submit", "--coordinator", url])
        .arg(job)
        .assert()
        .code(2);
    let error = String::from_utf8_lossy(&refused.get_output().stderr).into_owned();
    for phrase in says {
        assert!(
            error.contains(phrase),
            "the error must say {phrase:?}: {error}"
        );
    }
    assert!(!error.contains("panicked"), "{error}");
    let listed = vcp()
        .args(["status", "--json", "--coordinator", url])
        .assert()
        .success();
    let jobs: serde_json::Value = serde_json::from_slice(&listed.get_output().stdout).unwrap();
    assert_eq!(jobs, serde_json::json!([]), "nothing was submitted");
}

fn status(url: &str, job: &str, extra: &[&str]) -> serde_json::Value {
    let output = vcp()
        .args(["status", "--json", "--coordinator", url, job])
        .args(extra)
        .assert()
        .success();
    serde_json::from_slice(&output.get_output().stdout).unwrap()
}

fn watch_until_success(url: &str, job: &str, extra: &[&str]) {
    vcp()
        .args(["watch", "--coordinator", url, job])
        .args(extra)
        .assert()
        .success();
}

fn fetch_result(url: &str, job: &str, out: &Path, extra: &[&str]) {
    vcp()
        .args(["result", "--coordinator", url, job, "-o"])
        .arg(out)
        .args(extra)
        .assert()
        .success();
}

/// `vcp result` of `job` into `dir/into` gives the `model.bin` that `vcp run` wrote into
/// `dir/local`, byte for byte.
fn fetched_model_is_local(url: &str, job: &str, dir: &Path, into: &str, extra: &[&str]) {
    fetch_result(url, job, &dir.join(into), extra);
    same_file(&dir.join("local"), &dir.join(into), "model.bin");
}

fn same_file(a: &Path, b: &Path, name: &str) {
    let left = std::fs::read(a.join(name)).unwrap();
    let right = std::fs::read(b.join(name)).unwrap();
    assert!(
        left == right,
        "{name} differs between {} and {}",
        a.display(),
        b.display()
    );
}

fn report_evaluation(dir: &Path) -> serde_json::Value {
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap()).unwrap();
    report["evaluation"].clone()
}

#[test]
fn cluster_commands_have_help() {
    for sub in [
        "coordinator",
        "worker",
        "submit",
        "status",
        "watch",
        "cancel",
        "result",
        "workers",
    ] {
        vcp().args([sub, "--help"]).assert().success();
    }
}

#[test]
fn three_workers_give_the_model_bytes_of_vcp_run() {
    let dir = tempfile::tempdir().unwrap();
    // Tree tops and subtrees; whole trees, each with the leaves that score it.
    let forest = blob_forest_job(dir.path(), 12);
    let trees = forest_job_with(dir.path(), 3000, 24, "");
    let grid = example("gridworld-q-learning.toml");
    run_locally(&forest, &dir.path().join("local-forest"));
    run_locally(&trees, &dir.path().join("local-trees"));
    run_locally(&grid, &dir.path().join("local-grid"));

    let coordinator = coordinator_in(dir.path(), &[]);
    let _workers: Vec<Proc> = (0..3)
        .map(|_| {
            start_worker(
                dir.path(),
                &coordinator.url,
                "1",
                &["--listen", "127.0.0.1:0"],
            )
        })
        .collect();
    let forest_id = submit(&coordinator.url, &forest, &["--watch"]);
    let trees_id = submit(&coordinator.url, &trees, &["--watch"]);
    let grid_id = submit(&coordinator.url, &grid, &["--watch"]);
    fetch_result(
        &coordinator.url,
        &forest_id,
        &dir.path().join("cluster-forest"),
        &[],
    );
    fetch_result(
        &coordinator.url,
        &trees_id,
        &dir.path().join("cluster-trees"),
        &[],
    );
    fetch_result(
        &coordinator.url,
        &grid_id,
        &dir.path().join("cluster-grid"),
        &[],
    );

    for (local, cluster) in [
        ("local-forest", "cluster-forest"),
        ("local-trees", "cluster-trees"),
    ] {
        for file in ["model.bin", "job.toml"] {
            same_file(&dir.path().join(local), &dir.path().join(cluster), file);
        }
    }
    // The scores are the same whoever finds the leaves (the tree tasks, or the coordinator
    // for assembled trees).
    let scores = |dir: &Path| {
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(dir.join("report.json")).unwrap())
                .unwrap();
        (
            report["training_score"].clone(),
            report["test_score"].clone(),
        )
    };
    assert_eq!(
        scores(&dir.path().join("local-forest")),
        scores(&dir.path().join("cluster-forest"))
    );
    let (training, test) = scores(&dir.path().join("cluster-trees"));
    assert!(training.as_f64().unwrap() > 0.99, "{training}");
    assert!(test.as_f64().unwrap() > 0.3, "{test}");
    assert_eq!((training, test), scores(&dir.path().join("local-trees")));
    // A finished job says how long its tasks kept workers busy, and the rest of its wall time.
    let finished = status(&coordinator.url, &forest_id, &[]);
    let busy = finished["task_busy_seconds"].as_f64().unwrap();
    let wall = finished["wall_seconds"].as_f64().unwrap();
    let outside = finished["outside_tasks_fraction"].as_f64().unwrap();
    assert!(busy > 0.0, "{finished}");
    assert!(wall >= 0.0 && (0.0..=1.0).contains(&outside), "{finished}");
    for file in [
        "model.json",
        "q_table.csv",
        "policy.txt",
        "learning_curve.csv",
        "job.toml",
    ] {
        same_file(
            &dir.path().join("local-grid"),
            &dir.path().join("cluster-grid"),
            file,
        );
    }
    assert_eq!(
        report_evaluation(&dir.path().join("local-grid")),
        report_evaluation(&dir.path().join("cluster-grid")),
        "the evaluation (run as tasks on the workers) differs"
    );
    vcp()
        .args(["workers", "--coordinator", &coordinator.url])
        .assert()
        .success()
        .stdout(predicate::str::contains("THREADS"));
}

#[test]
fn a_worker_killed_mid_job_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let forest = forest_job(dir.path(), 1500, 40);
    run_locally(&forest, &dir.path().join("local"));
    let coordinator = coordinator_in(dir.path(), &["--lease-ms", "300"]);
    // The victim works alone at first, so the job cannot finish without the others; it serves
    // its pieces, so the survivors are told to fetch from a dead peer first.
    let listen = ["--listen", "127.0.0.1:0"];
    let mut victim = start_worker(dir.path(), &coordinator.url, "1", &listen);
    let job = submit(&coordinator.url, &forest, &[]);
    wait_until("the victim finishing two tasks", || {
        status(&coordinator.url, &job, &[])["tasks_done"]
            .as_u64()
            .unwrap_or(0)
            >= 2
    });
    victim.kill();
    let after_kill = status(&coordinator.url, &job, &[]);
    assert_eq!(after_kill["state"], "running", "{after_kill}");
    let _survivors: Vec<Proc> = (0..2)
        .map(|_| start_worker(dir.path(), &coordinator.url, "1", &listen))
        .collect();
    watch_until_success(&coordinator.url, &job, &[]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
}

#[test]
fn a_coordinator_killed_and_restarted_resumes_with_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    // Whole trees, so the killed coordinator was writing `model.bin` tree by tree.
    let forest = forest_job_with(dir.path(), 6000, 60, "");
    run_locally(&forest, &dir.path().join("local"));
    let data = dir.path().join("data");
    let mut first = start_coordinator(dir.path(), &data, "127.0.0.1:0", &["--lease-ms", "500"]);
    let _worker = start_worker(dir.path(), &first.url, "1", &[]);
    let job = submit(&first.url, &forest, &[]);
    let mut done_before_kill = 0;
    wait_until("two finished tasks", || {
        done_before_kill = status(&first.url, &job, &[])["tasks_done"]
            .as_u64()
            .unwrap_or(0);
        done_before_kill >= 2
    });
    first.proc.kill();
    // Same address, so the running worker finds the new coordinator by itself.
    let second = start_coordinator(dir.path(), &data, &first.address, &["--lease-ms", "500"]);
    watch_until_success(&second.url, &job, &[]);
    let finished = status(&second.url, &job, &[]);
    assert!(
        finished["tasks_cached"].as_u64().unwrap() >= done_before_kill,
        "tasks finished before the kill were run again: {finished}"
    );
    fetched_model_is_local(&second.url, &job, dir.path(), "cluster", &[]);
    // The half-written model of the killed coordinator is gone from its blob directory.
    let mut partial = Vec::new();
    let mut folders = vec![data.join("blobs")];
    while let Some(folder) = folders.pop() {
        for entry in std::fs::read_dir(&folder).unwrap() {
            let path = entry.unwrap().path();
            if path.is_dir() {
                folders.push(path);
            } else if path.to_string_lossy().ends_with(".partial") {
                partial.push(path);
            }
        }
    }
    assert!(partial.is_empty(), "{partial:?}");
}

#[test]
fn a_wrong_token_is_refused_for_workers_and_clients() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "right-token\n").unwrap();
    let coordinator = coordinator_in(dir.path(), &["--token-file", token_file.to_str().unwrap()]);
    let mut worker = start_worker(dir.path(), &coordinator.url, "1", &["--token", "wrong"]);
    assert_eq!(
        worker.wait_exit(),
        Some(2),
        "a refused worker exits with code 2"
    );
    let mut anonymous = start_worker(dir.path(), &coordinator.url, "1", &[]);
    assert_eq!(anonymous.wait_exit(), Some(2));
    vcp()
        .args([
            "status",
            "--coordinator",
            &coordinator.url,
            "--token",
            "wrong",
        ])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("wrong token"));
    vcp()
        .args(["status", "--coordinator", &coordinator.url])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("requires a token"));
    // The right token, from the environment variable, works.
    vcp()
        .args(["status", "--coordinator", &coordinator.url])
        .env("VCP_TOKEN", "right-token")
        .assert()
        .success();
}

#[test]
fn a_malformed_job_is_refused_at_submit_with_the_error_shown() {
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    let text = std::fs::read_to_string(forest_job(dir.path(), 100, 2))
        .unwrap()
        .replace("n_trees", "n_treez");
    let job = dir.path().join("typo.toml");
    std::fs::write(&job, text).unwrap();
    refused_at_submit(&coordinator.url, &job, &["typo.toml", "n_treez"]);
}

#[test]
fn a_coordinator_refuses_a_job_beyond_its_memory_budget_with_the_estimate_and_the_flag() {
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &["--memory-mb", "8"]);
    // The small visual gridworld needs a few tens of MiB: more than 8.
    refused_at_submit(
        &coordinator.url,
        &example("visual-gridworld-small.toml"),
        &[
            "needs about",
            "budget of 8 MiB",
            "vcp coordinator --memory-mb",
            "rlvc.interactions = 1000",
        ],
    );
}

#[test]
fn a_worker_refuses_a_task_beyond_its_memory_budget_and_the_job_fails_saying_so() {
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &["--retry-budget", "2"]);
    // 20,000 rows × 11 columns: a learning set of about 900 kB, which a tree task holds
    // encoded and decoded, beyond a budget of 1 MiB.
    let job = submit(
        &coordinator.url,
        &forest_job_with(dir.path(), 20_000, 1, ""),
        &[],
    );
    let mut worker = start_worker(dir.path(), &coordinator.url, "1", &["--memory-mb", "1"]);
    vcp()
        .args(["watch", "--coordinator", &coordinator.url, &job])
        .assert()
        .code(1);
    let after = status(&coordinator.url, &job, &[]);
    assert_eq!(after["state"], "failed", "{after}");
    let message = after["message"].as_str().unwrap();
    for part in [
        "needs about",
        "budget of 1 MiB",
        "vcp worker --memory-mb",
        "failed 2 times",
    ] {
        assert!(message.contains(part), "{part:?} in {message}");
    }
    // Refusing the task did not stop the worker.
    assert_eq!(worker.0.try_wait().unwrap(), None, "the worker exited");
}

/// The coordinator validates what reaches it too (a client need not be `vcp`), and refuses
/// other protocol versions; health needs no token.
#[test]
fn the_coordinator_refuses_bad_requests_with_clear_statuses() {
    use vcp_proto::v1::client_service_client::ClientServiceClient;
    use vcp_proto::v1::{GetJobRequest, SubmitJobRequest};
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &["--token", "t"]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(coordinator.url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
        let serving = health
            .check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(
            serving.status,
            tonic_health::pb::health_check_response::ServingStatus::Serving as i32
        );

        let token = vcp_proto::connect::BearerToken::new(Some("t")).unwrap();
        let mut client = ClientServiceClient::with_interceptor(channel, token);
        let refused = client
            .submit_job(SubmitJobRequest {
                protocol_version: vcp_proto::PROTOCOL_VERSION,
                job_text: String::new(),
                resolved_job: "name = \"x\"\nkind = \"extra-trees\"\nseed = 1\nbogus = 2\n".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::InvalidArgument);
        assert!(refused.message().contains("bogus"), "{}", refused.message());
        let refused = client
            .get_job(GetJobRequest {
                protocol_version: 99,
                job_id: "job-1".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::FailedPrecondition);
        let refused = client
            .get_job(GetJobRequest {
                protocol_version: vcp_proto::PROTOCOL_VERSION,
                job_id: "job-404".into(),
            })
            .await
            .unwrap_err();
        assert_eq!(refused.code(), tonic::Code::NotFound);
    });
}

/// A new certificate authority: its certificate (PEM) and what signs with it.
fn certificate_authority() -> (String, rcgen::Issuer<'static, rcgen::KeyPair>) {
    let key = rcgen::KeyPair::generate().unwrap();
    let mut params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    let pem = params.self_signed(&key).unwrap().pem();
    (pem, rcgen::Issuer::new(params, key))
}

/// A certificate for `name` signed by `issuer`, and its key, both PEM.
fn signed_certificate(issuer: &rcgen::Issuer<'_, rcgen::KeyPair>, name: &str) -> (String, String) {
    let key = rcgen::KeyPair::generate().unwrap();
    let certificate = rcgen::CertificateParams::new(vec![name.to_owned()])
        .unwrap()
        .signed_by(&key, issuer)
        .unwrap();
    (certificate.pem(), key.serialize_pem())
}

#[test]
fn mutual_tls_lets_certified_nodes_in_and_keeps_others_out() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: String| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_owned()
    };
    // A CA, a server certificate for "localhost" and a client certificate, both signed by it.
    let (ca_pem, issuer) = certificate_authority();
    let ca = write("ca.pem", ca_pem);
    let (server_cert, server_key) = signed_certificate(&issuer, "localhost");
    let server_pem = write("server.pem", server_cert);
    let server_key_pem = write("server.key", server_key);
    let (client_cert, client_key) = signed_certificate(&issuer, "worker");
    let client_pem = write("client.pem", client_cert);
    let client_key_pem = write("client.key", client_key);

    let coordinator = coordinator_in(
        dir.path(),
        &[
            "--tls-cert",
            &server_pem,
            "--tls-key",
            &server_key_pem,
            "--tls-client-ca",
            &ca,
        ],
    );
    let url = format!("https://{}", coordinator.address);
    let tls = [
        "--tls-ca",
        &ca,
        "--tls-domain",
        "localhost",
        "--tls-cert",
        &client_pem,
        "--tls-key",
        &client_key_pem,
    ];
    let forest = forest_job(dir.path(), 100, 3);
    run_locally(&forest, &dir.path().join("local"));
    let _worker = start_worker(dir.path(), &url, "2", &tls);
    let job = submit(&url, &forest, &[&["--watch"], &tls[..]].concat());
    fetched_model_is_local(&url, &job, dir.path(), "cluster", &tls);
    // Each TLS mistake is told for what it is, as a usage error (exit code 2).
    let (foreign_ca_pem, foreign_issuer) = certificate_authority();
    let foreign_ca = write("foreign-ca.pem", foreign_ca_pem);
    let (stranger_cert, stranger_key) = signed_certificate(&foreign_issuer, "worker");
    let stranger_pem = write("stranger.pem", stranger_cert);
    let stranger_key_pem = write("stranger.key", stranger_key);
    let foreign_identity = [
        &tls[..4],
        &["--tls-cert", &stranger_pem, "--tls-key", &stranger_key_pem],
    ]
    .concat();
    let unknown_ca = [&["--tls-ca", foreign_ca.as_str()], &tls[2..]].concat();
    let wrong_host = [&tls[..2], &["--tls-domain", "elsewhere"], &tls[4..]].concat();
    for (args, expected) in [
        (tls[..4].to_vec(), "requires a client certificate"),
        (
            foreign_identity,
            "does not accept this node's client certificate",
        ),
        (unknown_ca, "not signed by the CA given with --tls-ca"),
        (wrong_host, "not valid for the host name"),
    ] {
        vcp()
            .args(["status", "--coordinator", &url])
            .args(&args)
            .assert()
            .code(2)
            .stderr(predicate::str::contains(expected));
        // A worker set up so exits with the same words instead of retrying forever.
        let mut worker = start_worker(dir.path(), &url, "1", &args);
        assert_eq!(worker.wait_exit(), Some(2), "{expected}");
    }
}

#[test]
fn a_cancelled_job_stops_and_stays_cancelled() {
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    // No worker yet: the job's tasks wait in the queue.
    let job = submit(&coordinator.url, &forest_job(dir.path(), 200, 8), &[]);
    wait_until("the job's tasks being queued", || {
        status(&coordinator.url, &job, &[])["tasks_total"]
            .as_u64()
            .unwrap_or(0)
            > 0
    });
    vcp()
        .args(["cancel", "--coordinator", &coordinator.url, &job])
        .assert()
        .success()
        .stdout(predicate::str::contains("cancelled"));
    let _worker = start_worker(dir.path(), &coordinator.url, "1", &[]);
    vcp()
        .args(["watch", "--coordinator", &coordinator.url, &job])
        .assert()
        .code(1)
        .stderr(predicate::str::contains("cancelled"));
    let after = status(&coordinator.url, &job, &[]);
    assert_eq!(after["state"], "cancelled", "{after}");
    assert_eq!(
        after["tasks_done"], 0,
        "no task of a cancelled job runs: {after}"
    );
    vcp()
        .args(["result", "--coordinator", &coordinator.url, &job, "-o"])
        .arg(dir.path().join("out"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("cancelled"));
}

#[test]
fn a_worker_stopped_with_sigterm_finishes_its_task_and_exits_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let forest = forest_job(dir.path(), 1500, 40);
    run_locally(&forest, &dir.path().join("local"));
    // A short lease: a task handed out in a pull that the stop interrupted comes back soon.
    let coordinator = coordinator_in(dir.path(), &["--lease-ms", "500"]);
    let mut stopping = start_worker(dir.path(), &coordinator.url, "1", &[]);
    let job = submit(&coordinator.url, &forest, &[]);
    wait_until("a first finished task", || {
        status(&coordinator.url, &job, &[])["tasks_done"]
            .as_u64()
            .unwrap_or(0)
            >= 1
    });
    let sigterm = std::process::Command::new("kill")
        .args(["-TERM", &stopping.0.id().to_string()])
        .status()
        .unwrap();
    assert!(sigterm.success());
    assert_eq!(stopping.wait_exit(), Some(0), "SIGTERM is a clean stop");
    // It left: the coordinator forgot it at once (not three lease times later) and holds
    // none of its leases.
    let workers = workers_by_name(&coordinator.url);
    assert!(workers.is_empty(), "{workers:?}");
    let _next = start_worker(dir.path(), &coordinator.url, "2", &[]);
    watch_until_success(&coordinator.url, &job, &[]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
}

/// Runs `job` with `vcp run` into `dir/local`, and on a coordinator with two one-thread
/// workers with its result fetched into `dir/cluster`.
fn run_here_and_on_two_workers(dir: &Path, job: &Path) {
    run_here_and_on_workers(dir, job, 2);
}

/// [`run_here_and_on_two_workers`] with `workers` one-thread workers.
fn run_here_and_on_workers(dir: &Path, job: &Path, workers: usize) {
    run_locally(job, &dir.join("local"));
    let coordinator = start_coordinator(dir, &dir.join("data"), "127.0.0.1:0", &[]);
    let _workers: Vec<Proc> = (0..workers)
        .map(|_| start_worker(dir, &coordinator.url, "1", &[]))
        .collect();
    let id = submit(&coordinator.url, job, &["--watch"]);
    fetch_result(&coordinator.url, &id, &dir.join("cluster"), &[]);
}

#[test]
fn an_rlvc_job_gives_the_model_bytes_of_vcp_run() {
    let dir = tempfile::tempdir().unwrap();
    let job = example("binary-gridworld.toml");
    run_here_and_on_two_workers(dir.path(), &job);
    for file in ["model.json", "job.toml"] {
        same_file(&dir.path().join("local"), &dir.path().join("cluster"), file);
    }
}

#[test]
fn an_rlvc_job_with_composites_gives_the_model_bytes_of_vcp_run_on_three_workers() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("composites.toml");
    // Local descriptors alone (no colour layout, no grid fill-in) and few interactions: the
    // last stage finds no significant descriptor and scores composites.
    std::fs::write(
        &job,
        "name = \"composites\"\nkind = \"rlvc\"\nseed = 2\n\
         [task.visual-gridworld]\npreset = \"small\"\nphoto = \"chelsea\"\nview = 64\n\
         [rlvc]\ninteractions = 150\nmax_episode_steps = 20\ntest = \"f-test\"\n\
         exploration = \"balanced\"\nmax_stages = 40\ncandidates_per_task = 40\n\
         composites = true\ncomposite_pairs = 60\n\
         [rlvc.features]\nmax_keypoints = 30\n[rlvc.features.dense]\nfill_below = 0\n\
         [rlvc.features.appearance]\nenabled = false\n\
         [evaluation]\nepisodes = 4\nmax_steps = 30\nduring_learning = false\n",
    )
    .unwrap();
    run_here_and_on_workers(dir.path(), &job, 3);
    for file in ["model.json", "job.toml"] {
        same_file(&dir.path().join("local"), &dir.path().join("cluster"), file);
    }
    let composites_per_stage = |run: &str| -> Vec<usize> {
        let csv = std::fs::read_to_string(dir.path().join(run).join("stages.csv")).unwrap();
        let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
        let column = header.iter().position(|&c| c == "composites").unwrap();
        csv.lines()
            .skip(1)
            .map(|row| row.split(',').nth(column).unwrap().parse().unwrap())
            .collect()
    };
    let drawn = composites_per_stage("local");
    assert!(
        drawn.iter().sum::<usize>() > 0,
        "no composite scored: {drawn:?}"
    );
    assert_eq!(drawn, composites_per_stage("cluster"));
}

#[test]
fn an_rljc_job_gives_the_model_bytes_of_vcp_run_on_three_workers() {
    // The thesis's single first class, then a first cut into force parts with perceptual
    // splits shared by each region's parts.
    for extra in [
        "",
        "initial_action_parts = [4]\nshared_percept_splits = true\n",
    ] {
        let dir = tempfile::tempdir().unwrap();
        let job = dir.path().join("rljc.toml");
        std::fs::write(
            &job,
            format!(
                "name = \"rljc\"\nkind = \"rljc\"\nseed = 3\n\
                 [task.car-on-the-hill]\nobservation = \"state\"\nforces = \"continuous\"\n\
                 [rljc]\ninteractions = 1500\nmax_episode_steps = 50\nmax_stages = 6\n\
                 candidates_per_task = 8\n{extra}[evaluation]\nepisodes = 4\nmax_steps = 50\n"
            ),
        )
        .unwrap();
        run_here_and_on_workers(dir.path(), &job, 3);
        for file in ["model.json", "job.toml"] {
            same_file(&dir.path().join("local"), &dir.path().join("cluster"), file);
        }
        let model = std::fs::read_to_string(dir.path().join("local/model.json")).unwrap();
        assert!(
            model.contains("action-below"),
            "the model splits on the force: {model}"
        );
        assert!(
            model.contains("\"percept\""),
            "the model splits on the state: {model}"
        );
        // Car-on-the-hill's grid score, beside the reference optimum's.
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join("local/report.json")).unwrap(),
        )
        .unwrap();
        for key in ["grid", "reference_grid"] {
            assert_eq!(report[key]["starts"], 289, "{key}: {report}");
        }
        let text = std::fs::read_to_string(dir.path().join("local/report.txt")).unwrap();
        assert!(
            text.contains("\nscore      J = ")
                && text.contains("\nreference  the task's reference policy"),
            "{text}"
        );
    }
}

/// `vcp workers --json`, keyed by worker name.
fn workers_by_name(url: &str) -> std::collections::HashMap<String, serde_json::Value> {
    let output = vcp()
        .args(["workers", "--json", "--coordinator", url])
        .assert()
        .success();
    let list: Vec<serde_json::Value> = serde_json::from_slice(&output.get_output().stdout).unwrap();
    list.into_iter()
        .map(|w| (w["name"].as_str().unwrap().to_owned(), w))
        .collect()
}

fn count(worker: &serde_json::Value, field: &str) -> u64 {
    worker[field]
        .as_u64()
        .unwrap_or_else(|| panic!("{field} in {worker}"))
}

/// A forest job over a learning set large enough to travel as a blob (about 100 kB).
fn blob_forest_job(dir: &Path, trees: usize) -> PathBuf {
    forest_job(dir, 2000, trees)
}

#[test]
fn a_worker_fetches_the_learning_set_from_a_peer_that_holds_it() {
    let dir = tempfile::tempdir().unwrap();
    // Shallow trees: the forests the scoring tasks read stay inline (under 16 KiB), so the only
    // blob is the learning set.
    let first = forest_job_with(dir.path(), 2000, 4, "split_depth = 2\nmax_depth = 4");
    // Same seed and data, more trees: new tasks over the same learning set.
    let second = forest_job_with(dir.path(), 2000, 10, "split_depth = 2\nmax_depth = 4");
    run_locally(&second, &dir.path().join("local"));
    let coordinator = coordinator_in(dir.path(), &[]);
    let listen = ["--listen", "127.0.0.1:0"];
    let _seed = start_worker(
        dir.path(),
        &coordinator.url,
        "1",
        &[&listen[..], &["--name", "seed"]].concat(),
    );
    submit(&coordinator.url, &first, &["--watch"]);
    let before = workers_by_name(&coordinator.url);
    let blob_bytes = count(&before["seed"], "piece_bytes_from_coordinator");
    assert!(
        blob_bytes > 0,
        "the first worker got the blob from the coordinator"
    );
    assert_eq!(count(&before["seed"], "blobs_held"), 0, "the batch ended");

    let _leecher = start_worker(
        dir.path(),
        &coordinator.url,
        "1",
        &[&listen[..], &["--name", "leecher"]].concat(),
    );
    wait_until("the second worker registering", || {
        workers_by_name(&coordinator.url).contains_key("leecher")
    });
    let job = submit(&coordinator.url, &second, &["--watch"]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
    let after = workers_by_name(&coordinator.url);
    let leecher = &after["leecher"];
    assert!(count(leecher, "completed") > 0, "{leecher}");
    assert_eq!(
        count(leecher, "piece_bytes_from_peers"),
        blob_bytes,
        "{leecher}"
    );
    assert_eq!(
        count(leecher, "piece_bytes_from_coordinator"),
        0,
        "{leecher}"
    );
    assert_eq!(
        count(&after["seed"], "piece_bytes_from_coordinator"),
        blob_bytes,
        "the first worker already held the blob"
    );
    // The coordinator uploaded the blob once, whatever the number of workers.
    vcp()
        .args(["workers", "--coordinator", &coordinator.url])
        .assert()
        .success()
        .stdout(predicate::str::contains(format!(
            "piece bytes: {blob_bytes} served by the coordinator, {blob_bytes} fetched from peers"
        )));
}

/// The coordinator's own count of piece bytes it served (`vcp workers`' summary line).
fn coordinator_served_bytes(url: &str) -> u64 {
    let output = vcp()
        .args(["workers", "--coordinator", url])
        .assert()
        .success();
    let text = String::from_utf8(output.get_output().stdout.clone()).unwrap();
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("piece bytes: "))
        .unwrap_or_else(|| panic!("no piece bytes line in {text}"));
    line.split(' ').next().unwrap().parse().unwrap()
}

/// Four workers started as peers, all asking for a learning set of several pieces at once: the
/// coordinator seeds each piece about once and the workers pass the rest among themselves, so
/// it serves less than twice the set (plain download: four times), and the model is still
/// `vcp run`'s.
#[test]
fn four_peer_workers_take_the_learning_set_mostly_from_each_other() {
    let dir = tempfile::tempdir().unwrap();
    // About 6 MiB of rows (1 MiB pieces); shallow trees keep every other input inline.
    let job = forest_job_with(dir.path(), 120_000, 8, "split_depth = 2\nmax_depth = 4");
    run_locally(&job, &dir.path().join("local"));
    let coordinator = start_coordinator(dir.path(), &dir.path().join("data"), "127.0.0.1:0", &[]);
    let names = ["p1", "p2", "p3", "p4"];
    let _workers: Vec<Proc> = names
        .iter()
        .map(|name| {
            start_worker(
                dir.path(),
                &coordinator.url,
                "1",
                &["--listen", "127.0.0.1:0", "--name", name],
            )
        })
        .collect();
    wait_until("four workers registering", || {
        workers_by_name(&coordinator.url).len() == names.len()
    });
    let id = submit(&coordinator.url, &job, &["--watch"]);
    fetched_model_is_local(&coordinator.url, &id, dir.path(), "cluster", &[]);
    let workers = workers_by_name(&coordinator.url);
    let fetched = |w: &serde_json::Value| {
        count(w, "piece_bytes_from_peers") + count(w, "piece_bytes_from_coordinator")
    };
    // Every worker that fetched got the whole set once: that is its size.
    let set_bytes = workers.values().map(fetched).max().unwrap();
    assert!(
        set_bytes > 4 << 20,
        "the learning set spans pieces: {set_bytes} bytes"
    );
    let fetchers = workers.values().filter(|w| fetched(w) > 0).count();
    assert!(fetchers >= 3, "most workers fetched the set: {workers:?}");
    let served = coordinator_served_bytes(&coordinator.url);
    assert!(
        served < 2 * set_bytes,
        "the coordinator served {served} bytes for a set of {set_bytes} to {fetchers} workers: {workers:?}"
    );
}

mod fake_peer {
    //! A peer that proxies the coordinator's pieces with one bit flipped.
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};
    use tonic::{Request, Response, Status};
    use vcp_proto::v1::piece_service_client::PieceServiceClient;
    use vcp_proto::v1::piece_service_server::PieceService;
    use vcp_proto::v1::{GetManifestReply, GetManifestRequest, GetPieceReply, GetPieceRequest};

    pub struct CorruptPeer {
        pub coordinator: PieceServiceClient<tonic::transport::Channel>,
        pub served: Arc<AtomicU64>,
    }

    #[tonic::async_trait]
    impl PieceService for CorruptPeer {
        async fn get_manifest(
            &self,
            request: Request<GetManifestRequest>,
        ) -> Result<Response<GetManifestReply>, Status> {
            self.coordinator
                .clone()
                .get_manifest(request.into_inner())
                .await
        }

        async fn get_piece(
            &self,
            request: Request<GetPieceRequest>,
        ) -> Result<Response<GetPieceReply>, Status> {
            let mut reply = self
                .coordinator
                .clone()
                .get_piece(request.into_inner())
                .await?
                .into_inner();
            reply.data[7] ^= 0x20;
            self.served.fetch_add(1, Ordering::SeqCst);
            Ok(Response::new(reply))
        }
    }
}

/// A peer that serves a corrupt piece: the worker throws it away, gets the piece from the
/// coordinator, the tracker counts the bad peer, and the model is still `vcp run`'s. The piece
/// service refuses malformed requests with clear statuses on the way.
#[test]
fn a_corrupt_piece_from_a_peer_is_thrown_away_and_fetched_again() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicU64, Ordering};
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::piece_service_client::PieceServiceClient;
    use vcp_proto::v1::piece_service_server::PieceServiceServer;
    use vcp_proto::v1::worker_service_client::WorkerServiceClient;
    use vcp_proto::v1::{
        AnnouncePiecesRequest, GetManifestRequest, GetPieceRequest, LocatePiecesRequest,
        TaskFailure, task_result::Outcome,
    };

    let dir = tempfile::tempdir().unwrap();
    let job_file = blob_forest_job(dir.path(), 6);
    run_locally(&job_file, &dir.path().join("local"));
    let coordinator = coordinator_in(dir.path(), &[]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let served = Arc::new(AtomicU64::new(0));
    let (fake_id, job) = runtime.block_on(async {
        let channel = tonic::transport::Endpoint::from_shared(coordinator.url.clone())
            .unwrap()
            .connect()
            .await
            .unwrap();
        let pieces = PieceServiceClient::new(channel.clone());
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let fake_url = format!("http://{}", listener.local_addr().unwrap());
        let fake = fake_peer::CorruptPeer {
            coordinator: pieces.clone(),
            served: Arc::clone(&served),
        };
        tokio::spawn(
            tonic::transport::Server::builder()
                .add_service(PieceServiceServer::new(fake))
                .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
        );
        // The fake registers as a worker, takes a task to learn the blob, claims to hold all of
        // it, and hands the task back.
        let mut workers = WorkerServiceClient::new(channel);
        let registered = workers
            .register_worker(by_hand::registration("liar", 1, &fake_url))
            .await
            .unwrap()
            .into_inner();
        let fake_id = registered.worker_id;
        let secret = registered.session_secret;
        let job = submit(&coordinator.url, &job_file, &[]);
        let task = workers
            .pull_tasks(by_hand::pull(&fake_id, &secret, 1))
            .await
            .unwrap()
            .into_inner()
            .tasks
            .remove(0);
        assert_eq!(task.blobs.len(), 1, "the learning set travels as a blob");
        let blob = task.blobs[0].clone();
        let manifest = pieces
            .clone()
            .get_manifest(GetManifestRequest {
                protocol_version: PROTOCOL_VERSION,
                blob: blob.clone(),
            })
            .await
            .unwrap()
            .into_inner()
            .manifest
            .unwrap();
        workers
            .announce_pieces(AnnouncePiecesRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: fake_id.clone(),
                blob: blob.clone(),
                held: (0..manifest.pieces.len() as u32).collect(),
                session_secret: secret.clone(),
                ..Default::default()
            })
            .await
            .unwrap();
        workers
            .report_result(by_hand::report(
                &task,
                &fake_id,
                &secret,
                Outcome::Failure(TaskFailure {
                    message: "handed back by the test".into(),
                    permanent: false,
                }),
            ))
            .await
            .unwrap();

        // Malformed piece and tracker requests get statuses, not a crash.
        let piece = |blob: Vec<u8>, index: u32| {
            let mut pieces = pieces.clone();
            async move {
                pieces
                    .get_piece(GetPieceRequest {
                        protocol_version: PROTOCOL_VERSION,
                        blob,
                        index,
                    })
                    .await
                    .unwrap_err()
            }
        };
        let short = piece(vec![1; 31], 0).await;
        assert_eq!(short.code(), tonic::Code::InvalidArgument, "{short:?}");
        assert!(short.message().contains("32 bytes"), "{short:?}");
        assert_eq!(piece(vec![1; 32], 0).await.code(), tonic::Code::NotFound);
        let past = piece(blob.clone(), manifest.pieces.len() as u32).await;
        assert_eq!(past.code(), tonic::Code::OutOfRange, "{past:?}");
        let oversized = piece(vec![0; 10_000], 0).await;
        assert_eq!(oversized.code(), tonic::Code::OutOfRange, "{oversized:?}");
        let bad_announce = workers
            .announce_pieces(AnnouncePiecesRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: fake_id.clone(),
                blob: blob.clone(),
                held: vec![manifest.pieces.len() as u32],
                session_secret: secret.clone(),
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(bad_announce.code(), tonic::Code::OutOfRange);
        let stranger = workers
            .locate_pieces(LocatePiecesRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: "w-nobody".into(),
                blob: blob.clone(),
                session_secret: Vec::new(),
                want_from_coordinator: 0,
            })
            .await
            .unwrap_err();
        assert_eq!(stranger.code(), tonic::Code::NotFound);
        (fake_id, job)
    });

    let _honest = start_worker(dir.path(), &coordinator.url, "2", &["--name", "honest"]);
    watch_until_success(&coordinator.url, &job, &[]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
    assert!(served.load(Ordering::SeqCst) >= 1, "the liar was asked");
    let workers = workers_by_name(&coordinator.url);
    assert_eq!(count(&workers["liar"], "corrupt_pieces_served"), 1);
    assert_eq!(workers["liar"]["worker_id"], fake_id.as_str());
    let honest = &workers["honest"];
    assert_eq!(count(honest, "piece_bytes_from_peers"), 0, "{honest}");
    assert!(
        count(honest, "piece_bytes_from_coordinator") > 0,
        "{honest}"
    );
}

#[test]
fn a_vapi_job_gives_the_forest_bytes_of_vcp_run() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("vapi.toml");
    std::fs::write(
        &job,
        r#"
name = "vapi-small"
kind = "vapi"
seed = 2

[task.visual-gridworld]
preset = "small"
photo = "chelsea"
view = 64

[vapi]
interactions = 300
iterations = 2
backups = 2
trees = 4
k = 11
selection_episodes = 8

[vapi.features]
max_keypoints = 40

[evaluation]
episodes = 10
max_steps = 50
"#,
    )
    .unwrap();
    run_here_and_on_two_workers(dir.path(), &job);
    for file in [
        "model.json",
        "q-action-0.forest",
        "q-action-1.forest",
        "q-action-2.forest",
        "q-action-3.forest",
    ] {
        same_file(&dir.path().join("local"), &dir.path().join("cluster"), file);
    }
}

/// A raw gRPC channel to `url`, as a hostile client holding a valid token would open it.
async fn raw_channel(url: &str) -> tonic::transport::Channel {
    tonic::transport::Endpoint::from_shared(url.to_owned())
        .unwrap()
        .connect()
        .await
        .unwrap()
}

/// The requests of a worker that a test drives by hand over the raw protocol.
mod by_hand {
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::{
        PullTasksRequest, RegisterWorkerRequest, ReportResultRequest, TaskAssignment, TaskResult,
        task_result::Outcome,
    };

    /// Registers `name` with `threads` slots, serving pieces at `piece_url` (empty: none).
    pub fn registration(name: &str, threads: u32, piece_url: &str) -> RegisterWorkerRequest {
        RegisterWorkerRequest {
            protocol_version: PROTOCOL_VERSION,
            name: name.into(),
            threads,
            task_kinds: super::builtin_task_kinds(),
            piece_url: piece_url.into(),
        }
    }

    /// Asks for up to `max_tasks` tasks, waiting up to 20 s for one.
    pub fn pull(worker_id: &str, secret: &[u8], max_tasks: u32) -> PullTasksRequest {
        PullTasksRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: worker_id.to_owned(),
            max_tasks,
            wait_ms: 20_000,
            session_secret: secret.to_vec(),
        }
    }

    /// `worker_id`'s report of `outcome` for `task`.
    pub fn report(
        task: &TaskAssignment,
        worker_id: &str,
        secret: &[u8],
        outcome: Outcome,
    ) -> ReportResultRequest {
        ReportResultRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: worker_id.to_owned(),
            session_secret: secret.to_vec(),
            result: Some(TaskResult {
                protocol_version: PROTOCOL_VERSION,
                job_id: task.job_id.clone(),
                task_id: task.task_id.clone(),
                task_hash: task.task_hash.clone(),
                execution_us: 0,
                outcome: Some(outcome),
            }),
        }
    }
}

/// Hand-made submissions naming files of the coordinator's disk (absolute paths, `..`, a
/// device): each is refused at submission, reads nothing, and stores no job. Oversized and
/// lying requests get their statuses, and the coordinator goes on serving.
#[test]
fn a_submitted_job_that_names_a_path_is_refused_and_reads_nothing() {
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::client_service_client::ClientServiceClient;
    use vcp_proto::v1::{ListJobsRequest, SubmitJobRequest};

    let dir = tempfile::tempdir().unwrap();
    // A file on the coordinator's machine that the client must not reach.
    let private = dir.path().join("private.csv");
    std::fs::write(&private, "salary,secret_column\n1,2\n3,4\n5,6\n7,8\n").unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    let forest = |data: &str| {
        format!(
            "name = \"f\"\nkind = \"extra-trees\"\nseed = 1\n[data]\n{data}\n[forest]\nn_trees = 2\n"
        )
    };
    let grid = |keys: &str| {
        format!(
            "name = \"g\"\nkind = \"q-learning\"\nseed = 1\n[task.gridworld]\n{keys}\n\
             [q_learning]\nepisodes = 10\n"
        )
    };
    let visual = |photo: &str| {
        format!(
            "name = \"v\"\nkind = \"rlvc\"\nseed = 1\n[task.visual-gridworld]\npreset = \"small\"\n\
             photo = {photo:?}\nview = 64\n"
        )
    };
    let hostile = [
        forest(&format!(
            "csv = {:?}\ntarget = \"secret_column\"",
            private.display().to_string()
        )),
        forest("csv = \"../../../../../../../../etc/passwd\"\ntarget = \"x\""),
        forest("csv = \"/etc/shadow\"\ntarget = \"x\""),
        grid("layout_file = \"/dev/zero\""),
        grid("layout_file = \"../../etc/passwd\""),
        visual("/etc/passwd"),
        visual("../../../../etc/hostname"),
    ];
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut client = ClientServiceClient::new(raw_channel(&coordinator.url).await)
            .max_encoding_message_size(128 << 20);
        for job in &hostile {
            let refused = client
                .submit_job(SubmitJobRequest {
                    protocol_version: PROTOCOL_VERSION,
                    job_text: job.clone(),
                    resolved_job: job.clone(),
                })
                .await
                .unwrap_err();
            assert_eq!(
                refused.code(),
                tonic::Code::InvalidArgument,
                "{job}: {refused:?}"
            );
            let message = refused.message();
            assert!(
                message.contains("no file path in a submitted job"),
                "{message}"
            );
            // Nothing of the file came back: not its columns, not an OS error about it.
            assert!(
                !message.contains("salary") && !message.contains("os error"),
                "{message}"
            );
        }
        // Oversized: cut off by the message limit, named.
        let huge = "#".repeat(65 << 20);
        let oversized = client
            .submit_job(SubmitJobRequest {
                protocol_version: PROTOCOL_VERSION,
                job_text: String::new(),
                resolved_job: huge,
            })
            .await
            .unwrap_err();
        assert_eq!(oversized.code(), tonic::Code::OutOfRange, "{oversized:?}");
        // Lying about the protocol, or sending nothing.
        let wrong_version = client
            .submit_job(SubmitJobRequest {
                protocol_version: 99,
                job_text: String::new(),
                resolved_job: forest("[data.synthetic]\ngenerator = \"friedman1\"\nrows = 10"),
            })
            .await
            .unwrap_err();
        assert_eq!(wrong_version.code(), tonic::Code::FailedPrecondition);
        let empty = client
            .submit_job(SubmitJobRequest {
                protocol_version: PROTOCOL_VERSION,
                ..Default::default()
            })
            .await
            .unwrap_err();
        assert_eq!(empty.code(), tonic::Code::InvalidArgument);
        // No job was stored, and the coordinator still serves.
        let jobs = client
            .list_jobs(ListJobsRequest {
                protocol_version: PROTOCOL_VERSION,
            })
            .await
            .unwrap()
            .into_inner()
            .jobs;
        assert!(jobs.is_empty(), "{jobs:?}");
    });
    // The CLI refuses an upload larger than the message limit before sending it, naming it.
    let big = dir.path().join("big.csv");
    let mut text = String::from("x,y\n");
    while text.len() < 66 << 20 {
        text.push_str("0.123456789,0.987654321\n");
    }
    std::fs::write(&big, text).unwrap();
    let job = dir.path().join("big.toml");
    std::fs::write(
        &job,
        forest("csv = \"big.csv\"\ntarget = \"y\"\nholdout = 0"),
    )
    .unwrap();
    vcp()
        .args(["submit", "--coordinator", &coordinator.url])
        .arg(&job)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("more than the 64 MiB"));
}

/// Results are bound to leases: another registered worker cannot report (or fail) a task
/// leased to someone else, nor use another worker's id; a malformed output from the lease
/// holder is refused, never stored, and the task goes to another worker, so the job still
/// gives `vcp run`'s model bytes.
#[test]
fn forged_and_malformed_results_are_refused_and_never_stored() {
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::worker_service_client::WorkerServiceClient;
    use vcp_proto::v1::{
        HeartbeatRequest, ReportResultRequest, TaskAssignment, TaskFailure, TaskResult,
        task_result::Outcome,
    };

    let dir = tempfile::tempdir().unwrap();
    let job_file = forest_job_with(dir.path(), 300, 3, "");
    run_locally(&job_file, &dir.path().join("local"));
    let coordinator = coordinator_in(dir.path(), &[]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let job = runtime.block_on(async {
        let mut workers = WorkerServiceClient::new(raw_channel(&coordinator.url).await);
        let mut register = async |name: &str| {
            let reply = workers
                .register_worker(by_hand::registration(name, 1, ""))
                .await
                .unwrap()
                .into_inner();
            assert_eq!(reply.session_secret.len(), 32);
            (reply.worker_id, reply.session_secret)
        };
        let (holder, holder_secret) = register("holder").await;
        let (forger, forger_secret) = register("forger").await;
        let job = submit(&coordinator.url, &job_file, &[]);
        let task: TaskAssignment = workers
            .pull_tasks(by_hand::pull(&holder, &holder_secret, 1))
            .await
            .unwrap()
            .into_inner()
            .tasks
            .remove(0);
        let report = |worker_id: &str, secret: &[u8], outcome: Outcome| {
            by_hand::report(&task, worker_id, secret, outcome)
        };
        let garbage = || Outcome::Output(b"not a tree at all".to_vec());
        let failure = || {
            Outcome::Failure(TaskFailure {
                message: "forged".into(),
                permanent: true,
            })
        };
        // Someone else's lease, with one's own credentials.
        for outcome in [garbage(), failure()] {
            let refused = workers
                .report_result(report(&forger, &forger_secret, outcome))
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::Aborted, "{refused:?}");
            assert!(refused.message().contains("not leased to"), "{refused:?}");
        }
        // The holder's id without its secret (ids are public: `vcp workers` lists them).
        let impostor = workers
            .report_result(report(&holder, &forger_secret, failure()))
            .await
            .unwrap_err();
        assert_eq!(
            impostor.code(),
            tonic::Code::PermissionDenied,
            "{impostor:?}"
        );
        let heartbeat = workers
            .heartbeat(HeartbeatRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: holder.clone(),
                running: 0,
                session_secret: Vec::new(),
            })
            .await
            .unwrap_err();
        assert_eq!(heartbeat.code(), tonic::Code::PermissionDenied);
        let short_hash = workers
            .report_result(ReportResultRequest {
                result: Some(TaskResult {
                    task_hash: vec![1; 31],
                    ..report(&holder, &holder_secret, garbage()).result.unwrap()
                }),
                ..report(&holder, &holder_secret, garbage())
            })
            .await
            .unwrap_err();
        assert_eq!(short_hash.code(), tonic::Code::InvalidArgument);
        // The holder's malformed output: refused, a failed attempt, the lease released.
        let malformed = workers
            .report_result(report(&holder, &holder_secret, garbage()))
            .await
            .unwrap_err();
        assert_eq!(
            malformed.code(),
            tonic::Code::InvalidArgument,
            "{malformed:?}"
        );
        assert!(
            malformed.message().contains("malformed output"),
            "{malformed:?}"
        );
        let again = workers
            .report_result(report(&holder, &holder_secret, garbage()))
            .await
            .unwrap_err();
        assert_eq!(
            again.code(),
            tonic::Code::Aborted,
            "the lease is gone: {again:?}"
        );
        job
    });
    // An honest worker finishes the job with `vcp run`'s bytes: nothing forged was used.
    let _honest = start_worker(dir.path(), &coordinator.url, "2", &[]);
    watch_until_success(&coordinator.url, &job, &[]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
    // And nothing forged was stored: the same job again takes every task from the store.
    let again = submit(&coordinator.url, &job_file, &["--watch"]);
    let done = status(&coordinator.url, &again, &[]);
    assert_eq!(done["tasks_cached"], done["tasks_total"], "{done}");
    fetched_model_is_local(&coordinator.url, &again, dir.path(), "again", &[]);
}

mod lying_coordinator {
    //! A coordinator that lies to `vcp result` about its artefacts.
    use std::pin::Pin;
    use tokio_stream::Stream;
    use tonic::{Request, Response, Status};
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::client_service_server::ClientService;
    use vcp_proto::v1::{
        Artifact, ArtifactChunk, GetArtifactRequest, GetJobRequest, JobState, JobStatus,
        ListJobsReply, ListJobsRequest, ListWorkersReply, ListWorkersRequest, SubmitJobRequest,
    };

    /// Declares `artifact` (`listed` times over), then streams `chunks` for it.
    pub struct Liar {
        pub artifact: Artifact,
        pub listed: usize,
        pub chunks: Vec<Vec<u8>>,
    }

    type Chunks = Pin<Box<dyn Stream<Item = Result<ArtifactChunk, Status>> + Send>>;
    type Statuses = Pin<Box<dyn Stream<Item = Result<JobStatus, Status>> + Send>>;

    fn refused<T>() -> Result<T, Status> {
        Err(Status::unimplemented("a liar"))
    }

    #[tonic::async_trait]
    impl ClientService for Liar {
        async fn submit_job(
            &self,
            _: Request<SubmitJobRequest>,
        ) -> Result<Response<JobStatus>, Status> {
            refused()
        }

        async fn get_job(&self, _: Request<GetJobRequest>) -> Result<Response<JobStatus>, Status> {
            Ok(Response::new(JobStatus {
                protocol_version: PROTOCOL_VERSION,
                job_id: "job-1".into(),
                state: JobState::Succeeded as i32,
                artifacts: vec![self.artifact.clone(); self.listed],
                ..Default::default()
            }))
        }

        async fn list_jobs(
            &self,
            _: Request<ListJobsRequest>,
        ) -> Result<Response<ListJobsReply>, Status> {
            refused()
        }

        type WatchJobStream = Statuses;

        async fn watch_job(
            &self,
            _: Request<GetJobRequest>,
        ) -> Result<Response<Self::WatchJobStream>, Status> {
            refused()
        }

        async fn cancel_job(
            &self,
            _: Request<GetJobRequest>,
        ) -> Result<Response<JobStatus>, Status> {
            refused()
        }

        type GetArtifactStream = Chunks;

        async fn get_artifact(
            &self,
            _: Request<GetArtifactRequest>,
        ) -> Result<Response<Self::GetArtifactStream>, Status> {
            let chunks: Vec<Result<ArtifactChunk, Status>> = self
                .chunks
                .iter()
                .map(|data| {
                    Ok(ArtifactChunk {
                        protocol_version: PROTOCOL_VERSION,
                        data: data.clone(),
                    })
                })
                .collect();
            Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
        }

        async fn list_workers(
            &self,
            _: Request<ListWorkersRequest>,
        ) -> Result<Response<ListWorkersReply>, Status> {
            refused()
        }
    }
}

/// `vcp result` trusts nothing a coordinator says: a declared size beyond any artefact, more
/// bytes than declared, bytes that do not hash to the declared BLAKE3, an escaping name and a
/// name listed twice are each refused with a message, without a panic, and leave no file behind.
#[test]
fn vcp_result_trusts_no_size_hash_or_name_a_coordinator_declares() {
    use vcp_proto::v1::Artifact;
    use vcp_proto::v1::client_service_server::ClientServiceServer;

    let mib = vec![7u8; 1 << 20];
    let hash = |bytes: &[u8]| blake3::hash(bytes).to_hex().to_string();
    let lies = [
        (
            Artifact {
                name: "model.bin".into(),
                size: 1 << 62,
                blake3: hash(b""),
            },
            vec![],
            "more than the 64 GiB",
        ),
        (
            Artifact {
                name: "model.bin".into(),
                size: 10,
                blake3: hash(&mib[..10]),
            },
            vec![mib.clone(), mib.clone(), mib.clone()],
            "more than the 10 bytes it declared",
        ),
        (
            Artifact {
                name: "model.bin".into(),
                size: mib.len() as u64,
                blake3: hash(b"something else"),
            },
            vec![mib.clone()],
            "arrived corrupt",
        ),
        (
            Artifact {
                name: "../escaped".into(),
                size: 3,
                blake3: hash(b"abc"),
            },
            vec![b"abc".to_vec()],
            "unsafe artefact name",
        ),
        (
            Artifact {
                name: "model.bin".into(),
                size: 3,
                blake3: hash(b"abc"),
            },
            vec![b"abc".to_vec()],
            "lists artefact model.bin twice",
        ),
    ];
    let dir = tempfile::tempdir().unwrap();
    let runtime = tokio::runtime::Runtime::new().unwrap();
    for (i, (artifact, chunks, expected)) in lies.into_iter().enumerate() {
        let listed = if expected.contains("twice") { 2 } else { 1 };
        let listener = runtime
            .block_on(tokio::net::TcpListener::bind("127.0.0.1:0"))
            .unwrap();
        let url = format!("http://{}", listener.local_addr().unwrap());
        let server = runtime.spawn(
            tonic::transport::Server::builder()
                .add_service(ClientServiceServer::new(lying_coordinator::Liar {
                    artifact,
                    listed,
                    chunks,
                }))
                .serve_with_incoming(tokio_stream::wrappers::TcpListenerStream::new(listener)),
        );
        let out = dir.path().join(format!("out-{i}"));
        vcp()
            .args(["result", "--coordinator", &url, "job-1", "-o"])
            .arg(&out)
            .assert()
            .failure()
            .code(predicate::ne(101))
            .stderr(predicate::str::contains(expected))
            .stderr(predicate::str::contains("panicked").not());
        let left: Vec<_> = std::fs::read_dir(&out)
            .map(|entries| entries.map(|e| e.unwrap().file_name()).collect())
            .unwrap_or_default();
        assert!(left.is_empty(), "{expected}: {left:?}");
        assert!(!dir.path().join("escaped").exists());
        server.abort();
    }
}

/// `vcp watch` ends when the coordinator goes away under it, with an error, rather than
/// waiting forever for a job nobody runs.
#[test]
fn vcp_watch_ends_when_the_coordinator_goes_away() {
    let dir = tempfile::tempdir().unwrap();
    let mut coordinator = coordinator_in(dir.path(), &[]);
    // No worker: the job waits in the queue, and the watch with it.
    let job = submit(&coordinator.url, &forest_job(dir.path(), 200, 4), &[]);
    let mut watch = std::process::Command::new(vcp_path())
        .args(["watch", "--coordinator", &coordinator.url, &job])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    wait_until("the job's tasks being queued", || {
        status(&coordinator.url, &job, &[])["tasks_total"]
            .as_u64()
            .unwrap_or(0)
            > 0
    });
    std::thread::sleep(Duration::from_millis(200));
    assert!(watch.try_wait().unwrap().is_none(), "the watch waits");
    coordinator.proc.kill();
    let deadline = Instant::now() + TIMEOUT;
    let code = loop {
        if let Some(exit) = watch.try_wait().unwrap() {
            break exit.code();
        }
        if Instant::now() > deadline {
            let _ = watch.kill();
            panic!("vcp watch did not end after the coordinator died");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    assert_eq!(code, Some(1));
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut watch.stderr.take().unwrap(), &mut stderr).unwrap();
    assert!(stderr.contains("coordinator"), "{stderr}");
}

/// The piece tracker's calls are a worker's own: another registered worker (or anyone who read
/// the id in `vcp workers`) cannot speak for it without its session secret.
#[test]
fn the_piece_tracker_refuses_calls_without_the_workers_session_secret() {
    use vcp_proto::PROTOCOL_VERSION;
    use vcp_proto::v1::worker_service_client::WorkerServiceClient;
    use vcp_proto::v1::{AnnouncePiecesRequest, CorruptPiece, LocatePiecesRequest};

    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    let runtime = tokio::runtime::Runtime::new().unwrap();
    runtime.block_on(async {
        let mut workers = WorkerServiceClient::new(raw_channel(&coordinator.url).await);
        let mut register = async |name: &str| {
            let reply = workers
                .register_worker(by_hand::registration(name, 1, "http://127.0.0.1:9"))
                .await
                .unwrap()
                .into_inner();
            (reply.worker_id, reply.session_secret)
        };
        let (victim, victim_secret) = register("victim").await;
        let (other, other_secret) = register("other").await;
        let blob = vec![7; 32];
        // As the victim, claiming bytes it never fetched and corrupt pieces from the other.
        let announcement = |secret: &[u8]| AnnouncePiecesRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: victim.clone(),
            blob: blob.clone(),
            bytes_from_peers: 1000,
            corrupt: vec![CorruptPiece {
                worker_id: other.clone(),
                index: 0,
            }],
            session_secret: secret.to_vec(),
            ..Default::default()
        };
        for secret in [other_secret.clone(), Vec::new()] {
            let refused = workers
                .announce_pieces(announcement(&secret))
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::PermissionDenied, "{refused:?}");
            assert!(refused.message().contains("session secret"), "{refused:?}");
            let refused = workers
                .locate_pieces(LocatePiecesRequest {
                    protocol_version: PROTOCOL_VERSION,
                    worker_id: victim.clone(),
                    blob: blob.clone(),
                    session_secret: secret,
                    want_from_coordinator: 0,
                })
                .await
                .unwrap_err();
            assert_eq!(refused.code(), tonic::Code::PermissionDenied, "{refused:?}");
        }
        // With its own secret, the victim is heard.
        workers
            .announce_pieces(announcement(&victim_secret))
            .await
            .unwrap();
        let unknown_blob = workers
            .locate_pieces(LocatePiecesRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: other.clone(),
                blob: vec![8; 32],
                session_secret: other_secret.clone(),
                want_from_coordinator: 0,
            })
            .await
            .unwrap_err();
        assert_eq!(
            unknown_blob.code(),
            tonic::Code::NotFound,
            "{unknown_blob:?}"
        );
        assert!(
            unknown_blob.message().contains("nobody holds blob"),
            "{unknown_blob:?}"
        );
    });
    // Only the announcement with the right secret counted.
    let workers = workers_by_name(&coordinator.url);
    assert_eq!(count(&workers["victim"], "piece_bytes_from_peers"), 1000);
    assert_eq!(count(&workers["other"], "corrupt_pieces_served"), 1);
}

/// The verified output of a task: what `vcp_worker` computes for it, or a panic naming why not.
fn honest_output(
    registry: &vcp_worker::TaskRegistry,
    task: &vcp_proto::v1::TaskAssignment,
) -> Vec<u8> {
    assert!(task.blobs.is_empty(), "{} reads a blob", task.task_id);
    match vcp_worker::run_assignment(registry, task, Vec::new()).outcome {
        Some(vcp_proto::v1::task_result::Outcome::Output(output)) => output,
        other => panic!("task {} gave no output: {other:?}", task.task_id),
    }
}

/// `--verify-fraction 1` against a liar: a raw client that registers, takes two tasks of one
/// kind, runs both honestly and returns each one's output as the other's (well-formed, so
/// only a second execution can tell). With one honest worker the two tasks wait for a third
/// (the coordinator says so); with a second one, the honest outputs win, the liar is counted
/// and refused further tasks, and the model is `vcp run`'s; nothing forged was stored.
#[test]
fn with_verification_a_lying_worker_is_outvoted_and_its_outputs_never_stored() {
    use vcp_proto::v1::task_result::Outcome;
    use vcp_proto::v1::worker_service_client::WorkerServiceClient;

    let dir = tempfile::tempdir().unwrap();
    let job_file = forest_job_with(dir.path(), 300, 4, "");
    run_locally(&job_file, &dir.path().join("local"));
    // Long leases: the liar, which sends no heartbeats, stays registered and listed.
    let coordinator = coordinator_in(
        dir.path(),
        &["--verify-fraction", "1", "--lease-ms", "120000"],
    );
    let runtime = tokio::runtime::Runtime::new().unwrap();
    let mut workers =
        runtime.block_on(async { WorkerServiceClient::new(raw_channel(&coordinator.url).await) });
    let (liar, liar_secret, job) = runtime.block_on(async {
        let registered = workers
            .register_worker(by_hand::registration("liar", 2, ""))
            .await
            .unwrap()
            .into_inner();
        let (liar, secret) = (registered.worker_id, registered.session_secret);
        let job = submit(&coordinator.url, &job_file, &[]);
        let mut tasks = Vec::new();
        while tasks.len() < 2 {
            let max = 2 - tasks.len() as u32;
            tasks.extend(
                workers
                    .pull_tasks(by_hand::pull(&liar, &secret, max))
                    .await
                    .unwrap()
                    .into_inner()
                    .tasks,
            );
        }
        assert_eq!(tasks[0].kind, tasks[1].kind);
        let registry = vcp_worker::TaskRegistry::with_builtin_tasks();
        let outputs: Vec<Vec<u8>> = tasks.iter().map(|t| honest_output(&registry, t)).collect();
        assert_ne!(outputs[0], outputs[1], "a swap that changes something");
        for (task, forged) in tasks.iter().zip(outputs.into_iter().rev()) {
            let reply = workers
                .report_result(by_hand::report(
                    task,
                    &liar,
                    &secret,
                    Outcome::Output(forged),
                ))
                .await
                .unwrap()
                .into_inner();
            assert!(reply.accepted, "well-formed: held for verification");
        }
        (liar, secret, job)
    });

    let _honest = start_worker(dir.path(), &coordinator.url, "1", &["--name", "honest"]);
    wait_until(
        "the coordinator to say a verified task waits for another worker",
        || {
            std::fs::read_to_string(&coordinator.log)
                .unwrap_or_default()
                .contains("waits for another worker")
        },
    );
    let _second = start_worker(dir.path(), &coordinator.url, "1", &["--name", "second"]);
    watch_until_success(&coordinator.url, &job, &[]);
    fetched_model_is_local(&coordinator.url, &job, dir.path(), "cluster", &[]);
    let listed = workers_by_name(&coordinator.url);
    assert_eq!(count(&listed["liar"], "disagreements"), 2, "{listed:?}");
    assert_eq!(count(&listed["honest"], "disagreements"), 0);
    assert_eq!(count(&listed["second"], "disagreements"), 0);
    // The liar gets no more tasks, and is told why.
    let refused = runtime
        .block_on(workers.pull_tasks(by_hand::pull(&liar, &liar_secret, 1)))
        .unwrap_err();
    assert_eq!(refused.code(), tonic::Code::PermissionDenied, "{refused:?}");
    assert!(refused.message().contains("no more tasks"), "{refused:?}");
    // Nothing forged was stored: the same job again takes every task from the store.
    let again = submit(&coordinator.url, &job_file, &["--watch"]);
    let done = status(&coordinator.url, &again, &[]);
    assert_eq!(done["tasks_cached"], done["tasks_total"], "{done}");
    fetched_model_is_local(&coordinator.url, &again, dir.path(), "again", &[]);
}

/// `--verify-fraction 1` with honest workers: every task runs on both, and the model is still
/// `vcp run`'s.
#[test]
fn with_verification_two_honest_workers_give_the_model_bytes_of_vcp_run() {
    let dir = tempfile::tempdir().unwrap();
    let job = forest_job(dir.path(), 300, 4);
    run_locally(&job, &dir.path().join("local"));
    let coordinator = coordinator_in(dir.path(), &["--verify-fraction", "1"]);
    let _workers: Vec<Proc> = ["a", "b"]
        .iter()
        .map(|name| start_worker(dir.path(), &coordinator.url, "1", &["--name", name]))
        .collect();
    let id = submit(&coordinator.url, &job, &["--watch"]);
    fetched_model_is_local(&coordinator.url, &id, dir.path(), "cluster", &[]);
    // Each task ran on both workers, and they never disagreed.
    let done = status(&coordinator.url, &id, &[]);
    let tasks = done["tasks_total"].as_u64().unwrap();
    let listed = workers_by_name(&coordinator.url);
    for name in ["a", "b"] {
        assert_eq!(
            count(&listed[name], "completed"),
            tasks,
            "{name}: {listed:?}"
        );
        assert_eq!(count(&listed[name], "disagreements"), 0);
    }
}

/// A verify fraction outside 0..=1 is refused with the flag named.
#[test]
fn a_verify_fraction_outside_zero_to_one_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    for bad in ["1.5", "-0.1", "NaN"] {
        let flag = format!("--verify-fraction={bad}");
        vcp()
            .args(["coordinator", "--listen", "127.0.0.1:0", "--data-dir"])
            .arg(dir.path().join("data"))
            .arg(&flag)
            .assert()
            .failure()
            .stderr(predicate::str::contains(
                "--verify-fraction must be between 0 and 1",
            ));
    }
}

/// Every task kind a real worker declares at registration.
fn builtin_task_kinds() -> Vec<String> {
    vcp_worker::TaskRegistry::with_builtin_tasks()
        .kinds()
        .map(str::to_owned)
        .collect()
}

#[test]
fn log_warnings_carry_no_colour_codes_when_stderr_is_not_a_terminal() {
    // Without a token the coordinator warns before it listens; its stderr is a file here.
    let dir = tempfile::tempdir().unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    let log = std::fs::read_to_string(&coordinator.log).unwrap();
    assert!(
        log.contains("WARN") && log.contains("no token configured"),
        "{log}"
    );
    assert!(!log.contains('\x1b'), "escape codes in a log file: {log:?}");
}

#[test]
fn watch_counts_the_jobs_planned_work_from_the_first_status() {
    // V-API plans 10 iterations and stops after 3 here, the policy stable; every iteration
    // queues new tasks, so the tasks queued so far would be a total that grows.
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("watched.toml");
    std::fs::write(
        &job,
        "name = \"watched\"\nkind = \"vapi\"\nseed = 4\n[task.binary-gridworld]\n\
         distractor_bits = 0\n[vapi]\ninteractions = 300\niterations = 10\ntrees = 5\n\
         selection_episodes = 0\n[evaluation]\nepisodes = 10\n",
    )
    .unwrap();
    let coordinator = coordinator_in(dir.path(), &[]);
    let _worker = start_worker(dir.path(), &coordinator.url, "2", &[]);
    let id = submit(&coordinator.url, &job, &[]);
    let watched = vcp()
        .args(["watch", &id, "--json", "--coordinator", &coordinator.url])
        .assert()
        .success();
    let statuses: Vec<serde_json::Value> = String::from_utf8(watched.get_output().stdout.clone())
        .unwrap()
        .lines()
        .map(|line| serde_json::from_str(line).unwrap())
        .collect();
    let last = statuses.last().expect("at least one status");
    assert_eq!(last["state"], "succeeded", "{last}");
    // Once learning is over, the total is the count reached (an early stop), as `vcp run`
    // ends its line; until then, the plan. (That the first status already has it is
    // `jobs::tests::a_submitted_job_reports_its_plan_before_its_driver_starts`.)
    let iterations = last["progress"]["done"].as_u64().unwrap();
    assert!(iterations < 10, "V-API was to stop early here: {last}");
    let mut done = 0;
    let mut stopped = false;
    for status in &statuses {
        let progress = &status["progress"];
        assert_eq!(progress["unit"], "iterations", "{status}");
        let now = progress["done"].as_u64().unwrap();
        assert!(now >= done, "the count went back from {done}: {status}");
        done = now;
        if progress["total"] != 10 {
            stopped = true;
        }
        if stopped {
            assert_eq!(progress["total"], iterations, "{status}");
            assert_eq!(progress["at_most"], false);
        } else {
            assert_eq!(progress["total"], 10, "the plan, from the start: {status}");
            assert_eq!(progress["at_most"], true);
        }
    }
    let report = last["message"].as_str().unwrap();
    assert!(
        report.contains(&format!("{iterations} iterations")),
        "{report}"
    );
}
