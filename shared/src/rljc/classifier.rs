//! The joint classifier J_k (thesis Def. 7.6): a binary tree whose tests bear on the percept
//! (RLVC's perceptual features) or on the action (thresholds `[a_i < t]` on a component of a
//! box action space, §7.3.2–7.3.3). Its leaves are the joint classes; each stands for a set of
//! percepts times an axis-aligned box of actions.

use crate::policy::MalformedModel;
use crate::rlvc::{Feature, FeatureTree, Node, PerceptFeatures};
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
    /// The box's centre: the thesis's action seeker (Algorithm 7.4), and where
    /// [`crate::rljc::RljcModel::seek`] starts from.
    pub fn centre(&self) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(&l, &h)| ((f64::from(l) + f64::from(h)) / 2.0) as f32)
            .collect()
    }

    /// Whether `action` lies in the box, a part of the action box `space`: `high` excluded
    /// but where it is the space's own upper bound.
    pub fn holds(&self, action: &[f32], space: &ActionBox) -> bool {
        action.len() == self.low.len()
            && action.iter().enumerate().all(|(d, &a)| {
                self.low[d] <= a
                    && (a < self.high[d]
                        || (a == self.high[d] && space.high.get(d) == Some(&self.high[d])))
            })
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

/// The joint classifier: a tree over joint features, whose leaves are the joint classes, and
/// the action box. Serialised as the tree's fields then `actions`, one flat struct, as model
/// files and tasks have always held it.
#[derive(Debug, Clone, PartialEq)]
pub struct JointClassifier {
    /// The tree; a test's `present` child holds the (percept, action) pairs with its feature.
    pub tree: FeatureTree<JointFeature>,
    /// The action space, a box: `[low_i, high_i]`.
    pub actions: ActionBox,
    /// Which components of the action wrap around (a heading: `high` is `low` again); empty:
    /// none. The action seeker looks across a periodic component's ends. `None`: a model
    /// written before the seeker looked beyond its box, which keeps acting at its boxes'
    /// centres.
    pub periodic: Option<Vec<bool>>,
}

// By hand rather than `#[serde(flatten)]`: flatten writes a map of unknown length, which
// postcard (the tasks' wire format) cannot encode.
impl Serialize for JointClassifier {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        use serde::ser::SerializeStruct;
        let tree = &self.tree;
        let mut fields = serializer.serialize_struct("JointClassifier", 6)?;
        fields.serialize_field("features", &tree.features)?;
        fields.serialize_field("epsilon", &tree.epsilon)?;
        fields.serialize_field("nodes", &tree.nodes)?;
        fields.serialize_field("n_classes", &tree.n_classes)?;
        fields.serialize_field("actions", &self.actions)?;
        fields.serialize_field("periodic", &self.periodic)?;
        fields.end()
    }
}

impl<'de> Deserialize<'de> for JointClassifier {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        /// What [`JointClassifier::serialize`] writes.
        #[derive(Deserialize)]
        #[serde(rename = "JointClassifier")]
        struct Stored {
            features: Vec<JointFeature>,
            epsilon: f32,
            nodes: Vec<Node>,
            n_classes: usize,
            actions: ActionBox,
            /// Absent from models written before the seeker looked beyond its box.
            #[serde(default)]
            periodic: Option<Vec<bool>>,
        }
        let stored = Stored::deserialize(deserializer)?;
        Ok(JointClassifier {
            tree: FeatureTree {
                features: stored.features,
                epsilon: stored.epsilon,
                nodes: stored.nodes,
                n_classes: stored.n_classes,
            },
            actions: stored.actions,
            periodic: stored.periodic,
        })
    }
}

impl JointClassifier {
    /// The classifier of one joint class over the action box `actions`.
    pub fn single_class(epsilon: f32, actions: ActionBox) -> Self {
        JointClassifier {
            tree: FeatureTree::single_class(epsilon),
            actions,
            periodic: Some(Vec::new()),
        }
    }

