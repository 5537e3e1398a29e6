//! The units of work of forest fitting, as [`Task`]s: one tree, one tree top, one subtree;
//! and of scoring a forest: one row range.
//!
//! Each task carries the learning set it reads (a [`Shared`]: not copied inside one process, one
//! content-addressed blob on the wire), the parameters, the forest seed and the identity of what
//! it builds; its output depends on
//! nothing else, so any executor, local or remote, returns the same bytes.

use serde::{Deserialize, Serialize};

use super::TreesError;
use super::builder::{build_subtree, build_tree, build_tree_top};
use super::data::LearningSet;
use super::forest::{Forest, ScorePart};
use super::params::ExtraTreesParams;
use super::tree::{NodePath, Side, Tree, TreeTop};
use crate::exec::{Shared, Task, TaskError, TaskId};
use crate::seed::Seed;

impl From<TreesError> for TaskError {
    fn from(error: TreesError) -> TaskError {
        match error {
            TreesError::InvalidData(_) | TreesError::InvalidParams(_) => {
                TaskError::InvalidInput(error.to_string())
            }
            other => TaskError::Failed(other.to_string()),
        }
    }
}

/// Grow one whole tree ([`build_tree`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TreeTask {
    /// The learning set every tree of the forest sees whole.
    pub learning_set: Shared<LearningSet>,
    /// `M`, `K`, `n_min`, depth bound.
    pub params: ExtraTreesParams,
    /// The seed of the forest; the tree's seeds derive from it and `tree_index`.
    pub forest_seed: Seed,
    /// Which tree of the forest.
    pub tree_index: u32,
}

impl Task for TreeTask {
    const KIND: &'static str = "extra-trees-tree";
    type Output = Tree;

    fn id(&self) -> TaskId {
        TaskId(format!("extra-trees/tree-{}", self.tree_index))
    }

    fn run(&self) -> Result<Tree, TaskError> {
        Ok(build_tree(
            &self.learning_set,
            &self.params,
            self.forest_seed,
            self.tree_index,
        )?)
    }
}

/// Grow the top `depth` levels of one tree ([`build_tree_top`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TreeTopTask {
    /// The learning set.
    pub learning_set: Shared<LearningSet>,
    /// `M`, `K`, `n_min`, depth bound.
    pub params: ExtraTreesParams,
    /// The seed of the forest.
    pub forest_seed: Seed,
    /// Which tree of the forest.
    pub tree_index: u32,
    /// The depth of the frontier nodes.
    pub depth: u32,
}

impl Task for TreeTopTask {
    const KIND: &'static str = "extra-trees-top";
    type Output = TreeTop;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "extra-trees/tree-{}/top-{}",
            self.tree_index, self.depth
        ))
    }

    fn run(&self) -> Result<TreeTop, TaskError> {
        Ok(build_tree_top(
            &self.learning_set,
            &self.params,
            self.forest_seed,
            self.tree_index,
            self.depth,
        )?)
    }
}

/// Grow the subtree under one node of one tree ([`build_subtree`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SubtreeTask {
    /// The learning set.
    pub learning_set: Shared<LearningSet>,
    /// `M`, `K`, `n_min`, depth bound.
    pub params: ExtraTreesParams,
    /// The seed of the forest.
    pub forest_seed: Seed,
    /// Which tree of the forest.
    pub tree_index: u32,
    /// The node whose subtree is grown.
    pub path: NodePath,
}

impl Task for SubtreeTask {
    const KIND: &'static str = "extra-trees-subtree";
    type Output = Tree;

    fn id(&self) -> TaskId {
        let sides: String = self
            .path
            .sides()
            .map(|side| match side {
                Side::Left => 'L',
                Side::Right => 'R',
            })
            .collect();
        TaskId(format!("extra-trees/tree-{}/node-{sides}", self.tree_index))
    }

    fn run(&self) -> Result<Tree, TaskError> {
        Ok(build_subtree(
            &self.learning_set,
            &self.params,
            self.forest_seed,
            self.tree_index,
            &self.path,
        )?)
    }
}

/// Score a forest on one row range of a set ([`Forest::score_part`]): what
/// [`super::score_forest`] hands out. The forest and the set are blobs, sent once per worker.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScoreTask {
    /// The forest scored.
    pub forest: Shared<Forest>,
    /// The set it is scored on (the learning set or a test set).
    pub data: Shared<LearningSet>,
    /// The first row of the range.
    pub start: u64,
    /// One past its last row.
    pub end: u64,
}

impl Task for ScoreTask {
    const KIND: &'static str = "extra-trees-score";
    type Output = ScorePart;

    fn id(&self) -> TaskId {
        TaskId(format!(
            "extra-trees/score/rows-{}-{}",
            self.start, self.end
        ))
    }

    fn run(&self) -> Result<ScorePart, TaskError> {
        let row = |r: u64| {
            usize::try_from(r)
                .map_err(|_| TaskError::InvalidInput(format!("row {r} is out of range")))
        };
        Ok(self
            .forest
            .score_part(&self.data, row(self.start)?..row(self.end)?)?)
    }
}
