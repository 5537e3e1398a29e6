//! What an `extra-trees` job file asks for: its `[data]` (a CSV learning set or generated
//! rows) and its `[forest]`, checked key by key, and the learning sets made from them.

use super::data::LearningSet;
use super::{ExtraTreesParams, TreesError, friedman1, learning_set_from_csv};
use crate::files::JobFiles;
use crate::limits;
use crate::param_error::ParamError;
use crate::seed::Seed;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// `[data]`: a CSV file (or its text) with a target column, or generated data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct DataSpec {
    /// A CSV file relative to the job file (header row, numeric attribute columns).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub csv: Option<PathBuf>,
    /// The CSV text itself (what `csv` is read into before the job leaves the client).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub csv_inline: Option<String>,
    /// The CSV column to predict.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub target: Option<String>,
    /// The target is a class label (classification) rather than a number (regression).
    #[serde(default)]
    pub classification: bool,
    /// Generated data instead of a CSV file.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub synthetic: Option<SyntheticSpec>,
    /// Fraction of the CSV's rows held out (drawn by the job's seed) to score the forest out of
    /// sample; 0 trains on every row.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub holdout: Option<f64>,
}

/// `[data.synthetic]`: Friedman's regression problem #1,
/// `y = 10 sin(π x₁x₂) + 20 (x₃ − ½)² + 10 x₄ + 5 x₅ + noise·N(0, 1)`, `x ~ U[0, 1]^features`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SyntheticSpec {
    /// Only `"friedman1"` for now.
    pub generator: String,
    /// Learning-set rows.
    pub rows: usize,
    /// Attributes (at least 5; those beyond the fifth are pure noise).
    #[serde(default = "default_features")]
    pub features: usize,
    /// Standard deviation of the output noise.
    #[serde(default = "default_noise")]
    pub noise: f64,
    /// Rows of an independent test set (0: none), scored in the report.
    #[serde(default)]
    pub test_rows: usize,
}

fn default_features() -> usize {
    10
}
fn default_noise() -> f64 {
    1.0
}

/// The columns of a CSV-trained model, `columns.json` beside its `model.bin`: what
/// `vcp predict` needs to read a new CSV the way the learning set was read.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Columns {
    /// Attribute columns, in the model's feature order.
    pub features: Vec<String>,
    /// The predicted column.
    pub target: String,
    /// Class names by label (classification), empty for regression.
    pub classes: Vec<String>,
}

/// The learning sets of a job's `[data]`.
#[derive(Debug, Clone, PartialEq)]
pub struct JobData {
    /// What the forest is fitted on.
    pub learning_set: LearningSet,
    /// What it is scored on out of sample: the CSV's held-out rows or the generated test rows.
    pub test_set: Option<LearningSet>,
    /// For the report: "CSV, target y, 20 rows held out" or "friedman1, noise 1".
    pub description: String,
    /// The CSV's columns; `None` for generated data.
    pub columns: Option<Columns>,
}

impl DataSpec {
    /// The held-out fraction of a CSV learning set (default 0.2).
    pub fn holdout_fraction(&self) -> f64 {
        self.holdout.unwrap_or(0.2)
    }

    /// Reads the CSV file into `csv_inline` and checks every key; returns the learning set's
    /// attribute count. Errors name the job file's key (`data.holdout`).
    pub fn resolve_and_validate(&mut self, files: JobFiles) -> Result<usize, ParamError> {
        if let Some(file) = self.csv.take() {
            if self.csv_inline.is_some() {
                return Err(ParamError::new(
                    "data.csv",
                    "either `csv` or `csv_inline`, not both",
                ));
            }
            let text = files
                .read_to_string(&file, limits::MAX_CSV_BYTES)
                .map_err(|e| ParamError::new("data.csv", e.to_string()))?;
            self.csv_inline = Some(text);
        }
        match (&self.csv_inline, &self.synthetic) {
            (Some(_), Some(_)) => Err(ParamError::new(
                "data",
                "either a CSV (`csv`) or `[data.synthetic]`, not both",
            )),
            (None, None) => Err(ParamError::new(
                "data",
                "a CSV file (`csv = \"file.csv\"` with `target`) or `[data.synthetic]`",
            )),
            (Some(text), None) => self.check_csv(text),
            (None, Some(synthetic)) => self.check_synthetic(synthetic),
        }
    }

