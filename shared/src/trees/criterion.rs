//! Split scores: relative variance reduction (regression) and normalised information gain
//! (classification), per Geurts, Ernst & Wehenkel 2006.
//!
//! A criterion follows a small protocol. [`Criterion::init`] summarises the targets of one node
//! once; [`Criterion::score`] then rates a candidate cut from the node's gathered attribute values
//! and its targets, both aligned with the node's sample range `samples[start..end]`; the leaf
//! value comes from the same summary. The builder is generic over the criterion (no `dyn` in
//! the hot loop).

use super::tree::Node;

/// Summarises a node's targets and scores candidate cuts on them.
pub(crate) trait Criterion {
    /// What one sample's target is: `f64` outputs or `u32` class labels.
    type Target: Copy + Send + Sync;

    /// Summarises the targets of one node (the samples of `samples[start..end]`, in order).
    fn init(&mut self, targets: &[Self::Target]);

    /// True if every target of the node is the same (Geurts's third stopping rule).
    fn is_constant(&self) -> bool;

    /// Rates the cut `[value < cut]` of the node summarised by the last `init`; higher is better.
    /// `values[i]` is the attribute of the sample whose target is `targets[i]`. Both sides of
    /// the cut are non-empty by construction.
    ///
    /// The number only ranks the cuts of one node: for regression it is the variance reduction
    /// times `|S|` (the constant denominator of the relative reduction is left out).
    fn score(&mut self, values: &[f32], targets: &[Self::Target], cut: f32) -> f64;

    /// The leaf that predicts the node summarised by the last `init`; class distributions are
    /// appended to `distributions`.
    fn leaf(&self, distributions: &mut Vec<f64>) -> Node;

    /// A leaf to hold a place in a tree top until a subtree is grafted there.
    fn placeholder(&self) -> Node;
}

/// Relative variance reduction (regression).
///
/// With targets centred on the node mean `ȳ`, the reduction of `|S|·var` achieved by a cut is
/// `(Σ_l (y − ȳ))² · |S| / (|S_l| · |S_r|)`, which needs one pass summing the left targets.
#[derive(Debug, Default)]
pub(crate) struct VarianceReduction {
    n: usize,
    mean: f64,
    constant: bool,
}

/// Independent partial sums in the hot loop let the compiler use vector registers; their
/// order is fixed, so the result stays a pure function of the node's samples.
const LANES: usize = 4;

impl Criterion for VarianceReduction {
    type Target = f64;

    fn init(&mut self, targets: &[f64]) {
        self.n = targets.len();
        let first = targets.first().copied().unwrap_or(0.0);
        let mut sum = 0.0;
        let mut constant = true;
        for &y in targets {
            sum += y;
            constant &= y == first;
        }
        self.mean = if self.n == 0 {
            0.0
        } else {
            sum / self.n as f64
        };
        self.constant = constant;
    }

    fn is_constant(&self) -> bool {
        self.constant
    }

    #[inline]
    fn score(&mut self, values: &[f32], targets: &[f64], cut: f32) -> f64 {
        // Selecting a target by masking its bits (all ones or all zeros) instead of branching
        // lets the lanes below compile to vector compares, ands and adds.
        let select = |v: f32, y: f64| -> (f64, u64) {
            let left = u64::from(v < cut);
            (f64::from_bits(y.to_bits() & left.wrapping_neg()), left)
        };
        let mut sums = [0.0f64; LANES];
        let mut counts = [0u64; LANES];
        let value_chunks = values.chunks_exact(LANES);
        let target_chunks = targets.chunks_exact(LANES);
        let (value_rest, target_rest) = (value_chunks.remainder(), target_chunks.remainder());
        for (v, y) in value_chunks.zip(target_chunks) {
            for lane in 0..LANES {
                let (y, left) = select(v[lane], y[lane]);
                sums[lane] += y;
                counts[lane] += left;
            }
        }
        for (&v, &y) in value_rest.iter().zip(target_rest) {
            let (y, left) = select(v, y);
            sums[0] += y;
            counts[0] += left;
        }
        let sum_left = (sums[0] + sums[1]) + (sums[2] + sums[3]);
        let n_left = counts.iter().sum::<u64>() as usize;
        let n_right = self.n - n_left;
        if n_left == 0 || n_right == 0 {
            return f64::NEG_INFINITY;
        }
        let centred = sum_left - n_left as f64 * self.mean;
        centred * centred * self.n as f64 / (n_left as f64 * n_right as f64)
    }

    fn leaf(&self, _distributions: &mut Vec<f64>) -> Node {
        Node::Value(self.mean)
    }

    fn placeholder(&self) -> Node {
        Node::Value(0.0)
    }
}

