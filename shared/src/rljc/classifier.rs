//! The joint classifier J_k (thesis Def. 7.6): a binary tree whose tests bear on the percept
//! (RLVC's perceptual features) or on the action (thresholds `[a_i < t]` on a component of a
//! box action space, §7.3.2–7.3.3). Its leaves are the joint classes; each stands for a set of
//! percepts times an axis-aligned box of actions.

use crate::policy::MalformedModel;
use crate::rlvc::{Feature, Node, PerceptFeatures};
use serde::{Deserialize, Serialize};

/// A joint feature (§7.3.4): a test on the percept or on the action.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum JointFeature {
    /// D_S(s, f): a perceptual feature of RLVC (a bit, a descriptor, a threshold on a value).
    Percept(Feature),
    /// D_A(a, f): component `dim` of the action is below `threshold`.
    ActionBelow {
        /// The action component.
        dim: usize,
        /// The threshold t of `[a_dim < t]`.
        threshold: f32,
    },
}

impl JointFeature {
    /// Whether this feature is a test on the action.
    pub fn is_action(&self) -> bool {
        matches!(self, JointFeature::ActionBelow { .. })
    }

    /// D((s, a), f): whether the pair has the feature (squared presence threshold `eps2`).
    pub fn holds(&self, percept: &PerceptFeatures, action: &[f32], eps2: f32) -> bool {
        match self {
            JointFeature::Percept(f) => percept.has(f, eps2),
            // A component the action does not have (a file made for another task) is not below.
            JointFeature::ActionBelow { dim, threshold } => {
                action.get(*dim).is_some_and(|&a| a < *threshold)
            }
        }
    }
}

/// An axis-aligned box of actions `[low_i, high_i)` per component: the actions a joint class
/// holds for a percept.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionBox {
    /// Lower bounds (included).
    pub low: Vec<f32>,
    /// Upper bounds (excluded, but for the action space's own upper bound).
    pub high: Vec<f32>,
}

impl ActionBox {
    /// The action seeker of continuous components (Algorithm 7.4): the box's centre.
    pub fn centre(&self) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(&l, &h)| ((f64::from(l) + f64::from(h)) / 2.0) as f32)
            .collect()
    }

    /// Whether `action` lies in the box (`high` excluded).
    pub fn contains(&self, action: &[f32]) -> bool {
        action.len() == self.low.len()
            && action
                .iter()
                .zip(self.low.iter().zip(&self.high))
                .all(|(&a, (&l, &h))| l <= a && a < h)
    }
}

/// A leaf compatible with a percept: its joint class and the actions it holds there.
#[derive(Debug, Clone, PartialEq)]
pub struct CompatibleLeaf {
    /// The joint class.
    pub class: usize,
    /// The actions of the class for that percept.
    pub region: ActionBox,
}

/// The joint classifier: a flat tree (root at node 0) over joint features, and the action box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JointClassifier {
    /// The selected features, in order of selection.
    pub features: Vec<JointFeature>,
    /// Presence threshold ε of descriptor features.
    pub epsilon: f32,
    /// The tree, flat; a test's `present` child holds the pairs with the feature.
    pub nodes: Vec<Node>,
    /// Number of joint classes (leaves).
    pub n_classes: usize,
    /// The action space, a box: `[low_i, high_i]`.
    pub actions: ActionBox,
}

impl JointClassifier {
    /// The classifier of one joint class over the action box `actions`.
    pub fn single_class(epsilon: f32, actions: ActionBox) -> Self {
        JointClassifier {
            features: Vec::new(),
            epsilon,
            nodes: vec![Node::Leaf { class: 0 }],
            n_classes: 1,
            actions,
        }
    }

