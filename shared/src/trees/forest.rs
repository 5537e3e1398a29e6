//! A forest: `M` trees, predicting by the mean output (regression) or the mean class
//! frequencies (classification); and fitting one through an [`Executor`].

use super::TreesError;
use super::data::{FeatureMatrix, LearningSet, Targets};
use super::params::ExtraTreesParams;
use super::task::{ScoredTree, ScoredTreeTask, SubtreeTask, TreeTask, TreeTopTask};
use super::tree::{LOCKSTEP, Node, Tree};
use crate::exec::{Executor, Shared};
use crate::seed::Seed;

/// What a forest predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ForestKind {
    /// A real output.
    Regression,
    /// A class among `n_classes`.
    Classification {
        /// The number of classes.
        n_classes: u32,
    },
}

impl ForestKind {
    /// The kind of forest a learning set with these targets trains.
    pub fn of(targets: &Targets) -> ForestKind {
        match targets.n_classes() {
            None => ForestKind::Regression,
            Some(n_classes) => ForestKind::Classification { n_classes },
        }
    }

    /// The class count stored in the trees (0 for regression).
    pub(crate) fn n_classes(self) -> u32 {
        match self {
            ForestKind::Regression => 0,
            ForestKind::Classification { n_classes } => n_classes,
        }
    }
}

/// Checks that tree `index` can join a forest of this kind over `n_features` attributes.
pub(crate) fn check_tree_fits(
    kind: ForestKind,
    n_features: usize,
    index: usize,
    tree: &Tree,
) -> Result<(), TreesError> {
    if tree.n_classes() != kind.n_classes() {
        return Err(TreesError::MalformedTree(format!(
            "tree {index} has {} classes, the forest {}",
            tree.n_classes(),
            kind.n_classes()
        )));
    }
    if let Some(feature) = tree.max_feature().filter(|&f| f as usize >= n_features) {
        return Err(TreesError::MalformedTree(format!(
            "tree {index} tests attribute {feature} of {n_features}"
        )));
    }
    Ok(())
}

/// An Extra-Trees ensemble.
#[derive(Debug, Clone, PartialEq)]
pub struct Forest {
    kind: ForestKind,
    n_features: u32,
    trees: Vec<Tree>,
}

impl Forest {
    /// Joins trees into a forest over `n_features` attributes, checking that they all fit it.
    pub fn new(
        kind: ForestKind,
        n_features: usize,
        trees: Vec<Tree>,
    ) -> Result<Forest, TreesError> {
        let n_features_u32 = u32::try_from(n_features)
            .map_err(|_| TreesError::InvalidData(format!("{n_features} attributes is too many")))?;
        if trees.is_empty() {
            return Err(TreesError::MalformedTree(
                "a forest needs at least one tree".into(),
            ));
        }
        for (i, tree) in trees.iter().enumerate() {
            check_tree_fits(kind, n_features, i, tree)?;
        }
        Ok(Forest {
            kind,
            n_features: n_features_u32,
            trees,
        })
    }

    /// Regression or classification.
    pub fn kind(&self) -> ForestKind {
        self.kind
    }

    /// The number of attributes a row must have.
    pub fn n_features(&self) -> usize {
        self.n_features as usize
    }

    /// The trees, in tree-index order.
    pub fn trees(&self) -> &[Tree] {
        &self.trees
    }

    /// The total number of nodes over all trees.
    pub fn n_nodes(&self) -> usize {
        self.trees.iter().map(Tree::n_nodes).sum()
    }

    fn check_row(&self, row: &[f32]) -> Result<(), TreesError> {
        if row.len() != self.n_features() {
            return Err(TreesError::InvalidData(format!(
                "a row has {} attributes, the forest expects {}",
                row.len(),
                self.n_features
            )));
        }
        Ok(())
    }

    fn check_matrix(&self, x: &FeatureMatrix) -> Result<(), TreesError> {
        if x.n_features() != self.n_features() {
            return Err(TreesError::InvalidData(format!(
                "the rows have {} attributes, the forest expects {}",
                x.n_features(),
                self.n_features
            )));
        }
        Ok(())
    }

