//! The Extra-Trees node split (Geurts 2006, "Split_a_node").
//!
//! Draw attributes uniformly without replacement, skipping those constant in the node, until
//! `K` non-constant ones have been seen (or none are left); for each, draw one cut-point
//! uniformly between its minimum and maximum in the node; keep the cut with the best score.
//!
//! Walking a Fisher–Yates shuffle and skipping constant attributes picks a uniform `K`-subset of
//! the non-constant attributes, as Geurts specifies, without scanning every attribute first. The
//! shuffle starts afresh from the identity at every node, so a node's draws depend only on its
//! own seed, never on the nodes built before it.
//!
//! Attributes are drawn and gathered in batches of up to [`BATCH`] (never more than are still
//! needed to reach `K`): one pass over the node's samples loads several columns, which keeps
//! more cache misses in flight than one column at a time. The draw order is fixed, so the
//! split stays a pure function of the node's seed and samples.

use rand::RngExt;

use super::criterion::Criterion;
use super::data::Columns;
use super::partition::{gather_columns, gather_min_max};
use crate::seed::Rng;

/// The chosen test of a node: `[attribute feature < threshold]` goes left.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SplitRecord {
    /// The attribute tested.
    pub feature: u32,
    /// The cut-point.
    pub threshold: f32,
    /// The criterion's score of this cut.
    pub score: f64,
}

/// How many attributes are gathered in one pass over a node's samples.
pub(crate) const BATCH: usize = 4;

/// The buffers one tree's splits reuse: an attribute order and value buffers.
pub(crate) struct RandomSplitter {
    order: Vec<u32>,
    /// The gathered values of the batch of candidates being scored.
    candidates: [Vec<f32>; BATCH],
    /// The gathered values of the best candidate so far (swapped with a candidate buffer, not
    /// copied), aligned with the node's samples: what the partition reads.
    best: Vec<f32>,
    k: usize,
}

impl RandomSplitter {
    /// Buffers for nodes of up to `max_samples` samples, drawing `k` attributes per node.
    pub(crate) fn new(n_features: usize, max_samples: usize, k: usize) -> Self {
        RandomSplitter {
            order: (0..n_features as u32).collect(),
            candidates: std::array::from_fn(|_| vec![0.0; max_samples]),
            best: vec![0.0; max_samples],
            k,
        }
    }

    /// The best of `K` random cuts for the node whose samples (rows) are `samples`, or `None`
    /// if every attribute is constant in the node. `criterion` must have been `init`ed on
    /// `targets`, which are aligned with `samples`.
    pub(crate) fn split<C: Criterion>(
        &mut self,
        features: Columns<'_>,
        samples: &[u32],
        targets: &[C::Target],
        criterion: &mut C,
        rng: &mut Rng,
    ) -> Option<SplitRecord> {
        let n = samples.len();
        let n_features = self.order.len();
        for (i, slot) in self.order.iter_mut().enumerate() {
            *slot = i as u32;
        }
        let mut best: Option<SplitRecord> = None;
        let mut drawn = 0;
        let mut walked = 0;
        while drawn < self.k && walked < n_features {
            let batch_len = (self.k - drawn).min(BATCH).min(n_features - walked);
            let mut batch = [0u32; BATCH];
            for slot in &mut batch[..batch_len] {
                let pick = if walked + 1 < n_features {
                    rng.random_range(walked..n_features)
                } else {
                    walked
                };
                self.order.swap(walked, pick);
                *slot = self.order[walked];
                walked += 1;
            }
            let ranges = self.gather(features, &batch[..batch_len], samples);
            for (j, &(lo, hi)) in ranges.iter().enumerate().take(batch_len) {
                if lo >= hi {
                    continue;
                }
                drawn += 1;
                let threshold = draw_cut(rng, lo, hi);
                let score = criterion.score(&self.candidates[j][..n], targets, threshold);
                if best.is_none_or(|b| score > b.score) {
                    best = Some(SplitRecord {
                        feature: batch[j],
                        threshold,
                        score,
                    });
                    std::mem::swap(&mut self.candidates[j], &mut self.best);
                }
            }
        }
        best
    }

    /// Gathers the node's values of the attributes of `batch` into the candidate buffers and
    /// returns the (min, max) of each.
    fn gather(
        &mut self,
        features: Columns<'_>,
        batch: &[u32],
        samples: &[u32],
    ) -> [(f32, f32); BATCH] {
        let n = samples.len();
        let column = |j: usize| features.column(batch[j] as usize);
        let [a, b, c, d] = &mut self.candidates;
        let (a, b, c, d) = (&mut a[..n], &mut b[..n], &mut c[..n], &mut d[..n]);
        let mut ranges = [(0.0, 0.0); BATCH];
        match batch.len() {
            0 => {}
            1 => ranges[0] = gather_min_max(column(0), samples, a),
            2 => ranges[..2].copy_from_slice(&gather_columns(
                [column(0), column(1)],
                samples,
                [a, b],
            )),
            3 => ranges[..3].copy_from_slice(&gather_columns(
                [column(0), column(1), column(2)],
                samples,
                [a, b, c],
            )),
            _ => {
                ranges = gather_columns(
                    [column(0), column(1), column(2), column(3)],
                    samples,
                    [a, b, c, d],
                )
            }
        }
        ranges
    }

    /// The attribute values of the best split's samples, as gathered by the last [`Self::split`].
    pub(crate) fn best_values(&self, n: usize) -> &[f32] {
        &self.best[..n]
    }
}

/// A cut-point uniform in `(lo, hi]` for `lo < hi`, so that both `[x < cut]` sides are non-empty.
///
/// The draw is `lo + (hi − lo)·u` with `u` uniform in `[0, 1)`, rounded to `f32`; a draw that
/// rounds down to `lo` (which would leave the left side empty) is replaced by `hi`.
fn draw_cut(rng: &mut Rng, lo: f32, hi: f32) -> f32 {
    let u: f64 = rng.random();
    let cut = (f64::from(lo) + (f64::from(hi) - f64::from(lo)) * u) as f32;
    if cut > lo { cut.min(hi) } else { hi }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::Seed;

    #[test]
    fn cuts_always_leave_both_sides_non_empty() {
        let mut rng = Seed::job(3).rng();
        let lo = 1.0f32;
        let hi = f32::from_bits(lo.to_bits() + 1);
        for _ in 0..1000 {
            let cut = draw_cut(&mut rng, lo, hi);
            assert!(lo < cut && cut <= hi);
            let cut = draw_cut(&mut rng, -5.0, 5.0);
            assert!(-5.0 < cut && cut <= 5.0);
        }
    }
}
