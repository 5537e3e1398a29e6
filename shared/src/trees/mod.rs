//! Extremely randomized trees (Geurts, Ernst & Wehenkel 2006): the supervised learner of V-API
//! and the unit of work of the cluster.
//!
//! # Roles
//! - [`LearningSet`] ([`data`]): a column-major `f32` [`FeatureMatrix`] with `f64` targets or
//!   class labels.
//! - [`ExtraTreesParams`]: `M`, `K`, `n_min` and an optional depth bound, with Geurts's
//!   defaults.
//! - The builder ([`build_tree`], [`build_tree_top`], [`build_subtree`]) grows one tree on one
//!   permutation of the sample indices, partitioned in place; the splitter draws `K` attributes
//!   and one uniform cut-point each; the criterion scores cuts (relative variance reduction or
//!   normalised information gain).
//! - [`Tree`] and [`Forest`] hold the result and predict; [`format`](mod@format) reads and
//!   writes the model file; [`csv`] reads learning sets from CSV files, and [`synthetic`]
//!   generates them (Friedman #1); [`spec`] holds an `extra-trees` job's `[data]` and
//!   `[forest]` and makes its learning sets (a CSV's holdout split, generated test rows).
//! - [`TreeTask`], [`TreeTopTask`] and [`SubtreeTask`] are the [`crate::exec::Task`]s that
//!   [`fit_forest`] and [`fit_forest_by_subtrees`] hand to an executor; [`ScoredTreeTask`]
//!   (a tree and the leaves its rows reach) is what [`fit_forest_scored`] hands out, so that
//!   a [`ForestScore`] adds up the scores tree by tree as the trees arrive.
//!
//! # Determinism
//! The draws at a node come only from [`node_seed`]`(forest seed, tree index, node path)`, and
//! the samples inside a node are always in row order. So a tree is the same whether it is
//! built in one go, on any thread, or assembled from subtrees built anywhere, and so are the
//! model bytes.
//!
//! # Example
//! ```
//! use std::sync::Arc;
//! use vcp_core::exec::LocalExecutor;
//! use vcp_core::seed::Seed;
//! use vcp_core::trees::{fit_forest, ExtraTreesParams, FeatureMatrix, Forest, LearningSet};
//!
//! // y = 2x on 0, 1, …, 19.
//! let x: Vec<f32> = (0..20).map(|i| i as f32).collect();
//! let y: Vec<f64> = (0..20).map(|i| 2.0 * i as f64).collect();
//! let data = LearningSet::regression(FeatureMatrix::from_columns(20, 1, x).unwrap(), y).unwrap();
//! let params = ExtraTreesParams { n_trees: 10, k: None, n_min: 2, max_depth: None };
//! let executor = LocalExecutor::new(2).unwrap();
//! let forest = fit_forest(&executor, Arc::new(data), &params, Seed::job(7)).unwrap();
//! assert_eq!(forest.predict_row(&[3.0]).unwrap(), 6.0);
//! let again = Forest::from_bytes(&forest.to_bytes()).unwrap();
//! assert_eq!(again, forest);
//! ```

/// Gives `$checked` (which names `#[serde(try_from = "$raw")]`) its unchecked serde twin `$raw`,
/// whose fields go through `$check`: whatever a file or the wire holds meets the same checks as
/// a value built in code, with the same error.
macro_rules! deserialize_through {
    ($checked:ident, $raw:ident { $($field:ident: $type:ty),+ $(,)? } => $check:path) => {
        /// The unchecked serde form of the type of the same fields; validated on the way in.
        #[derive(serde::Deserialize)]
        struct $raw {
            $($field: $type),+
        }

        impl TryFrom<$raw> for $checked {
            type Error = $crate::trees::TreesError;
            fn try_from(raw: $raw) -> Result<Self, Self::Error> {
                $check($(raw.$field),+)
            }
        }
    };
}

mod builder;
mod criterion;
pub mod csv;
pub mod data;
mod forest;
pub mod format;
mod params;
mod partition;
pub mod spec;
mod splitter;
pub mod synthetic;
mod task;
mod tree;

pub use builder::{build_subtree, build_tree, build_tree_top, build_tree_with_leaves, node_seed};
pub use csv::{CsvError, CsvLearningSet, features_from_csv, learning_set_from_csv};
pub use data::{FeatureMatrix, LearningSet, Targets};
pub use forest::{
    Forest, ForestKind, ForestScore, fit_forest, fit_forest_by_subtrees, fit_forest_scored,
    r_squared,
};
pub use format::{FormatError, ModelEncoder};
pub use params::ExtraTreesParams;
pub use spec::{Columns, DataSpec, ForestSpec, JobData, SyntheticSpec};
pub use synthetic::{friedman1, friedman1_row};
pub use task::{ScoredTree, ScoredTreeTask, SubtreeTask, TreeTask, TreeTopTask};
pub use tree::{Node, NodePath, PathStep, Side, Tree, TreeTop};

use crate::exec::ExecError;

/// Why a forest could not be built, assembled or used.
#[derive(Debug, thiserror::Error)]
pub enum TreesError {
    /// The learning set or a row to predict is unusable.
    #[error("invalid data: {0}")]
    InvalidData(String),
    /// The parameters cannot grow a tree.
    #[error("invalid Extra-Trees parameters: {0}")]
    InvalidParams(String),
    /// A tree (received, read or assembled) is not a valid tree.
    #[error("malformed tree: {0}")]
    MalformedTree(String),
    /// A buffer sized from the learning set could not be allocated: a machine with more
    /// memory may succeed (a retry elsewhere, not the input's fault).
    #[error(transparent)]
    OutOfMemory(#[from] crate::limits::OutOfMemory),
    /// A regression call on a classification forest or the reverse.
    #[error("{0}")]
    WrongKind(&'static str),
    /// The executor could not run the fitting tasks.
    #[error(transparent)]
    Exec(#[from] ExecError),
    /// A model file could not be read or written.
    #[error(transparent)]
    Format(#[from] FormatError),
}
