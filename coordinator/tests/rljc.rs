//! `vcp run` of an RLJC job on continuous navigation over a user's own photograph, then
//! `vcp act` (a heading and its joint class's box) and `vcp eval` on the model it wrote.

mod common;

use common::{report, run_saying, users_photo, users_photo_and_job, vcp};
use predicates::prelude::*;

#[test]
fn rljc_learns_headings_to_the_goal_then_act_and_eval() {
    // The colour layout alone (no keypoints): the photograph's gradients tell places apart.
    let (dir, job) = users_photo_and_job(
        r#"
name = "my-room"
kind = "rljc"
seed = 2

[task.continuous-navigation]
photo = "my-room.png"
photo_size = [200, 200]
window = 48
step = 0.1
noise = 0.01
start = [0.2, 0.2]
goal = { x0 = 0.7, y0 = 0.7, x1 = 1.0, y1 = 1.0 }

[rljc]
interactions = 3000
max_episode_steps = 20

[rljc.features]
detector = "none"

[evaluation]
episodes = 20
max_steps = 40
"#,
    );
    let out = dir.path().join("run");
    run_saying(
        &job,
        &out,
        &["success 100.0%"],
        &[
            "model.json",
            "report.json",
            "report.txt",
            "stages.csv",
            "heading.png",
            "heading.csv",
            "value.png",
            "partition.png",
        ],
    );
    let report = report(&out);
    // heading.csv: one row per lattice point outside the goal, its heading inside its class's
    // box, its error what heading.png colours.
    let csv = std::fs::read_to_string(out.join("heading.csv")).unwrap();
    let mut rows = csv.lines();
    assert!(
        rows.next()
            .unwrap()
            .starts_with("x,y,heading,optimal_heading,error_degrees,class")
    );
    let rows: Vec<Vec<f64>> = rows
        .map(|r| {
            r.split(',')
                .map(|c| c.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    assert_eq!(
        rows.len() as u64,
        report["heading"]["points"].as_u64().unwrap()
    );
    let within = rows
        .iter()
        .filter(|r| {
            // A box's top is excluded, but for the headings' own top, 2π.
            let top = r[7] >= f64::from(std::f32::consts::TAU);
            assert!(
                r[6] <= r[2] && (r[2] < r[7] || (top && r[2] == r[7])),
                "heading outside its box: {r:?}"
            );
            r[4] < 22.5
        })
        .count();
    assert_eq!(
        within as u64,
        report["heading"]["within_22_5_degrees"].as_u64().unwrap()
    );
    assert!(
        report["action_splits"].as_u64().unwrap() > 0,
        "the headings must be split: {report}"
    );
    // Straight to the goal takes 8 steps of 0.1 (√2 · 0.5 / 0.1, rounded up); a heading that
    // stays within its joint class's sector of the best one costs little more.
    let ratio = report["evaluation"]["steps_ratio"].as_f64().unwrap();
    assert!(ratio < 1.3, "steps ratio {ratio}");

    // The start's view (the photograph resampled as the task does, the window at (0.2, 0.2)):
    // the heading, then the joint class and its box of headings.
    let start = dir.path().join("start.png");
    let (side, window) = (200u32, 48u32);
    let resized = image::imageops::resize(
        &users_photo(),
        side,
        side,
        image::imageops::FilterType::CatmullRom,
    );
    let left = (0.2 * f64::from(side - window)).round() as u32;
    image::imageops::crop_imm(&resized, left, left, window, window)
        .to_image()
        .save(&start)
        .unwrap();
    let act = vcp().arg("act").arg(&out).arg(&start).assert().success();
    let said = String::from_utf8_lossy(&act.get_output().stdout).into_owned();
    let mut lines = said.lines();
    let heading: f64 = lines.next().unwrap().trim().parse().unwrap();
    // South-east, towards the goal's corner: π/4, within a wide sector.
    assert!(
        (heading - std::f64::consts::FRAC_PI_4).abs() < 0.8,
        "{said}"
    );
    assert!(lines.next().unwrap().starts_with("joint class "), "{said}");
    let verbose = vcp()
        .args(["act", "--verbose"])
        .arg(&out)
        .arg(&start)
        .assert()
        .success();
    let said = String::from_utf8_lossy(&verbose.get_output().stdout).into_owned();
    assert!(said.contains("← chosen"), "{said}");
    vcp()
        .args(["eval", "--episodes", "10"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success()
        .stdout(
            predicates::str::contains("10 episodes")
                .and(predicates::str::contains("success 100.0%")),
        );
}
