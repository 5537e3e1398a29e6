//! The `vcp` command as a user runs it.

mod common;

use common::{example, vcp};
use predicates::prelude::*;
use std::path::Path;

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn version_and_help_are_available_on_every_subcommand() {
    vcp()
        .arg("--version")
        .assert()
        .success()
        .stdout(predicate::str::contains(env!("CARGO_PKG_VERSION")));
    for sub in ["run", "tasks"] {
        vcp().args([sub, "--help"]).assert().success();
    }
}

#[test]
fn tasks_lists_the_gridworld_and_its_parameters() {
    vcp()
        .arg("tasks")
        .assert()
        .success()
        .stdout(predicate::str::contains("gridworld").and(predicate::str::contains("slip")));
    let out = vcp().args(["tasks", "--json"]).assert().success();
    let parsed: serde_json::Value = serde_json::from_slice(&out.get_output().stdout).unwrap();
    assert_eq!(parsed[0]["name"], "gridworld");
    // Defaults are JSON values of the key's type, null when unset.
    let default = |key: &str| {
        let params = parsed[0]["params"].as_array().unwrap();
        let param = params.iter().find(|p| p["name"] == key).unwrap();
        param["default"].clone()
    };
    assert_eq!(default("goal_reward"), serde_json::json!(1.0));
    assert_eq!(default("start_anywhere"), serde_json::json!(false));
    assert_eq!(default("layout"), serde_json::json!(""));
    assert_eq!(default("layout_file"), serde_json::Value::Null);
}

#[test]
fn run_learns_the_example_and_writes_its_outputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .arg(example("gridworld-q-learning.toml"))
        .assert()
        .success()
        .stdout(predicate::str::contains("success 100.0%"));
    for file in [
        "job.toml",
        "model.json",
        "q_table.csv",
        "policy.txt",
        "learning_curve.csv",
        "report.json",
        "report.txt",
    ] {
        assert!(out.join(file).is_file(), "{file} is missing");
    }
    let report = read_json(&out.join("report.json"));
    assert_eq!(report["evaluation"]["success_rate"], 1.0);
    let ratio = report["steps_ratio_to_optimal_policy"].as_f64().unwrap();
    assert!(ratio < 1.1, "learned policy is far from optimal: {ratio}");
    let curve = std::fs::read_to_string(out.join("learning_curve.csv")).unwrap();
    assert_eq!(
        curve.lines().count(),
        2001,
        "one line per training episode plus a header"
    );
}

#[test]
fn a_job_gives_the_same_model_on_any_thread_count() {
    let dir = tempfile::tempdir().unwrap();
    let mut models = Vec::new();
    for threads in ["1", "3"] {
        let out = dir.path().join(threads);
        vcp()
            .args(["run", "--quiet", "--threads", threads, "--out"])
            .arg(&out)
            .arg(example("gridworld-q-learning.toml"))
            .assert()
            .success();
        let report = read_json(&out.join("report.json"));
        models.push((
            std::fs::read(out.join("model.json")).unwrap(),
            report["evaluation"].clone(),
        ));
    }
    assert!(
        models[0] == models[1],
        "model or evaluation differs between thread counts"
    );
}

#[test]
fn a_misspelt_key_is_refused_with_exit_code_2_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(example("gridworld-q-learning.toml"))
        .unwrap()
        .replace("epsilon_final", "epsilon_finale");
    let job = dir.path().join("typo.toml");
    std::fs::write(&job, text).unwrap();
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(dir.path().join("out"))
        .arg(&job)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("typo.toml")
                .and(predicate::str::contains("epsilon_finale"))
                .and(predicate::str::contains("panicked").not()),
        );
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a refused job"
    );
}

#[test]
fn a_reward_that_is_not_a_number_is_refused_with_the_job_file_and_exit_code_2() {
    // Every task checks its rewards when the job file is read; a task that returned NaN anyway
    // would be refused at learning time as the task's fault (`LearnError::Environment`, tested
    // in the shared crate), also with exit code 2.
    let dir = tempfile::tempdir().unwrap();
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(dir.path().join("out"))
        .arg(example("campus.toml"))
        .args(["--set", "task.campus.step_reward=nan"])
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("step_reward")
                .and(predicate::str::contains("a finite number"))
                .and(predicate::str::contains("unavailable").not())
                .and(predicate::str::contains("panicked").not()),
        );
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a refused job"
    );
}

#[test]
fn bad_campus_view_counts_are_refused_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    for (setting, key, says) in [
        (
            "task.campus.views_per_pose=0",
            "task.campus.views_per_pose",
            "at least 1",
        ),
        (
            "task.campus.test_views_per_pose=100000",
            "task.campus.test_views_per_pose",
            "at most 256",
        ),
    ] {
        vcp()
            .args(["run", "--quiet", "--out"])
            .arg(dir.path().join("out"))
            .arg(example("campus.toml"))
            .args(["--set", setting])
            .assert()
            .code(2)
            .stderr(
                predicate::str::contains(key)
                    .and(predicate::str::contains(says))
                    .and(predicate::str::contains("panicked").not()),
            );
    }
    assert!(!dir.path().join("out").exists());
}

