//! The sample index array of one tree: gathering a node's attribute values and partitioning the
//! node's range in place.
//!
//! A tree owns one permutation of its sample indices (and, aligned with it, a copy of the
//! targets). Each node is a contiguous range `start..end` of that permutation; splitting a node
//! reorders its range so the left child's samples come first. Nothing is copied per node.
//!
//! The partition is *stable*: inside every node the samples stay in increasing row order. That
//! order is the one [`super::builder::build_subtree`] gets by filtering the rows that reach a
//! node, so floating-point sums over a node come out bit-identical whichever way the node was
//! reached.

/// Copies the attribute values of the node's samples into `out` (same order as `samples`) and
/// returns their minimum and maximum.
///
/// `out` must be as long as `samples`; `column` is one attribute over all rows.
#[inline]
pub(crate) fn gather_min_max(column: &[f32], samples: &[u32], out: &mut [f32]) -> (f32, f32) {
    debug_assert_eq!(samples.len(), out.len());
    // Four independent minima and maxima keep the comparisons from waiting on each other.
    const LANES: usize = 4;
    let mut lo = [f32::INFINITY; LANES];
    let mut hi = [f32::NEG_INFINITY; LANES];
    let mut out_chunks = out.chunks_exact_mut(LANES);
    let mut sample_chunks = samples.chunks_exact(LANES);
    for (slots, rows) in (&mut out_chunks).zip(&mut sample_chunks) {
        for lane in 0..LANES {
            let v = column[rows[lane] as usize];
            slots[lane] = v;
            // Plain comparisons (the values are finite) compile to single min/max instructions.
            lo[lane] = if v < lo[lane] { v } else { lo[lane] };
            hi[lane] = if v > hi[lane] { v } else { hi[lane] };
        }
    }
    for (slot, &row) in out_chunks
        .into_remainder()
        .iter_mut()
        .zip(sample_chunks.remainder())
    {
        let v = column[row as usize];
        *slot = v;
        lo[0] = if v < lo[0] { v } else { lo[0] };
        hi[0] = if v > hi[0] { v } else { hi[0] };
    }
    let min = lo
        .iter()
        .fold(f32::INFINITY, |a, &b| if b < a { b } else { a });
    let max = hi
        .iter()
        .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    (min, max)
}

/// [`gather_min_max`] for `M` attributes in one pass over the samples: `outs[j]` receives the
/// values of `columns[j]`, and entry `j` of the result is their (min, max).
#[inline]
pub(crate) fn gather_columns<const M: usize>(
    columns: [&[f32]; M],
    samples: &[u32],
    outs: [&mut [f32]; M],
) -> [(f32, f32); M] {
    let mut lo = [f32::INFINITY; M];
    let mut hi = [f32::NEG_INFINITY; M];
    for (i, &row) in samples.iter().enumerate() {
        for j in 0..M {
            let v = columns[j][row as usize];
            outs[j][i] = v;
            lo[j] = if v < lo[j] { v } else { lo[j] };
            hi[j] = if v > hi[j] { v } else { hi[j] };
        }
    }
    std::array::from_fn(|j| (lo[j], hi[j]))
}

/// Reorders `samples` and `targets` (aligned with `values`) so that the entries with
/// `value < cut` come first, keeping the relative order on both sides; returns how many went left.
///
/// `scratch_samples` and `scratch_targets` must each hold at least `samples.len()` entries; they
/// receive the right side before it is copied back.
pub(crate) fn stable_partition<T: Copy>(
    samples: &mut [u32],
    targets: &mut [T],
    values: &[f32],
    cut: f32,
    scratch_samples: &mut [u32],
    scratch_targets: &mut [T],
) -> usize {
    let n = samples.len();
    debug_assert!(targets.len() == n && values.len() == n);
    debug_assert!(scratch_samples.len() >= n && scratch_targets.len() >= n);
    let mut n_left = 0;
    let mut n_right = 0;
    for i in 0..n {
        let (row, target) = (samples[i], targets[i]);
        // Writing both destinations and advancing one counter avoids an unpredictable branch;
        // `n_left <= i`, so the left write never overtakes the read.
        samples[n_left] = row;
        targets[n_left] = target;
        scratch_samples[n_right] = row;
        scratch_targets[n_right] = target;
        let left = values[i] < cut;
        n_left += usize::from(left);
        n_right += usize::from(!left);
    }
    samples[n_left..].copy_from_slice(&scratch_samples[..n_right]);
    targets[n_left..].copy_from_slice(&scratch_targets[..n_right]);
    n_left
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partition_is_stable_on_both_sides() {
        let mut samples = [10, 11, 12, 13, 14, 15];
        let mut targets = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let values = [5.0, 1.0, 4.0, 2.0, 6.0, 0.0];
        let (mut s, mut t) = ([0u32; 6], [0.0f64; 6]);
        let n_left = stable_partition(&mut samples, &mut targets, &values, 3.0, &mut s, &mut t);
        assert_eq!(n_left, 3);
        assert_eq!(samples, [11, 13, 15, 10, 12, 14]);
        assert_eq!(targets, [1.0, 3.0, 5.0, 0.0, 2.0, 4.0]);
    }

    #[test]
    fn batched_gather_matches_one_column_at_a_time() {
        let a = [9.0, -3.0, 2.0, 7.0, 1.0, 0.5];
        let b = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
        let samples = [0, 2, 3, 5, 1];
        let (mut out_a, mut out_b) = ([0.0; 5], [0.0; 5]);
        let ranges = gather_columns([&a, &b], &samples, [&mut out_a, &mut out_b]);
        let mut single = [0.0; 5];
        assert_eq!(ranges[0], gather_min_max(&a, &samples, &mut single));
        assert_eq!(out_a, single);
        assert_eq!(ranges[1], gather_min_max(&b, &samples, &mut single));
        assert_eq!(out_b, single);
    }

    #[test]
    fn gather_reports_extremes_of_the_node_only() {
        let column = [9.0, -3.0, 2.0, 7.0];
        let mut out = [0.0; 2];
        assert_eq!(gather_min_max(&column, &[2, 3], &mut out), (2.0, 7.0));
        assert_eq!(out, [2.0, 7.0]);
    }
}
