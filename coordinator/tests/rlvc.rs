//! `vcp run` of an RLVC job on a user's own photograph and layout, then `vcp act` and `vcp eval`
//! on the model it wrote.

mod common;

use common::{act_refuses, learn_on_users_photo, report};

/// The learner's table of both tests: the photograph's 1,500 interactions in 20-step episodes.
const RLVC: &str = "\n[rlvc]\ninteractions = 1500\nmax_episode_steps = 20\n";

#[test]
fn rlvc_on_a_users_photo_and_layout_then_act_and_eval() {
    let run = learn_on_users_photo(
        "rlvc",
        RLVC,
        &[
            "model.json",
            "report.json",
            "report.txt",
            "policy.png",
            "value.png",
            "classes.png",
            "learning_curve.png",
        ],
    );
    let report = report(&run.out);
    let stopped = report["stopped"]["reason"].as_str().unwrap_or_default();
    assert!(
        [
            "no-aliased-class",
            "no-significant-feature",
            "stage-cap",
            "class-cap"
        ]
        .contains(&stopped),
        "the report says why refinement ended: {}",
        report["stopped"]
    );
    let summary = std::fs::read_to_string(run.out.join("report.txt")).unwrap();
    assert!(summary.contains("\nstopped    "), "{summary}");

    run.act_and_eval(&["visual class", "Q(class"]);
    // A missing image and a file that is not a model are named.
    act_refuses(&run.out, &run.dir.path().join("nowhere.png"), "nowhere.png");
    act_refuses(
        &run.job,
        &run.dir.path().join("start.png"),
        "not a vcp model",
    );
}

#[test]
fn rlvc_with_compaction_learns_a_diagram_that_act_reads_and_records_its_merges() {
    let run = learn_on_users_photo(
        "rlvc",
        &format!("{RLVC}compaction = true\n"),
        &["model.json", "stages.csv", "learning_curve.png"],
    );
    let csv = std::fs::read_to_string(run.out.join("stages.csv")).unwrap();
    let header: Vec<&str> = csv.lines().next().unwrap().split(',').collect();
    let (after, before) = (
        header.iter().position(|&c| c == "classes").unwrap(),
        header
            .iter()
            .position(|&c| c == "classes_before_merge")
            .unwrap(),
    );
    for row in csv.lines().skip(1) {
        let cells: Vec<usize> = row
            .split(',')
            .take(before + 1)
            .map(|c| c.parse().unwrap())
            .collect();
        assert!(cells[after] <= cells[before], "{row}");
    }
    run.act_and_eval(&["visual class", "Q(class"]);
}