    fn require_regression(&self) -> Result<(), TreesError> {
        match self.kind {
            ForestKind::Regression => Ok(()),
            ForestKind::Classification { .. } => Err(TreesError::WrongKind(
                "a classification forest predicts classes, not values",
            )),
        }
    }

    fn require_classification(&self) -> Result<usize, TreesError> {
        match self.kind {
            ForestKind::Classification { n_classes } => Ok(n_classes as usize),
            ForestKind::Regression => Err(TreesError::WrongKind(
                "a regression forest predicts values, not classes",
            )),
        }
    }

    /// The mean of the trees' outputs for one row (regression forests). No allocation.
    pub fn predict_row(&self, row: &[f32]) -> Result<f64, TreesError> {
        self.require_regression()?;
        self.check_row(row)?;
        Ok(self.mean_value(|f| row[f]))
    }

    #[inline]
    fn mean_value(&self, value: impl Fn(usize) -> f32 + Copy) -> f64 {
        let mut sum = 0.0;
        self.for_each_leaf(value, |_, leaf| {
            if let super::Node::Value(v) = leaf {
                sum += v;
            }
        });
        sum / self.trees.len() as f64
    }

    /// Calls `visit(tree, leaf)` for the leaf each tree sends a row to, in tree order.
    ///
    /// A row's path through one tree is a chain of dependent cache misses; walking
    /// [`LOCKSTEP`] trees one level at a time keeps that many misses in flight, without
    /// allocating anything.
    #[inline]
    fn for_each_leaf<'a>(
        &'a self,
        value: impl Fn(usize) -> f32 + Copy,
        mut visit: impl FnMut(&'a Tree, &'a super::Node),
    ) {
        for group in self.trees.chunks(LOCKSTEP) {
            let mut at = [0usize; LOCKSTEP];
            let mut walking = [false; LOCKSTEP];
            walking[..group.len()].fill(true);
            let mut left = group.len();
            while left > 0 {
                for (j, tree) in group.iter().enumerate() {
                    if walking[j] {
                        match tree.child(at[j], value) {
                            Some(next) => at[j] = next,
                            None => {
                                walking[j] = false;
                                left -= 1;
                            }
                        }
                    }
                }
            }
            for (j, tree) in group.iter().enumerate() {
                visit(tree, &tree.nodes()[at[j]]);
            }
        }
    }

    /// The mean class frequencies of the trees' leaves for one row, written to `out` (one
    /// entry per class). No allocation.
    pub fn predict_proba_row(&self, row: &[f32], out: &mut [f64]) -> Result<(), TreesError> {
        let n_classes = self.require_classification()?;
        self.check_row(row)?;
        if out.len() != n_classes {
            return Err(TreesError::InvalidData(format!(
                "{} output slots for {n_classes} classes",
                out.len()
            )));
        }
        self.mean_frequencies(|f| row[f], out);
        Ok(())
    }

    fn mean_frequencies(&self, value: impl Fn(usize) -> f32 + Copy, out: &mut [f64]) {
        out.fill(0.0);
        self.for_each_leaf(value, |tree, leaf| tree.add_frequencies(leaf, out));
        let m = self.trees.len() as f64;
        out.iter_mut().for_each(|p| *p /= m);
    }

    /// Calls `visit(row, tree, leaf)` for every row of `x` and every tree, trees outside (one
    /// tree's nodes stay in cache for the whole batch), rows in order inside.
    fn for_each_row_leaf<'a>(
        &'a self,
        x: &FeatureMatrix,
        mut visit: impl FnMut(usize, &'a Tree, &'a Node),
    ) {
        for tree in &self.trees {
            tree.for_each_row_leaf(x, |row, leaf| visit(row, tree, &tree.nodes()[leaf]));
        }
    }

    /// The most likely class for one row (the first one on ties).
    pub fn predict_class_row(&self, row: &[f32]) -> Result<u32, TreesError> {
        let mut frequencies = vec![0.0; self.require_classification()?];
        self.predict_proba_row(row, &mut frequencies)?;
        Ok(argmax(&frequencies))
    }

    /// One prediction per row of `x` (regression forests).
    pub fn predict(&self, x: &FeatureMatrix) -> Result<Vec<f64>, TreesError> {
        self.require_regression()?;
        self.check_matrix(x)?;
        let mut sums = vec![0.0; x.n_rows()];
        self.for_each_row_leaf(x, |row, _, leaf| {
            if let super::Node::Value(v) = leaf {
                sums[row] += v;
            }
        });
        let m = self.trees.len() as f64;
        Ok(sums.into_iter().map(|s| s / m).collect())
    }

    /// Class frequencies for every row of `x`, row-major (`n_rows × n_classes`).
    pub fn predict_proba(&self, x: &FeatureMatrix) -> Result<Vec<f64>, TreesError> {
        let n_classes = self.require_classification()?;
        self.check_matrix(x)?;
        let mut out = vec![0.0; x.n_rows() * n_classes];
        self.for_each_row_leaf(x, |row, tree, leaf| {
            tree.add_frequencies(leaf, &mut out[row * n_classes..][..n_classes]);
        });
        let m = self.trees.len() as f64;
        out.iter_mut().for_each(|p| *p /= m);
        Ok(out)
    }

    /// The most likely class of every row of `x`.
    pub fn predict_classes(&self, x: &FeatureMatrix) -> Result<Vec<u32>, TreesError> {
        let n_classes = self.require_classification()?;
        let proba = self.predict_proba(x)?;
        Ok(proba.chunks_exact(n_classes).map(argmax).collect())
    }

    /// R² (regression) or accuracy (classification) on a learning set: a [`ForestScore`] of
    /// every tree, the trees' leaves found a few trees at a time in parallel.
    pub fn score(&self, data: &LearningSet) -> Result<f64, TreesError> {
        use rayon::prelude::*;
        let x = data.features();
        self.check_matrix(x)?;
        let mut score = ForestScore::new(self.kind, data.n_rows());
        // A few trees' leaves at a time: n_rows × 4 bytes each.
        for group in self.trees.chunks(2 * rayon::current_num_threads().max(1)) {
            let leaves: Vec<Vec<u32>> = group.par_iter().map(|t| t.leaf_indices(x)).collect();
            for (tree, leaves) in group.iter().zip(&leaves) {
                score.add_tree(tree, leaves)?;
            }
        }
        score.score(data)
    }
}

