//! The percept classifier C_k: a binary tree of feature tests (presence of a bit or a
//! descriptor, or a value below a threshold) whose leaves are the visual classes (thesis §4.3,
//! Fig. 4.2).

use super::percepts::{Feature, PerceptFeatures};
use crate::policy::MalformedModel;
use serde::{Deserialize, Serialize};

/// A node of the classifier tree.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Node {
    /// A visual class.
    Leaf {
        /// Class index.
        class: usize,
    },
    /// A feature test.
    Test {
        /// Index into [`PerceptClassifier::features`].
        feature: usize,
        /// Child index when the feature is present (a threshold test holds).
        present: usize,
        /// Child index when it is absent (does not hold).
        absent: usize,
    },
}

/// A binary tree of feature tests (root at node 0), the selected features, and ε.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PerceptClassifier {
    /// The selected features, in order of selection.
    pub features: Vec<Feature>,
    /// Presence threshold ε of descriptor features.
    pub epsilon: f32,
    /// The tree, flat; node 0 is the root.
    pub nodes: Vec<Node>,
    /// Number of visual classes (leaves).
    pub n_classes: usize,
}

impl PerceptClassifier {
    /// The classifier that puts every percept in class 0.
    pub fn single_class(epsilon: f32) -> Self {
        PerceptClassifier {
            features: Vec::new(),
            epsilon,
            nodes: vec![Node::Leaf { class: 0 }],
            n_classes: 1,
        }
    }

    /// The visual class of a percept.
    pub fn classify(&self, percept: &PerceptFeatures) -> usize {
        self.path(percept).1
    }

    /// The tests a percept meets from the root, each `(feature index, present)`, and the
    /// class it ends in: why the classifier put it there.
    pub fn path(&self, percept: &PerceptFeatures) -> (Vec<(usize, bool)>, usize) {
        let eps2 = self.epsilon * self.epsilon;
        let mut tests = Vec::new();
        let mut node = 0;
        // A tree built by `split` has no cycles; the bound guards a hand-edited file.
        for _ in 0..=self.nodes.len() {
            match self.nodes.get(node) {
                Some(Node::Leaf { class }) => return (tests, *class),
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => {
                    let hit = self
                        .features
                        .get(*feature)
                        .is_some_and(|f| percept.has(f, eps2));
                    tests.push((*feature, hit));
                    node = if hit { *present } else { *absent };
                }
                None => return (tests, 0),
            }
        }
        (tests, 0)
    }

    /// Replaces the leaf of `class` by a test of `feature`: percepts without it keep `class`,
    /// percepts with it form the new class, which is returned.
    pub fn split(&mut self, class: usize, feature: Feature) -> Option<usize> {
        let leaf = self.nodes.iter().position(|n| *n == Node::Leaf { class })?;
        let feature_index = match self.features.iter().position(|f| *f == feature) {
            Some(i) => i,
            None => {
                self.features.push(feature);
                self.features.len() - 1
            }
        };
        let new_class = self.n_classes;
        self.n_classes += 1;
        let present = self.nodes.len();
        self.nodes.push(Node::Leaf { class: new_class });
        let absent = self.nodes.len();
        self.nodes.push(Node::Leaf { class });
        self.nodes[leaf] = Node::Test {
            feature: feature_index,
            present,
            absent,
        };
        Some(new_class)
    }

    /// Checks the structure of a classifier read from a file: indices in range, every class
    /// a leaf once, no node reachable twice, every threshold a number.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        for (i, feature) in self.features.iter().enumerate() {
            feature
                .validate()
                .map_err(|e| MalformedModel(format!("feature {i}: {e}")))?;
        }
        let mut seen = vec![false; self.nodes.len()];
        let mut classes = vec![false; self.n_classes];
        let mut stack = vec![0usize];
        while let Some(i) = stack.pop() {
            let node = self
                .nodes
                .get(i)
                .ok_or_else(|| MalformedModel(format!("node {i} does not exist")))?;
            if std::mem::replace(&mut seen[i], true) {
                return Err(MalformedModel(format!("node {i} is reachable twice")));
            }
            match node {
                Node::Leaf { class } => {
                    let slot = classes.get_mut(*class).ok_or_else(|| {
                        MalformedModel(format!("class {class} ≥ n_classes {}", self.n_classes))
                    })?;
                    *slot = true;
                }
                Node::Test {
                    feature,
                    present,
                    absent,
                } => {
                    if *feature >= self.features.len() {
                        return Err(MalformedModel(format!(
                            "node {i} tests feature {feature}, which does not exist"
                        )));
                    }
                    stack.push(*present);
                    stack.push(*absent);
                }
            }
        }
        if let Some(c) = classes.iter().position(|&c| !c) {
            return Err(MalformedModel(format!("class {c} has no leaf")));
        }
        Ok(())
    }
}
