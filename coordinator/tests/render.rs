//! `vcp render` and `vcp tasks` on every bundled example: what a user checks before learning.

mod common;

use common::vcp;
use predicates::prelude::*;
use std::path::{Path, PathBuf};

fn examples() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        // Extra-Trees jobs learn from a table: they have no task to render.
        .filter(|p| {
            !std::fs::read_to_string(p)
                .unwrap()
                .contains("kind = \"extra-trees\"")
        })
        .collect();
    files.sort();
    files
}

#[test]
fn every_example_renders_its_task() {
    let dir = tempfile::tempdir().unwrap();
    let files = examples();
    assert!(files.len() >= 9, "one example per thesis experiment");
    for job in files {
        let name = job.file_stem().unwrap().to_string_lossy().to_string();
        let out = dir.path().join(&name);
        vcp()
            .args(["render", "--episodes", "1", "--steps", "2", "-o"])
            .arg(&out)
            .arg(&job)
            .assert()
            .success();
        let index = std::fs::read_to_string(out.join("observations.tsv")).unwrap();
        assert_eq!(
            index.lines().count(),
            1 + 3,
            "{name}: a header and three samples"
        );
        // Plain columns a spreadsheet or `cut` reads: a value per field, no Rust debug text.
        let header: Vec<&str> = index.lines().next().unwrap().split('\t').collect();
        assert_eq!(header[..2], ["episode", "step"], "{name}");
        if name == "visual-gridworld-small" {
            let columns = ["row", "column", "image", "width", "height"];
            assert_eq!(header[2..], columns, "{name}");
        }
        for line in index.lines() {
            assert_eq!(line.split('\t').count(), header.len(), "{name}: {line}");
            assert!(!line.contains(['{', '[', '(', ' ']), "{name}: {line}");
        }
        let pngs = std::fs::read_dir(&out)
            .unwrap()
            .filter(|e| {
                e.as_ref()
                    .unwrap()
                    .path()
                    .extension()
                    .is_some_and(|x| x == "png")
            })
            .count();
        assert!(pngs >= 1, "{name}: no picture written");
        for entry in std::fs::read_dir(&out).unwrap() {
            let path = entry.unwrap().path();
            if path.extension().is_some_and(|x| x == "png") {
                image::open(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            }
        }
    }
}

#[test]
fn render_refuses_a_missing_photo_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(
        &job,
        "name = \"x\"\nkind = \"rlvc\"\nseed = 1\n[task.navigation]\nphoto = \"holiday.jpg\"\n",
    )
    .unwrap();
    vcp()
        .args(["render", "-o"])
        .arg(dir.path().join("out"))
        .arg(&job)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("task.navigation.photo")
                .and(predicate::str::contains("holiday.jpg")),
        );
}

#[test]
fn tasks_lists_every_thesis_task() {
    let out = vcp().args(["tasks", "--json"]).assert().success();
    let tasks: serde_json::Value = serde_json::from_slice(&out.get_output().stdout).unwrap();
    let names: Vec<&str> = tasks
        .as_array()
        .unwrap()
        .iter()
        .map(|t| t["name"].as_str().unwrap())
        .collect();
    for expected in [
        "gridworld",
        "binary-gridworld",
        "visual-gridworld",
        "navigation",
        "campus",
        "car-on-the-hill",
        "continuous-navigation",
    ] {
        assert!(
            names.contains(&expected),
            "{expected} missing from {names:?}"
        );
    }
}

#[test]
fn features_counts_and_draws_keypoints_and_names_bad_images() {
    let dir = tempfile::tempdir().unwrap();
    let photo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/chelsea.png");
    let out = dir.path().join("drawn.png");
    vcp()
        .args(["features", "--max-keypoints", "50", "-o"])
        .arg(&out)
        .arg(&photo)
        .assert()
        .success()
        .stdout(predicate::str::contains("50 keypoints"));
    let drawn = image::open(&out).unwrap().to_rgb8();
    let original = image::open(&photo).unwrap().to_rgb8();
    assert_eq!(drawn.dimensions(), original.dimensions());
    assert_ne!(drawn, original, "keypoints must be drawn");
    std::fs::write(dir.path().join("fake.png"), b"not a png").unwrap();
    vcp()
        .arg("features")
        .arg(dir.path().join("fake.png"))
        .assert()
        .code(2)
        .stderr(predicate::str::contains("fake.png"));
}