/// A forest's score on one set (R² for regression, accuracy for classification), summed tree
/// by tree from the leaf each row of the set reaches in each tree. Each row's sum adds the
/// trees in the order they are given, so adding them in tree order gives the same bits
/// wherever the leaves were found: in the tree tasks ([`fit_forest_scored`]) or by
/// [`Forest::score`]. A row's prediction is [`Forest::predict`]'s.
#[derive(Debug, Clone)]
pub struct ForestScore {
    kind: ForestKind,
    n_rows: usize,
    n_trees: usize,
    /// Per row: the sum of the trees' values (regression) or class frequencies
    /// (classification, `n_classes` per row).
    sums: Vec<f64>,
}

impl ForestScore {
    /// No tree yet, for a set of `n_rows` rows.
    pub fn new(kind: ForestKind, n_rows: usize) -> Self {
        let width = (kind.n_classes() as usize).max(1);
        ForestScore {
            kind,
            n_rows,
            n_trees: 0,
            sums: vec![0.0; n_rows * width],
        }
    }

    /// Adds one tree: `leaves[row]` is the index of the leaf that row reaches in it. Refuses a
    /// tree of another kind, a wrong count or an index that is not a leaf (leaves may come
    /// from another machine).
    pub fn add_tree(&mut self, tree: &Tree, leaves: &[u32]) -> Result<(), TreesError> {
        if tree.n_classes() != self.kind.n_classes() {
            return Err(TreesError::WrongKind(
                "the tree and the score are not of the same kind (regression, classification)",
            ));
        }
        if leaves.len() != self.n_rows {
            return Err(TreesError::InvalidData(format!(
                "{} leaves for a set of {} rows",
                leaves.len(),
                self.n_rows
            )));
        }
        // Checked first, so a refused tree adds nothing (a tree of the right kind has only
        // leaves of its kind).
        let nodes = tree.nodes();
        if let Some(&leaf) = leaves
            .iter()
            .find(|&&leaf| matches!(nodes.get(leaf as usize), None | Some(Node::Split { .. })))
        {
            return Err(TreesError::InvalidData(format!(
                "node {leaf} is not a leaf of the tree"
            )));
        }
        match self.kind {
            ForestKind::Regression => {
                for (sum, &leaf) in self.sums.iter_mut().zip(leaves) {
                    if let Node::Value(v) = nodes[leaf as usize] {
                        *sum += v;
                    }
                }
            }
            ForestKind::Classification { n_classes } => {
                let width = n_classes as usize;
                for (out, &leaf) in self.sums.chunks_exact_mut(width).zip(leaves) {
                    tree.add_frequencies(&nodes[leaf as usize], out);
                }
            }
        }
        self.n_trees += 1;
        Ok(())
    }

