//! The percept classifier C_k: a binary tree of feature tests (presence of a bit or a
//! descriptor, or a value below a threshold) whose leaves are the visual classes (thesis §4.3,
//! Fig. 4.2). With compaction (thesis §5.1), the same nodes form a reduced ordered decision
//! diagram instead ([`super::bdd`]): features are tested in the order they were selected,
//! subgraphs are shared, and a class may be a union of tree leaves.

use super::bdd::{Diagram, Ref};
use super::percepts::{Feature, PerceptFeatures};
use crate::policy::MalformedModel;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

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
        /// Index into [`FeatureTree::features`].
        feature: usize,
        /// Child index when the feature is present (a threshold test holds).
        present: usize,
        /// Child index when it is absent (does not hold).
        absent: usize,
    },
}

/// A binary tree of tests on features `F` (root at node 0), the selected features, and ε: what
/// RLVC's percept classifier (tests on the percept) and RLJC's joint classifier
/// ([`crate::rljc::JointClassifier`], tests on the percept or the action) are made of.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FeatureTree<F> {
    /// The selected features, in order of selection.
    pub features: Vec<F>,
    /// Presence threshold ε of descriptor features.
    pub epsilon: f32,
    /// The tree, flat; node 0 is the root; a test's `present` child holds what has its feature.
    pub nodes: Vec<Node>,
    /// Number of classes (leaves).
    pub n_classes: usize,
}

/// RLVC's percept classifier: a tree of tests on the percept, whose leaves are the visual
/// classes.
pub type PerceptClassifier = FeatureTree<Feature>;

impl<F: PartialEq> FeatureTree<F> {
    /// The tree that puts everything in class 0.
    pub fn single_class(epsilon: f32) -> Self {
        FeatureTree {
            features: Vec::new(),
            epsilon,
            nodes: vec![Node::Leaf { class: 0 }],
            n_classes: 1,
        }
    }

    /// The class a walk from the root ends in, `has(i)` saying whether what is classified has
    /// feature `i`; class 0 where a damaged file points at no node.
    pub fn walk(&self, mut has: impl FnMut(usize) -> bool) -> usize {
        let mut node = 0;
        // Valid nodes have no cycle (children come after parents); the bound guards a file.
        for _ in 0..=self.nodes.len() {
            match self.nodes.get(node) {
                Some(Node::Leaf { class }) => return *class,
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => node = if has(*feature) { *present } else { *absent },
                None => return 0,
            }
        }
        0
    }

    /// Replaces the leaf of `class` by a test of `feature` (added to the features unless
    /// already there): what has the feature forms the new class, which is returned; the rest
    /// keeps `class`. `None`: no leaf of that class.
    pub fn split(&mut self, class: usize, feature: F) -> Option<usize> {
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

    /// Checks the structure of a tree read from a file ([`validate_nodes`]).
    pub(crate) fn validate_nodes(&self) -> Result<(), MalformedModel> {
        validate_nodes(&self.nodes, self.features.len(), self.n_classes)
    }
}

impl PerceptClassifier {
    /// The visual class of a percept.
    pub fn classify(&self, percept: &PerceptFeatures) -> usize {
        self.path(percept).1
    }

    /// The tests a percept meets from the root, each `(feature index, present)`, and the
    /// class it ends in: why the classifier put it there.
    pub fn path(&self, percept: &PerceptFeatures) -> (Vec<(usize, bool)>, usize) {
        let eps2 = self.epsilon * self.epsilon;
        let mut tests = Vec::new();
        let class = self.walk(|i| {
            let hit = self.features.get(i).is_some_and(|f| percept.has(f, eps2));
            tests.push((i, hit));
            hit
        });
        (tests, class)
    }

    /// Algorithm 5.1 on the classifier as a decision diagram: `class` becomes `class ∧ ¬x`
    /// and the new class, returned, `class ∧ x`, where x is the presence of `feature`; every
    /// other class keeps its percepts. The nodes become the reduced ordered diagram of the
    /// result, so a feature already selected is tested once on any path.
    pub fn split_ordered(&mut self, class: usize, feature: Feature) -> usize {
        let var = match self.features.iter().position(|f| *f == feature) {
            Some(i) => i,
            None => {
                self.features.push(feature);
                self.features.len() - 1
            }
        };
        let new_class = self.n_classes as u32;
        let (mut diagram, root) = self.to_diagram();
        let with_new = diagram.map_leaves(root, &|c| if c == class as u32 { new_class } else { c });
        let split = diagram.select(var as u32, with_new, root);
        self.n_classes += 1;
        self.set_diagram(&diagram, split);
        new_class as usize
    }