    fn check_csv(&self, text: &str) -> Result<usize, ParamError> {
        let Some(target) = &self.target else {
            return Err(ParamError::new(
                "data.target",
                "the name of the CSV column to predict",
            ));
        };
        let csv = learning_set_from_csv(text, target, self.classification)
            .map_err(|e| ParamError::new("data.csv", format!("a usable CSV file, but {e}")))?;
        let rows = csv.learning_set.n_rows();
        let fraction = self.holdout_fraction();
        if !(0.0..0.9).contains(&fraction) {
            return Err(ParamError::new("data.holdout", "a fraction in [0, 0.9)"));
        }
        let held = held_out_rows(rows, fraction);
        if fraction > 0.0 && (held == 0 || held + 2 > rows) {
            return Err(ParamError::new(
                "data.holdout",
                format!("a fraction leaving at least one held-out and two training rows of {rows}"),
            ));
        }
        Ok(csv.learning_set.n_features())
    }

    fn check_synthetic(&self, synthetic: &SyntheticSpec) -> Result<usize, ParamError> {
        let invalid = |key: &str, expected: String| {
            Err(ParamError::new(format!("data.synthetic.{key}"), expected))
        };
        if synthetic.generator != "friedman1" {
            return invalid(
                "generator",
                format!("\"friedman1\", but found {:?}", synthetic.generator),
            );
        }
        if synthetic.features < 5 {
            return invalid(
                "features",
                "at least 5 (friedman1 uses five attributes)".into(),
            );
        }
        if synthetic.rows < 2 {
            return invalid("rows", "at least 2".into());
        }
        let cells =
            (synthetic.rows.saturating_add(synthetic.test_rows)).saturating_mul(synthetic.features);
        if cells > limits::MAX_LEARNING_SET_CELLS {
            return invalid(
                "rows",
                format!(
                    "(rows + test_rows) × features at most {} (the learning set is held in \
                     memory and read by every tree task), but it is {cells}",
                    limits::MAX_LEARNING_SET_CELLS
                ),
            );
        }
        if !synthetic.noise.is_finite() || synthetic.noise < 0.0 {
            return invalid("noise", "a finite number ≥ 0".into());
        }
        if self.holdout.is_some() {
            return Err(ParamError::new(
                "data.holdout",
                "no holdout with synthetic data (use `test_rows`)",
            ));
        }
        if self.classification || self.target.is_some() {
            return Err(ParamError::new(
                "data",
                "no `target` or `classification` with synthetic data (friedman1 is a regression)",
            ));
        }
        Ok(synthetic.features)
    }

    /// The learning set and test set of a checked `[data]`, every draw from the job's root
    /// seed: the CSV's held-out rows from `root / "holdout"`, generated rows from
    /// `root / "data"` and `root / "test-data"`.
    pub fn learning_sets(&self, root: Seed) -> Result<JobData, TreesError> {
        match (&self.csv_inline, &self.synthetic) {
            (Some(text), _) => {
                let target = self.target.as_deref().unwrap_or_default();
                let csv =
                    learning_set_from_csv(text, target, self.classification).map_err(|e| {
                        TreesError::InvalidData(format!("cannot read the CSV data: {e}"))
                    })?;
                let (learning_set, test_set) = csv
                    .learning_set
                    .holdout_split(self.holdout_fraction(), root.child("holdout"))?;
                let description = format!(
                    "CSV, target {target}, {} rows held out",
                    test_set.as_ref().map_or(0, LearningSet::n_rows)
                );
                let columns = Columns {
                    features: csv.feature_names,
                    target: target.to_owned(),
                    classes: csv.class_names,
                };
                Ok(JobData {
                    learning_set,
                    test_set,
                    description,
                    columns: Some(columns),
                })
            }
            (None, Some(synthetic)) => {
                let generate = |rows, seed| {
                    friedman1(rows, synthetic.features, synthetic.noise, root.child(seed))
                };
                let learning_set = generate(synthetic.rows, "data")?;
                let test_set = (synthetic.test_rows > 0)
                    .then(|| generate(synthetic.test_rows, "test-data"))
                    .transpose()?;
                Ok(JobData {
                    learning_set,
                    test_set,
                    description: format!("friedman1, noise {}", synthetic.noise),
                    columns: None,
                })
            }
            (None, None) => Err(TreesError::InvalidData(
                "the job has no data (it was not validated)".into(),
            )),
        }
    }
}

