//! The cluster with real processes on 127.0.0.1: a coordinator, workers and the CLI client,
//! all the `vcp` binary. Ports are chosen by the kernel (`--listen 127.0.0.1:0`) and read from
//! `--address-file`; every wait polls with a bounded timeout; every child is killed on drop.

use assert_cmd::Command;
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
    let mut command = Command::new(vcp_path());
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
}

/// Starts a coordinator on `listen` (port 0: any) over `data_dir`; waits for its address.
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
fn forest_job(dir: &Path, rows: usize, trees: usize) -> PathBuf {
    let path = dir.join(format!("forest-{rows}-{trees}.toml"));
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
split_depth = 2
"#
        ),
    )
    .unwrap();
    path
}

fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name)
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
    let forest = forest_job(dir.path(), 300, 12);
    let grid = example("gridworld-q-learning.toml");
    run_locally(&forest, &dir.path().join("local-forest"));
    run_locally(&grid, &dir.path().join("local-grid"));

    let coordinator = start_coordinator(dir.path(), &dir.path().join("data"), "127.0.0.1:0", &[]);
    let _workers: Vec<Proc> = (0..3)
        .map(|_| start_worker(dir.path(), &coordinator.url, "1", &[]))
        .collect();
    let forest_id = submit(&coordinator.url, &forest, &["--watch"]);
    let grid_id = submit(&coordinator.url, &grid, &["--watch"]);
    fetch_result(
        &coordinator.url,
        &forest_id,
        &dir.path().join("cluster-forest"),
        &[],
    );
    fetch_result(
        &coordinator.url,
        &grid_id,
        &dir.path().join("cluster-grid"),
        &[],
    );

    for file in ["model.bin", "job.toml"] {
        same_file(
            &dir.path().join("local-forest"),
            &dir.path().join("cluster-forest"),
            file,
        );
    }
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
    let coordinator = start_coordinator(
        dir.path(),
        &dir.path().join("data"),
        "127.0.0.1:0",
        &["--lease-ms", "300"],
    );
    // The victim works alone at first, so the job cannot finish without the others.
    let mut victim = start_worker(dir.path(), &coordinator.url, "1", &[]);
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
        .map(|_| start_worker(dir.path(), &coordinator.url, "1", &[]))
        .collect();
    watch_until_success(&coordinator.url, &job, &[]);
    fetch_result(&coordinator.url, &job, &dir.path().join("cluster"), &[]);
    same_file(
        &dir.path().join("local"),
        &dir.path().join("cluster"),
        "model.bin",
    );
}

#[test]
fn a_coordinator_killed_and_restarted_resumes_with_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let forest = forest_job(dir.path(), 1500, 40);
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
    fetch_result(&second.url, &job, &dir.path().join("cluster"), &[]);
    same_file(
        &dir.path().join("local"),
        &dir.path().join("cluster"),
        "model.bin",
    );
}

#[test]
fn a_wrong_token_is_refused_for_workers_and_clients() {
    let dir = tempfile::tempdir().unwrap();
    let token_file = dir.path().join("token");
    std::fs::write(&token_file, "right-token\n").unwrap();
    let coordinator = start_coordinator(
        dir.path(),
        &dir.path().join("data"),
        "127.0.0.1:0",
        &["--token-file", token_file.to_str().unwrap()],
    );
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
    let coordinator = start_coordinator(dir.path(), &dir.path().join("data"), "127.0.0.1:0", &[]);
    let text = std::fs::read_to_string(forest_job(dir.path(), 100, 2))
        .unwrap()
        .replace("n_trees", "n_treez");
    let job = dir.path().join("typo.toml");
    std::fs::write(&job, text).unwrap();
    vcp()
        .args(["submit", "--coordinator", &coordinator.url])
        .arg(&job)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("typo.toml")
                .and(predicate::str::contains("n_treez"))
                .and(predicate::str::contains("panicked").not()),
        );
    let listed = vcp()
        .args(["status", "--json", "--coordinator", &coordinator.url])
        .assert()
        .success();
    let jobs: serde_json::Value = serde_json::from_slice(&listed.get_output().stdout).unwrap();
    assert_eq!(jobs, serde_json::json!([]), "nothing was submitted");
}

