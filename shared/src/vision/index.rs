//! An ε-range index over a [`DescriptorSet`] for the presence test (thesis Def. 4.3), giving the
//! same bitsets as the brute-force scan with fewer distance evaluations.
//!
//! Descriptors are projected on the top principal axes of the set. An orthonormal projection
//! never lengthens a difference, so the projected distance is a lower bound of the true one, and
//! a k-d tree over the projections prunes whole groups of descriptors whose bounding box is
//! farther than ε. Survivors are decided by [`super::presence::BlockOrder::within`] in the set's
//! block order, exactly as on the brute-force path, which is what makes both paths agree bit for bit.

use rayon::prelude::*;

use super::error::VisionError;
use super::presence::{Bitset, BlockOrder, DescriptorSet};

/// Dimensions of the projected space the tree splits.
const PROJECTED: usize = 8;
/// Descriptors per leaf.
const LEAF: usize = 24;
/// Rows used to estimate the principal axes.
const PCA_SAMPLE: usize = 4096;
/// Power-iteration steps per principal axis.
const POWER_STEPS: usize = 30;
/// Relative slack on ε² before a lower bound prunes, so that rounding in the projection can
/// never discard a true neighbour.
const PRUNE_SLACK: f32 = 1e-4;

#[derive(Debug, Clone)]
struct Node {
    /// Rows `start..end` of the tree order.
    start: u32,
    end: u32,
    /// Children, or `u32::MAX` for a leaf.
    left: u32,
    right: u32,
    lower: [f32; PROJECTED],
    upper: [f32; PROJECTED],
}

/// A k-d tree over principal-axis projections of a descriptor set.
#[derive(Debug, Clone)]
pub struct PresenceIndex {
    dim: usize,
    images: usize,
    mean: Vec<f32>,
    /// `PROJECTED` unit axes of `dim` floats each.
    axes: Vec<f32>,
    /// Descriptors in tree order, row-major.
    rows: Vec<f32>,
    /// Projections in tree order.
    projections: Vec<[f32; PROJECTED]>,
    /// Owning image of each row in tree order.
    owners: Vec<u32>,
    nodes: Vec<Node>,
    /// The set's block order, so that exact tests sum exactly as the brute-force path does.
    order: BlockOrder,
}

impl PresenceIndex {
    /// Builds the index (deterministic: no randomness, fixed iteration counts). The set's
    /// descriptors become the index's, reordered in place: building holds one copy of them,
    /// not two.
    ///
    /// It runs on the calling thread alone (no rayon), so that the tasks sharing one index can
    /// wait for its build without a pool thread ever waiting on itself.
    pub fn build(set: DescriptorSet) -> Self {
        let dim = set.dim();
        let n = set.rows();
        let mean = mean_row(&set);
        let axes = principal_axes(&set, &mean);
        let project = |row: &[f32]| {
            let mut p = [0.0f32; PROJECTED];
            for (k, axis) in axes.chunks_exact(dim).enumerate() {
                p[k] = row
                    .iter()
                    .zip(axis)
                    .zip(&mean)
                    .map(|((x, a), m)| (x - m) * a)
                    .sum();
            }
            p
        };
        let owners_by_row = set.row_images();
        let mut items: Vec<(u32, [f32; PROJECTED])> =
            (0..n).map(|r| (r as u32, project(set.row(r)))).collect();
        let mut nodes = Vec::new();
        if n > 0 {
            build_node(&mut items, 0, n, &mut nodes);
        }
        let owners = items
            .iter()
            .map(|(r, _)| owners_by_row[*r as usize])
            .collect();
        let projections = items.iter().map(|(_, p)| *p).collect();
        let images = set.images();
        let order = set.block_order();
        let source_rows: Vec<u32> = items.into_iter().map(|(r, _)| r).collect();
        let mut rows = set.into_data();
        rows.shrink_to_fit();
        reorder_rows(&mut rows, dim, &source_rows);
        PresenceIndex {
            dim,
            images,
            mean,
            axes,
            rows,
            projections,
            owners,
            nodes,
            order,
        }
    }