    /// The classifier whose classes cut the action box into `parts[d]` equal parts along
    /// each component d (a component without an entry is not cut), over every percept: a
    /// balanced tree of action tests, the parts of the lowest actions first.
    pub fn action_grid(epsilon: f32, actions: ActionBox, parts: &[usize]) -> Self {
        let mut classifier = Self::single_class(epsilon, actions);
        for (dim, &k) in parts.iter().enumerate().take(classifier.actions.low.len()) {
            let (lo, hi) = (
                f64::from(classifier.actions.low[dim]),
                f64::from(classifier.actions.high[dim]),
            );
            let cut = |j: usize| (lo + (hi - lo) * j as f64 / k as f64) as f32;
            // Every leaf so far spans the whole component: cut each into parts [0, k).
            let mut pending: Vec<(usize, usize, usize)> =
                (0..classifier.tree.n_classes).map(|c| (c, 0, k)).collect();
            while let Some((class, first, end)) = pending.pop() {
                if end - first < 2 {
                    continue;
                }
                let middle = (first + end) / 2;
                let feature = JointFeature::ActionBelow {
                    dim,
                    threshold: cut(middle),
                };
                if let Some(below) = classifier.split(class, feature) {
                    pending.push((class, middle, end));
                    pending.push((below, first, middle));
                }
            }
        }
        classifier
    }

    /// J_k(s, a): the joint class of a (percept, action) pair.
    pub fn classify(&self, percept: &PerceptFeatures, action: &[f32]) -> usize {
        let eps2 = self.tree.epsilon * self.tree.epsilon;
        self.tree.walk(|i| {
            self.tree
                .features
                .get(i)
                .is_some_and(|f| f.holds(percept, action, eps2))
        })
    }