    /// R² (regression) or accuracy (classification) of the trees added so far, against the
    /// targets of `data` (the set the leaves are of).
    pub fn score(&self, data: &LearningSet) -> Result<f64, TreesError> {
        if data.n_rows() != self.n_rows {
            return Err(TreesError::InvalidData(format!(
                "a score of {} rows for a set of {}",
                self.n_rows,
                data.n_rows()
            )));
        }
        if self.n_trees == 0 {
            return Err(TreesError::InvalidData("a score of no tree".into()));
        }
        let m = self.n_trees as f64;
        match (self.kind, data.targets()) {
            (ForestKind::Regression, Targets::Regression(y)) => {
                let squared_error = self
                    .sums
                    .iter()
                    .zip(y)
                    .map(|(sum, y)| {
                        let error = y - sum / m;
                        error * error
                    })
                    .sum();
                Ok(r_squared_from_sums(squared_error, total_sum_of_squares(y)))
            }
            (ForestKind::Classification { n_classes }, Targets::Classification { labels, .. }) => {
                let correct = self
                    .sums
                    .chunks_exact(n_classes as usize)
                    .zip(labels)
                    .filter(|(frequencies, label)| argmax(frequencies) == **label)
                    .count();
                Ok(correct as f64 / labels.len().max(1) as f64)
            }
            _ => Err(TreesError::WrongKind(
                "the forest and the set are not of the same kind (regression, classification)",
            )),
        }
    }
}

/// Σ (y − ȳ)².
fn total_sum_of_squares(y: &[f64]) -> f64 {
    let mean = y.iter().sum::<f64>() / y.len().max(1) as f64;
    y.iter().map(|y| (y - mean) * (y - mean)).sum()
}

fn r_squared_from_sums(ss_res: f64, ss_tot: f64) -> f64 {
    if ss_tot == 0.0 {
        if ss_res == 0.0 { 1.0 } else { 0.0 }
    } else {
        1.0 - ss_res / ss_tot
    }
}

fn argmax(values: &[f64]) -> u32 {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best as u32
}

/// The coefficient of determination `1 − SS_res / SS_tot` (1 for a perfect fit; 0 when the
/// targets are constant and predicted exactly is reported as 1).
pub fn r_squared(targets: &[f64], predictions: &[f64]) -> f64 {
    let ss_res: f64 = targets
        .iter()
        .zip(predictions)
        .map(|(y, p)| (y - p) * (y - p))
        .sum();
    r_squared_from_sums(ss_res, total_sum_of_squares(targets))
}

