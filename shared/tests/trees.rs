//! Extra-Trees: determinism across threads and subtrees, exact fits, and the model format.

use std::sync::Arc;

use rand::RngExt;
use vcp_shared::exec::{EncodedTask, LocalExecutor, Shared, Task, TaskError, decode_task};
use vcp_shared::seed::Seed;
use vcp_shared::trees::{
    ExtraTreesParams, FeatureMatrix, Forest, FormatError, LearningSet, Node, ScoreTask, Tree,
    TreeTask, build_subtree, build_tree, build_tree_top, fit_forest, fit_forest_by_subtrees,
    score_forest, score_forest_by,
};

/// `n` rows of `d` uniform attributes with a nonlinear noisy target.
fn regression_set(n: usize, d: usize, seed: u64) -> LearningSet {
    let mut rng = Seed::job(seed).rng();
    let x: Vec<f32> = (0..n * d).map(|_| rng.random::<f32>()).collect();
    let features = FeatureMatrix::from_columns(n, d, x).unwrap();
    let y = (0..n)
        .map(|r| {
            let v = |f: usize| f64::from(features.get(r, f % d));
            (6.0 * v(0)).sin() + v(1) * v(2) + 0.1 * rng.random::<f64>()
        })
        .collect();
    LearningSet::regression(features, y).unwrap()
}

/// Three classes in overlapping clusters, so some leaves hold mixed distributions.
fn classification_set(n: usize, d: usize, seed: u64) -> LearningSet {
    let mut rng = Seed::job(seed).rng();
    let labels: Vec<u32> = (0..n).map(|_| rng.random_range(0..3u32)).collect();
    let mut x = vec![0.0f32; n * d];
    for f in 0..d {
        for (r, &label) in labels.iter().enumerate() {
            x[f * n + r] = label as f32 * 0.5 + rng.random::<f32>();
        }
    }
    // Duplicate rows with different labels force impure leaves.
    for f in 0..d {
        x[f * n + 1] = x[f * n];
    }
    let mut labels = labels;
    labels[1] = (labels[0] + 1) % 3;
    LearningSet::classification(FeatureMatrix::from_columns(n, d, x).unwrap(), labels, 3).unwrap()
}

fn params(n_trees: usize, k: Option<usize>, n_min: usize) -> ExtraTreesParams {
    ExtraTreesParams {
        n_trees,
        k,
        n_min,
        max_depth: None,
    }
}

fn fit(threads: usize, data: &Arc<LearningSet>, p: &ExtraTreesParams, seed: u64) -> Forest {
    let executor = LocalExecutor::new(threads).unwrap();
    fit_forest(&executor, Arc::clone(data), p, Seed::job(seed)).unwrap()
}

#[test]
fn trees_forest_bytes_are_identical_on_1_2_and_4_threads() {
    for (data, p) in [
        (regression_set(400, 5, 1), params(8, None, 2)),
        (classification_set(300, 4, 2), params(8, None, 2)),
    ] {
        let data = Arc::new(data);
        let one = fit(1, &data, &p, 11).to_bytes();
        assert_eq!(
            one,
            fit(2, &data, &p, 11).to_bytes(),
            "2 threads differ from 1"
        );
        assert_eq!(
            one,
            fit(4, &data, &p, 11).to_bytes(),
            "4 threads differ from 1"
        );
    }
}

#[test]
fn trees_assembled_from_depth_2_subtrees_equal_the_one_go_tree() {
    let cases = [
        (regression_set(500, 4, 3), params(1, Some(2), 2)),
        (regression_set(300, 3, 4), params(1, None, 5)),
        (classification_set(300, 4, 5), params(1, None, 2)),
    ];
    for (data, p) in cases {
        for tree_index in 0..3 {
            let seed = Seed::job(99);
            let whole = build_tree(&data, &p, seed, tree_index).unwrap();
            let top = build_tree_top(&data, &p, seed, tree_index, 2).unwrap();
            // A cut can isolate a single sample, so a depth-2 top has 2 to 4 frontiers.
            assert!((2..=4).contains(&top.frontiers().len()));
            let subtrees: Vec<Tree> = top
                .frontiers()
                .map(|path| build_subtree(&data, &p, seed, tree_index, path).unwrap())
                .collect();
            let assembled = top.graft(&subtrees).unwrap();
            assert_eq!(assembled, whole, "tree {tree_index}");
        }
    }
}

