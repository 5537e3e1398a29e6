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
use super::data::{Columns, LearningSet, Targets};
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
    let root = Root::whole_tree(learning_set, forest_seed, tree_index);
    Ok(grow_any(learning_set, params, root, Limits::full())?.tree)
}

/// Grows the same tree as [`build_tree`] and tells, for every row of the learning set, the
/// index of the leaf it ended in: the tree's predictions on its own learning set, known
/// without walking it (the builder partitions the rows anyway).
pub fn build_tree_with_leaves(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    forest_seed: Seed,
    tree_index: u32,
) -> Result<(Tree, Vec<u32>), TreesError> {
    params.validate()?;
    let root = Root::whole_tree(learning_set, forest_seed, tree_index);
    let limits = Limits {
        record_leaves: true,
        ..Limits::full()
    };
    let grown = grow_any(learning_set, params, root, limits)?;
    Ok((grown.tree, grown.leaf_of_row))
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
    Ok(grow_any(learning_set, params, root, Limits::full())?.tree)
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
    let root = Root::whole_tree(learning_set, forest_seed, tree_index);
    let grown = grow_any(learning_set, params, root, Limits::top(depth))?;
    Ok(TreeTop {
        tree: grown.tree,
        frontiers: grown.frontiers,
    })
}

/// Where growth stops, and how large a local block may be.
#[derive(Debug, Clone, Copy)]
struct Limits {
    /// Nodes at this depth are left as frontiers (tree tops).
    frontier_depth: Option<u32>,
    /// See [`LOCAL_BYTES`].
    local_bytes: usize,
    /// Whether to note each row's leaf ([`Grown::leaf_of_row`]).
    record_leaves: bool,
}

impl Limits {
    fn full() -> Self {
        Limits {
            frontier_depth: None,
            local_bytes: LOCAL_BYTES,
            record_leaves: false,
        }
    }

    fn top(depth: u32) -> Self {
        Limits {
            frontier_depth: Some(depth),
            ..Limits::full()
        }
    }
}

/// Where growth starts: the rows reaching the node (in increasing order), its path and seed.
struct Root {
    rows: Vec<u32>,
    path: NodePath,
    seed: Seed,
}

impl Root {
    /// The root of tree `tree_index`: every row.
    fn whole_tree(learning_set: &LearningSet, forest_seed: Seed, tree_index: u32) -> Root {
        Root {
            rows: (0..learning_set.n_rows() as u32).collect(),
            path: NodePath::root(),
            seed: forest_seed.child(u64::from(tree_index)),
        }
    }
}

struct Grown {
    tree: Tree,
    frontiers: Vec<(u32, NodePath)>,
    /// With [`Limits::record_leaves`]: the leaf index of every row of the learning set (rows
    /// that do not reach the growth root keep 0); otherwise empty.
    leaf_of_row: Vec<u32>,
}

