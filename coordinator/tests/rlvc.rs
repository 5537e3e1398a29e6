//! `vcp run` of an RLVC job on a user's own photograph and layout, then `vcp act` and `vcp eval`
//! on the model it wrote.

mod common;

use common::{LAYOUT, start_view, users_photo, vcp};
use predicates::prelude::*;

#[test]
fn rlvc_on_a_users_photo_and_layout_then_act_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let photo = users_photo();
    photo.save(dir.path().join("my-room.png")).unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(
        &job,
        format!(
            r#"
name = "my-room"
kind = "rlvc"
seed = 3

[task.visual-gridworld]
layout = """
{LAYOUT}"""
photo = "my-room.png"
view = 64

[rlvc]
interactions = 1500
max_episode_steps = 20

[rlvc.features]
max_keypoints = 60

[rlvc.features.scale_space]
upsample = true

[rlvc.features.dog]
contrast_threshold = 0.02

[evaluation]
episodes = 20
max_steps = 50
"#
        ),
    )
    .unwrap();
    let out = dir.path().join("run");
    vcp()
        .args(["run", "--quiet", "--out"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success()
        .stdout(
            predicate::str::contains("success 100.0%").and(predicate::str::contains("ratio 1.000")),
        );
    for file in [
        "model.json",
        "report.json",
        "report.txt",
        "policy.png",
        "value.png",
        "classes.png",
        "learning_curve.png",
    ] {
        assert!(out.join(file).is_file(), "{file} missing");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let cells = &report["cells_with_optimal_action"];
    assert_eq!(
        cells[0], cells[1],
        "every cell must take an optimal action: {cells}"
    );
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
    let summary = std::fs::read_to_string(out.join("report.txt")).unwrap();
    assert!(summary.contains("\nstopped    "), "{summary}");

    // `vcp act` on the start cell's view: the start (row 1, column 1) must move right (action 1).
    let view = image::imageops::crop_imm(&photo, 0, 0, 64, 64).to_image();
    let start = start_view(&photo);
    start.save(dir.path().join("start.png")).unwrap();
    view.save(dir.path().join("corner.png")).unwrap();
    vcp()
        .arg("act")
        .arg(&out)
        .arg(dir.path().join("start.png"))
        .assert()
        .success()
        .stdout(predicate::str::starts_with("1\n"));
    vcp()
        .args(["act", "--verbose"])
        .arg(out.join("model.json"))
        .arg(dir.path().join("start.png"))
        .assert()
        .success()
        .stdout(predicate::str::contains("visual class").and(predicate::str::contains("Q(class")));
    vcp()
        .args(["eval", "--episodes", "10"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success()
        .stdout(
            predicate::str::contains("10 episodes").and(predicate::str::contains("success 100.0%")),
        );
    // A missing image and a file that is not a model are named.
    vcp()
        .arg("act")
        .arg(&out)
        .arg(dir.path().join("nowhere.png"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("nowhere.png"));
    vcp()
        .arg("act")
        .arg(&job)
        .arg(dir.path().join("start.png"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("not a vcp model"));
}