    /// Presence of `candidate` in every image of the indexed set.
    pub fn presence(&self, candidate: &[f32], epsilon: f32) -> Result<Bitset, VisionError> {
        if candidate.len() != self.dim {
            return Err(VisionError::DimensionMismatch {
                expected: self.dim,
                got: candidate.len(),
            });
        }
        let eps2 = epsilon * epsilon;
        let prune = eps2 * (1.0 + PRUNE_SLACK) + 1e-7;
        let mut query = [0.0f32; PROJECTED];
        for (k, axis) in self.axes.chunks_exact(self.dim).enumerate() {
            query[k] = candidate
                .iter()
                .zip(axis)
                .zip(&self.mean)
                .map(|((x, a), m)| (x - m) * a)
                .sum();
        }
        let mut bits = Bitset::new(self.images);
        if self.nodes.is_empty() {
            return Ok(bits);
        }
        let mut stack = vec![0u32];
        while let Some(id) = stack.pop() {
            let node = &self.nodes[id as usize];
            if box_distance(&query, &node.lower, &node.upper) > prune {
                continue;
            }
            if node.left != u32::MAX {
                stack.push(node.right);
                stack.push(node.left);
                continue;
            }
            for r in node.start as usize..node.end as usize {
                let owner = self.owners[r] as usize;
                if bits.get(owner) || projected_distance(&query, &self.projections[r]) > prune {
                    continue;
                }
                if self.order.within(
                    &self.rows[r * self.dim..(r + 1) * self.dim],
                    candidate,
                    eps2,
                ) {
                    bits.set(owner);
                }
            }
        }
        Ok(bits)
    }

    /// Presence of each candidate (rows of `candidates`), candidates in parallel.
    pub fn presence_many(
        &self,
        candidates: &[f32],
        epsilon: f32,
    ) -> Result<Vec<Bitset>, VisionError> {
        super::presence::check_candidate_rows(self.dim, candidates)?;
        candidates
            .par_chunks_exact(self.dim)
            .map(|c| self.presence(c, epsilon))
            .collect()
    }
}

fn build_node(
    items: &mut [(u32, [f32; PROJECTED])],
    start: usize,
    end: usize,
    nodes: &mut Vec<Node>,
) -> u32 {
    let mut lower = [f32::INFINITY; PROJECTED];
    let mut upper = [f32::NEG_INFINITY; PROJECTED];
    for (_, p) in &items[start..end] {
        for k in 0..PROJECTED {
            lower[k] = lower[k].min(p[k]);
            upper[k] = upper[k].max(p[k]);
        }
    }
    let id = nodes.len() as u32;
    nodes.push(Node {
        start: start as u32,
        end: end as u32,
        left: u32::MAX,
        right: u32::MAX,
        lower,
        upper,
    });
    if end - start <= LEAF {
        return id;
    }
    // Split the widest projected dimension at its median.
    let axis = (0..PROJECTED)
        .max_by(|&a, &b| (upper[a] - lower[a]).total_cmp(&(upper[b] - lower[b])))
        .unwrap_or(0);
    let mid = start + (end - start) / 2;
    items[start..end].select_nth_unstable_by(mid - start, |a, b| {
        a.1[axis].total_cmp(&b.1[axis]).then(a.0.cmp(&b.0))
    });
    let left = build_node(items, start, mid, nodes);
    let right = build_node(items, mid, end, nodes);
    nodes[id as usize].left = left;
    nodes[id as usize].right = right;
    id
}

