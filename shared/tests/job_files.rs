//! Job files: every mistake a user can make is refused with a message naming the file and key.

use std::path::Path;
use vcp_core::job::{Job, JobError, parse_job};

mod common;

use common::MAZE_JOB as GOOD;

fn parse(text: &str) -> Result<Job, JobError> {
    parse_job(text, Path::new("jobs/maze.toml"), Path::new("."))
}

#[test]
fn a_good_job_parses_with_defaults() {
    let Job::QLearning(job) = parse(GOOD).unwrap() else {
        panic!("a q-learning job")
    };
    assert_eq!(job.name, "maze");
    assert_eq!(job.q_learning.episodes, 50);
    assert_eq!(
        job.q_learning.max_steps, 200,
        "unset keys take their defaults"
    );
    assert_eq!(job.evaluation.episodes, 10);
}

#[test]
fn a_misspelt_key_is_refused_by_name() {
    let text = GOOD.replace("discount = 0.9", "discont = 0.9");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("jobs/maze.toml"), "{message}");
    assert!(message.contains("discont"), "{message}");
    assert!(
        message.contains("discount"),
        "the message lists the expected keys: {message}"
    );
}

#[test]
fn a_wrong_type_is_refused_with_what_was_expected() {
    let text = GOOD.replace("episodes = 50", "episodes = \"many\"");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("episodes"), "{message}");
    assert!(message.contains("expected u64"), "{message}");
}

#[test]
fn out_of_range_values_name_the_dotted_key() {
    let text = GOOD.replace("discount = 0.9", "discount = 1.5");
    let message = parse(&text).unwrap_err().to_string();
    assert!(message.contains("`q_learning.discount`"), "{message}");
    assert!(message.contains("[0, 1)"), "{message}");
    let text = GOOD.replace("[evaluation]\nepisodes = 10", "[evaluation]\nepisodes = 0");
    assert!(
        parse(&text)
            .unwrap_err()
            .to_string()
            .contains("`evaluation.episodes`")
    );
}

#[test]
fn unknown_kinds_tasks_and_bad_layouts_are_refused() {
    let message = parse(&GOOD.replace("q-learning", "q-lerning"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("`kind`"), "{message}");
    // One list of kinds, each named: the learners and the forests on a dataset.
    for kind in vcp_core::job::JOB_KINDS {
        assert!(message.contains(&format!("{kind:?}")), "{kind}: {message}");
    }
    let message = parse(&GOOD.replace("task.gridworld", "task.gridwrld"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("gridwrld"), "{message}");
    let message = parse(&GOOD.replace("#S.G#", "#S.?#"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("`task.gridworld.layout`"), "{message}");
    assert!(message.contains("'?'"), "{message}");
    let message = parse(&GOOD.replace("kind = \"q-learning\"\n", ""))
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("`kind`") && message.contains("extra-trees"),
        "{message}"
    );
}

#[test]
fn layout_files_are_read_relative_to_the_job_and_missing_ones_are_named() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("maze.txt"), "#####\n#S.G#\n#####\n").unwrap();
    let text = GOOD.replace(
        "layout = \"\"\"\n#####\n#S.G#\n#####\n\"\"\"",
        "layout_file = \"maze.txt\"",
    );
    let Job::QLearning(job) = parse_job(&text, &dir.path().join("job.toml"), dir.path()).unwrap()
    else {
        panic!("a q-learning job")
    };
    let vcp_core::env::TaskSpec::Gridworld(grid) = job.task else {
        panic!("a gridworld")
    };
    assert!(grid.layout.contains("#S.G#"));

    let missing = text.replace("maze.txt", "nowhere.txt");
    let message = parse_job(&missing, &dir.path().join("job.toml"), dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("layout_file") && message.contains("nowhere.txt"),
        "{message}"
    );
}

#[test]
fn a_missing_job_file_is_named() {
    let message = vcp_core::job::load_job(Path::new("no/such/job.toml"))
        .unwrap_err()
        .to_string();
    assert!(message.contains("no/such/job.toml"), "{message}");
}

/// The examples' folder, where `iris-species.toml` reads `data/iris.csv`.
fn examples() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

fn iris() -> String {
    std::fs::read_to_string(examples().join("iris-species.toml")).unwrap()
}

#[test]
fn an_extra_trees_job_round_trips_through_its_resolved_form() {
    let job = vcp_core::job::load_job(&examples().join("iris-species.toml")).unwrap();
    assert_eq!((job.kind(), job.name()), ("extra-trees", "iris-species"));
    // Resolved, the CSV travels inside the job: read back, it names no path at all.
    let resolved = job.to_resolved_toml().unwrap();
    assert!(resolved.contains("csv_inline") && !resolved.contains("data/iris.csv"));
    let again = vcp_core::job::parse_submitted_job(&resolved, Path::new("r.toml"));
    assert_eq!(again.unwrap(), job);
}

#[test]
fn a_q_learning_job_round_trips_through_its_resolved_form() {
    let job = vcp_core::job::load_job(&examples().join("gridworld-q-learning.toml")).unwrap();
    let resolved = job.to_resolved_toml().unwrap();
    let again = vcp_core::job::parse_submitted_job(&resolved, Path::new("r.toml"));
    assert_eq!(again.unwrap(), job);
}

#[test]
fn a_bad_forest_key_is_named() {
    let parse = |text: &str| {
        parse_job(text, Path::new("iris.toml"), &examples())
            .unwrap_err()
            .to_string()
    };
    let error = parse(&iris().replace("n_trees = 100", "n_tree = 100"));
    assert!(error.contains("n_tree"), "{error}");
    let error = parse(&iris().replace("n_min = 2", "n_min = 1"));
    assert!(
        error.contains("`forest`") && error.contains("n_min"),
        "{error}"
    );
}

#[test]
fn a_submitted_extra_trees_job_must_carry_its_csv() {
    let error = vcp_core::job::parse_submitted_job(&iris(), Path::new("submitted job"))
        .unwrap_err()
        .to_string();
    assert!(
        error.contains("`data.csv`") && error.contains("no file path in a submitted job"),
        "{error}"
    );
}
