//! Learning sets: a column-major `f32` feature matrix and its targets.
//!
//! Column-major because every hot loop of the tree builder reads one attribute over the samples
//! of a node; with one column contiguous in memory those reads stay within a few cache lines.

use serde::{Deserialize, Serialize};

use super::TreesError;

/// The largest attribute count a model can hold: higher `u32` values mark leaves in the node
/// encoding of [`super::format`].
pub const MAX_FEATURES: usize = 0xFFFF_FF00;

/// A dense matrix of `f32` attributes, stored column by column.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawMatrix")]
pub struct FeatureMatrix {
    n_rows: usize,
    n_features: usize,
    /// `values[f * n_rows + r]` is attribute `f` of row `r`.
    values: Vec<f32>,
}

deserialize_through!(FeatureMatrix, RawMatrix {
    n_rows: usize,
    n_features: usize,
    values: Vec<f32>,
} => FeatureMatrix::from_columns);

impl FeatureMatrix {
    /// Wraps column-major values (`values[f * n_rows + r]`). Every value must be finite.
    pub fn from_columns(
        n_rows: usize,
        n_features: usize,
        values: Vec<f32>,
    ) -> Result<Self, TreesError> {
        let expected = n_rows.checked_mul(n_features).ok_or_else(|| {
            TreesError::InvalidData(format!("{n_rows} rows × {n_features} features overflows"))
        })?;
        if values.len() != expected {
            return Err(TreesError::InvalidData(format!(
                "{n_rows} rows × {n_features} features needs {expected} values, got {}",
                values.len()
            )));
        }
        if n_features > MAX_FEATURES {
            return Err(TreesError::InvalidData(format!(
                "{n_features} features is more than the supported {MAX_FEATURES}"
            )));
        }
        if n_rows > u32::MAX as usize {
            return Err(TreesError::InvalidData(format!(
                "{n_rows} rows is more than the supported {}",
                u32::MAX
            )));
        }
        if let Some(position) = values.iter().position(|v| !v.is_finite()) {
            return Err(TreesError::InvalidData(format!(
                "attribute {} of row {} is not a finite number",
                position / n_rows.max(1),
                position % n_rows.max(1)
            )));
        }
        Ok(FeatureMatrix {
            n_rows,
            n_features,
            values,
        })
    }

    /// Transposes row-major values (`values[r * n_features + f]`), the layout most callers hold.
    pub fn from_rows(
        n_rows: usize,
        n_features: usize,
        row_major: &[f32],
    ) -> Result<Self, TreesError> {
        if Some(row_major.len()) != n_rows.checked_mul(n_features) {
            return Err(TreesError::InvalidData(format!(
                "{n_rows} rows × {n_features} features does not match {} values",
                row_major.len()
            )));
        }
        let mut values = vec![0.0f32; row_major.len()];
        for (r, row) in row_major.chunks_exact(n_features.max(1)).enumerate() {
            for (f, &v) in row.iter().enumerate() {
                values[f * n_rows + r] = v;
            }
        }
        FeatureMatrix::from_columns(n_rows, n_features, values)
    }

    /// Number of rows (samples).
    pub fn n_rows(&self) -> usize {
        self.n_rows
    }

    /// Number of attributes per row.
    pub fn n_features(&self) -> usize {
        self.n_features
    }

    /// All values of attribute `feature`, one per row.
    ///
    /// # Panics
    /// If `feature >= n_features()`.
    pub fn column(&self, feature: usize) -> &[f32] {
        &self.values[feature * self.n_rows..(feature + 1) * self.n_rows]
    }

    /// The matrix as the builder reads it.
    pub(crate) fn columns(&self) -> Columns<'_> {
        Columns {
            values: &self.values,
            n_rows: self.n_rows,
            n_features: self.n_features,
        }
    }

    /// Attribute `feature` of row `row`.
    ///
    /// # Panics
    /// If either index is out of range.
    #[inline]
    pub fn get(&self, row: usize, feature: usize) -> f32 {
        self.values[feature * self.n_rows + row]
    }

    /// Copies row `row` into `out` (which must hold `n_features()` values).
    pub fn copy_row(&self, row: usize, out: &mut [f32]) {
        for (f, slot) in out.iter_mut().enumerate().take(self.n_features) {
            *slot = self.get(row, f);
        }
    }

    /// The matrix made of the given rows, in that order (used to hold out a test set).
    pub fn select_rows(&self, rows: &[usize]) -> Result<FeatureMatrix, TreesError> {
        if let Some(&bad) = rows.iter().find(|&&r| r >= self.n_rows) {
            return Err(TreesError::InvalidData(format!(
                "row {bad} is out of range ({} rows)",
                self.n_rows
            )));
        }
        let mut values = Vec::with_capacity(rows.len() * self.n_features);
        for f in 0..self.n_features {
            let column = self.column(f);
            values.extend(rows.iter().map(|&r| column[r]));
        }
        FeatureMatrix::from_columns(rows.len(), self.n_features, values)
    }
}

