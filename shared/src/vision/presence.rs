//! The visual feature detector `D_V` (thesis Def. 4.3): a feature `v` is present in an image
//! when some descriptor of the image lies within Euclidean distance ε of it.
//!
//! This is RLVC's inner loop (#candidates × #images × #descriptors distance tests), so the
//! descriptors of all images live in one flat row-major buffer ([`DescriptorSet`]), squared
//! distances stop as soon as a block of components has exceeded ε², an image stops at its first
//! hit, and many candidates run in parallel over rayon. [`super::index::PresenceIndex`] answers
//! the same question with pruning and gives bit-identical answers.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::error::VisionError;

/// Components summed between two early-exit checks: 16 floats fill two AVX registers.
const BLOCK: usize = 16;
/// Candidates that share one pass over the descriptors in [`DescriptorSet::presence_many`].
pub const TILE: usize = 16;

/// The descriptors of many images in one contiguous buffer.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct DescriptorSet {
    dim: usize,
    data: Vec<f32>,
    /// Image `i` owns rows `bounds[i]..bounds[i + 1]`.
    bounds: Vec<u32>,
}

impl DescriptorSet {
    /// An empty set of `dim`-dimensional descriptors.
    pub fn new(dim: usize) -> Self {
        DescriptorSet {
            dim,
            data: Vec::new(),
            bounds: vec![0],
        }
    }

    /// An empty set with room for `rows` descriptors of `images` images, so that filling it
    /// allocates once.
    pub fn with_capacity(dim: usize, rows: usize, images: usize) -> Self {
        let mut bounds = Vec::with_capacity(images + 1);
        bounds.push(0);
        DescriptorSet {
            dim,
            data: Vec::with_capacity(rows * dim),
            bounds,
        }
    }

    /// Appends one image's descriptors (`rows.len()` must be a multiple of the dimension).
    pub fn push_image(&mut self, rows: &[f32]) -> Result<(), VisionError> {
        if self.dim == 0 || !rows.len().is_multiple_of(self.dim) {
            return Err(VisionError::DimensionMismatch {
                expected: self.dim,
                got: rows.len(),
            });
        }
        self.data.extend_from_slice(rows);
        let total = u32::try_from(self.data.len() / self.dim).unwrap_or(u32::MAX);
        self.bounds.push(total);
        Ok(())
    }

    /// Descriptor dimension.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of images.
    pub fn images(&self) -> usize {
        self.bounds.len() - 1
    }

    /// Number of descriptors over all images.
    pub fn rows(&self) -> usize {
        self.data.len() / self.dim.max(1)
    }

    /// The descriptors of image `i`, row-major.
    pub fn image(&self, i: usize) -> &[f32] {
        let (start, end) = (self.bounds[i] as usize, self.bounds[i + 1] as usize);
        &self.data[start * self.dim..end * self.dim]
    }

    /// Descriptor `row` (over all images).
    pub fn row(&self, row: usize) -> &[f32] {
        &self.data[row * self.dim..(row + 1) * self.dim]
    }