/// Picks the criterion for the learning set's targets (the one `dyn`-free dispatch point).
fn grow_any(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    root: Root,
    limits: Limits,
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
                limits,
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
                limits,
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

/// The bytes of attribute values a node's local copy may hold. Measured on 50,000 × 128
/// (`bench/extratrees`): 0.5–2 MiB all help, 2 MiB the most; a column of the copy is then a few
/// pages, so the subtree's reads hit the cache and the TLB.
const LOCAL_BYTES: usize = 2 << 20;

fn grow<C: Criterion>(
    learning_set: &LearningSet,
    params: &ExtraTreesParams,
    root: Root,
    mut targets: Vec<C::Target>,
    criterion: C,
    n_classes: u32,
    limits: Limits,
) -> Result<Grown, TreesError> {
    let Limits {
        frontier_depth,
        local_bytes,
        record_leaves,
    } = limits;
    let features = learning_set.features();
    let n_features = features.n_features();
    let k = params.resolved_k(n_features, n_classes > 0);
    let mut samples = root.rows;
    let n = samples.len();
    let local_rows = (local_bytes / (4 * n_features.max(1))).min(n);
    // Sized from the learning set's rows: a task on a machine without the memory fails.
    let scratch_samples = crate::limits::try_filled_vec(n, 0u32, "a tree's sample indices")
        .map_err(TreesError::OutOfMemory)?;
    let leaf_of_row = if record_leaves {
        crate::limits::try_filled_vec(features.n_rows(), 0, "a tree's leaf of each row")
            .map_err(TreesError::OutOfMemory)?
    } else {
        Vec::new()
    };
    let mut grower = Grower {
        params,
        frontier_depth,
        root_path: &root.path,
        criterion,
        splitter: RandomSplitter::new(n_features, n, k),
        scratch_samples,
        scratch_targets: targets.clone(),
        local_rows,
        local_values: Vec::new(),
        local_samples: Vec::new(),
        nodes: Vec::new(),
        distributions: Vec::new(),
        links: Vec::new(),
        frontiers: Vec::new(),
        leaf_of_row,
    };
    let first = PendingNode {
        start: 0,
        end: n,
        depth: root.path.depth(),
        seed: root.seed,
        side: None,
        parent: 0,
    };
    grower.grow_from(features.columns(), &mut samples, &mut targets, first, None);
    let Grower {
        nodes,
        distributions,
        frontiers,
        leaf_of_row,
        ..
    } = grower;
    if nodes.len() > u32::MAX as usize {
        return Err(TreesError::InvalidData(
            "the tree would have more than 2³² nodes".into(),
        ));
    }
    let tree = Tree::from_parts(nodes, distributions, n_classes)?;
    Ok(Grown {
        tree,
        frontiers,
        leaf_of_row,
    })
}

/// The state of one growth: the nodes made so far and the buffers the splits reuse.
struct Grower<'a, C: Criterion> {
    params: &'a ExtraTreesParams,
    frontier_depth: Option<u32>,
    root_path: &'a NodePath,
    criterion: C,
    splitter: RandomSplitter,
    scratch_samples: Vec<u32>,
    scratch_targets: Vec<C::Target>,
    /// Nodes with at most this many samples are grown on a local copy of their rows.
    local_rows: usize,
    local_values: Vec<f32>,
    local_samples: Vec<u32>,
    nodes: Vec<Node>,
    distributions: Vec<f64>,
    /// Only tree tops need parent links, to write out the paths of their frontiers.
    links: Vec<(u32, Option<Side>)>,
    frontiers: Vec<(u32, NodePath)>,
    /// See [`Grown::leaf_of_row`].
    leaf_of_row: Vec<u32>,
}