#[test]
fn trees_forest_by_subtrees_has_the_bytes_of_the_forest_by_trees() {
    let data = Arc::new(regression_set(300, 4, 6));
    let mut p = params(5, None, 2);
    p.max_depth = Some(9);
    let executor = LocalExecutor::new(2).unwrap();
    let by_trees = fit_forest(&executor, Arc::clone(&data), &p, Seed::job(5)).unwrap();
    for depth in [0, 1, 2, 3] {
        let by_subtrees =
            fit_forest_by_subtrees(&executor, Arc::clone(&data), &p, Seed::job(5), depth).unwrap();
        assert_eq!(
            by_subtrees.to_bytes(),
            by_trees.to_bytes(),
            "split depth {depth}"
        );
    }
}

#[test]
fn trees_serialized_bytes_repeat_for_one_seed_and_change_with_it() {
    let data = Arc::new(regression_set(300, 3, 7));
    let p = params(4, None, 2);
    let first = fit(2, &data, &p, 21).to_bytes();
    assert_eq!(first, fit(2, &data, &p, 21).to_bytes());
    assert_ne!(first, fit(2, &data, &p, 22).to_bytes());
}

#[test]
fn trees_totally_randomised_trees_fit_a_noiseless_step_exactly() {
    let n = 200;
    let x: Vec<f32> = (0..n).map(|i| i as f32 / n as f32).collect();
    let y: Vec<f64> = x
        .iter()
        .map(|&v| if v < 0.37 { -1.0 } else { 2.5 })
        .collect();
    let features = FeatureMatrix::from_columns(n, 1, x.clone()).unwrap();
    let data = Arc::new(LearningSet::regression(features, y.clone()).unwrap());
    let forest = fit(2, &data, &params(10, Some(1), 2), 3);
    for (v, target) in x.iter().zip(&y) {
        assert_eq!(forest.predict_row(&[*v]).unwrap(), *target, "at x = {v}");
    }
    assert_eq!(forest.score(&data).unwrap(), 1.0);
}

#[test]
fn trees_with_k_1_have_a_structure_independent_of_the_outputs() {
    let data = regression_set(300, 4, 14);
    let vcp_shared::trees::Targets::Regression(y) = data.targets() else {
        unreachable!()
    };
    let other_y: Vec<f64> = y.iter().map(|v| (v * 7.0).cos() + 3.0).collect();
    let other = LearningSet::regression(data.features().clone(), other_y).unwrap();
    let p = params(1, Some(1), 2);
    let structure = |tree: &Tree| -> Vec<Option<(u32, f32, u32)>> {
        tree.nodes()
            .iter()
            .map(|n| match *n {
                Node::Split {
                    feature,
                    threshold,
                    right,
                } => Some((feature, threshold, right)),
                _ => None,
            })
            .collect()
    };
    let a = build_tree(&data, &p, Seed::job(3), 0).unwrap();
    let b = build_tree(&other, &p, Seed::job(3), 0).unwrap();
    assert_eq!(structure(&a), structure(&b));
    assert_ne!(a, b, "the leaves do depend on the outputs");
}

