//! The learning curve's per-stage (per-iteration) evaluation: it is the reported evaluation at
//! its last (best) point, it is written to the CSV and the report, and it changes no model byte.

mod common;

use common::vcp;

/// Runs `job_text` (a job file written into a fresh directory) and returns its run directory.
fn run(dir: &std::path::Path, name: &str, job_text: &str) -> std::path::PathBuf {
    let job = dir.join(format!("{name}.toml"));
    std::fs::write(&job, job_text).unwrap();
    let out = dir.join(name);
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success();
    out
}

fn report(out: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

fn model_bytes(out: &std::path::Path) -> Vec<(String, Vec<u8>)> {
    let mut files: Vec<(String, Vec<u8>)> = std::fs::read_dir(out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| {
            let name = p.file_name().unwrap().to_string_lossy();
            name == "model.json" || name.ends_with(".forest")
        })
        .map(|p| {
            (
                p.file_name().unwrap().to_string_lossy().into_owned(),
                std::fs::read(&p).unwrap(),
            )
        })
        .collect();
    files.sort();
    files
}

#[test]
fn rlvc_evaluates_every_stage_without_changing_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let example = include_str!("../../examples/binary-gridworld.toml");
    let with = run(
        dir.path(),
        "with",
        &example.replace("[evaluation]", "[evaluation]\nduring_learning = true"),
    );
    let without = run(dir.path(), "without", example);
    assert_eq!(model_bytes(&with), model_bytes(&without));
    assert!(!model_bytes(&with).is_empty());

    let with_report = report(&with);
    let stages = with_report["stages"].as_array().unwrap();
    let evaluations = with_report["stage_evaluations"].as_array().unwrap();
    assert_eq!(evaluations.len(), stages.len(), "one evaluation per stage");
    assert!(stages.len() > 1, "the example refines: {stages:?}");
    assert_eq!(
        evaluations.last().unwrap(),
        &with_report["evaluation"],
        "the last stage's policy is the model: its evaluation is the reported one"
    );
    // The single-class policy of stage 0 cannot reach the goal from everywhere; the last can.
    assert!(
        evaluations[0]["success_rate"].as_f64().unwrap()
            < evaluations.last().unwrap()["success_rate"]
                .as_f64()
                .unwrap()
    );
    assert_eq!(
        report(&without)["stage_evaluations"]
            .as_array()
            .unwrap()
            .len(),
        0
    );
    assert_eq!(report(&without)["evaluation"], with_report["evaluation"]);

    let csv = std::fs::read_to_string(with.join("stages.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let column = header
        .iter()
        .position(|&c| c == "evaluation_success")
        .unwrap();
    let last: Vec<&str> = csv.lines().last().unwrap().split(',').collect();
    assert_eq!(
        last[column].parse::<f64>().unwrap(),
        with_report["evaluation"]["success_rate"].as_f64().unwrap()
    );
    for picture in ["learning_curve.png", "summary.png"] {
        assert!(with.join(picture).is_file(), "{picture} missing");
        assert!(without.join(picture).is_file(), "{picture} missing");
    }
}

#[test]
fn vapi_evaluates_every_iteration_without_changing_the_model() {
    let dir = tempfile::tempdir().unwrap();
    let job = include_str!("../../examples/car-on-the-hill-state.toml")
        .replace("interactions = 55000", "interactions = 1500")
        .replace("iterations = 10", "iterations = 3")
        .replace("backups = 10", "backups = 3")
        .replace("trees = 50", "trees = 5");
    let with = run(
        dir.path(),
        "with",
        &job.replace("[evaluation]", "[evaluation]\nduring_learning = true"),
    );
    let without = run(dir.path(), "without", &job);
    assert_eq!(model_bytes(&with), model_bytes(&without));
    let with_report = report(&with);
    let evaluations = with_report["iteration_evaluations"].as_array().unwrap();
    assert_eq!(
        evaluations.len(),
        with_report["iterations"].as_array().unwrap().len()
    );
    let best = with_report["best_iteration"].as_u64().unwrap() as usize;
    assert_eq!(evaluations[best], with_report["evaluation"]);
    assert_eq!(report(&without)["evaluation"], with_report["evaluation"]);
}