    /// Algorithm 5.2's merge: class `c` becomes class `group[c]` (groups numbered from 0
    /// without gaps), and features no class depends on any more are dropped.
    pub fn merge(&mut self, group: &[usize]) {
        debug_assert_eq!(group.len(), self.n_classes);
        let (mut diagram, root) = self.to_diagram();
        let merged = diagram.map_leaves(root, &|c| group[c as usize] as u32);
        self.n_classes = group.iter().max().map_or(1, |&g| g + 1);
        self.set_diagram(&diagram, merged);
    }

    /// The classifier as a reduced ordered decision diagram over its feature indices, with
    /// class ids at the leaves: the same classification, whatever order the tree tests in.
    pub fn to_diagram(&self) -> (Diagram, Ref) {
        fn build(
            c: &PerceptClassifier,
            node: usize,
            diagram: &mut Diagram,
            memo: &mut HashMap<usize, Ref>,
        ) -> Ref {
            if let Some(&done) = memo.get(&node) {
                return done;
            }
            let result = match c.nodes.get(node) {
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => {
                    let hi = build(c, *present, diagram, memo);
                    let lo = build(c, *absent, diagram, memo);
                    diagram.select(*feature as u32, hi, lo)
                }
                Some(Node::Leaf { class }) => diagram.leaf(*class as u32),
                // What `path` gives a node that does not exist (only in a damaged file).
                None => diagram.leaf(0),
            };
            memo.insert(node, result);
            result
        }
        let mut diagram = Diagram::new();
        let root = build(self, 0, &mut diagram, &mut HashMap::new());
        (diagram, root)
    }

    /// Makes the nodes those of `root` in `diagram`, root first and every child after its
    /// parents, keeping only the features the diagram tests (renumbered in their order, which
    /// keeps the diagram ordered).
    fn set_diagram(&mut self, diagram: &Diagram, root: Ref) {
        let support = diagram.support(root);
        let renumber: HashMap<u32, usize> =
            support.iter().enumerate().map(|(k, &v)| (v, k)).collect();
        self.features = support
            .iter()
            .map(|&v| self.features[v as usize].clone())
            .collect();
        // Exported children first: reversed, the root is node 0 and children come later.
        let stored = diagram.export(root);
        let last = stored.len() - 1;
        self.nodes = stored
            .iter()
            .rev()
            .map(|node| match *node {
                super::bdd::DiagramNode::Leaf { value } => Node::Leaf {
                    class: value as usize,
                },
                super::bdd::DiagramNode::Test { var, lo, hi } => Node::Test {
                    feature: renumber[&var],
                    present: last - hi,
                    absent: last - lo,
                },
            })
            .collect();
    }

    /// Checks the structure of a classifier read from a file: indices in range, every child
    /// after its parents (a tree, or a diagram sharing subgraphs; never a cycle), every node
    /// reachable, every class reached, every threshold a number.
    pub fn validate(&self) -> Result<(), MalformedModel> {
        for (i, feature) in self.features.iter().enumerate() {
            feature
                .validate()
                .map_err(|e| MalformedModel(format!("feature {i}: {e}")))?;
        }
        self.validate_nodes()
    }
}

/// Checks the structure of a classifier's `nodes` read from a file: indices in range (of
/// `n_features` features), every child after its parents (a tree, or a diagram sharing
/// subgraphs; never a cycle), every node reachable, every one of `n_classes` classes reached.
fn validate_nodes(
    nodes: &[Node],
    n_features: usize,
    n_classes: usize,
) -> Result<(), MalformedModel> {
    if nodes.is_empty() {
        return Err(MalformedModel("the classifier has no node".into()));
    }
    let mut reached = vec![false; nodes.len()];
    reached[0] = true;
    let mut classes = vec![false; n_classes];
    for (i, node) in nodes.iter().enumerate() {
        if !reached[i] {
            return Err(MalformedModel(format!(
                "node {i} is not reachable from the root"
            )));
        }
        match node {
            Node::Leaf { class } => {
                let slot = classes.get_mut(*class).ok_or_else(|| {
                    MalformedModel(format!("class {class} ≥ n_classes {}", n_classes))
                })?;
                *slot = true;
            }
            Node::Test {
                feature,
                present,
                absent,
            } => {
                if *feature >= n_features {
                    return Err(MalformedModel(format!(
                        "node {i} tests feature {feature}, which does not exist"
                    )));
                }
                for &child in [present, absent] {
                    if child <= i || child >= nodes.len() {
                        return Err(MalformedModel(format!(
                            "node {i} points at node {child}, which is not a later node"
                        )));
                    }
                    reached[child] = true;
                }
            }
        }
    }
    if let Some(c) = classes.iter().position(|&c| !c) {
        return Err(MalformedModel(format!("class {c} has no leaf")));
    }
    Ok(())
}