/// Fits a forest: one [`TreeTask`] per tree, run by `executor`, trees kept in tree-index order.
///
/// The result depends only on the learning set, the parameters and `forest_seed`, never on the
/// executor or its parallelism.
pub fn fit_forest<E: Executor + ?Sized>(
    executor: &E,
    learning_set: impl Into<Shared<LearningSet>>,
    params: &ExtraTreesParams,
    forest_seed: Seed,
) -> Result<Forest, TreesError> {
    params.validate()?;
    let learning_set: Shared<LearningSet> = learning_set.into();
    let kind = ForestKind::of(learning_set.targets());
    let n_features = learning_set.n_features();
    let batch = (0..params.n_trees as u32)
        .map(|tree_index| TreeTask {
            learning_set: learning_set.clone(),
            params: params.clone(),
            forest_seed,
            tree_index,
        })
        .collect();
    let trees = executor.run(batch)?;
    Forest::new(kind, n_features, trees)
}

/// Fits the forest [`fit_forest`] fits, one [`ScoredTreeTask`] per tree, and hands each tree
/// to `each` in tree order, as soon as it and every tree before it are in, with the leaves the
/// rows of the learning set (and of `test_set`) reach in it. A caller writes the model file
/// and adds the scores ([`ForestScore`]) while later trees still grow, and the forest never
/// travels back to the workers to be scored.
pub fn fit_forest_scored<E: Executor + ?Sized>(
    executor: &E,
    learning_set: impl Into<Shared<LearningSet>>,
    test_set: Option<Shared<LearningSet>>,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    mut each: impl FnMut(ScoredTree),
) -> Result<(), TreesError> {
    params.validate()?;
    let learning_set: Shared<LearningSet> = learning_set.into();
    if let Some(test) = &test_set
        && test.n_features() != learning_set.n_features()
    {
        return Err(TreesError::InvalidData(format!(
            "the test set has {} attributes, the learning set {}",
            test.n_features(),
            learning_set.n_features()
        )));
    }
    let batch = (0..params.n_trees as u32)
        .map(|tree_index| ScoredTreeTask {
            tree: TreeTask {
                learning_set: learning_set.clone(),
                params: params.clone(),
                forest_seed,
                tree_index,
            },
            test_set: test_set.clone(),
        })
        .collect();
    executor.run_in_order(batch, |_, scored| each(scored))?;
    Ok(())
}

/// Fits the same forest as [`fit_forest`], but as two rounds of smaller tasks: the top
/// `split_depth` levels of every tree ([`TreeTopTask`]), then one [`SubtreeTask`] per frontier
/// node, grafted back in order. This is how a cluster spreads a few large trees over many
/// workers.
pub fn fit_forest_by_subtrees<E: Executor + ?Sized>(
    executor: &E,
    learning_set: impl Into<Shared<LearningSet>>,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    split_depth: u32,
) -> Result<Forest, TreesError> {
    params.validate()?;
    let learning_set: Shared<LearningSet> = learning_set.into();
    let kind = ForestKind::of(learning_set.targets());
    let n_features = learning_set.n_features();
    let tops = executor.run(
        (0..params.n_trees as u32)
            .map(|tree_index| TreeTopTask {
                learning_set: learning_set.clone(),
                params: params.clone(),
                forest_seed,
                tree_index,
                depth: split_depth,
            })
            .collect(),
    )?;
    let mut subtree_batch = Vec::new();
    for (tree_index, top) in tops.iter().enumerate() {
        for path in top.frontiers() {
            subtree_batch.push(SubtreeTask {
                learning_set: learning_set.clone(),
                params: params.clone(),
                forest_seed,
                tree_index: tree_index as u32,
                path: path.clone(),
            });
        }
    }
    let mut subtrees = executor.run(subtree_batch)?.into_iter();
    let mut trees = Vec::with_capacity(tops.len());
    for top in &tops {
        let own: Vec<Tree> = subtrees.by_ref().take(top.frontiers().len()).collect();
        trees.push(top.graft(&own)?);
    }
    Forest::new(kind, n_features, trees)
}