/// The coordinator validates what reaches it too (a client need not be `vcp`), and refuses
/// other protocol versions; health needs no token.
#[test]
fn the_coordinator_refuses_bad_requests_with_clear_statuses() {
    use vcp_proto::v1::client_service_client::ClientServiceClient;
    use vcp_proto::v1::{GetJobRequest, SubmitJobRequest};
    let dir = tempfile::tempdir().unwrap();
    let coordinator = start_coordinator(
        dir.path(),
        &dir.path().join("data"),
        "127.0.0.1:0",
        &["--token", "t"],
    );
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

#[test]
fn mutual_tls_lets_certified_nodes_in_and_keeps_others_out() {
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: String| {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        path.to_str().unwrap().to_owned()
    };
    // A CA, a server certificate for "localhost" and a client certificate, both signed by it.
    let ca_key = rcgen::KeyPair::generate().unwrap();
    let mut ca_params = rcgen::CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = rcgen::IsCa::Ca(rcgen::BasicConstraints::Unconstrained);
    let ca_cert = ca_params.self_signed(&ca_key).unwrap();
    let issuer = rcgen::Issuer::new(ca_params, ca_key);
    let server_key = rcgen::KeyPair::generate().unwrap();
    let server_cert = rcgen::CertificateParams::new(vec!["localhost".to_owned()])
        .unwrap()
        .signed_by(&server_key, &issuer)
        .unwrap();
    let client_key = rcgen::KeyPair::generate().unwrap();
    let client_cert = rcgen::CertificateParams::new(vec!["worker".to_owned()])
        .unwrap()
        .signed_by(&client_key, &issuer)
        .unwrap();
    let ca = write("ca.pem", ca_cert.pem());
    let server_pem = write("server.pem", server_cert.pem());
    let server_key_pem = write("server.key", server_key.serialize_pem());
    let client_pem = write("client.pem", client_cert.pem());
    let client_key_pem = write("client.key", client_key.serialize_pem());

    let coordinator = start_coordinator(
        dir.path(),
        &dir.path().join("data"),
        "127.0.0.1:0",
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
    fetch_result(&url, &job, &dir.path().join("cluster"), &tls);
    same_file(
        &dir.path().join("local"),
        &dir.path().join("cluster"),
        "model.bin",
    );
    // Without a client certificate the handshake fails, and the CLI says it cannot connect.
    vcp()
        .args(["status", "--coordinator", &url])
        .args(&tls[..4])
        .assert()
        .failure()
        .stderr(predicate::str::contains("coordinator"));
}

#[test]
fn a_cancelled_job_stops_and_stays_cancelled() {
    let dir = tempfile::tempdir().unwrap();
    let coordinator = start_coordinator(dir.path(), &dir.path().join("data"), "127.0.0.1:0", &[]);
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
    let coordinator = start_coordinator(
        dir.path(),
        &dir.path().join("data"),
        "127.0.0.1:0",
        &["--lease-ms", "500"],
    );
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
    let _next = start_worker(dir.path(), &coordinator.url, "2", &[]);
    watch_until_success(&coordinator.url, &job, &[]);
    fetch_result(&coordinator.url, &job, &dir.path().join("cluster"), &[]);
    same_file(
        &dir.path().join("local"),
        &dir.path().join("cluster"),
        "model.bin",
    );
}

#[test]
fn an_rlvc_job_gives_the_model_bytes_of_vcp_run() {
    let dir = tempfile::tempdir().unwrap();
    let job = example("binary-gridworld.toml");
    run_locally(&job, &dir.path().join("local"));
    let coordinator = start_coordinator(dir.path(), &dir.path().join("data"), "127.0.0.1:0", &[]);
    let _workers: Vec<Proc> = (0..2)
        .map(|_| start_worker(dir.path(), &coordinator.url, "1", &[]))
        .collect();
    let id = submit(&coordinator.url, &job, &["--watch"]);
    fetch_result(&coordinator.url, &id, &dir.path().join("cluster"), &[]);
    for file in ["model.json", "job.toml"] {
        same_file(&dir.path().join("local"), &dir.path().join("cluster"), file);
    }
}
