//! What the `vcp` command's integration tests share: the built binary, the bundled examples,
//! and a user's own photograph and layout for the learners' tests.
// Each test file is its own crate and uses a part of this module.
#![allow(dead_code)]

use assert_cmd::Command;
use predicates::prelude::*;
use std::path::{Path, PathBuf};

/// The `vcp` binary cargo built for these tests.
pub fn vcp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vcp"))
}

/// A bundled example job file, by file name.
pub fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name)
}

/// A photograph of one's own, 320×200: smooth colour gradients with a grid of dark dots.
pub fn users_photo() -> image::RgbImage {
    image::RgbImage::from_fn(320, 200, |x, y| {
        let dot = (x % 23 < 4 && y % 19 < 4) || ((x + 2 * y) % 41 < 3);
        if dot {
            image::Rgb([20, 20, 30])
        } else {
            image::Rgb([
                (x * 255 / 320) as u8,
                (y * 255 / 200) as u8,
                ((x * y) % 256) as u8,
            ])
        }
    })
}

/// The layout both tests learn on: the start at row 1, column 1 of a 6×4 grid.
pub const LAYOUT: &str = "######\n#S..G#\n#.#..#\n######\n";

/// The 64-pixel view of the start cell of [`LAYOUT`] over [`users_photo`]: the crop at its
/// column and row, views spread evenly over the photograph.
pub fn start_view(photo: &image::RgbImage) -> image::RgbImage {
    let (sx, sy) = ((320 - 64) as f64 / 5.0, (200 - 64) as f64 / 3.0);
    image::imageops::crop_imm(photo, sx.round() as u32, sy.round() as u32, 64, 64).to_image()
}

/// A new folder holding [`users_photo`] as `my-room.png` and `job_text` as `job.toml` beside
/// it; returns the folder and the job file.
pub fn users_photo_and_job(job_text: &str) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    users_photo().save(dir.path().join("my-room.png")).unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(&job, job_text).unwrap();
    (dir, job)
}

/// `vcp run --quiet --out OUT JOB`, which must succeed, print each of `says` and write each of
/// `outputs` into `out`.
pub fn run_saying(job: &Path, out: &Path, says: &[&str], outputs: &[&str]) {
    let run = vcp()
        .args(["run", "--quiet", "--out"])
        .arg(out)
        .arg(job)
        .assert()
        .success();
    let printed = String::from_utf8_lossy(&run.get_output().stdout).into_owned();
    for said in says {
        assert!(
            printed.contains(said),
            "`vcp run` did not print {said:?}:\n{printed}"
        );
    }
    for file in outputs {
        assert!(out.join(file).is_file(), "{file} missing");
    }
}

/// A job a user wrote on their own photograph, learned by `vcp run`: [`users_photo`] saved as
/// `my-room.png` beside `job.toml`, and the run's output folder.
pub struct UsersJob {
    /// Holds the photograph, the job file, the run and whatever the test adds.
    pub dir: tempfile::TempDir,
    pub photo: image::RgbImage,
    pub job: PathBuf,
    pub out: PathBuf,
}

/// Writes a job of `kind` over [`LAYOUT`] and [`users_photo`] (64-pixel views, seed 3, 20
/// evaluation episodes of at most 50 steps, up to 60 DoG keypoints of contrast 0.02 on the
/// doubled image) and the learner's own table, runs it, and checks
/// what a user relies on: 100 % success at the optimal length, every file in `outputs`, and an
/// optimal action in every cell.
pub fn learn_on_users_photo(kind: &str, learner_tables: &str, outputs: &[&str]) -> UsersJob {
    let (dir, job) = users_photo_and_job(&format!(
        r#"
name = "my-room"
kind = "{kind}"
seed = 3

[task.visual-gridworld]
layout = """
{LAYOUT}"""
photo = "my-room.png"
view = 64
{learner_tables}
[{kind}.features]
max_keypoints = 60

[{kind}.features.scale_space]
upsample = true

[{kind}.features.dog]
contrast_threshold = 0.02

[evaluation]
episodes = 20
max_steps = 50
"#
    ));
    let out = dir.path().join("run");
    run_saying(&job, &out, &["success 100.0%", "ratio 1.000"], outputs);
    let report = report(&out);
    let cells = &report["cells_with_optimal_action"];
    assert_eq!(
        cells[0], cells[1],
        "every cell must take an optimal action: {cells}"
    );
    UsersJob {
        dir,
        photo: users_photo(),
        job,
        out,
    }
}

/// A run's `report.json`.
pub fn report(out: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
}

/// `vcp act MODEL IMAGE` must fail as a usage error (exit code 2) saying `says`.
pub fn act_refuses(model: &Path, image: &Path, says: &str) {
    vcp()
        .arg("act")
        .arg(model)
        .arg(image)
        .assert()
        .code(2)
        .stderr(predicates::str::contains(says));
}

impl UsersJob {
    /// `vcp act` on the start cell's view (saved as `start.png`) must move right (action 1),
    /// `vcp act --verbose` must explain it with `explains`, and `vcp eval` of 10 episodes must
    /// succeed on all.
    pub fn act_and_eval(&self, explains: &[&str]) {
        let start = self.dir.path().join("start.png");
        start_view(&self.photo).save(&start).unwrap();
        vcp()
            .arg("act")
            .arg(&self.out)
            .arg(&start)
            .assert()
            .success()
            .stdout(predicates::str::starts_with("1\n"));
        let verbose = vcp()
            .args(["act", "--verbose"])
            .arg(self.out.join("model.json"))
            .arg(&start)
            .assert()
            .success();
        let said = String::from_utf8_lossy(&verbose.get_output().stdout).into_owned();
        for phrase in explains {
            assert!(
                said.contains(phrase),
                "`vcp act --verbose` must say {phrase:?}: {said}"
            );
        }
        vcp()
            .args(["eval", "--episodes", "10"])
            .arg(&self.out)
            .arg(&self.job)
            .assert()
            .success()
            .stdout(
                predicates::str::contains("10 episodes")
                    .and(predicates::str::contains("success 100.0%")),
            );
    }
}