/// Normalised Shannon information gain (classification): `2·I(split; class) / (H_split + H_class)`
/// (the Wehenkel–Pavella normalisation used by Geurts).
#[derive(Debug)]
pub(crate) struct InformationGain {
    n: usize,
    counts: Vec<u32>,
    left_counts: Vec<u32>,
    class_entropy: f64,
}

impl InformationGain {
    pub(crate) fn new(n_classes: u32) -> Self {
        InformationGain {
            n: 0,
            counts: vec![0; n_classes as usize],
            left_counts: vec![0; n_classes as usize],
            class_entropy: 0.0,
        }
    }
}

/// `Σ c·ln c` over counts, from which entropies follow as `ln n − (Σ c ln c)/n`.
fn sum_c_ln_c(counts: &[u32]) -> f64 {
    counts
        .iter()
        .filter(|&&c| c > 0)
        .map(|&c| {
            let c = f64::from(c);
            c * c.ln()
        })
        .sum()
}

fn entropy(n: f64, sum_c_ln_c: f64) -> f64 {
    if n <= 0.0 {
        0.0
    } else {
        n.ln() - sum_c_ln_c / n
    }
}

impl Criterion for InformationGain {
    type Target = u32;

    fn init(&mut self, targets: &[u32]) {
        self.n = targets.len();
        self.counts.fill(0);
        for &label in targets {
            self.counts[label as usize] += 1;
        }
        self.class_entropy = entropy(self.n as f64, sum_c_ln_c(&self.counts));
    }

    fn is_constant(&self) -> bool {
        self.counts.iter().any(|&c| c as usize == self.n)
    }

    fn score(&mut self, values: &[f32], targets: &[u32], cut: f32) -> f64 {
        self.left_counts.fill(0);
        for (&v, &label) in values.iter().zip(targets) {
            self.left_counts[label as usize] += u32::from(v < cut);
        }
        let n_left: u32 = self.left_counts.iter().sum();
        let n = self.n as f64;
        let (nl, nr) = (f64::from(n_left), n - f64::from(n_left));
        if nl == 0.0 || nr == 0.0 {
            return f64::NEG_INFINITY;
        }
        let left_sum = sum_c_ln_c(&self.left_counts);
        let right_sum: f64 = self
            .counts
            .iter()
            .zip(&self.left_counts)
            .map(|(&all, &left)| all - left)
            .filter(|&c| c > 0)
            .map(|c| {
                let c = f64::from(c);
                c * c.ln()
            })
            .sum();
        let conditional = (nl * entropy(nl, left_sum) + nr * entropy(nr, right_sum)) / n;
        let information = self.class_entropy - conditional;
        let split_entropy = entropy(n, nl * nl.ln() + nr * nr.ln());
        let denominator = split_entropy + self.class_entropy;
        if denominator <= 0.0 {
            0.0
        } else {
            2.0 * information / denominator
        }
    }

    fn leaf(&self, distributions: &mut Vec<f64>) -> Node {
        if let Some(class) = self.counts.iter().position(|&c| c as usize == self.n) {
            return Node::Class(class as u32);
        }
        let n_classes = self.counts.len();
        let offset = distributions.len() / n_classes.max(1);
        let n = self.n.max(1) as f64;
        distributions.extend(self.counts.iter().map(|&c| f64::from(c) / n));
        Node::Distribution(offset as u32)
    }

    fn placeholder(&self) -> Node {
        Node::Class(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn variance_score_is_the_reduction_of_the_sum_of_squares() {
        let targets = [1.0, 2.0, 3.0, 10.0, 11.0];
        let values = [0.0, 1.0, 2.0, 3.0, 4.0];
        let mut criterion = VarianceReduction::default();
        criterion.init(&targets);
        let sse = |ys: &[f64]| {
            let m = ys.iter().sum::<f64>() / ys.len() as f64;
            ys.iter().map(|y| (y - m) * (y - m)).sum::<f64>()
        };
        let expected = sse(&targets) - sse(&targets[..3]) - sse(&targets[3..]);
        let got = criterion.score(&values, &targets, 2.5);
        assert!((got - expected).abs() < 1e-9, "{got} vs {expected}");
    }

    #[test]
    fn a_perfect_class_split_scores_one() {
        let mut criterion = InformationGain::new(2);
        let targets = [0, 0, 1, 1];
        criterion.init(&targets);
        let perfect = criterion.score(&[0.0, 1.0, 2.0, 3.0], &targets, 1.5);
        let useless = criterion.score(&[0.0, 2.0, 1.0, 3.0], &targets, 1.5);
        assert!((perfect - 1.0).abs() < 1e-12, "{perfect}");
        assert!(useless.abs() < 1e-12, "{useless}");
    }
}
