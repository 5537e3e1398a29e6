//! Growing one tree, a tree's top, or the subtree under one node.
//!
//! Depth-first with an explicit stack of [`PendingNode`] records, left child first, so nodes
//! come out in canonical pre-order. A pending node is everything needed to build the subtree
//! under it: its sample range, depth, and where its seed comes from.
//!
//! # Seeds
//! Every node draws from its own generator, `node_seed(forest_seed, tree_index, path).rng()`,
//! so the subtree under a node is the same wherever and whenever it is built:
//! - the root's seed is `forest_seed.child(tree_index)` (BLAKE3, [`crate::seed`]);
//! - a node's generator first draws two `u64`s, the seeds of its left and right children, and
//!   only then the draws of its own split.
//!
//! A child's seed is thus a pure function of its parent's seed and its side, as `Seed::child`
//! would be, but costs two generator steps instead of a BLAKE3 hash: with one hash per node,
//! hashing took a third of the fitting time of fully grown trees (measured with `perf` on the
//! 58,000 × 3 benchmark).

use super::TreesError;
use super::criterion::{Criterion, InformationGain, VarianceReduction};
use super::data::{LearningSet, Targets};
use super::params::ExtraTreesParams;
use super::partition::stable_partition;
use super::splitter::RandomSplitter;
use super::tree::{Node, NodePath, PathStep, Side, Tree, TreeTop};
use rand::RngExt;

use crate::seed::{Rng, Seed};

/// The seed of the node reached by `path` in tree `tree_index` (see the module docs).
pub fn node_seed(forest_seed: Seed, tree_index: u32, path: &NodePath) -> Seed {
    path.sides()
        .fold(forest_seed.child(u64::from(tree_index)), |seed, side| {
            let [left, right] = children_seeds(&mut seed.rng());
            match side {
                Side::Left => left,
                Side::Right => right,
            }
        })
}

/// The seeds of a node's children: the first two draws of the node's generator.
fn children_seeds(node_rng: &mut Rng) -> [Seed; 2] {
    [Seed(node_rng.random()), Seed(node_rng.random())]
}

/// Grows tree `tree_index` of the forest seeded by `forest_seed`, on the whole learning set.
pub fn build_tree(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    tree_index: u32,
) -> Result<Tree, TreesError> {
    params.validate()?;
    let rows = (0..learning_set.n_rows() as u32).collect();
    let root = Root {
        rows,
        path: NodePath::root(),
        seed: forest_seed.child(u64::from(tree_index)),
    };
    Ok(grow_any(learning_set, params, root, None)?.tree)
}

/// Grows exactly the subtree that [`build_tree`] grows under the node reached by `path`.
///
/// The samples reaching the node are selected by replaying the path's tests over the learning
/// set, in row order (the order the full build keeps them in), so the result is bit-identical.
pub fn build_subtree(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    tree_index: u32,
    path: &NodePath,
) -> Result<Tree, TreesError> {
    params.validate()?;
    let features = learning_set.features();
    if let Some(step) = path
        .steps
        .iter()
        .find(|s| s.feature as usize >= features.n_features())
    {
        return Err(TreesError::InvalidParams(format!(
            "the node path tests attribute {} of a learning set with {}",
            step.feature,
            features.n_features()
        )));
    }
    let rows = (0..features.n_rows() as u32)
        .filter(|&row| {
            path.steps
                .iter()
                .all(|step| step.admits(features.get(row as usize, step.feature as usize)))
        })
        .collect();
    let root = Root {
        rows,
        path: path.clone(),
        seed: node_seed(forest_seed, tree_index, path),
    };
    Ok(grow_any(learning_set, params, root, None)?.tree)
}

/// Grows the top `depth` levels of tree `tree_index`: the nodes at depth `depth` are left as
/// frontiers, to be built by [`build_subtree`] and joined by [`TreeTop::graft`].
pub fn build_tree_top(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    tree_index: u32,
    depth: u32,
) -> Result<TreeTop, TreesError> {
    params.validate()?;
    let rows = (0..learning_set.n_rows() as u32).collect();
    let root = Root {
        rows,
        path: NodePath::root(),
        seed: forest_seed.child(u64::from(tree_index)),
    };
    let grown = grow_any(learning_set, params, root, Some(depth))?;
    Ok(TreeTop {
        tree: grown.tree,
        frontiers: grown.frontiers,
    })
}

/// Where growth starts: the rows reaching the node (in increasing order), its path and seed.
struct Root {
    rows: Vec<u32>,
    path: NodePath,
    seed: Seed,
}

struct Grown {
    tree: Tree,
    frontiers: Vec<(u32, NodePath)>,
}