#[test]
fn a_missing_job_file_is_exit_code_2() {
    vcp()
        .args(["run", "no/such/job.toml"])
        .assert()
        .code(2)
        .stderr(predicate::str::contains("no/such/job.toml"));
}

#[test]
fn an_earlier_run_is_never_overwritten() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::write(out.join("model.json"), "precious").unwrap();
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .arg(example("gridworld-q-learning.toml"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("already holds files"));
    assert_eq!(
        std::fs::read_to_string(out.join("model.json")).unwrap(),
        "precious"
    );
}

#[test]
fn seed_and_set_change_the_job_a_run_learns_and_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    vcp()
        .args(["run", "--quiet", "--seed", "7"])
        .args([
            "--set",
            "q_learning.episodes=300",
            "--set",
            "evaluation.episodes=20",
        ])
        .arg("--out")
        .arg(&out)
        .arg(example("gridworld-q-learning.toml"))
        .assert()
        .success();
    let curve = std::fs::read_to_string(out.join("learning_curve.csv")).unwrap();
    assert_eq!(curve.lines().count(), 301, "one line per training episode");
    // job.toml holds the job as run, so the run can be repeated from its directory alone.
    let kept: toml::Table = std::fs::read_to_string(out.join("job.toml"))
        .unwrap()
        .parse()
        .unwrap();
    assert_eq!(kept["seed"].as_integer(), Some(7));
    assert_eq!(kept["q_learning"]["episodes"].as_integer(), Some(300));
    assert_eq!(kept["q_learning"]["discount"].as_float(), Some(0.95));
    let again = dir.path().join("again");
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(&again)
        .arg(out.join("job.toml"))
        .assert()
        .success();
    assert_eq!(
        std::fs::read(out.join("model.json")).unwrap(),
        std::fs::read(again.join("model.json")).unwrap(),
        "the kept job.toml does not give the same model"
    );
}

#[test]
fn a_bad_override_is_refused_with_exit_code_2_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let refused = |set: &str, says: &[&str]| {
        let assert = vcp()
            .args(["run", "--quiet", "--set", set, "--out"])
            .arg(dir.path().join("out"))
            .arg(example("gridworld-q-learning.toml"))
            .assert()
            .code(2);
        let stderr = String::from_utf8_lossy(&assert.get_output().stderr).into_owned();
        for word in says {
            assert!(
                stderr.contains(word),
                "--set {set}: {word:?} not in {stderr}"
            );
        }
        assert!(!stderr.contains("panicked"), "{stderr}");
    };
    refused(
        "q_learning.episode=5",
        &["gridworld-q-learning.toml", "episode"],
    );
    refused("q_learning.episodes=many", &["q_learning.episodes", "many"]);
    refused("q_learning.discount=2", &["`q_learning.discount`"]);
    refused("seed.low=1", &["`seed`", "an integer"]);
    refused("no-equals-sign", &["--set", "KEY=VALUE"]);
    assert!(
        !dir.path().join("out").exists(),
        "nothing is written for a refused job"
    );
}

#[test]
fn submit_checks_its_overrides_before_connecting() {
    // Nothing listens on port 9: the refusal must come from the job, not the network.
    vcp()
        .args(["submit", "--coordinator", "http://127.0.0.1:9"])
        .args(["--set", "q_learning.epsilon_finale=0.1"])
        .arg(example("gridworld-q-learning.toml"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("epsilon_finale"));
}

#[test]
fn completions_cover_every_shell_and_name_the_commands_and_flags() {
    for shell in ["bash", "zsh", "fish", "elvish", "powershell"] {
        let out = vcp().args(["completions", shell]).assert().success();
        let script = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
        // fish spells a flag `-l seed`, the others `--seed`.
        for word in ["submit", "seed", "memory-mb", "advertise"] {
            assert!(script.contains(word), "{shell} completions lack {word}");
        }
    }
    vcp().args(["completions", "tcsh"]).assert().code(2);
}

#[test]
fn man_prints_a_roff_page_and_writes_one_per_command() {
    let out = vcp().arg("man").assert().success();
    let page = String::from_utf8_lossy(&out.get_output().stdout).into_owned();
    assert!(page.contains(".TH vcp 1"), "{page}");
    assert!(page.contains("completions"), "the page lists the commands");
    let dir = tempfile::tempdir().unwrap();
    let man1 = dir.path().join("man1");
    vcp().args(["man", "--out"]).arg(&man1).assert().success();
    let run = std::fs::read_to_string(man1.join("vcp-run.1")).unwrap();
    assert!(
        run.contains(".TH vcp-run 1") && run.contains("seed"),
        "{run}"
    );
    assert!(man1.join("vcp-submit.1").is_file());
}

#[test]
fn errors_carry_no_colour_codes_when_stderr_is_not_a_terminal() {
    vcp()
        .args(["run", "no/such/job.toml"])
        .assert()
        .code(2)
        .stderr(predicate::str::starts_with("error: ").and(predicate::str::contains("\x1b").not()));
}
