//! Extra-Trees: determinism across threads and subtrees, exact fits, and the model format.

mod seeds;

use std::sync::Arc;

use rand::RngExt;
use vcp_core::exec::{EncodedTask, LocalExecutor, Shared, Task, TaskError, decode_task};
use vcp_core::seed::Seed;
use vcp_core::trees::{
    ExtraTreesParams, FeatureMatrix, Forest, ForestKind, ForestScore, FormatError, LearningSet,
    ModelEncoder, Node, ScoredTree, ScoredTreeTask, Tree, TreeTask, build_subtree, build_tree,
    build_tree_top, fit_forest, fit_forest_by_subtrees, fit_forest_scored,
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

/// A forest file reads back to the same forest; small ones of each kind are seeds of the
/// `model_file` fuzz target, without their checksum (the target appends it, so that the fuzzer
/// reaches the trees behind it).
#[test]
fn small_forests_read_back_from_their_bytes_the_fuzz_seeds() {
    for (name, data) in [
        ("regression", regression_set(24, 3, 1)),
        ("classification", classification_set(24, 3, 2)),
    ] {
        let bytes = fit(1, &Arc::new(data), &params(2, None, 6), 5).to_bytes();
        let read = Forest::from_bytes(&bytes).unwrap();
        assert_eq!(read.to_bytes(), bytes);
        seeds::write(
            "model_file",
            &format!("{name}.trees"),
            &bytes[..bytes.len() - 32],
        );
    }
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
    let vcp_core::trees::Targets::Regression(y) = data.targets() else {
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

/// `fit_forest_scored` on `threads` threads: the trees in the order they were handed over,
/// their leaves, and the scores and model bytes added up from them as they came.
fn fit_scored(
    threads: usize,
    data: &Arc<LearningSet>,
    test: &Arc<LearningSet>,
    p: &ExtraTreesParams,
    seed: u64,
) -> (Vec<ScoredTree>, f64, f64, Vec<u8>) {
    let executor = LocalExecutor::new(threads).unwrap();
    let kind = ForestKind::of(data.targets());
    let mut training = ForestScore::new(kind, data.n_rows());
    let mut testing = ForestScore::new(kind, test.n_rows());
    let (mut encoder, mut model) = ModelEncoder::new(kind, data.n_features(), p.n_trees).unwrap();
    let mut trees = Vec::new();
    fit_forest_scored(
        &executor,
        Arc::clone(data),
        Some(Shared::new(Arc::clone(test))),
        p,
        Seed::job(seed),
        |scored| {
            training
                .add_tree(&scored.tree, &scored.learning_leaves)
                .unwrap();
            testing.add_tree(&scored.tree, &scored.test_leaves).unwrap();
            model.extend(encoder.tree(&scored.tree).unwrap());
            trees.push(scored);
        },
    )
    .unwrap();
    model.extend(encoder.finish().unwrap());
    let scores = (training.score(data).unwrap(), testing.score(test).unwrap());
    (trees, scores.0, scores.1, model)
}

#[test]
fn trees_scored_fits_hand_over_the_plain_forest_its_leaves_scores_and_model_bytes() {
    for (data, test, p) in [
        (
            regression_set(1000, 5, 3),
            regression_set(300, 5, 4),
            params(10, None, 2),
        ),
        (
            classification_set(900, 4, 4),
            classification_set(200, 4, 5),
            params(10, None, 5),
        ),
    ] {
        let (data, test) = (Arc::new(data), Arc::new(test));
        let forest = fit(2, &data, &p, 5);
        let (trees, training, testing, model) = fit_scored(1, &data, &test, &p, 5);
        // The same trees, in tree order, as a plain fit.
        let plain: Vec<&Tree> = forest.trees().iter().collect();
        let scored: Vec<&Tree> = trees.iter().map(|t| &t.tree).collect();
        assert_eq!(plain, scored);
        // The leaves noted while growing are the leaves a walk finds.
        for scored in &trees {
            assert_eq!(
                scored.learning_leaves,
                scored.tree.leaf_indices(data.features())
            );
            assert_eq!(
                scored.test_leaves,
                scored.tree.leaf_indices(test.features())
            );
        }
        // The scores added tree by tree are Forest::score's to the bit; the streamed model
        // is the model file.
        assert_eq!(training.to_bits(), forest.score(&data).unwrap().to_bits());
        assert_eq!(testing.to_bits(), forest.score(&test).unwrap().to_bits());
        assert!(
            testing < training,
            "{testing} on the test set, {training} on its own"
        );
        assert_eq!(model, forest.to_bytes());
        // Any parallelism hands over the same.
        let (_, training_3, testing_3, model_3) = fit_scored(3, &data, &test, &p, 5);
        assert_eq!(training_3.to_bits(), training.to_bits());
        assert_eq!(testing_3.to_bits(), testing.to_bits());
        assert_eq!(model_3, model);
    }
}

#[test]
fn trees_scores_and_streamed_models_refuse_what_does_not_fit() {
    let data = Arc::new(regression_set(300, 3, 8));
    let classes = Arc::new(classification_set(300, 3, 9));
    let tree = build_tree(&data, &params(1, None, 2), Seed::job(1), 0).unwrap();
    let class_tree = build_tree(&classes, &params(1, None, 2), Seed::job(1), 0).unwrap();
    let leaves = tree.leaf_indices(data.features());
    let mut score = ForestScore::new(ForestKind::Regression, data.n_rows());
    // Nothing added yet: no score.
    assert!(score.score(&data).is_err());
    // A wrong count of leaves, a split node given as a leaf, a classification tree.
    assert!(score.add_tree(&tree, &leaves[1..]).is_err());
    let mut split = leaves.clone();
    split[7] = 0;
    assert!(score.add_tree(&tree, &split).is_err());
    let mut past = leaves.clone();
    past[7] = tree.n_nodes() as u32;
    assert!(score.add_tree(&tree, &past).is_err());
    assert!(score.add_tree(&class_tree, &leaves).is_err());
    score.add_tree(&tree, &leaves).unwrap();
    let fit = score.score(&data).unwrap();
    assert!(fit > 0.999, "n_min 2 nearly fits its own set: {fit}");
    // A score of another set, or of another kind, is refused.
    assert!(score.score(&regression_set(30, 3, 8)).is_err());
    assert!(score.score(&classes).is_err());

    // A model encoder takes exactly the header's trees, each of the forest's kind and width.
    let (mut encoder, _) = ModelEncoder::new(ForestKind::Regression, 3, 2).unwrap();
    assert!(encoder.tree(&class_tree).is_err());
    encoder.tree(&tree).unwrap();
    let (mut short, _) = ModelEncoder::new(ForestKind::Regression, 3, 2).unwrap();
    short.tree(&tree).unwrap();
    assert!(short.finish().is_err(), "one tree of two");
    encoder.tree(&tree).unwrap();
    assert!(encoder.tree(&tree).is_err(), "a third tree of two");
    let (mut narrow, _) = ModelEncoder::new(ForestKind::Regression, 1, 1).unwrap();
    assert!(
        narrow.tree(&tree).is_err(),
        "the tree tests attributes 1 and 2"
    );
    assert!(ModelEncoder::new(ForestKind::Regression, 3, 0).is_err());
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
    // A scored tree task sends the learning set and the test set as blobs, and gives the
    // tree of the plain task; a test set of another width is refused.
    let mut scored = ScoredTreeTask {
        tree: task.clone(),
        test_set: Some(Shared::new(Arc::new(regression_set(1500, 3, 14)))),
    };
    let encoded = EncodedTask::encode(&scored).unwrap();
    assert_eq!(encoded.blobs.len(), 2);
    let decoded: ScoredTreeTask = decode_task(&encoded).unwrap();
    let output = scored.run().unwrap();
    assert_eq!(output.tree, tree);
    assert_eq!(decoded.run().unwrap(), output);
    assert_eq!(decoded.id(), task.id());
    scored.test_set = Some(Shared::new(Arc::new(regression_set(1500, 4, 14))));
    assert!(matches!(scored.run(), Err(TaskError::InvalidInput(_))));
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
