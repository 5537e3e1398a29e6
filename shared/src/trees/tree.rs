//! One tree: a flat array of nodes in canonical pre-order, plus a table of class distributions.
//!
//! # Layout
//! `nodes[0]` is the root. A split node's left child is the next node (`i + 1`); its right child
//! is `right`, the first node after the whole left subtree. Every tree, whether built in one go
//! or assembled from subtrees, is stored in this one order, so equal trees have equal bytes.
//! Leaves hold their prediction inline ([`Node::Value`], [`Node::Class`]) or point into the
//! `distributions` table (`n_classes` frequencies per impure classification leaf).

use serde::{Deserialize, Serialize};

use super::TreesError;
use super::data::FeatureMatrix;

/// How many rows (batches) or trees (one-row prediction) are walked side by side.
pub(crate) const LOCKSTEP: usize = 10;

/// One node of a tree.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Node {
    /// An internal node: samples with `x[feature] < threshold` go to the left child (the next
    /// node), the others to `right`.
    Split {
        /// The attribute tested.
        feature: u32,
        /// The cut-point.
        threshold: f32,
        /// Index of the right child.
        right: u32,
    },
    /// A regression leaf: the mean output of its samples.
    Value(f64),
    /// A classification leaf whose samples all have this class.
    Class(u32),
    /// A classification leaf with mixed classes: its class frequencies are
    /// `distributions[index * n_classes..][..n_classes]`.
    Distribution(u32),
}

/// Which child a path step goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Side {
    /// The child of the samples that pass the test (`x[feature] < threshold`).
    Left,
    /// The child of the other samples.
    Right,
}

/// One step from a node to a child: the node's test and the side taken.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PathStep {
    /// The attribute the node tests.
    pub feature: u32,
    /// The node's cut-point.
    pub threshold: f32,
    /// The child the path goes to.
    pub side: Side,
}

impl PathStep {
    /// True if a row whose tested attribute is `value` follows this step.
    #[inline]
    pub fn admits(&self, value: f32) -> bool {
        (value < self.threshold) == (self.side == Side::Left)
    }
}

/// The way from the root of a tree to one of its nodes: the tests passed and the sides taken.
///
/// The sides name the node (and derive its seed); the tests let anyone select the samples that
/// reach it without rebuilding the nodes above.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct NodePath {
    /// The steps, from the root down.
    pub steps: Vec<PathStep>,
}

impl NodePath {
    /// The path of the root.
    pub fn root() -> Self {
        NodePath::default()
    }

    /// The depth of the node this path reaches (the root has depth 0).
    pub fn depth(&self) -> u32 {
        self.steps.len() as u32
    }

    /// The sides taken, from the root down.
    pub fn sides(&self) -> impl Iterator<Item = Side> + '_ {
        self.steps.iter().map(|s| s.side)
    }
}

/// One tree of a forest, in canonical pre-order (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawTree")]
pub struct Tree {
    nodes: Vec<Node>,
    distributions: Vec<f64>,
    n_classes: u32,
}

deserialize_through!(Tree, RawTree {
    nodes: Vec<Node>,
    distributions: Vec<f64>,
    n_classes: u32,
} => Tree::from_parts);