#[inline]
/// Puts row `source_rows[t]` of `rows` (rows of `dim` floats) at row `t`, in place: each cycle
/// of the permutation is followed with one row held aside.
fn reorder_rows(rows: &mut [f32], dim: usize, source_rows: &[u32]) {
    let mut placed = vec![false; source_rows.len()];
    let mut held = vec![0.0f32; dim];
    for start in 0..source_rows.len() {
        if placed[start] {
            continue;
        }
        held.copy_from_slice(&rows[start * dim..(start + 1) * dim]);
        let mut at = start;
        loop {
            placed[at] = true;
            let from = source_rows[at] as usize;
            if from == start {
                rows[at * dim..(at + 1) * dim].copy_from_slice(&held);
                break;
            }
            rows.copy_within(from * dim..(from + 1) * dim, at * dim);
            at = from;
        }
    }
}

fn box_distance(q: &[f32; PROJECTED], lower: &[f32; PROJECTED], upper: &[f32; PROJECTED]) -> f32 {
    let mut total = 0.0;
    for k in 0..PROJECTED {
        let gap = (lower[k] - q[k]).max(q[k] - upper[k]).max(0.0);
        total += gap * gap;
    }
    total
}

#[inline]
fn projected_distance(a: &[f32; PROJECTED], b: &[f32; PROJECTED]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

fn mean_row(set: &DescriptorSet) -> Vec<f32> {
    let dim = set.dim();
    let mut mean = vec![0.0f64; dim];
    for row in set.data().chunks_exact(dim.max(1)) {
        for (m, &x) in mean.iter_mut().zip(row) {
            *m += f64::from(x);
        }
    }
    let n = set.rows().max(1) as f64;
    mean.iter().map(|m| (m / n) as f32).collect()
}

/// The top principal axes of the set by power iteration with deflation on the covariance
/// matrix; fewer than `PROJECTED` real axes (tiny or degenerate sets) are padded with zero axes,
/// which project everything to 0 and so never prune wrongly.
fn principal_axes(set: &DescriptorSet, mean: &[f32]) -> Vec<f32> {
    let dim = set.dim();
    let mut cov = vec![0.0f64; dim * dim];
    // Principal axes only steer pruning, so an even subsample of the rows is plenty.
    let stride = set.rows().div_ceil(PCA_SAMPLE).max(1);
    for row in set.data().chunks_exact(dim.max(1)).step_by(stride) {
        let centred: Vec<f64> = row
            .iter()
            .zip(mean)
            .map(|(x, m)| f64::from(x - m))
            .collect();
        for (line, ci) in cov.chunks_exact_mut(dim.max(1)).zip(&centred) {
            for (c, cj) in line.iter_mut().zip(&centred) {
                *c += ci * cj;
            }
        }
    }
    let mut axes = vec![0.0f32; PROJECTED * dim];
    let mut found: Vec<Vec<f64>> = Vec::new();
    for k in 0..PROJECTED.min(dim) {
        // A fixed start that is unlikely to be orthogonal to any axis.
        let mut v: Vec<f64> = (0..dim)
            .map(|i| 1.0 + ((i * 7 + k * 13) % 11) as f64 / 11.0)
            .collect();
        for _ in 0..POWER_STEPS {
            orthogonalise(&mut v, &found);
            let mut next = vec![0.0f64; dim];
            for (i, n) in next.iter_mut().enumerate() {
                *n = cov[i * dim..(i + 1) * dim]
                    .iter()
                    .zip(&v)
                    .map(|(c, x)| c * x)
                    .sum();
            }
            orthogonalise(&mut next, &found);
            let norm = next.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-12 {
                v = vec![0.0; dim];
                break;
            }
            v = next.iter().map(|x| x / norm).collect();
        }
        for (a, x) in axes[k * dim..(k + 1) * dim].iter_mut().zip(&v) {
            *a = *x as f32;
        }
        found.push(v);
    }
    axes
}

fn orthogonalise(v: &mut [f64], basis: &[Vec<f64>]) {
    for b in basis {
        let dot: f64 = v.iter().zip(b).map(|(x, y)| x * y).sum();
        for (x, y) in v.iter_mut().zip(b) {
            *x -= dot * y;
        }
    }
}