impl<C: Criterion> Grower<'_, C> {
    /// Grows the subtree under `first`, whose samples are `samples[first.start..first.end]`
    /// (rows of `columns`), appending its nodes in pre-order.
    ///
    /// Deep nodes' rows are scattered over the learning set, so reading one attribute of each
    /// costs a cache miss. Once a node is small enough (and this is not already a local
    /// block), its rows are copied once into a compact block and the whole subtree under it is
    /// grown on that block, renumbered `0..n` in the same order: every value, and so every
    /// split, is the same. `block_rows` is `None` on the learning set itself, or the learning
    /// set's row of each row of a local block.
    fn grow_from(
        &mut self,
        columns: Columns<'_>,
        samples: &mut [u32],
        targets: &mut [C::Target],
        first: PendingNode,
        block_rows: Option<&[u32]>,
    ) {
        let mut stack = vec![first];
        while let Some(pending) = stack.pop() {
            let (start, end) = (pending.start, pending.end);
            if block_rows.is_none()
                && end - start <= self.local_rows
                && end - start < columns.n_rows
                && end - start >= self.params.n_min.max(2)
                && self.frontier_depth.is_none_or(|d| pending.depth < d)
            {
                self.grow_local(
                    columns,
                    &samples[start..end],
                    &mut targets[start..end],
                    pending,
                );
                continue;
            }
            let index = self.nodes.len() as u32;
            if pending.side == Some(Side::Right)
                && let Node::Split { right, .. } = &mut self.nodes[pending.parent as usize]
            {
                *right = index;
            }
            if self.frontier_depth.is_some() {
                self.links.push((pending.parent, pending.side));
            }
            if self.frontier_depth == Some(pending.depth) {
                let path = trace_path(self.root_path, &self.nodes, &self.links, index);
                self.frontiers.push((index, path));
                self.nodes.push(self.criterion.placeholder());
                continue;
            }
            let node_targets = &targets[start..end];
            self.criterion.init(node_targets);
            let may_split = end - start >= self.params.n_min
                && self.params.max_depth.is_none_or(|max| pending.depth < max)
                && !self.criterion.is_constant();
            let mut seeds_and_split = None;
            if may_split {
                let mut rng = pending.seed.rng();
                let seeds = children_seeds(&mut rng);
                seeds_and_split = self
                    .splitter
                    .split(
                        columns,
                        &samples[start..end],
                        node_targets,
                        &mut self.criterion,
                        &mut rng,
                    )
                    .map(|split| (seeds, split));
            }
            let Some(([left_seed, right_seed], split)) = seeds_and_split else {
                self.nodes
                    .push(self.criterion.leaf(&mut self.distributions));
                if !self.leaf_of_row.is_empty() {
                    for &sample in &samples[start..end] {
                        let row = block_rows.map_or(sample, |rows| rows[sample as usize]);
                        self.leaf_of_row[row as usize] = index;
                    }
                }
                continue;
            };
            let n_left = stable_partition(
                &mut samples[start..end],
                &mut targets[start..end],
                self.splitter.best_values(end - start),
                split.threshold,
                &mut self.scratch_samples,
                &mut self.scratch_targets,
            );
            self.nodes.push(Node::Split {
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
    }

    /// Grows the subtree under `pending` (whose rows are `rows`, aligned with `targets`) on a
    /// compact copy of those rows.
    fn grow_local(
        &mut self,
        columns: Columns<'_>,
        rows: &[u32],
        targets: &mut [C::Target],
        pending: PendingNode,
    ) {
        let n = rows.len();
        let n_features = columns.n_features;
        let mut values = std::mem::take(&mut self.local_values);
        let mut local_samples = std::mem::take(&mut self.local_samples);
        values.clear();
        values.resize(n * n_features, 0.0);
        for (f, out) in values.chunks_exact_mut(n).enumerate() {
            let column = columns.column(f);
            for (slot, &r) in out.iter_mut().zip(rows) {
                *slot = column[r as usize];
            }
        }
        local_samples.clear();
        local_samples.extend(0..n as u32);
        let local = Columns {
            values: &values,
            n_rows: n,
            n_features,
        };
        let first = PendingNode {
            start: 0,
            end: n,
            ..pending
        };
        self.grow_from(local, &mut local_samples, targets, first, Some(rows));
        self.local_values = values;
        self.local_samples = local_samples;
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trees::FeatureMatrix;

    fn learning_set(classification: bool) -> LearningSet {
        let (n, d) = (3000, 7);
        let mut rng = Seed::job(11).rng();
        let x: Vec<f32> = (0..n * d)
            .map(|_| rng.random_range(0..50) as f32 / 7.0)
            .collect();
        let features = FeatureMatrix::from_columns(n, d, x.clone()).unwrap();
        if classification {
            let labels = (0..n).map(|r| u32::from(x[r] + x[n + r] > 7.0)).collect();
            LearningSet::classification(features, labels, 2).unwrap()
        } else {
            let y = (0..n)
                .map(|r| f64::from(x[r] * x[2 * n + r]) + (r % 3) as f64)
                .collect();
            LearningSet::regression(features, y).unwrap()
        }
    }

    #[test]
    fn local_blocks_grow_the_same_tree_as_the_learning_set() {
        let params = ExtraTreesParams {
            n_trees: 1,
            k: Some(3),
            n_min: 2,
            max_depth: None,
        };
        for classification in [false, true] {
            let ls = learning_set(classification);
            let root = || Root {
                rows: (0..ls.n_rows() as u32).collect(),
                path: NodePath::root(),
                seed: Seed::job(5).child(0u64),
            };
            // No local blocks; blocks from a few hundred rows down; blocks from the root's
            // children down.
            let grown = [0, 4 * 7 * 300, LOCAL_BYTES].map(|local_bytes| {
                let limits = Limits {
                    local_bytes,
                    ..Limits::full()
                };
                grow_any(&ls, &params, root(), limits).unwrap().tree
            });
            assert!(grown[0].n_nodes() > 100);
            assert_eq!(grown[0], grown[1]);
            assert_eq!(grown[0], grown[2]);
        }
    }
}