    /// Its descriptors, row-major, as an owned buffer.
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }

    /// All descriptors, row-major.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// The image that owns each row: `bounds` expanded.
    pub fn row_images(&self) -> Vec<u32> {
        let mut owners = Vec::with_capacity(self.rows());
        for i in 0..self.images() {
            let count = (self.bounds[i + 1] - self.bounds[i]) as usize;
            owners.extend(std::iter::repeat_n(i as u32, count));
        }
        owners
    }

    /// Presence of `candidate` in every image (brute force).
    pub fn presence(&self, candidate: &[f32], epsilon: f32) -> Result<Bitset, VisionError> {
        self.check(candidate.len())?;
        let mut bits = self.presence_tile(candidate, epsilon * epsilon, &self.block_order());
        Ok(bits.pop().unwrap_or_else(|| Bitset::new(self.images())))
    }

    /// Presence of each candidate (rows of `candidates`) in every image, brute force.
    ///
    /// Candidates go in tiles of [`TILE`] over rayon: each image's descriptors are read once
    /// per tile while they sit in cache, rather than once per candidate, because streaming the
    /// whole set from memory for every candidate, not arithmetic, is the cost of a plain scan.
    pub fn presence_many(
        &self,
        candidates: &[f32],
        epsilon: f32,
    ) -> Result<Vec<Bitset>, VisionError> {
        check_candidate_rows(self.dim, candidates)?;
        let order = self.block_order();
        let eps2 = epsilon * epsilon;
        let tiles: Vec<Vec<Bitset>> = candidates
            .par_chunks(TILE * self.dim)
            .map(|tile| self.presence_tile(tile, eps2, &order))
            .collect();
        Ok(tiles.into_iter().flatten().collect())
    }

    fn presence_tile(&self, tile: &[f32], eps2: f32, order: &BlockOrder) -> Vec<Bitset> {
        #[cfg(target_arch = "x86_64")]
        {
            if std::is_x86_feature_detected!("avx512f") {
                // SAFETY: the CPU supports AVX-512F, checked just above.
                return unsafe { self.presence_tile_avx512(tile, eps2, order) };
            }
            if std::is_x86_feature_detected!("avx2") {
                // SAFETY: the CPU supports AVX2, checked just above.
                return unsafe { self.presence_tile_avx2(tile, eps2, order) };
            }
        }
        self.presence_tile_body(tile, eps2, order)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f")]
    fn presence_tile_avx512(&self, tile: &[f32], eps2: f32, order: &BlockOrder) -> Vec<Bitset> {
        self.presence_tile_body(tile, eps2, order)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn presence_tile_avx2(&self, tile: &[f32], eps2: f32, order: &BlockOrder) -> Vec<Bitset> {
        self.presence_tile_body(tile, eps2, order)
    }

    /// Inlined into plain and SIMD copies; element-wise arithmetic and a fixed summation tree
    /// make all copies give the same bits.
    #[inline(always)]
    fn presence_tile_body(&self, tile: &[f32], eps2: f32, order: &BlockOrder) -> Vec<Bitset> {
        let mut bits = vec![Bitset::new(self.images()); tile.len() / self.dim];
        for i in 0..self.images() {
            let rows = self.image(i);
            for (candidate, b) in tile.chunks_exact(self.dim).zip(&mut bits) {
                if rows
                    .chunks_exact(self.dim)
                    .any(|row| order.within(row, candidate, eps2))
                {
                    b.set(i);
                }
            }
        }
        bits
    }

    /// The order in which distance computations visit blocks of components: most varied first,
    /// so that partial sums pass ε² as early as possible (for SIFT, the central cells). Computed
    /// from an even sample of the rows; a pure function of the set's contents.
    pub fn block_order(&self) -> BlockOrder {
        let dim = self.dim.max(1);
        let mut sum = vec![0.0f64; dim];
        let mut sum_sq = vec![0.0f64; dim];
        let stride = self.rows().div_ceil(ORDER_SAMPLE).max(1);
        let mut count = 0.0f64;
        for row in self.data.chunks_exact(dim).step_by(stride) {
            for (k, &v) in row.iter().enumerate() {
                sum[k] += f64::from(v);
                sum_sq[k] += f64::from(v) * f64::from(v);
            }
            count += 1.0;
        }
        let variance: Vec<f64> = (0..dim)
            .map(|k| sum_sq[k] / count.max(1.0) - (sum[k] / count.max(1.0)).powi(2))
            .collect();
        let mut starts: Vec<usize> = (0..dim).step_by(BLOCK).collect();
        let spread = |start: usize| {
            variance[start..(start + BLOCK).min(dim)]
                .iter()
                .sum::<f64>()
        };
        starts.sort_by(|&a, &b| spread(b).total_cmp(&spread(a)).then(a.cmp(&b)));
        BlockOrder { dim, starts }
    }

    fn check(&self, got: usize) -> Result<(), VisionError> {
        if got == self.dim {
            Ok(())
        } else {
            Err(VisionError::DimensionMismatch {
                expected: self.dim,
                got,
            })
        }
    }
}

/// Rows sampled to order the blocks of a [`DescriptorSet`].
const ORDER_SAMPLE: usize = 4096;

/// A permutation of the blocks of 16 components of a descriptor (see
/// [`DescriptorSet::block_order`]). Every presence path of one set uses the same order, hence
/// the same floating-point sums, which is what makes their answers agree to the bit.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct BlockOrder {
    dim: usize,
    starts: Vec<usize>,
}

impl BlockOrder {
    /// Components in their natural order.
    pub fn natural(dim: usize) -> Self {
        BlockOrder {
            dim,
            starts: (0..dim).step_by(BLOCK).collect(),
        }
    }

    /// Whether `‖a − b‖² ≤ eps2`, summing block by block in this order and giving up as soon as
    /// a partial sum exceeds `eps2`. Partial sums of squares only grow, so the early exit never
    /// changes the answer.
    #[inline]
    pub fn within(&self, a: &[f32], b: &[f32], eps2: f32) -> bool {
        debug_assert!(a.len() == self.dim && b.len() == self.dim);
        within_blocks(a, b, eps2, self.starts.iter().copied())
    }
}