/// The rows a holdout of `fraction` takes from `rows`.
fn held_out_rows(rows: usize, fraction: f64) -> usize {
    (rows as f64 * fraction).round() as usize
}

impl LearningSet {
    /// Splits off `fraction` of the rows (a seeded shuffle) as a test set; both keep their rows
    /// in the original order. No test set when the fraction rounds to no row.
    pub fn holdout_split(
        &self,
        fraction: f64,
        seed: Seed,
    ) -> Result<(LearningSet, Option<LearningSet>), TreesError> {
        let n = self.n_rows();
        let held = held_out_rows(n, fraction);
        if held == 0 {
            return Ok((self.clone(), None));
        }
        let mut order: Vec<usize> = (0..n).collect();
        let mut rng = seed.rng();
        for i in (1..n).rev() {
            order.swap(i, rng.random_range(0..=i));
        }
        let (test_rows, train_rows) = order.split_at(held);
        let (mut train_rows, mut test_rows) = (train_rows.to_vec(), test_rows.to_vec());
        train_rows.sort_unstable();
        test_rows.sort_unstable();
        Ok((
            self.select_rows(&train_rows)?,
            Some(self.select_rows(&test_rows)?),
        ))
    }
}

/// `[forest]`: Extra-Trees parameters (defaults: FQI's `M = 50, K = n, n_min = 2`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ForestSpec {
    /// `M`: the number of trees.
    pub n_trees: usize,
    /// `K`: attributes drawn at each node (unset: Geurts's default).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub k: Option<usize>,
    /// `n_min`: nodes with fewer samples become leaves.
    pub n_min: usize,
    /// Depth bound (unset: fully grown).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_depth: Option<u32>,
    /// 0: one task per tree. d > 0: one task per tree top of depth d, then one per subtree
    /// below it (more, smaller tasks for a cluster). The model is the same either way.
    pub split_depth: u32,
}

impl Default for ForestSpec {
    fn default() -> Self {
        ForestSpec {
            n_trees: 50,
            k: None,
            n_min: 2,
            max_depth: None,
            split_depth: 0,
        }
    }
}

impl ForestSpec {
    /// The parameters as the trees module takes them.
    pub fn params(&self) -> ExtraTreesParams {
        ExtraTreesParams {
            n_trees: self.n_trees,
            k: self.k,
            n_min: self.n_min,
            max_depth: self.max_depth,
        }
    }

    /// Checks the forest for a learning set of `n_features` attributes; errors name the job
    /// file's key (`forest.k`).
    pub fn validate(&self, n_features: usize) -> Result<(), ParamError> {
        self.params()
            .validate()
            .map_err(|e| ParamError::new("forest", format!("usable parameters, but {e}")))?;
        limits::at_most(self.n_trees, limits::MAX_TREES, limits::TREES_WHY)
            .map_err(|e| ParamError::new("forest.n_trees", e))?;
        if let Some(k) = self.k {
            limits::at_most(
                k,
                n_features,
                "K attributes are drawn among the learning set's attributes",
            )
            .map_err(|e| ParamError::new("forest.k", e))?;
        }
        if self.split_depth > 20 {
            return Err(ParamError::new("forest.split_depth", "at most 20"));
        }
        Ok(())
    }
}
