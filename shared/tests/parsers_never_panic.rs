//! Property tests: job files and CSV text, mutated at random from the examples and the tests'
//! own inputs, are parsed and validated without a panic (an answer, `Ok` or a refusal, always
//! comes back). The case counts are bounded so the suite stays fast; `bench/fuzz.sh` runs
//! the same properties for longer. The mutations are shared with `model_files.rs`.

mod mutate;
mod seeds;
use mutate::{apply, config, edit};

use proptest::prelude::*;
use std::path::{Path, PathBuf};
use vcp_core::job::parse_job;
use vcp_core::trees::{features_from_csv, learning_set_from_csv};

fn examples() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples")
}

/// The example job files, sorted.
fn example_files() -> Vec<PathBuf> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(examples())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 10, "{files:?}");
    files
}

/// Every example job file, the seeds of the job mutations.
fn job_seeds() -> Vec<String> {
    example_files()
        .iter()
        .map(|p| std::fs::read_to_string(p).unwrap())
        .collect()
}

const CSV_SEEDS: &[&str] = &[
    "x,y,label\n0.5,1,a\n1.5,2,b\n2.5,3,a\n",
    "a, b ,target\n1,2,0.5\n3,4,1.5\r\n\n5,6,2.5\n",
    "target,x1,x2,x3\n1,0,0,0\n2,1,1,1\n3,1e3,-2,0.25\n",
];

/// The mutations start from valid inputs: the example job files are accepted, and so are the
/// CSV seeds; all are seeds of the `job_file` and `csv` fuzz targets.
#[test]
fn the_fuzz_seeds_are_accepted() {
    for (path, text) in example_files().iter().zip(job_seeds()) {
        let name = path.file_name().unwrap().to_str().unwrap();
        let kind = text
            .lines()
            .find_map(|line| line.strip_prefix("kind = "))
            .unwrap_or_default()
            .trim_matches('"');
        match parse_job(&text, path, &examples()) {
            Ok(job) => assert_eq!(job.kind(), kind, "{name}"),
            Err(e) => panic!("{name}: {e}"),
        }
        seeds::write("job_file", name, text.as_bytes());
    }
    for (i, (csv, target, classification)) in [
        (CSV_SEEDS[0], "label", true),
        (CSV_SEEDS[1], "target", false),
        (CSV_SEEDS[2], "target", false),
    ]
    .into_iter()
    .enumerate()
    {
        learning_set_from_csv(csv, target, classification).unwrap_or_else(|e| panic!("{csv}: {e}"));
        seeds::write("csv", &format!("seed-{i}.csv"), csv.as_bytes());
    }
}

proptest! {
    #![proptest_config(config())]

    #[test]
    fn mutated_job_files_are_answered_without_a_panic(
        seed in any::<usize>(),
        edits in prop::collection::vec(edit(), 1..6),
    ) {
        let seeds = job_seeds();
        let text = apply(&seeds[seed % seeds.len()], &edits);
        // Accepted or refused; a refusal names the file.
        if let Err(error) = parse_job(&text, Path::new("mutated.toml"), &examples()) {
            prop_assert!(error.to_string().contains("mutated.toml"), "{}", error);
        }
    }

    #[test]
    fn mutated_csv_is_answered_without_a_panic(
        seed in any::<usize>(),
        edits in prop::collection::vec(edit(), 1..8),
        classification in any::<bool>(),
    ) {
        let text = apply(CSV_SEEDS[seed % CSV_SEEDS.len()], &edits);
        for target in ["label", "target", "y", "x"] {
            let _ = learning_set_from_csv(&text, target, classification);
        }
        let _ = features_from_csv(&text, &["x".to_owned(), "a".to_owned()]);
    }
}