/// Column-major attribute values of some rows, as the tree builder reads them: the whole
/// learning set, or a node's local copy (see [`super::builder`]).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Columns<'a> {
    /// `values[f * n_rows + r]` is attribute `f` of row `r`.
    pub values: &'a [f32],
    pub n_rows: usize,
    pub n_features: usize,
}

impl<'a> Columns<'a> {
    /// All values of attribute `feature`, one per row.
    #[inline]
    pub fn column(&self, feature: usize) -> &'a [f32] {
        &self.values[feature * self.n_rows..(feature + 1) * self.n_rows]
    }
}

/// What the trees learn to predict.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum Targets {
    /// One real output per row (scored by relative variance reduction).
    Regression(Vec<f64>),
    /// One class label in `0..n_classes` per row (scored by normalised information gain).
    Classification {
        /// The label of each row.
        labels: Vec<u32>,
        /// How many classes there are; labels are below this.
        n_classes: u32,
    },
}

impl Targets {
    fn len(&self) -> usize {
        match self {
            Targets::Regression(y) => y.len(),
            Targets::Classification { labels, .. } => labels.len(),
        }
    }

    /// The number of classes, or `None` for regression.
    pub fn n_classes(&self) -> Option<u32> {
        match self {
            Targets::Regression(_) => None,
            Targets::Classification { n_classes, .. } => Some(*n_classes),
        }
    }

    fn select_rows(&self, rows: &[usize]) -> Targets {
        match self {
            Targets::Regression(y) => Targets::Regression(rows.iter().map(|&r| y[r]).collect()),
            Targets::Classification { labels, n_classes } => Targets::Classification {
                labels: rows.iter().map(|&r| labels[r]).collect(),
                n_classes: *n_classes,
            },
        }
    }
}

/// A feature matrix and one target per row: the input of every tree of a forest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawLearningSet")]
pub struct LearningSet {
    features: FeatureMatrix,
    targets: Targets,
}

deserialize_through!(LearningSet, RawLearningSet {
    features: FeatureMatrix,
    targets: Targets,
} => LearningSet::new);

impl LearningSet {
    /// Pairs features with targets, checking lengths, finiteness and label ranges.
    pub fn new(features: FeatureMatrix, targets: Targets) -> Result<Self, TreesError> {
        if targets.len() != features.n_rows() {
            return Err(TreesError::InvalidData(format!(
                "{} targets for {} rows",
                targets.len(),
                features.n_rows()
            )));
        }
        match &targets {
            Targets::Regression(y) => {
                if let Some(row) = y.iter().position(|v| !v.is_finite()) {
                    return Err(TreesError::InvalidData(format!(
                        "the target of row {row} is not a finite number"
                    )));
                }
            }
            Targets::Classification { labels, n_classes } => {
                if *n_classes == 0 || *n_classes > u32::MAX / 2 {
                    return Err(TreesError::InvalidData(format!(
                        "{n_classes} classes is not a usable class count"
                    )));
                }
                if let Some(row) = labels.iter().position(|l| l >= n_classes) {
                    return Err(TreesError::InvalidData(format!(
                        "row {row} has label {} but there are only {n_classes} classes",
                        labels[row]
                    )));
                }
            }
        }
        Ok(LearningSet { features, targets })
    }

    /// Shorthand for a regression learning set.
    pub fn regression(features: FeatureMatrix, y: Vec<f64>) -> Result<Self, TreesError> {
        LearningSet::new(features, Targets::Regression(y))
    }

    /// Shorthand for a classification learning set with labels in `0..n_classes`.
    pub fn classification(
        features: FeatureMatrix,
        labels: Vec<u32>,
        n_classes: u32,
    ) -> Result<Self, TreesError> {
        LearningSet::new(features, Targets::Classification { labels, n_classes })
    }

    /// The attributes.
    pub fn features(&self) -> &FeatureMatrix {
        &self.features
    }

    /// The targets.
    pub fn targets(&self) -> &Targets {
        &self.targets
    }

    /// Number of samples.
    pub fn n_rows(&self) -> usize {
        self.features.n_rows()
    }

    /// Number of attributes.
    pub fn n_features(&self) -> usize {
        self.features.n_features()
    }

    /// The learning set made of the given rows, in that order.
    pub fn select_rows(&self, rows: &[usize]) -> Result<LearningSet, TreesError> {
        let features = self.features.select_rows(rows)?;
        LearningSet::new(features, self.targets.select_rows(rows))
    }
}