/// Picks the criterion for the learning set's targets (the one `dyn`-free dispatch point).
fn grow_any(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    root: Root,
    frontier_depth: Option<u32>,
) -> Result<Grown, TreesError> {
    if learning_set.n_rows() == 0 {
        return Err(TreesError::InvalidData(
            "cannot grow a tree on an empty learning set".into(),
        ));
    }
    match learning_set.targets() {
        Targets::Regression(y) => {
            let targets = root.rows.iter().map(|&r| y[r as usize]).collect();
            grow(
                learning_set,
                params,
                root,
                targets,
                VarianceReduction::default(),
                0,
                frontier_depth,
            )
        }
        Targets::Classification { labels, n_classes } => {
            let targets = root.rows.iter().map(|&r| labels[r as usize]).collect();
            grow(
                learning_set,
                params,
                root,
                targets,
                InformationGain::new(*n_classes),
                *n_classes,
                frontier_depth,
            )
        }
    }
}

/// A node waiting on the stack: everything needed to build the subtree under it.
struct PendingNode {
    /// Its samples are `samples[start..end]` of the tree's permutation.
    start: usize,
    end: usize,
    depth: u32,
    /// The seed of its generator.
    seed: Seed,
    /// The side it hangs on (`None` for the growth root).
    side: Option<Side>,
    /// The parent's index, for back-patching the right-child link and tracing frontier paths.
    parent: u32,
}

fn grow<C: Criterion>(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    root: Root,
    mut targets: Vec<C::Target>,
    mut criterion: C,
    n_classes: u32,
    frontier_depth: Option<u32>,
) -> Result<Grown, TreesError> {
    let features = learning_set.features();
    let k = params.resolved_k(features.n_features(), n_classes > 0);
    let mut samples = root.rows;
    let n = samples.len();
    let mut scratch_samples = vec![0u32; n];
    let mut scratch_targets = targets.clone();
    let mut splitter = RandomSplitter::new(features.n_features(), n, k);
    let root_depth = root.path.depth();

    let mut nodes: Vec<Node> = Vec::new();
    let mut distributions = Vec::new();
    // Only tree tops need parent links, to write out the paths of their frontiers.
    let mut links: Vec<(u32, Option<Side>)> = Vec::new();
    let mut frontiers = Vec::new();
    let mut stack = vec![PendingNode {
        start: 0,
        end: n,
        depth: root_depth,
        seed: root.seed,
        side: None,
        parent: 0,
    }];
    while let Some(pending) = stack.pop() {
        let index = nodes.len() as u32;
        if pending.side == Some(Side::Right)
            && let Node::Split { right, .. } = &mut nodes[pending.parent as usize]
        {
            *right = index;
        }
        if frontier_depth.is_some() {
            links.push((pending.parent, pending.side));
        }
        let (start, end) = (pending.start, pending.end);
        if frontier_depth == Some(pending.depth) {
            frontiers.push((index, trace_path(&root.path, &nodes, &links, index)));
            nodes.push(criterion.placeholder());
            continue;
        }
        let node_targets = &targets[start..end];
        criterion.init(node_targets);
        let may_split = end - start >= params.n_min
            && params.max_depth.is_none_or(|max| pending.depth < max)
            && !criterion.is_constant();
        let mut seeds_and_split = None;
        if may_split {
            let mut rng = pending.seed.rng();
            let seeds = children_seeds(&mut rng);
            seeds_and_split = splitter
                .split(
                    features,
                    &samples[start..end],
                    node_targets,
                    &mut criterion,
                    &mut rng,
                )
                .map(|split| (seeds, split));
        }
        let Some(([left_seed, right_seed], split)) = seeds_and_split else {
            nodes.push(criterion.leaf(&mut distributions));
            continue;
        };
        let n_left = stable_partition(
            &mut samples[start..end],
            &mut targets[start..end],
            splitter.best_values(end - start),
            split.threshold,
            &mut scratch_samples,
            &mut scratch_targets,
        );
        nodes.push(Node::Split {
            feature: split.feature,
            threshold: split.threshold,
            right: 0,
        });
        for (side, seed, start, end) in [
            (Side::Right, right_seed, start + n_left, end),
            (Side::Left, left_seed, start, start + n_left),
        ] {
            stack.push(PendingNode {
                start,
                end,
                depth: pending.depth + 1,
                seed,
                side: Some(side),
                parent: index,
            });
        }
    }
    if nodes.len() > u32::MAX as usize {
        return Err(TreesError::InvalidData(
            "the tree would have more than 2³² nodes".into(),
        ));
    }
    let tree = Tree::from_parts(nodes, distributions, n_classes)?;
    Ok(Grown { tree, frontiers })
}

/// The path from the growth root to node `index`, following parent links.
fn trace_path(
    root_path: &NodePath,
    nodes: &[Node],
    links: &[(u32, Option<Side>)],
    index: u32,
) -> NodePath {
    let mut steps = Vec::new();
    let mut at = index as usize;
    while let (parent, Some(side)) = links[at] {
        if let Node::Split {
            feature, threshold, ..
        } = nodes[parent as usize]
        {
            steps.push(PathStep {
                feature,
                threshold,
                side,
            });
        }
        at = parent as usize;
    }
    steps.reverse();
    let mut path = root_path.clone();
    path.steps.extend(steps);
    path
}