    /// J_k(s, a): the joint class of a (percept, action) pair.
    pub fn classify(&self, percept: &PerceptFeatures, action: &[f32]) -> usize {
        let eps2 = self.epsilon * self.epsilon;
        let mut node = 0;
        // Valid nodes have no cycle (children come after parents); the bound guards a file.
        for _ in 0..=self.nodes.len() {
            match self.nodes.get(node) {
                Some(Node::Leaf { class }) => return *class,
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => {
                    let hit = self
                        .features
                        .get(*feature)
                        .is_some_and(|f| f.holds(percept, action, eps2));
                    node = if hit { *present } else { *absent };
                }
                None => return 0,
            }
        }
        0
    }

    /// The joint classes compatible with a percept, with the actions each holds for it
    /// (Algorithm 7.2's walk, Fig. 7.2): a perceptual test follows its one branch, an action
    /// test both, narrowing the box; a branch whose box is empty is skipped. In walk order,
    /// the actions below a threshold first: the order ties are broken in.
    pub fn compatible(&self, percept: &PerceptFeatures) -> Vec<CompatibleLeaf> {
        let eps2 = self.epsilon * self.epsilon;
        let mut out = Vec::new();
        let mut stack = vec![(0usize, self.actions.clone())];
        // Each node is pushed at most once per path; the bound guards a damaged file.
        let mut budget = self.nodes.len().saturating_mul(self.nodes.len()).max(16);
        while let Some((node, region)) = stack.pop() {
            budget = budget.saturating_sub(1);
            if budget == 0 {
                break;
            }
            match self.nodes.get(node) {
                Some(Node::Leaf { class }) => out.push(CompatibleLeaf {
                    class: *class,
                    region,
                }),
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => match self.features.get(*feature) {
                    Some(JointFeature::ActionBelow { dim, threshold })
                        if *dim < region.low.len() =>
                    {
                        let (lo, hi) = (region.low[*dim], region.high[*dim]);
                        let mut below = region.clone();
                        below.high[*dim] = hi.min(*threshold);
                        let mut above = region;
                        above.low[*dim] = lo.max(*threshold);
                        // Pushed in reverse: the actions below are walked first.
                        if above.low[*dim] < above.high[*dim] {
                            stack.push((*absent, above));
                        }
                        if below.low[*dim] < below.high[*dim] {
                            stack.push((*present, below));
                        }
                    }
                    Some(f) => {
                        let hit = f.holds(percept, &[], eps2);
                        stack.push((if hit { *present } else { *absent }, region));
                    }
                    None => {}
                },
                None => {}
            }
        }
        out
    }

    /// Replaces the leaf of `class` by a test of `feature`: the pairs with it form the new
    /// class, which is returned; the rest keep `class`.
    pub fn split(&mut self, class: usize, feature: JointFeature) -> Option<usize> {
        crate::rlvc::split_leaf(
            &mut self.nodes,
            &mut self.features,
            &mut self.n_classes,
            class,
            feature,
        )
    }

    /// Tests on the action among the selected features: the action splits.
    pub fn action_features(&self) -> usize {
        self.features.iter().filter(|f| f.is_action()).count()
    }

    /// Checks a classifier read from a file: the action box, every feature, the tree.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        let ActionBox { low, high } = &self.actions;
        if low.is_empty()
            || low.len() != high.len()
            || low
                .iter()
                .zip(high)
                .any(|(l, h)| !(l.is_finite() && h.is_finite() && l < h))
        {
            return Err(MalformedModel(format!(
                "the action box {low:?} to {high:?} is not a non-empty box of finite bounds"
            )));
        }
        for (i, feature) in self.features.iter().enumerate() {
            match feature {
                JointFeature::Percept(f) => f
                    .validate()
                    .map_err(|e| MalformedModel(format!("feature {i}: {e}")))?,
                JointFeature::ActionBelow { dim, threshold } => {
                    if *dim >= low.len() || !threshold.is_finite() {
                        return Err(MalformedModel(format!(
                            "feature {i} tests action component {dim} against {threshold}, but \
                             actions have {} components and thresholds are finite",
                            low.len()
                        )));
                    }
                }
            }
        }
        crate::rlvc::validate_nodes(&self.nodes, self.features.len(), self.n_classes)
    }
}