impl Tree {
    /// Checks and wraps a node array; `n_classes` is 0 for a regression tree.
    ///
    /// The nodes must form exactly one tree in canonical pre-order, leaves must match the kind
    /// of tree, and distribution indices must be in range: whatever passes can be traversed
    /// without going out of bounds or looping.
    pub fn from_parts(
        nodes: Vec<Node>,
        distributions: Vec<f64>,
        n_classes: u32,
    ) -> Result<Tree, TreesError> {
        let malformed = |why: String| Err(TreesError::MalformedTree(why));
        if nodes.is_empty() {
            return malformed("a tree needs at least one node".into());
        }
        if nodes.len() > u32::MAX as usize {
            return malformed(format!("{} nodes is too many", nodes.len()));
        }
        let stride = n_classes as usize;
        if n_classes == 0 && !distributions.is_empty() {
            return malformed("a regression tree has no class distributions".into());
        }
        if stride > 0 && !distributions.len().is_multiple_of(stride) {
            return malformed(format!(
                "{} distribution values is not a multiple of {n_classes} classes",
                distributions.len()
            ));
        }
        if distributions.iter().any(|p| !(0.0..=1.0).contains(p)) {
            return malformed("a class frequency is outside [0, 1]".into());
        }
        let n_distributions = distributions.len().checked_div(stride).unwrap_or(0);
        // Split nodes whose left subtree is being read (false) or whose right one is (true).
        let mut open: Vec<(usize, bool)> = Vec::new();
        for (i, node) in nodes.iter().enumerate() {
            if i > 0 && open.is_empty() {
                return malformed(format!("node {i} is after the end of the tree"));
            }
            match *node {
                Node::Split {
                    threshold, right, ..
                } => {
                    if !threshold.is_finite() {
                        return malformed(format!("node {i} has a non-finite threshold"));
                    }
                    if right as usize <= i + 1 || right as usize >= nodes.len() {
                        return malformed(format!("node {i} has right child {right}"));
                    }
                    open.push((i, false));
                    continue;
                }
                Node::Value(v) if n_classes == 0 && v.is_finite() => {}
                Node::Class(c) if c < n_classes => {}
                Node::Distribution(d) if n_classes > 0 && (d as usize) < n_distributions => {}
                _ => return malformed(format!("node {i} is not a valid leaf for this tree")),
            }
            // A leaf closes subtrees until one of them was a left subtree.
            while let Some(top) = open.last_mut() {
                if top.1 {
                    open.pop();
                    continue;
                }
                let parent = top.0;
                if let Node::Split { right, .. } = nodes[parent]
                    && right as usize != i + 1
                {
                    return malformed(format!(
                        "node {parent}'s right child is {right}, but its left subtree ends at {i}"
                    ));
                }
                top.1 = true;
                break;
            }
        }
        if !open.is_empty() {
            return malformed("the node array ends inside the tree".into());
        }
        Ok(Tree {
            nodes,
            distributions,
            n_classes,
        })
    }

    /// The nodes, root first, in canonical pre-order.
    pub fn nodes(&self) -> &[Node] {
        &self.nodes
    }

    /// The class-frequency table of impure classification leaves.
    pub fn distributions(&self) -> &[f64] {
        &self.distributions
    }

    /// The number of classes (0 for a regression tree).
    pub fn n_classes(&self) -> u32 {
        self.n_classes
    }

    /// The number of nodes.
    pub fn n_nodes(&self) -> usize {
        self.nodes.len()
    }

    /// The largest attribute index this tree tests, if it has any split.
    pub fn max_feature(&self) -> Option<u32> {
        self.nodes
            .iter()
            .filter_map(|n| match n {
                Node::Split { feature, .. } => Some(*feature),
                _ => None,
            })
            .max()
    }

    /// The leaf reached by a row whose attribute `f` is `value(f)`.
    ///
    /// `value` must accept every feature index the tree tests (see [`Tree::max_feature`]).
    #[inline]
    pub fn leaf(&self, value: impl Fn(usize) -> f32) -> &Node {
        &self.nodes[self.leaf_index(value)]
    }

    /// The index of the leaf [`Tree::leaf`] reaches.
    #[inline]
    pub fn leaf_index(&self, value: impl Fn(usize) -> f32) -> usize {
        let mut i = 0;
        while let Some(next) = self.child(i, &value) {
            i = next;
        }
        i
    }

    /// Calls `visit(row, leaf index)` for every row of `x` (which must have the tree's
    /// attributes), in row order, walking [`LOCKSTEP`] rows side by side: a row's path is a
    /// chain of dependent cache misses, and this keeps that many in flight.
    pub(crate) fn for_each_row_leaf(&self, x: &FeatureMatrix, mut visit: impl FnMut(usize, usize)) {
        let n_rows = x.n_rows();
        for first in (0..n_rows).step_by(LOCKSTEP) {
            let n = LOCKSTEP.min(n_rows - first);
            let mut at = [0usize; LOCKSTEP];
            let mut walking = [false; LOCKSTEP];
            walking[..n].fill(true);
            let mut left = n;
            while left > 0 {
                for j in 0..n {
                    if walking[j] {
                        match self.child(at[j], |f| x.get(first + j, f)) {
                            Some(next) => at[j] = next,
                            None => {
                                walking[j] = false;
                                left -= 1;
                            }
                        }
                    }
                }
            }
            for (j, &leaf) in at.iter().enumerate().take(n) {
                visit(first + j, leaf);
            }
        }
    }

    /// The leaf index of every row of `x` (which must have the tree's attributes).
    pub fn leaf_indices(&self, x: &FeatureMatrix) -> Vec<u32> {
        let mut leaves = vec![0; x.n_rows()];
        self.for_each_row_leaf(x, |row, leaf| leaves[row] = leaf as u32);
        leaves
    }

