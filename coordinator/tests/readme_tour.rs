//! The README's five-minute tour, run as written: every line of its `sh` block, through `sh`
//! (so patterns such as `runs/small-*/` expand as they do for a user), in a temporary copy of
//! `examples/`, with this build's `vcp` first on the PATH.

use std::path::Path;
use std::process::Command;

/// The commands of the tour's first `sh` block, comments and blank lines dropped.
fn tour_commands() -> Vec<String> {
    let readme = include_str!("../../README.md");
    let section = readme
        .split("## A five-minute tour")
        .nth(1)
        .expect("the README has a section \"A five-minute tour\"");
    let block = section
        .split("```sh\n")
        .nth(1)
        .and_then(|rest| rest.split("\n```").next())
        .expect("the tour has a ```sh block");
    block
        .lines()
        .map(|line| line.split(" # ").next().unwrap_or("").trim().to_owned())
        .filter(|line| !line.is_empty() && !line.starts_with('#'))
        .collect()
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_tree(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

#[test]
fn the_readme_tour_runs_as_written() {
    let commands = tour_commands();
    for verb in ["run", "render", "act", "eval", "predict"] {
        assert!(
            commands
                .iter()
                .any(|c| c.starts_with(&format!("vcp {verb} "))),
            "the tour shows `vcp {verb}`: {commands:?}"
        );
    }
    let dir = tempfile::tempdir().unwrap();
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    copy_tree(&repo.join("examples"), &dir.path().join("examples"));
    let bin_dir = Path::new(env!("CARGO_BIN_EXE_vcp")).parent().unwrap();
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut outputs = Vec::new();
    for command in &commands {
        let output = Command::new("sh")
            .arg("-c")
            .arg(command)
            .current_dir(dir.path())
            .env("PATH", &path)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&output.stdout).into_owned();
        assert!(
            output.status.success(),
            "`{command}` failed ({}):\n{stdout}\n{}",
            output.status,
            String::from_utf8_lossy(&output.stderr)
        );
        outputs.push((command.clone(), stdout));
    }
    // What the tour says each step gives.
    let summary = dir.path().join("runs/small-rlvc/summary.png");
    assert!(summary.is_file(), "{} missing", summary.display());
    let (_, evaluated) = outputs
        .iter()
        .find(|(c, _)| c.starts_with("vcp eval "))
        .unwrap();
    assert_eq!(
        evaluated
            .lines()
            .filter(|l| l.contains("episodes on"))
            .count(),
        2,
        "one evaluation per run the pattern matched:\n{evaluated}"
    );
    let species = std::fs::read_to_string(dir.path().join("species.csv")).unwrap();
    assert_eq!(
        species.lines().count(),
        151,
        "a header and one species per iris"
    );
}
