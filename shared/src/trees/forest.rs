//! A forest: `M` trees, predicting by the mean output (regression) or the mean class
//! frequencies (classification); and fitting one through an [`Executor`].

use std::ops::Range;

use serde::{Deserialize, Serialize};

use super::TreesError;
use super::data::{FeatureMatrix, LearningSet, Targets};
use super::params::ExtraTreesParams;
use super::task::{ScoreTask, SubtreeTask, TreeTask, TreeTopTask};
use super::tree::Tree;
use crate::exec::{Executor, Shared};
use crate::seed::Seed;

/// How many trees (one-row prediction) or rows (batches) are walked side by side.
const LOCKSTEP: usize = 10;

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
            if tree.n_classes() != kind.n_classes() {
                return Err(TreesError::MalformedTree(format!(
                    "tree {i} has {} classes, the forest {}",
                    tree.n_classes(),
                    kind.n_classes()
                )));
            }
            if let Some(feature) = tree.max_feature().filter(|&f| f >= n_features_u32) {
                return Err(TreesError::MalformedTree(format!(
                    "tree {i} tests attribute {feature} of {n_features}"
                )));
            }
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
    /// tree's nodes stay in cache for the whole batch) and, inside, [`LOCKSTEP`] rows walked
    /// side by side, as in [`Forest::for_each_leaf`].
    fn for_each_row_leaf<'a>(
        &'a self,
        x: &FeatureMatrix,
        visit: impl FnMut(usize, &'a Tree, &'a super::Node),
    ) {
        self.for_each_row_leaf_in(x, 0..x.n_rows(), visit);
    }

    /// [`Forest::for_each_row_leaf`] over the rows `range` of `x` only (within bounds).
    fn for_each_row_leaf_in<'a>(
        &'a self,
        x: &FeatureMatrix,
        range: Range<usize>,
        mut visit: impl FnMut(usize, &'a Tree, &'a super::Node),
    ) {
        for tree in &self.trees {
            for first in range.clone().step_by(LOCKSTEP) {
                let rows = LOCKSTEP.min(range.end - first);
                let mut at = [0usize; LOCKSTEP];
                let mut walking = [false; LOCKSTEP];
                walking[..rows].fill(true);
                let mut left = rows;
                while left > 0 {
                    for j in 0..rows {
                        if walking[j] {
                            match tree.child(at[j], |f| x.get(first + j, f)) {
                                Some(next) => at[j] = next,
                                None => {
                                    walking[j] = false;
                                    left -= 1;
                                }
                            }
                        }
                    }
                }
                for (j, &node) in at.iter().enumerate().take(rows) {
                    visit(first + j, tree, &tree.nodes()[node]);
                }
            }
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

    /// What the rows `range` of `data` contribute to [`Forest::score`]: the sum of squared
    /// errors in row order (regression), or the number of rows predicted right
    /// (classification). A row's prediction is the same as [`Forest::predict`]'s.
    pub fn score_part(
        &self,
        data: &LearningSet,
        range: Range<usize>,
    ) -> Result<ScorePart, TreesError> {
        let x = data.features();
        self.check_matrix(x)?;
        if range.start > range.end || range.end > x.n_rows() {
            return Err(TreesError::InvalidData(format!(
                "rows {}..{} of a set of {}",
                range.start,
                range.end,
                x.n_rows()
            )));
        }
        let first = range.start;
        let m = self.trees.len() as f64;
        match data.targets() {
            Targets::Regression(y) => {
                self.require_regression()?;
                let mut sums = vec![0.0; range.len()];
                self.for_each_row_leaf_in(x, range.clone(), |row, _, leaf| {
                    if let super::Node::Value(v) = leaf {
                        sums[row - first] += v;
                    }
                });
                let squared_error = sums
                    .iter()
                    .zip(&y[range])
                    .map(|(sum, y)| {
                        let error = y - sum / m;
                        error * error
                    })
                    .sum();
                Ok(ScorePart {
                    squared_error,
                    correct: 0,
                })
            }
            Targets::Classification { labels, .. } => {
                let n_classes = self.require_classification()?;
                let mut frequencies = vec![0.0; range.len() * n_classes];
                self.for_each_row_leaf_in(x, range.clone(), |row, tree, leaf| {
                    tree.add_frequencies(
                        leaf,
                        &mut frequencies[(row - first) * n_classes..][..n_classes],
                    );
                });
                let correct = frequencies
                    .chunks_exact(n_classes)
                    .zip(&labels[range])
                    .filter(|(f, label)| argmax(f) == **label)
                    .count() as u64;
                Ok(ScorePart {
                    squared_error: 0.0,
                    correct,
                })
            }
        }
    }

    /// R² (regression) or accuracy (classification) on a learning set.
    pub fn score(&self, data: &LearningSet) -> Result<f64, TreesError> {
        let whole = self.score_part(data, 0..data.n_rows())?;
        Ok(score_from_parts(data, &[whole]))
    }
}

/// One row range's share of a forest's score ([`Forest::score_part`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ScorePart {
    /// Regression: the sum of squared errors over the range, in row order.
    pub squared_error: f64,
    /// Classification: how many rows of the range are predicted right.
    pub correct: u64,
}

