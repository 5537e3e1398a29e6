//! `vcp run` of a V-API job on a user's own photograph and layout, then `vcp act` and
//! `vcp eval` on the model it wrote, and a damaged forest file refused by name.

mod common;

use common::{LAYOUT, start_view, users_photo, vcp};
use predicates::prelude::*;

#[test]
fn vapi_on_a_users_photo_and_layout_then_act_and_eval() {
    let dir = tempfile::tempdir().unwrap();
    let photo = users_photo();
    photo.save(dir.path().join("my-room.png")).unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(
        &job,
        format!(
            r#"
name = "my-room"
kind = "vapi"
seed = 3

[task.visual-gridworld]
layout = """
{LAYOUT}"""
photo = "my-room.png"
view = 64

[vapi]
interactions = 600
trees = 10
k = 11
backups = 4
selection_episodes = 10

[vapi.features]
max_keypoints = 60

[vapi.features.scale_space]
upsample = true

[vapi.features.dog]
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
        "q-action-0.forest",
        "q-action-3.forest",
        "report.json",
        "report.txt",
        "iterations.csv",
        "policy.png",
        "value.png",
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

    // The start cell (row 1, column 1 of the 6×4 grid) must move right (action 1).
    let start = start_view(&photo);
    start.save(dir.path().join("start.png")).unwrap();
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
        .stdout(
            predicate::str::contains("local features")
                .and(predicate::str::contains("Q(image, action 1)")),
        );
    vcp()
        .args(["eval", "--episodes", "10"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success()
        .stdout(
            predicate::str::contains("10 episodes").and(predicate::str::contains("success 100.0%")),
        );
    // A truncated forest file is refused, naming the file.
    let forest = out.join("q-action-2.forest");
    let bytes = std::fs::read(&forest).unwrap();
    std::fs::write(&forest, &bytes[..bytes.len() / 2]).unwrap();
    vcp()
        .arg("act")
        .arg(&out)
        .arg(dir.path().join("start.png"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("q-action-2.forest"));
}