#[test]
fn trees_scoring_as_tasks_gives_the_same_score_on_1_and_several_threads() {
    for (data, p) in [
        (regression_set(1000, 5, 3), params(10, None, 2)),
        (classification_set(900, 4, 4), params(10, None, 2)),
    ] {
        let data = Arc::new(data);
        let forest = Shared::new(Arc::new(fit(2, &data, &p, 5)));
        let set = Shared::new(Arc::clone(&data));
        let serial = forest.score(&data).unwrap();
        // Row ranges of 37 rows (28 tasks, the last one shorter), and the default split.
        let by_37 = |threads: usize| {
            let executor = LocalExecutor::new(threads).unwrap();
            score_forest_by(&executor, &forest, &set, 37).unwrap()
        };
        let one = by_37(1);
        assert_eq!(one.to_bits(), by_37(2).to_bits(), "2 threads differ from 1");
        assert_eq!(one.to_bits(), by_37(4).to_bits(), "4 threads differ from 1");
        assert!(
            (one - serial).abs() < 1e-12,
            "{one} against serial {serial}"
        );
        let executor = LocalExecutor::new(3).unwrap();
        let default = score_forest(&executor, &forest, &set).unwrap();
        assert!(
            (default - serial).abs() < 1e-12,
            "{default} against {serial}"
        );
        // One task over every row is the serial order exactly.
        assert_eq!(
            score_forest_by(&executor, &forest, &set, 1000)
                .unwrap()
                .to_bits(),
            serial.to_bits()
        );
    }
}

#[test]
fn trees_classification_of_separable_classes_is_perfect_on_the_training_set() {
    let n = 300;
    let mut rng = Seed::job(8).rng();
    let labels: Vec<u32> = (0..n).map(|i| (i % 2) as u32).collect();
    let mut x = vec![0.0f32; n * 3];
    for f in 0..3 {
        for r in 0..n {
            let offset = if f == 1 { 3.0 * labels[r] as f32 } else { 0.0 };
            x[f * n + r] = rng.random::<f32>() + offset;
        }
    }
    let features = FeatureMatrix::from_columns(n, 3, x).unwrap();
    let data = Arc::new(LearningSet::classification(features, labels, 2).unwrap());
    let forest = fit(2, &data, &ExtraTreesParams::classification_defaults(), 4);
    assert_eq!(forest.score(&data).unwrap(), 1.0);
    let mut proba = [0.0; 2];
    forest
        .predict_proba_row(&[0.5, 3.5, 0.5], &mut proba)
        .unwrap();
    assert_eq!(proba, [0.0, 1.0]);
    assert_eq!(forest.predict_class_row(&[0.5, 0.5, 0.5]).unwrap(), 0);
    let batch = forest.predict_proba(data.features()).unwrap();
    let mut row = [0.0f32; 3];
    for r in 0..n {
        data.features().copy_row(r, &mut row);
        forest.predict_proba_row(&row, &mut proba).unwrap();
        assert_eq!(proba, batch[2 * r..2 * r + 2], "row {r}");
    }
}

#[test]
fn trees_regression_generalises_on_held_out_rows() {
    let data = regression_set(1500, 3, 9);
    let train: Vec<usize> = (0..1000).collect();
    let test: Vec<usize> = (1000..1500).collect();
    let train = Arc::new(data.select_rows(&train).unwrap());
    let test = data.select_rows(&test).unwrap();
    let forest = fit(2, &train, &params(20, None, 2), 1);
    let r2 = forest.score(&test).unwrap();
    assert!(r2 > 0.9, "held-out R² {r2}");
    let batch = forest.predict(test.features()).unwrap();
    let mut row = [0.0f32; 3];
    for (r, &p) in batch.iter().enumerate().take(20) {
        test.features().copy_row(r, &mut row);
        assert_eq!(forest.predict_row(&row).unwrap(), p);
    }
}