/// How many rows one [`ScoreTask`] scores: a function of the set's size and the forest's
/// only (never of the executor), so the partial sums, and the score, are the same on any
/// executor. About 2^17 row × tree walks per task, at most 16 tasks.
pub fn score_rows_per_task(n_rows: usize, n_trees: usize) -> usize {
    let tasks = (n_rows.saturating_mul(n_trees) >> 17).clamp(1, 16);
    n_rows.div_ceil(tasks).max(1)
}

/// The forest's R² (regression) or accuracy (classification) on `data`, as in
/// [`Forest::score`], computed by [`ScoreTask`]s over row ranges run by `executor`. The
/// partial sums are added in row-range order, so the result is identical for any executor and
/// parallelism; it may differ from [`Forest::score`]'s serial sum in the last bits.
pub fn score_forest<E: Executor + ?Sized>(
    executor: &E,
    forest: &Shared<Forest>,
    data: &Shared<LearningSet>,
) -> Result<f64, TreesError> {
    let step = score_rows_per_task(data.n_rows(), forest.trees().len());
    score_forest_by(executor, forest, data, step)
}

/// [`score_forest`] with `rows_per_task` rows per task (the last one shorter). The score
/// depends on `rows_per_task` in its last bits, so a caller must not derive it from the
/// executor.
pub fn score_forest_by<E: Executor + ?Sized>(
    executor: &E,
    forest: &Shared<Forest>,
    data: &Shared<LearningSet>,
    rows_per_task: usize,
) -> Result<f64, TreesError> {
    let n = data.n_rows();
    let step = rows_per_task.max(1);
    forest.check_matrix(data.features())?;
    match (forest.kind(), data.targets()) {
        (ForestKind::Regression, Targets::Regression(_))
        | (ForestKind::Classification { .. }, Targets::Classification { .. }) => {}
        _ => {
            return Err(TreesError::WrongKind(
                "the forest and the set are not of the same kind (regression, classification)",
            ));
        }
    }
    let batch = (0..n)
        .step_by(step)
        .map(|start| ScoreTask {
            forest: forest.clone(),
            data: data.clone(),
            start: start as u64,
            end: (start + step).min(n) as u64,
        })
        .collect();
    let parts = executor.run(batch)?;
    Ok(score_from_parts(data, &parts))
}

/// The score of `data` from its row ranges' parts, added in range order.
fn score_from_parts(data: &LearningSet, parts: &[ScorePart]) -> f64 {
    match data.targets() {
        Targets::Regression(y) => {
            let ss_res: f64 = parts.iter().map(|p| p.squared_error).sum();
            r_squared_from_sums(ss_res, total_sum_of_squares(y))
        }
        Targets::Classification { labels, .. } => {
            let correct: u64 = parts.iter().map(|p| p.correct).sum();
            correct as f64 / labels.len().max(1) as f64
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
