//! `vcp run` of a V-API job on a user's own photograph and layout, then `vcp act` and
//! `vcp eval` on the model it wrote, and a damaged forest file refused by name.

mod common;

use common::{act_refuses, learn_on_users_photo};

#[test]
fn vapi_on_a_users_photo_and_layout_then_act_and_eval() {
    let run = learn_on_users_photo(
        "vapi",
        r#"
[vapi]
interactions = 600
trees = 10
k = 11
backups = 4
selection_episodes = 10
"#,
        &[
            "model.json",
            "q-action-0.forest",
            "q-action-3.forest",
            "report.json",
            "report.txt",
            "iterations.csv",
            "policy.png",
            "value.png",
            "learning_curve.png",
        ],
    );
    run.act_and_eval(&["local features", "Q(image, action 1)"]);
    // A truncated forest file is refused, naming the file.
    let forest = run.out.join("q-action-2.forest");
    let bytes = std::fs::read(&forest).unwrap();
    std::fs::write(&forest, &bytes[..bytes.len() / 2]).unwrap();
    act_refuses(
        &run.out,
        &run.dir.path().join("start.png"),
        "q-action-2.forest",
    );
}