    /// The joint classes compatible with a percept, with the actions each holds for it
    /// (Algorithm 7.2's walk, Fig. 7.2): a perceptual test follows its one branch, an action
    /// test both, narrowing the box; a branch whose box is empty is skipped. In walk order,
    /// the actions below a threshold first: the order ties are broken in.
    pub fn compatible(&self, percept: &PerceptFeatures) -> Vec<CompatibleLeaf> {
        let eps2 = self.tree.epsilon * self.tree.epsilon;
        let mut out = Vec::new();
        let mut stack = vec![(0usize, self.actions.clone())];
        // Each node is pushed at most once per path; the bound guards a damaged file.
        let mut budget = self
            .tree
            .nodes
            .len()
            .saturating_mul(self.tree.nodes.len())
            .max(16);
        while let Some((node, region)) = stack.pop() {
            budget = budget.saturating_sub(1);
            if budget == 0 {
                break;
            }
            match self.tree.nodes.get(node) {
                Some(Node::Leaf { class }) => out.push(CompatibleLeaf {
                    class: *class,
                    region,
                }),
                Some(Node::Test {
                    feature,
                    present,
                    absent,
                }) => match self.tree.features.get(*feature) {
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
        self.tree.split(class, feature)
    }

    /// The node where the percept region of `class` begins: the highest ancestor of its leaf
    /// reached from it through action tests only. Below it, every leaf holds the same percepts
    /// (in a tree whose perceptual tests all come before its action tests). `None`: no leaf of
    /// that class.
    pub fn region_root(&self, class: usize) -> Option<usize> {
        let mut parent = vec![None; self.tree.nodes.len()];
        for (i, node) in self.tree.nodes.iter().enumerate() {
            if let Node::Test {
                present, absent, ..
            } = node
            {
                for child in [*present, *absent] {
                    if let Some(p) = parent.get_mut(child) {
                        *p = Some(i);
                    }
                }
            }
        }
        let mut node = self
            .tree
            .nodes
            .iter()
            .position(|n| *n == Node::Leaf { class })?;
        while let Some(p) = parent[node] {
            let on_action = match &self.tree.nodes[p] {
                Node::Test { feature, .. } => self
                    .tree
                    .features
                    .get(*feature)
                    .is_some_and(|f| f.is_action()),
                Node::Leaf { .. } => false,
            };
            if !on_action {
                break;
            }
            node = p;
        }
        Some(node)
    }

    /// The joint classes of the percept region of `class` ([`Self::region_root`]): how many a
    /// shared perceptual split of it adds.
    pub fn region_classes(&self, class: usize) -> Option<usize> {
        let mut stack = vec![self.region_root(class)?];
        let mut leaves = 0;
        while let Some(node) = stack.pop() {
            match self.tree.nodes.get(node)? {
                Node::Leaf { .. } => leaves += 1,
                Node::Test {
                    present, absent, ..
                } => stack.extend([*present, *absent]),
            }
        }
        Some(leaves)
    }

    /// Splits the percepts of the whole region of `class` ([`Self::region_root`]) by a
    /// perceptual `feature`: the region's action partition is copied to the percepts with the
    /// feature, whose leaves become new classes (numbered in walk order); the rest keep their
    /// classes. As RLVC's split of a class holds for every action, the joint classes a view is
    /// compatible with keep sharing one set of percepts, so their Q compare actions on the same
    /// views. Returns the number of classes added (`None`: no such class). The nodes are
    /// renumbered in walk order.
    pub fn split_percept_region(&mut self, class: usize, feature: Feature) -> Option<usize> {
        let root = self.region_root(class)?;
        let feature = JointFeature::Percept(feature);
        let feature_index = match self.tree.features.iter().position(|f| *f == feature) {
            Some(i) => i,
            None => {
                self.tree.features.push(feature);
                self.tree.features.len() - 1
            }
        };
        let before = self.tree.n_classes;
        let mut rebuilt = Vec::with_capacity(self.tree.nodes.len() * 2);
        let mut next_class = self.tree.n_classes;
        // Work items: (old node, whether its leaves get new classes, where to write the new
        // index: the parent's slot), walked in preorder so children come after parents.
        enum Slot {
            Root,
            Present(usize),
            Absent(usize),
        }
        let mut stack = vec![(0usize, false, Slot::Root, true)];
        while let Some((old, relabel, slot, may_split)) = stack.pop() {
            let index = rebuilt.len();
            match slot {
                Slot::Root => {}
                Slot::Present(p) | Slot::Absent(p) => {
                    if let Some(Node::Test {
                        present, absent, ..
                    }) = rebuilt.get_mut(p)
                    {
                        if matches!(slot, Slot::Present(_)) {
                            *present = index;
                        } else {
                            *absent = index;
                        }
                    }
                }
            }
            if old == root && may_split {
                rebuilt.push(Node::Test {
                    feature: feature_index,
                    present: 0,
                    absent: 0,
                });
                // Pushed in reverse: the copy with the feature is walked first.
                stack.push((old, relabel, Slot::Absent(index), false));
                stack.push((old, true, Slot::Present(index), false));
                continue;
            }
            match self.tree.nodes.get(old)? {
                Node::Leaf { class } => {
                    let class = if relabel {
                        next_class += 1;
                        next_class - 1
                    } else {
                        *class
                    };
                    rebuilt.push(Node::Leaf { class });
                }
                Node::Test {
                    feature,
                    present,
                    absent,
                } => {
                    rebuilt.push(Node::Test {
                        feature: *feature,
                        present: 0,
                        absent: 0,
                    });
                    stack.push((*absent, relabel, Slot::Absent(index), may_split));
                    stack.push((*present, relabel, Slot::Present(index), may_split));
                }
            }
        }
        self.tree.nodes = rebuilt;
        self.tree.n_classes = next_class;
        Some(next_class - before)
    }

    /// Tests on the action among the selected features: the action splits.
    pub fn action_features(&self) -> usize {
        self.tree.features.iter().filter(|f| f.is_action()).count()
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
        if let Some(periodic) = &self.periodic
            && !periodic.is_empty()
            && periodic.len() != low.len()
        {
            return Err(MalformedModel(format!(
                "{} periodic flags for {} action components",
                periodic.len(),
                low.len()
            )));
        }
        for (i, feature) in self.tree.features.iter().enumerate() {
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
        self.tree.validate_nodes()
    }
}
