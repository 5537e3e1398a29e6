//! The units of work of forest fitting, as [`Task`]s: one tree (alone, or with the leaves
//! that score it), one tree top, one subtree.
//!
//! Each task carries the learning set it reads (a [`Shared`]: not copied inside one process, one
//! content-addressed blob on the wire), the parameters, the forest seed and the identity of what
//! it builds; its output depends on
//! nothing else, so any executor, local or remote, returns the same bytes.

use serde::{Deserialize, Serialize};

use super::TreesError;
use super::builder::{build_subtree, build_tree, build_tree_top, build_tree_with_leaves};
use super::data::LearningSet;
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

/// Grow one whole tree, as [`TreeTask`] does, and find the leaf each row of the learning set
/// reaches in it (known from the growth itself) and each row of an optional test set (by
/// walking the tree): what [`super::fit_forest_scored`] hands out.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ScoredTreeTask {
    /// The tree to grow.
    pub tree: TreeTask,
    /// A set scored besides the learning set, with the learning set's attributes.
    pub test_set: Option<Shared<LearningSet>>,
}

/// What a [`ScoredTreeTask`] gives back.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoredTree {
    /// The tree, as [`TreeTask`] grows it.
    pub tree: Tree,
    /// The leaf index of each row of the learning set.
    pub learning_leaves: Vec<u32>,
    /// The leaf index of each row of the test set (empty without one).
    pub test_leaves: Vec<u32>,
}

impl Task for ScoredTreeTask {
    const KIND: &'static str = "extra-trees-scored-tree";
    type Output = ScoredTree;

    fn id(&self) -> TaskId {
        self.tree.id()
    }

    fn run(&self) -> Result<ScoredTree, TaskError> {
        let grow = &self.tree;
        let (tree, learning_leaves) = build_tree_with_leaves(
            &grow.learning_set,
            &grow.params,
            grow.forest_seed,
            grow.tree_index,
        )?;
        let test_leaves = match &self.test_set {
            Some(test) if test.n_features() != grow.learning_set.n_features() => {
                return Err(TaskError::InvalidInput(format!(
                    "the test set has {} attributes, the learning set {}",
                    test.n_features(),
                    grow.learning_set.n_features()
                )));
            }
            Some(test) => tree.leaf_indices(test.features()),
            None => Vec::new(),
        };
        Ok(ScoredTree {
            tree,
            learning_leaves,
            test_leaves,
        })
    }
}