    /// One step down from node `at`: the child a row whose attribute `f` is `value(f)` goes to,
    /// or `None` if `at` is a leaf. `at` must be a node index of this tree.
    #[inline]
    pub(crate) fn child(&self, at: usize, value: impl Fn(usize) -> f32) -> Option<usize> {
        match self.nodes[at] {
            Node::Split {
                feature,
                threshold,
                right,
            } => Some(if value(feature as usize) < threshold {
                at + 1
            } else {
                right as usize
            }),
            _ => None,
        }
    }

    /// Adds the class frequencies of `leaf` (a leaf of this tree) to `out`.
    #[inline]
    pub(crate) fn add_frequencies(&self, leaf: &Node, out: &mut [f64]) {
        match *leaf {
            Node::Class(c) => out[c as usize] += 1.0,
            Node::Distribution(d) => {
                let stride = self.n_classes as usize;
                let frequencies = &self.distributions[d as usize * stride..][..stride];
                for (slot, p) in out.iter_mut().zip(frequencies) {
                    *slot += p;
                }
            }
            Node::Value(_) | Node::Split { .. } => {}
        }
    }
}

/// The top of a tree, built down to a fixed depth, with the nodes at that depth left as
/// *frontiers* where independently built subtrees are grafted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TreeTop {
    /// The top as a tree whose frontier nodes hold placeholder leaves.
    pub(crate) tree: Tree,
    /// The frontier nodes in pre-order: their index in `tree` and their path from the root.
    pub(crate) frontiers: Vec<(u32, NodePath)>,
}

impl TreeTop {
    /// The paths of the frontier nodes, in pre-order: build one subtree for each
    /// ([`super::build_subtree`]) and pass them to [`TreeTop::graft`] in this order.
    pub fn frontiers(&self) -> impl ExactSizeIterator<Item = &NodePath> {
        self.frontiers.iter().map(|(_, path)| path)
    }

    /// Replaces the frontier nodes by `subtrees` (one per frontier, in order) and renumbers
    /// the whole tree in canonical pre-order.
    pub fn graft(&self, subtrees: &[Tree]) -> Result<Tree, TreesError> {
        if subtrees.len() != self.frontiers.len() {
            return Err(TreesError::MalformedTree(format!(
                "{} subtrees for {} frontier nodes",
                subtrees.len(),
                self.frontiers.len()
            )));
        }
        let n_classes = self.tree.n_classes;
        let stride = n_classes as usize;
        let top = &self.tree.nodes;
        let extra: usize = subtrees.iter().map(|t| t.nodes.len()).sum();
        let mut nodes = Vec::with_capacity(top.len() + extra);
        let mut distributions = Vec::new();
        let mut new_index = Vec::with_capacity(top.len());
        let mut frontiers = self.frontiers.iter().zip(subtrees).peekable();
        for (i, node) in top.iter().enumerate() {
            new_index.push(nodes.len() as u32);
            if let Some(((_, _), subtree)) = frontiers.next_if(|((at, _), _)| *at as usize == i) {
                if subtree.n_classes != n_classes {
                    return Err(TreesError::MalformedTree(
                        "a subtree does not have the top's number of classes".into(),
                    ));
                }
                let node_base = nodes.len() as u32;
                let distribution_base = distributions.len().checked_div(stride).unwrap_or(0);
                nodes.extend(subtree.nodes.iter().map(|node| match *node {
                    Node::Split {
                        feature,
                        threshold,
                        right,
                    } => Node::Split {
                        feature,
                        threshold,
                        right: right + node_base,
                    },
                    Node::Distribution(d) => Node::Distribution(d + distribution_base as u32),
                    leaf => leaf,
                }));
                distributions.extend_from_slice(&subtree.distributions);
                continue;
            }
            nodes.push(match *node {
                Node::Distribution(d) => {
                    let index = distributions.len() / stride.max(1);
                    distributions.extend_from_slice(
                        &self.tree.distributions[d as usize * stride..][..stride],
                    );
                    Node::Distribution(index as u32)
                }
                other => other,
            });
        }
        if frontiers.next().is_some() {
            return Err(TreesError::MalformedTree(
                "a frontier index does not name a node of the top".into(),
            ));
        }
        // The grafted splits were offset above; the top's own splits still hold top indices.
        remap_top_splits(&mut nodes, top, &new_index);
        Tree::from_parts(nodes, distributions, n_classes)
    }
}

/// Rewrites the right-child indices of the top's own split nodes from top numbering to the
/// grafted numbering.
fn remap_top_splits(nodes: &mut [Node], top: &[Node], new_index: &[u32]) {
    for (old, node) in top.iter().enumerate() {
        if let Node::Split { right, .. } = *node
            && let Node::Split { right: slot, .. } = &mut nodes[new_index[old] as usize]
        {
            *slot = new_index[right as usize];
        }
    }
}
