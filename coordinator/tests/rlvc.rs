//! `vcp run` of an RLVC job on a user's own photograph and layout, then `vcp act` and `vcp eval`
//! on the model it wrote.

mod common;

use common::{act_refuses, example, learn_on_users_photo, report, vcp};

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

#[test]
fn rlvc_on_the_campus_reports_success_on_its_training_views_and_on_its_held_out_test_views() {
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, settings: &[&str]| {
        let out = dir.path().join(name);
        let mut command = vcp();
        command
            .args(["run", "--quiet", "--out"])
            .arg(&out)
            .arg(example("campus.toml"))
            .args([
                "--set",
                "rlvc.interactions=400",
                "--set",
                "rlvc.max_stages=3",
            ])
            .args(["--set", "evaluation.episodes=10"]);
        for setting in settings {
            command.args(["--set", setting]);
        }
        command.assert().success();
        out
    };
    let out = run("held-out", &[]);
    let held_out = report(&out);
    assert_eq!(held_out["evaluation"]["episodes"], 10);
    assert_eq!(
        held_out["test_evaluation"]["episodes"], 10,
        "the policy is evaluated on the test views too: {}",
        held_out["test_evaluation"]
    );
    // Per view: the example's 5 non-goal places × 4 headings, 8 training and 4 test views each.
    let views = &held_out["views_with_optimal_action"];
    assert_eq!(views["training"][1], 160, "{views}");
    assert_eq!(views["test"][1], 80, "{views}");
    let summary = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(
        summary.contains("\ntest views 10 episodes on views held out from learning: success"),
        "{summary}"
    );
    assert!(summary.contains("80 test views"), "{summary}");

    // Without held-out views there is nothing to report on them.
    let out = run("none-held-out", &["task.campus.test_views_per_pose=0"]);
    let report = report(&out);
    assert!(
        report["test_evaluation"].is_null(),
        "{}",
        report["test_evaluation"]
    );
    assert!(report["views_with_optimal_action"]["test"].is_null());
}