#[test]
fn trees_model_files_round_trip_and_stay_within_24_bytes_per_node() {
    for data in [regression_set(300, 3, 10), classification_set(300, 3, 11)] {
        let classification = data.targets().n_classes().is_some();
        let forest = fit(1, &Arc::new(data), &params(3, None, 2), 2);
        let mixed_leaves = forest.trees()[0]
            .nodes()
            .iter()
            .filter(|n| matches!(n, Node::Distribution(_)))
            .count();
        assert_eq!(
            classification,
            mixed_leaves > 0,
            "the format's every leaf kind is exercised"
        );
        let bytes = forest.to_bytes();
        assert_eq!(Forest::from_bytes(&bytes).unwrap(), forest);
        let per_node = bytes.len() as f64 / forest.n_nodes() as f64;
        assert!(per_node <= 24.0, "{per_node} bytes per node");
        let sent = postcard::to_stdvec(&forest).unwrap();
        assert_eq!(postcard::from_bytes::<Forest>(&sent).unwrap(), forest);
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("model.bin");
        forest.save(&path).unwrap();
        assert_eq!(Forest::load(&path).unwrap(), forest);
    }
}

fn small_model_bytes() -> Vec<u8> {
    fit(
        1,
        &Arc::new(classification_set(60, 2, 12)),
        &params(2, None, 2),
        3,
    )
    .to_bytes()
}

#[test]
fn trees_model_files_truncated_anywhere_are_refused() {
    let bytes = small_model_bytes();
    for len in 0..bytes.len() {
        let error = Forest::from_bytes(&bytes[..len]).unwrap_err();
        let expected = match len {
            0..8 => matches!(error, FormatError::NotAModel),
            8..60 => matches!(error, FormatError::Truncated { .. }),
            _ => matches!(error, FormatError::Checksum),
        };
        assert!(expected, "length {len}: {error}");
    }
}

#[test]
fn trees_model_files_with_any_corrupted_byte_are_refused() {
    let bytes = small_model_bytes();
    for at in 0..bytes.len() {
        let mut corrupted = bytes.clone();
        corrupted[at] ^= 0x10;
        let error = Forest::from_bytes(&corrupted).unwrap_err();
        assert!(error.to_string().contains("model"), "byte {at}: {error}");
    }
}

#[test]
fn trees_model_files_from_a_newer_version_are_refused_by_name() {
    let mut bytes = small_model_bytes();
    bytes[8..12].copy_from_slice(&2u32.to_le_bytes());
    let error = Forest::from_bytes(&bytes).unwrap_err();
    assert!(
        matches!(
            error,
            FormatError::NewerVersion {
                found: 2,
                supported: 1
            }
        ),
        "{error}"
    );
    assert!(error.to_string().contains("newer"), "{error}");
}

#[test]
fn trees_model_files_with_a_valid_checksum_but_a_broken_tree_are_refused() {
    let bytes = small_model_bytes();
    let content = &bytes[..bytes.len() - 32];
    // The first node of the first tree starts after the header and the tree's two counts;
    // point the root's right child at itself, then re-seal the file.
    let mut broken = content.to_vec();
    broken[36 + 8..36 + 12].copy_from_slice(&0u32.to_le_bytes());
    broken.extend_from_slice(blake3::hash(&broken).as_bytes());
    let error = Forest::from_bytes(&broken).unwrap_err();
    assert!(matches!(error, FormatError::Malformed(_)), "{error}");
}

#[test]
fn trees_resealed_random_corruptions_never_panic() {
    // Corruptions that keep a valid checksum reach the structural checks; whatever they
    // accept must still be safe to predict with.
    let bytes = small_model_bytes();
    let content = &bytes[..bytes.len() - 32];
    let mut rng = Seed::job(15).rng();
    let mut refused = 0;
    for _ in 0..300 {
        let mut mutated = content.to_vec();
        for _ in 0..rng.random_range(1..4) {
            let at = rng.random_range(28..mutated.len());
            mutated[at] = rng.random();
        }
        mutated.extend_from_slice(blake3::hash(&mutated).as_bytes());
        match Forest::from_bytes(&mutated) {
            Ok(forest) => {
                let row = vec![0.5f32; forest.n_features()];
                let _ = forest.predict_class_row(&row);
            }
            Err(_) => refused += 1,
        }
    }
    assert!(refused > 0);
}

