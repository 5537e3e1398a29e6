//! An `extra-trees` job on a user's CSV, scored on held-out rows, then `vcp predict`.

mod common;

use common::vcp;
use predicates::prelude::*;
use std::path::{Path, PathBuf};

/// Writes `job_text` as `job.toml` in `dir` and runs it into `dir/run`, which must succeed;
/// returns that directory and the run's outcome.
fn run_job(dir: &Path, job_text: &str) -> (PathBuf, assert_cmd::assert::Assert) {
    let job = dir.join("job.toml");
    std::fs::write(&job, job_text).unwrap();
    let out = dir.join("run");
    let run = vcp()
        .args(["run", "-q", "-o"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success();
    (out, run)
}

/// Row i of the data: attributes a, b and an ignored c; y = 3·a − 2·b; size "big" when y > 0.
fn row(i: usize) -> (f64, f64, f64, f64, &'static str) {
    let a = (i * 37 % 101) as f64 / 100.0;
    let b = (i * 53 % 97) as f64 / 96.0;
    let y = 3.0 * a - 2.0 * b;
    (
        a,
        b,
        (i * 11 % 7) as f64,
        y,
        if y > 0.0 { "big" } else { "small" },
    )
}

/// A CSV of `rows` rows with the named columns, in that order.
fn csv(rows: usize, header: &[&str]) -> String {
    let mut text = format!("{}\n", header.join(","));
    for i in 0..rows {
        let (a, b, c, y, size) = row(i);
        let cells: Vec<String> = header
            .iter()
            .map(|&name| match name {
                "a" => a.to_string(),
                "b" => b.to_string(),
                "c" => c.to_string(),
                "y" => y.to_string(),
                _ => size.to_string(),
            })
            .collect();
        text.push_str(&format!("{}\n", cells.join(",")));
    }
    text
}

#[test]
fn a_csv_job_reports_a_held_out_score_and_predicts_new_rows() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(
        dir.path().join("train.csv"),
        csv(600, &["a", "b", "c", "y"]),
    )
    .unwrap();
    std::fs::write(dir.path().join("new.csv"), csv(5, &["c", "b", "a"])).unwrap();
    let (out, run) = run_job(
        dir.path(),
        "name = \"linear\"\nkind = \"extra-trees\"\nseed = 4\n[data]\ncsv = \"train.csv\"\ntarget = \"y\"\nholdout = 0.25\n[forest]\nn_trees = 20\n",
    );
    run.stdout(predicate::str::contains("150 rows held out"));
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["rows"], 450);
    let held_out = report["test_score"].as_f64().unwrap();
    assert!(held_out > 0.95, "held-out R² {held_out}");
    // New rows with their columns in another order: predictions follow the names, not positions.
    let predicted = vcp()
        .arg("predict")
        .arg(&out)
        .arg(dir.path().join("new.csv"))
        .assert()
        .success();
    let text = String::from_utf8(predicted.get_output().stdout.clone()).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines[0], "y");
    assert_eq!(lines.len(), 6);
    for (i, line) in lines[1..].iter().enumerate() {
        let predicted: f64 = line.parse().unwrap();
        assert!((predicted - row(i).3).abs() < 0.35, "row {i}: {predicted}");
    }
    // A malformed CSV is refused naming its line.
    std::fs::write(dir.path().join("bad.csv"), "c,b,a\n1,2,3\n1,oops,3\n").unwrap();
    vcp()
        .arg("predict")
        .arg(&out)
        .arg(dir.path().join("bad.csv"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("line 3"));
    std::fs::write(dir.path().join("short.csv"), "c,b\n1,2\n").unwrap();
    vcp()
        .arg("predict")
        .arg(&out)
        .arg(dir.path().join("short.csv"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("a"));
}

#[test]
fn a_classification_csv_predicts_class_names() {
    let dir = tempfile::tempdir().unwrap();
    // Without y, the class must be learned from a and b.
    std::fs::write(
        dir.path().join("train.csv"),
        csv(400, &["a", "b", "c", "size"]),
    )
    .unwrap();
    std::fs::write(dir.path().join("new.csv"), "a,b,c\n0.9,0.1,0\n0.1,0.9,0\n").unwrap();
    let (out, _) = run_job(
        dir.path(),
        "name = \"sizes\"\nkind = \"extra-trees\"\nseed = 1\n[data]\ncsv = \"train.csv\"\ntarget = \"size\"\nclassification = true\n[forest]\nn_trees = 20\n",
    );
    vcp()
        .arg("predict")
        .arg(out.join("model.bin"))
        .arg(dir.path().join("new.csv"))
        .assert()
        .success()
        .stdout("size\nbig\nsmall\n");
    // A missing target column at training time names the column.
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "name = \"x\"\nkind = \"extra-trees\"\nseed = 1\n[data]\ncsv = \"train.csv\"\ntarget = \"weight\"\n").unwrap();
    vcp()
        .args(["run", "-q", "-o"])
        .arg(dir.path().join("r2"))
        .arg(&bad)
        .assert()
        .code(2)
        .stderr(predicate::str::contains("weight"));
}
