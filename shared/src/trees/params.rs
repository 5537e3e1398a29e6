//! The parameters of an Extra-Trees ensemble, with Geurts's defaults.

use serde::{Deserialize, Serialize};

use super::TreesError;

/// Parameters of Extra-Trees (Geurts, Ernst & Wehenkel 2006, §2.1).
///
/// Geurts's defaults: `K = n` (all attributes) for regression and `K = √n` for classification;
/// `n_min = 5` for regression and `n_min = 2` for classification; `M = 100` trees. Fitted Q
/// Iteration and V-API use `M = 50, K = n, n_min = 2`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ExtraTreesParams {
    /// `M`: the number of trees, each grown on the whole learning set (no bootstrap).
    pub n_trees: usize,
    /// `K`: attributes drawn (without replacement, among those not constant in the node) at each
    /// node. `None` means Geurts's default for the task: `n` for regression, `⌊√n⌉` for
    /// classification. Values above the attribute count mean all attributes.
    pub k: Option<usize>,
    /// `n_min`: a node with fewer samples than this becomes a leaf. At least 2.
    pub n_min: usize,
    /// An optional bound on depth (the root has depth 0); `None` grows the trees fully.
    pub max_depth: Option<u32>,
}

impl ExtraTreesParams {
    /// Geurts's regression defaults: `M = 100`, `K = n`, `n_min = 5`, no depth bound.
    pub fn regression_defaults() -> Self {
        ExtraTreesParams {
            n_trees: 100,
            k: None,
            n_min: 5,
            max_depth: None,
        }
    }

    /// Geurts's classification defaults: `M = 100`, `K = √n`, `n_min = 2`, no depth bound.
    pub fn classification_defaults() -> Self {
        ExtraTreesParams {
            n_trees: 100,
            k: None,
            n_min: 2,
            max_depth: None,
        }
    }

    /// Rejects parameters that cannot grow a tree.
    pub fn validate(&self) -> Result<(), TreesError> {
        if self.n_trees == 0 || self.n_trees > u32::MAX as usize {
            return Err(TreesError::InvalidParams(format!(
                "n_trees must be between 1 and {}, got {}",
                u32::MAX,
                self.n_trees
            )));
        }
        if self.k == Some(0) {
            return Err(TreesError::InvalidParams("k must be at least 1".into()));
        }
        if self.n_min < 2 {
            return Err(TreesError::InvalidParams(format!(
                "n_min must be at least 2 (a node needs two samples to split), got {}",
                self.n_min
            )));
        }
        Ok(())
    }

    /// The `K` actually used for `n_features` attributes, with or without classes.
    pub fn resolved_k(&self, n_features: usize, classification: bool) -> usize {
        let default = if classification {
            ((n_features as f64).sqrt().round() as usize).max(1)
        } else {
            n_features
        };
        self.k.unwrap_or(default).min(n_features).max(1)
    }
}