#[test]
fn trees_tasks_survive_the_wire_and_received_trees_are_validated() {
    // Large enough to travel as a blob beside the payload, not inside it.
    let data = Arc::new(regression_set(2000, 3, 13));
    let task = TreeTask {
        learning_set: data.into(),
        params: params(1, None, 2),
        forest_seed: Seed::job(1),
        tree_index: 4,
    };
    let encoded = EncodedTask::encode(&task).unwrap();
    assert_eq!(encoded.blobs.len(), 1);
    assert!(
        encoded.payload.len() < 200,
        "{} bytes",
        encoded.payload.len()
    );
    let decoded: TreeTask = decode_task(&encoded).unwrap();
    let tree = task.run().unwrap();
    assert_eq!(decoded.run().unwrap(), tree);
    // A scoring task sends the forest and the set as blobs; a range past the set is refused.
    let forest = fit(1, task.learning_set.arc(), &params(20, None, 2), 3);
    let mut score = ScoreTask {
        forest: Shared::new(Arc::new(forest)),
        data: task.learning_set.clone(),
        start: 100,
        end: 900,
    };
    let encoded = EncodedTask::encode(&score).unwrap();
    assert_eq!(encoded.blobs.len(), 2);
    // A forest shared with its model bytes encodes to the very same blob, and the model bytes
    // read from it are the model file's.
    let forest = (*score.forest).clone();
    let model = forest.to_bytes();
    let (shared, model_file) = forest.into_shared_with_model();
    assert_eq!(model_file.as_ref(), model.as_slice());
    let again = ScoreTask {
        forest: shared,
        ..score.clone()
    };
    let encoded_again = EncodedTask::encode(&again).unwrap();
    assert_eq!(encoded_again.payload, encoded.payload);
    assert_eq!(encoded_again.blobs[0].bytes(), encoded.blobs[0].bytes());
    // A forest small enough to travel inline has its model bytes on their own.
    let small = fit(1, task.learning_set.arc(), &params(1, None, 1000), 3);
    let (_, small_file) = small.clone().into_shared_with_model();
    assert_eq!(small_file.as_ref(), small.to_bytes().as_slice());
    let decoded: ScoreTask = decode_task(&encoded).unwrap();
    assert_eq!(decoded.run().unwrap(), score.run().unwrap());
    score.end = 2001;
    assert!(matches!(score.run(), Err(TaskError::InvalidInput(_))));
    let bytes = postcard::to_stdvec(&tree).unwrap();
    assert_eq!(postcard::from_bytes::<Tree>(&bytes).unwrap(), tree);
    // A tree whose root points past its end must not deserialize.
    let bogus = Tree::from_parts(
        vec![
            Node::Split {
                feature: 0,
                threshold: 0.5,
                right: 7,
            },
            Node::Value(1.0),
            Node::Value(2.0),
        ],
        vec![],
        0,
    );
    assert!(bogus.is_err());
}

#[test]
fn trees_bad_inputs_are_errors_not_panics() {
    assert!(FeatureMatrix::from_columns(2, 2, vec![0.0, 1.0, f32::NAN, 2.0]).is_err());
    assert!(FeatureMatrix::from_columns(2, 2, vec![0.0; 3]).is_err());
    let features = FeatureMatrix::from_columns(2, 1, vec![0.0, 1.0]).unwrap();
    assert!(LearningSet::classification(features.clone(), vec![0, 2], 2).is_err());
    assert!(LearningSet::regression(features.clone(), vec![0.0]).is_err());
    let data = Arc::new(LearningSet::regression(features, vec![0.0, 1.0]).unwrap());
    let executor = LocalExecutor::new(1).unwrap();
    assert!(
        fit_forest(
            &executor,
            Arc::clone(&data),
            &params(1, None, 1),
            Seed::job(0)
        )
        .is_err()
    );
    let forest = fit(1, &data, &params(1, None, 2), 0);
    assert!(forest.predict_row(&[0.0, 1.0]).is_err());
    assert!(forest.predict_class_row(&[0.0]).is_err());
}