#[inline(always)]
fn within_blocks(a: &[f32], b: &[f32], eps2: f32, starts: impl Iterator<Item = usize>) -> bool {
    let dim = a.len().min(b.len());
    let mut total = 0.0f32;
    for start in starts {
        let end = start + BLOCK;
        if end <= dim {
            let (xa, xb) = (&a[start..end], &b[start..end]);
            let mut lanes = [0.0f32; BLOCK];
            for k in 0..BLOCK {
                let d = xa[k] - xb[k];
                lanes[k] = d * d;
            }
            total += block_sum(&lanes);
        } else {
            for (x, y) in a[start..dim].iter().zip(&b[start..dim]) {
                let d = x - y;
                total += d * d;
            }
        }
        if total > eps2 {
            return false;
        }
    }
    total <= eps2
}

/// `D_V(s, v)` for one image: whether any row of `rows` lies within ε of `candidate`
/// (`eps2 = ε²`, compared with `≤`).
pub fn any_within(rows: &[f32], dim: usize, candidate: &[f32], eps2: f32) -> bool {
    rows.chunks_exact(dim)
        .any(|row| within(row, candidate, eps2))
}

/// Whether `‖a − b‖² ≤ eps2`, components in their natural order (see [`BlockOrder::within`]).
#[inline]
pub fn within(a: &[f32], b: &[f32], eps2: f32) -> bool {
    within_blocks(a, b, eps2, (0..a.len()).step_by(BLOCK))
}

/// Pairwise sum of one block, in a fixed order the compiler can vectorise.
#[inline]
fn block_sum(lanes: &[f32; BLOCK]) -> f32 {
    let mut half = [0.0f32; BLOCK / 2];
    for k in 0..BLOCK / 2 {
        half[k] = lanes[k] + lanes[k + BLOCK / 2];
    }
    let mut quarter = [0.0f32; BLOCK / 4];
    for k in 0..BLOCK / 4 {
        quarter[k] = half[k] + half[k + BLOCK / 4];
    }
    (quarter[0] + quarter[2]) + (quarter[1] + quarter[3])
}

/// A fixed-length set of image indices: the presence of one feature over N images.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Bitset {
    len: usize,
    words: Vec<u64>,
}

impl Bitset {
    /// `len` bits, all clear.
    pub fn new(len: usize) -> Self {
        Bitset {
            len,
            words: vec![0; len.div_ceil(64)],
        }
    }

    /// Number of bits.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether there are no bits at all.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Sets bit `i`.
    #[inline]
    pub fn set(&mut self, i: usize) {
        self.words[i / 64] |= 1 << (i % 64);
    }

    /// Bit `i`.
    #[inline]
    pub fn get(&self, i: usize) -> bool {
        self.words[i / 64] >> (i % 64) & 1 == 1
    }

    /// Number of set bits: in how many images the feature is present.
    pub fn count_ones(&self) -> usize {
        self.words.iter().map(|w| w.count_ones() as usize).sum()
    }

    /// Indices of the set bits, increasing.
    pub fn ones(&self) -> impl Iterator<Item = usize> + '_ {
        (0..self.len).filter(|&i| self.get(i))
    }

    /// Whether every bit of `self` is also set in `other`.
    pub fn is_subset(&self, other: &Bitset) -> bool {
        self.words
            .iter()
            .zip(&other.words)
            .all(|(a, b)| a & !b == 0)
    }
}

/// Refuses a candidate list that is not whole rows of `dim` values (or descriptors of no
/// dimension), naming both lengths.
pub(super) fn check_candidate_rows(dim: usize, candidates: &[f32]) -> Result<(), VisionError> {
    if dim == 0 || !candidates.len().is_multiple_of(dim) {
        return Err(VisionError::DimensionMismatch {
            expected: dim,
            got: candidates.len(),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_simd_copy_of_the_presence_scan_gives_the_same_bits() {
        let dim = 40;
        let mut set = DescriptorSet::new(dim);
        for i in 0..30 {
            let rows: Vec<f32> = (0..5 * dim)
                .map(|k| (((i * 31 + k * 7) % 23) as f32 / 23.0).sin())
                .collect();
            set.push_image(&rows).expect("multiple of dim");
        }
        let order = set.block_order();
        let tile: Vec<f32> = (0..TILE).flat_map(|r| set.row(r * 9).to_vec()).collect();
        for eps2 in [0.0f32, 0.5, 2.0, 4.0] {
            let plain = set.presence_tile_body(&tile, eps2, &order);
            assert_eq!(set.presence_tile(&tile, eps2, &order), plain);
            #[cfg(target_arch = "x86_64")]
            {
                if std::is_x86_feature_detected!("avx2") {
                    // SAFETY: detected just above.
                    assert_eq!(
                        unsafe { set.presence_tile_avx2(&tile, eps2, &order) },
                        plain
                    );
                }
                if std::is_x86_feature_detected!("avx512f") {
                    // SAFETY: detected just above.
                    assert_eq!(
                        unsafe { set.presence_tile_avx512(&tile, eps2, &order) },
                        plain
                    );
                }
            }
        }
    }
}