#[test]
fn render_warns_when_views_cannot_be_told_apart() {
    // A photograph whose left half is one flat colour: the cells cut from it show the same
    // image, and the start cell needs another move than its neighbour below.
    let dir = tempfile::tempdir().unwrap();
    let photo = image::RgbImage::from_fn(256, 192, |x, y| {
        if x < 150 || (x % 13 < 3 && y % 11 < 3) {
            image::Rgb([90, 140, 60])
        } else {
            image::Rgb([230, 220, 200])
        }
    });
    photo.save(dir.path().join("meadow.png")).unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(
        &job,
        "name = \"x\"\nkind = \"rlvc\"\nseed = 1\n[task.visual-gridworld]\n\
         layout = \"######\\n#S..G#\\n#.#..#\\n#....#\\n######\\n\"\n\
         photo = \"meadow.png\"\nview = 48\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    vcp()
        .args(["render", "--episodes", "1", "--steps", "1", "-o"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success()
        .stderr(
            // One label, plain: stderr is not a terminal here.
            predicate::str::starts_with("warning: ")
                .and(predicate::str::contains("warning:").count(1))
                .and(predicate::str::contains("\x1b").not())
                .and(predicate::str::contains("identical-looking views"))
                .and(predicate::str::contains(
                    "no policy over these features is optimal",
                ))
                .and(predicate::str::contains("perception.tsv")),
        )
        .stdout(predicate::str::contains("perception "));
    let table = std::fs::read_to_string(out.join("perception.tsv")).unwrap();
    let start = table
        .lines()
        .find(|l| l.starts_with("row 1, column 1\t"))
        .expect("the start cell is listed");
    let fields: Vec<&str> = start.split('\t').collect();
    assert_ne!(fields[2], "-", "the flat start view looks like other cells");
}

#[test]
fn render_views_writes_every_cell_with_its_moves_and_optimal_moves() {
    // A corridor S . G: right is the only optimal move, a move into a wall stays put.
    let dir = tempfile::tempdir().unwrap();
    let job = dir.path().join("job.toml");
    std::fs::write(
        &job,
        "name = \"x\"\nkind = \"rlvc\"\nseed = 1\n[task.visual-gridworld]\n\
         layout = \"#####\\n#S.G#\\n#####\\n\"\nphoto = \"coffee\"\nview = 32\ngoal_reward = 2.0\n",
    )
    .unwrap();
    let out = dir.path().join("out");
    vcp()
        .args(["render", "--views", "-o"])
        .arg(&out)
        .arg(&job)
        .assert()
        .success();
    let table: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("views.json")).unwrap()).unwrap();
    assert_eq!(table["task"], "visual-gridworld");
    assert_eq!(table["goal_reward"], 2.0);
    assert_eq!(
        table["actions"],
        serde_json::json!(["up", "right", "down", "left"])
    );
    let cells = table["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 3, "one entry per free cell");
    let expected = [
        // (start, goal, steps to goal, optimal moves, next state of up/right/down/left)
        (true, false, 2, vec![1], [0, 1, 0, 0]),
        (false, false, 1, vec![1], [1, 2, 1, 0]),
        (false, true, 0, vec![], [2, 2, 2, 1]),
    ];
    for (state, (start, goal, steps, optimal, next)) in expected.into_iter().enumerate() {
        let cell = &cells[state];
        assert_eq!(cell["state"], state);
        assert_eq!(
            (cell["row"].clone(), cell["column"].clone()),
            (1.into(), (state + 1).into())
        );
        assert_eq!(cell["start"], start, "state {state}");
        assert_eq!(cell["goal"], goal, "state {state}");
        assert_eq!(cell["steps_to_goal"], steps, "state {state}");
        assert_eq!(
            cell["optimal_actions"],
            serde_json::json!(optimal),
            "state {state}"
        );
        assert_eq!(cell["next"], serde_json::json!(next), "state {state}");
        let view = image::open(out.join(cell["view"].as_str().unwrap())).unwrap();
        assert_eq!((view.width(), view.height()), (32, 32));
    }
    // Neighbouring cells show different parts of the photograph.
    let first = image::open(out.join("views/state-0.png")).unwrap();
    let last = image::open(out.join("views/state-2.png")).unwrap();
    assert_ne!(first.as_bytes(), last.as_bytes());
}

#[test]
fn render_views_refuses_a_task_without_cells() {
    let dir = tempfile::tempdir().unwrap();
    vcp()
        .args(["render", "--views", "-o"])
        .arg(dir.path().join("out"))
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/navigation.toml"))
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("--views needs a visual-gridworld task")
                .and(predicate::str::contains("navigation")),
        );
}

#[test]
fn render_refuses_more_observations_than_it_would_write_sensibly() {
    let dir = tempfile::tempdir().unwrap();
    let job = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/gridworld-q-learning.toml");
    vcp()
        .args(["render", "--episodes", "1000000000000", "-o"])
        .arg(dir.path().join("out"))
        .arg(&job)
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("--episodes × --steps")
                .and(predicate::str::contains("at most 100000")),
        );
    assert!(!dir.path().join("out").exists(), "nothing is written");
}

#[test]
fn features_reads_an_image_path_with_its_bound() {
    // A device is a path too: it must be refused after the image bound, not read without end.
    if !Path::new("/dev/zero").exists() {
        return;
    }
    vcp()
        .args(["features", "/dev/zero"])
        .assert()
        .code(2)
        .stderr(
            predicate::str::contains("/dev/zero")
                .and(predicate::str::contains("larger than 256 MiB")),
        );
}
