//! What `vcp` does with input beyond its bounds or broken: a refusal with exit code 2 that
//! names the file, the key and the bound; never a panic, an abort or a run without end.

mod common;

use common::{example, vcp};
use predicates::prelude::*;
use std::path::Path;

/// Writes `text` as `name` in `dir` and runs `vcp run` on it, expecting a refusal.
fn refused(dir: &Path, name: &str, text: &str) -> assert_cmd::assert::Assert {
    let job = dir.join(name);
    std::fs::write(&job, text).unwrap();
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(dir.join("out"))
        .arg(&job)
        .assert()
        .code(2)
        .stderr(predicate::str::contains(name).and(predicate::str::contains("panicked").not()))
}

#[test]
fn a_job_beyond_its_bounds_is_refused_before_it_runs() {
    let dir = tempfile::tempdir().unwrap();
    let example = std::fs::read_to_string(example("gridworld-q-learning.toml")).unwrap();
    assert!(example.contains("episodes = 2000"));
    for value in ["1000000000000", "18446744073709551615"] {
        let text = example.replacen("episodes = 2000", &format!("episodes = {value}"), 1);
        refused(dir.path(), "huge.toml", &text).stderr(
            predicate::str::contains("q_learning.episodes")
                .and(predicate::str::contains(value))
                .and(predicate::str::contains(
                    vcp_core::limits::MAX_EPISODES.to_string(),
                )),
        );
    }
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a refused job"
    );
}

#[test]
fn an_extra_trees_k_beyond_the_attributes_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let text = r#"
name = "forest"
kind = "extra-trees"
seed = 3

[data.synthetic]
generator = "friedman1"
rows = 50
features = 10

[forest]
n_trees = 4
k = 99
"#;
    refused(dir.path(), "k.toml", text).stderr(
        predicate::str::contains("forest.k")
            .and(predicate::str::contains("99"))
            .and(predicate::str::contains("10")),
    );
}

#[test]
fn too_many_threads_are_refused_naming_the_bound() {
    vcp()
        .args(["run", "--threads", "100000"])
        .arg(example("gridworld-q-learning.toml"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("--threads").and(predicate::str::contains("1024")));
}

#[test]
fn a_missing_job_file_says_why_once() {
    let out = vcp().args(["run", "no/such/job.toml"]).assert().code(2);
    let stderr = String::from_utf8_lossy(&out.get_output().stderr).into_owned();
    assert_eq!(stderr.matches("No such file").count(), 1, "{stderr}");
}

#[test]
fn a_truncated_model_q_table_is_refused_by_act() {
    let dir = tempfile::tempdir().unwrap();
    // The smallest RLVC model: one class, no feature, Q over four actions cut to three values.
    let model = serde_json::json!({
        "kind": "rlvc",
        "format_version": 1,
        "n_actions": 4,
        "model": {
            "classifier": {
                "features": [],
                "epsilon": 0.35,
                "nodes": [{"leaf": {"class": 0}}],
                "n_classes": 1
            },
            "q": {"n_states": 1, "n_actions": 4, "values": [0.0, 1.0, 2.0], "available": [true, true, true]},
            "features": serde_json::to_value(vcp_core::vision::FeatureConfig::default()).unwrap()
        }
    });
    let path = dir.path().join("model.json");
    std::fs::write(&path, model.to_string()).unwrap();
    let image = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/coffee.png");
    vcp()
        .arg("act")
        .arg(&path)
        .arg(&image)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("model.json")
                .and(predicate::str::contains("1 states × 4 actions"))
                .and(predicate::str::contains("panicked").not()),
        );
    // The same file with its Q table whole is a model `vcp act` uses.
    let mut whole = model.clone();
    whole["model"]["q"]["values"] = serde_json::json!([0.0, 1.0, 2.0, 3.0]);
    whole["model"]["q"]["available"] = serde_json::json!([true, true, true, true]);
    std::fs::write(&path, whole.to_string()).unwrap();
    vcp()
        .arg("act")
        .arg(&path)
        .arg(&image)
        .assert()
        .success()
        .stdout("3\n");
}

#[test]
fn a_closed_stdout_ends_quietly() {
    use std::process::{Command, Stdio};
    let mut child = Command::new(assert_cmd::cargo::cargo_bin("vcp"))
        .arg("tasks")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Close the reading end before `vcp` writes (what `vcp tasks | head -1` does soon after).
    drop(child.stdout.take());
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
}

#[test]
fn a_job_beyond_the_memory_budget_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    vcp()
        .args(["run", "--quiet", "--memory-mb", "100", "--out"])
        .arg(dir.path().join("out"))
        .arg(example("navigation.toml"))
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("--memory-mb")
                .and(predicate::str::contains("100 MiB"))
                .and(predicate::str::contains("panicked").not()),
        );
    assert!(!dir.path().join("out").exists());
}
