//! Reduced ordered decision diagrams with values at their leaves (multi-terminal BDDs, Bryant
//! 1992): the representation of classifiers that can merge classes (thesis §5.1).
//!
//! A [`Diagram`] is an arena of hash-consed nodes. A node tests one variable (a selected
//! feature, by index) and has a `lo` child (the test fails) and a `hi` child (it holds).
//! Variables increase along every path, no node has two equal children, and no two nodes are
//! alike, so the representation is canonical: two [`Ref`]s of one arena are equal exactly when
//! they are the same function. A Boolean function is a diagram whose leaves are 0 and 1, so
//! `and`, `or` and `not` are operations on leaf values; a classifier is one diagram whose
//! leaves are class ids, which evaluates in at most one test per variable.

use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};

/// A function of a [`Diagram`]: one node of its arena, and everything below it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Ref(u32);

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
enum Node {
    Leaf(u32),
    Test { var: u32, lo: Ref, hi: Ref },
}

/// An arena of reduced, ordered, hash-consed decision-diagram nodes.
#[derive(Debug, Clone, Default)]
pub struct Diagram {
    nodes: Vec<Node>,
    unique: HashMap<Node, Ref>,
}

/// What the variable of a leaf compares as: below every real variable.
const NO_VARIABLE: u32 = u32::MAX;

impl Diagram {
    /// An empty arena.
    pub fn new() -> Self {
        Diagram::default()
    }

    /// The constant function `value`.
    pub fn leaf(&mut self, value: u32) -> Ref {
        self.intern(Node::Leaf(value))
    }

    /// The Boolean constant `value`.
    pub fn constant(&mut self, value: bool) -> Ref {
        self.leaf(u32::from(value))
    }

    /// The Boolean function "variable `var` holds".
    pub fn var(&mut self, var: u32) -> Ref {
        let (lo, hi) = (self.leaf(0), self.leaf(1));
        self.node(var, lo, hi)
    }

    /// The leaf value of `f` if it is constant.
    pub fn as_leaf(&self, f: Ref) -> Option<u32> {
        match self.get(f) {
            Node::Leaf(value) => Some(value),
            Node::Test { .. } => None,
        }
    }

    /// `f ∧ g` of Boolean functions.
    pub fn and(&mut self, f: Ref, g: Ref) -> Ref {
        self.apply(f, g, &|a, b| u32::from(a != 0 && b != 0))
    }

    /// `f ∨ g` of Boolean functions.
    pub fn or(&mut self, f: Ref, g: Ref) -> Ref {
        self.apply(f, g, &|a, b| u32::from(a != 0 || b != 0))
    }

    /// `¬f` of a Boolean function.
    pub fn not(&mut self, f: Ref) -> Ref {
        self.map_leaves(f, &|a| u32::from(a == 0))
    }

    /// The function whose value is `op(f(b), g(b))` for every input `b`: Shannon expansion on
    /// the smaller top variable, memoised on `(f, g)`.
    pub fn apply(&mut self, f: Ref, g: Ref, op: &impl Fn(u32, u32) -> u32) -> Ref {
        let mut memo = HashMap::new();
        self.apply_memo(f, g, op, &mut memo)
    }

    fn apply_memo(
        &mut self,
        f: Ref,
        g: Ref,
        op: &impl Fn(u32, u32) -> u32,
        memo: &mut HashMap<(Ref, Ref), Ref>,
    ) -> Ref {
        if let (Node::Leaf(a), Node::Leaf(b)) = (self.get(f), self.get(g)) {
            return self.leaf(op(a, b));
        }
        if let Some(&done) = memo.get(&(f, g)) {
            return done;
        }
        let var = self.top(f).min(self.top(g));
        let (f0, f1) = self.cofactors(f, var);
        let (g0, g1) = self.cofactors(g, var);
        let lo = self.apply_memo(f0, g0, op, memo);
        let hi = self.apply_memo(f1, g1, op, memo);
        let result = self.node(var, lo, hi);
        memo.insert((f, g), result);
        result
    }

    /// `f` with every leaf value `v` replaced by `relabel(v)`: merging classes, when two
    /// values map to one.
    pub fn map_leaves(&mut self, f: Ref, relabel: &impl Fn(u32) -> u32) -> Ref {
        let mut memo = HashMap::new();
        self.map_memo(f, relabel, &mut memo)
    }

    fn map_memo(
        &mut self,
        f: Ref,
        relabel: &impl Fn(u32) -> u32,
        memo: &mut HashMap<Ref, Ref>,
    ) -> Ref {
        if let Some(&done) = memo.get(&f) {
            return done;
        }
        let result = match self.get(f) {
            Node::Leaf(value) => self.leaf(relabel(value)),
            Node::Test { var, lo, hi } => {
                let lo = self.map_memo(lo, relabel, memo);
                let hi = self.map_memo(hi, relabel, memo);
                self.node(var, lo, hi)
            }
        };
        memo.insert(f, result);
        result
    }

    /// "If variable `var` holds then `hi` else `lo`", for any functions `hi` and `lo`: how a
    /// class is split by a feature (thesis Algorithm 5.1) when `hi` and `lo` differ only on
    /// that class's leaves.
    pub fn select(&mut self, var: u32, hi: Ref, lo: Ref) -> Ref {
        let mut memo = HashMap::new();
        self.select_memo(var, hi, lo, &mut memo)
    }

    fn select_memo(
        &mut self,
        var: u32,
        hi: Ref,
        lo: Ref,
        memo: &mut HashMap<(Ref, Ref), Ref>,
    ) -> Ref {
        if let Some(&done) = memo.get(&(hi, lo)) {
            return done;
        }
        let top = self.top(hi).min(self.top(lo));
        let result = if top > var {
            self.node(var, lo, hi)
        } else if top == var {
            let (_, hi_when_set) = self.cofactors(hi, var);
            let (lo_when_clear, _) = self.cofactors(lo, var);
            self.node(var, lo_when_clear, hi_when_set)
        } else {
            let (h0, h1) = self.cofactors(hi, top);
            let (l0, l1) = self.cofactors(lo, top);
            let when_clear = self.select_memo(var, h0, l0, memo);
            let when_set = self.select_memo(var, h1, l1, memo);
            self.node(top, when_clear, when_set)
        };
        memo.insert((hi, lo), result);
        result
    }

    /// The value of `f` on the input where variable `v` holds when `holds(v)`.
    pub fn eval(&self, f: Ref, holds: impl FnMut(u32) -> bool) -> u32 {
        self.path(f, holds).1
    }

    /// The tests an input meets from `f`'s root, each `(variable, holds)`, and the leaf value
    /// it ends at: why the diagram gave that value.
    pub fn path(&self, mut f: Ref, mut holds: impl FnMut(u32) -> bool) -> (Vec<(u32, bool)>, u32) {
        let mut tests = Vec::new();
        loop {
            match self.get(f) {
                Node::Leaf(value) => return (tests, value),
                Node::Test { var, lo, hi } => {
                    let set = holds(var);
                    tests.push((var, set));
                    f = if set { hi } else { lo };
                }
            }
        }
    }

    /// The variables `f` depends on, increasing: a variable outside it never needs testing.
    pub fn support(&self, f: Ref) -> Vec<u32> {
        let mut vars: Vec<u32> = self
            .reachable(f)
            .into_iter()
            .filter_map(|r| match self.get(r) {
                Node::Test { var, .. } => Some(var),
                Node::Leaf(_) => None,
            })
            .collect();
        vars.sort_unstable();
        vars.dedup();
        vars
    }

    /// The leaf values `f` can take, increasing.
    pub fn leaves(&self, f: Ref) -> Vec<u32> {
        let mut values: Vec<u32> = self
            .reachable(f)
            .into_iter()
            .filter_map(|r| self.as_leaf(r))
            .collect();
        values.sort_unstable();
        values
    }

    /// The number of nodes of `f`, leaves included.
    pub fn size(&self, f: Ref) -> usize {
        self.reachable(f).len()
    }

    /// `f` as a list of nodes, children before parents, root last: the readable form models
    /// store, independent of whatever else the arena holds.
    pub fn export(&self, f: Ref) -> Vec<DiagramNode> {
        let order = self.reachable(f);
        let index: HashMap<Ref, usize> = order.iter().enumerate().map(|(k, &r)| (r, k)).collect();
        order
            .iter()
            .map(|&r| match self.get(r) {
                Node::Leaf(value) => DiagramNode::Leaf { value },
                Node::Test { var, lo, hi } => DiagramNode::Test {
                    var,
                    lo: index[&lo],
                    hi: index[&hi],
                },
            })
            .collect()
    }

    /// A diagram read back from [`Diagram::export`]'s form, and its root. Refuses a list that
    /// is empty, points forward or out of range, tests variables out of order, has a node with
    /// equal children or two alike nodes, or has a node the root does not reach: what passes
    /// is canonical.
    pub fn import(nodes: &[DiagramNode]) -> Result<(Diagram, Ref), DiagramError> {
        let mut diagram = Diagram::new();
        let mut refs = Vec::with_capacity(nodes.len());
        for (k, node) in nodes.iter().enumerate() {
            let node = match *node {
                DiagramNode::Leaf { value } => Node::Leaf(value),
                DiagramNode::Test { var, lo, hi } => {
                    let child = |c: usize| {
                        refs.get(c)
                            .copied()
                            .ok_or(DiagramError::ForwardChild { node: k, child: c })
                    };
                    let (lo, hi) = (child(lo)?, child(hi)?);
                    if lo == hi {
                        return Err(DiagramError::EqualChildren { node: k });
                    }
                    if var == NO_VARIABLE || diagram.top(lo) <= var || diagram.top(hi) <= var {
                        return Err(DiagramError::Unordered { node: k, var });
                    }
                    Node::Test { var, lo, hi }
                }
            };
            if diagram.unique.contains_key(&node) {
                return Err(DiagramError::Duplicate { node: k });
            }
            refs.push(diagram.intern(node));
        }
        let root = *refs.last().ok_or(DiagramError::Empty)?;
        if diagram.size(root) != nodes.len() {
            return Err(DiagramError::Unreachable {
                nodes: nodes.len(),
                reached: diagram.size(root),
            });
        }
        Ok((diagram, root))
    }

    fn get(&self, f: Ref) -> Node {
        self.nodes[f.0 as usize]
    }

    fn top(&self, f: Ref) -> u32 {
        match self.get(f) {
            Node::Leaf(_) => NO_VARIABLE,
            Node::Test { var, .. } => var,
        }
    }

    /// `f` with `var` cleared and set; `f` itself twice when it does not test `var` first.
    fn cofactors(&self, f: Ref, var: u32) -> (Ref, Ref) {
        match self.get(f) {
            Node::Test { var: v, lo, hi } if v == var => (lo, hi),
            _ => (f, f),
        }
    }

    /// The node testing `var` with these children, made only if it is needed (reduction) and
    /// only once (hash-consing).
    fn node(&mut self, var: u32, lo: Ref, hi: Ref) -> Ref {
        if lo == hi {
            return lo;
        }
        debug_assert!(
            var < self.top(lo) && var < self.top(hi),
            "variables out of order"
        );
        self.intern(Node::Test { var, lo, hi })
    }

    fn intern(&mut self, node: Node) -> Ref {
        if let Some(&r) = self.unique.get(&node) {
            return r;
        }
        let r = Ref(u32::try_from(self.nodes.len()).expect("fewer than 2^32 diagram nodes"));
        self.nodes.push(node);
        self.unique.insert(node, r);
        r
    }

    /// The nodes reachable from `f`, children before parents, `f` last, in an order fixed by
    /// the function alone (depth first, `lo` before `hi`).
    fn reachable(&self, f: Ref) -> Vec<Ref> {
        fn visit(d: &Diagram, r: Ref, seen: &mut HashSet<Ref>, out: &mut Vec<Ref>) {
            if !seen.insert(r) {
                return;
            }
            if let Node::Test { lo, hi, .. } = d.get(r) {
                visit(d, lo, seen, out);
                visit(d, hi, seen, out);
            }
            out.push(r);
        }
        let mut out = Vec::new();
        visit(self, f, &mut HashSet::new(), &mut out);
        out
    }
}

/// A node of a diagram as models store it: children by their index in the list.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum DiagramNode {
    /// A constant: a class id, or 0/1 for a Boolean function.
    Leaf {
        /// The value.
        value: u32,
    },
    /// A test of variable `var`.
    Test {
        /// The variable (a feature index).
        var: u32,
        /// The child where the test fails.
        lo: usize,
        /// The child where it holds.
        hi: usize,
    },
}

/// Why a stored diagram was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DiagramError {
    /// No node at all.
    #[error("the diagram has no node")]
    Empty,
    /// A child that is not an earlier node.
    #[error("node {node} points at node {child}, which does not come before it")]
    ForwardChild {
        /// The node's index.
        node: usize,
        /// The child it names.
        child: usize,
    },
    /// A test whose two children are the same (the diagram is not reduced).
    #[error("node {node} has the same child on both sides")]
    EqualChildren {
        /// The node's index.
        node: usize,
    },
    /// A test not above its children's variables.
    #[error("node {node} tests variable {var} below a child testing an earlier variable")]
    Unordered {
        /// The node's index.
        node: usize,
        /// Its variable.
        var: u32,
    },
    /// A node equal to an earlier one (the diagram is not hash-consed).
    #[error("node {node} repeats an earlier node")]
    Duplicate {
        /// The node's index.
        node: usize,
    },
    /// Nodes the root does not reach.
    #[error("the diagram lists {nodes} nodes but its root reaches {reached}")]
    Unreachable {
        /// Nodes listed.
        nodes: usize,
        /// Nodes reached.
        reached: usize,
    },
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::seed::Seed;
    use rand::RngExt;

    const VARS: u32 = 4;

    /// Input `b` of a truth table: variable `v` holds when bit `v` of `b` is set.
    fn holds(b: u32) -> impl Fn(u32) -> bool {
        move |v| b >> v & 1 == 1
    }

    /// The diagram of a truth table over [`VARS`] variables, built by Shannon expansion.
    fn from_table(d: &mut Diagram, table: &[u32]) -> Ref {
        fn build(d: &mut Diagram, table: &[u32], var: u32, fixed: u32) -> Ref {
            if var == VARS {
                return d.leaf(table[fixed as usize]);
            }
            let lo = build(d, table, var + 1, fixed);
            let hi = build(d, table, var + 1, fixed | 1 << var);
            d.select(var, hi, lo)
        }
        build(d, table, 0, 0)
    }

    /// The same function as a disjunction of its minterms, the other way to build it.
    fn from_minterms(d: &mut Diagram, table: &[u32]) -> Ref {
        let mut f = d.constant(false);
        for b in (0..table.len()).filter(|&b| table[b] == 1) {
            let mut term = d.constant(true);
            for v in 0..VARS {
                let x = d.var(v);
                let literal = if b >> v & 1 == 1 { x } else { d.not(x) };
                term = d.and(term, literal);
            }
            f = d.or(f, term);
        }
        f
    }

    fn random_tables(values: u32, count: usize) -> Vec<Vec<u32>> {
        let mut rng = Seed(11).rng();
        (0..count)
            .map(|_| {
                (0..1 << VARS)
                    .map(|_| rng.random_range(0..values))
                    .collect()
            })
            .collect()
    }

    #[test]
    fn a_diagram_evaluates_to_its_truth_table_and_is_canonical() {
        let mut d = Diagram::new();
        for table in random_tables(2, 300) {
            let f = from_table(&mut d, &table);
            for b in 0..1 << VARS {
                assert_eq!(
                    d.eval(f, holds(b)),
                    table[b as usize],
                    "{table:?} at {b:04b}"
                );
            }
            // Canonical: built another way, the same function is the same node.
            assert_eq!(from_minterms(&mut d, &table), f, "{table:?}");
            // Reduced: a variable is in the support exactly when flipping it changes a value.
            let depends = |v: u32| (0..1 << VARS).any(|b: usize| table[b] != table[b ^ 1 << v]);
            let expected: Vec<u32> = (0..VARS).filter(|&v| depends(v)).collect();
            assert_eq!(d.support(f), expected, "{table:?}");
        }
    }

    #[test]
    fn and_or_not_follow_their_truth_tables() {
        let mut d = Diagram::new();
        let tables = random_tables(2, 60);
        for pair in tables.chunks(2) {
            let (f, g) = (from_table(&mut d, &pair[0]), from_table(&mut d, &pair[1]));
            let (and, or, not) = (d.and(f, g), d.or(f, g), d.not(f));
            for b in 0..1 << VARS {
                let (x, y) = (pair[0][b as usize] == 1, pair[1][b as usize] == 1);
                assert_eq!(d.eval(and, holds(b)), u32::from(x && y));
                assert_eq!(d.eval(or, holds(b)), u32::from(x || y));
                assert_eq!(d.eval(not, holds(b)), u32::from(!x));
            }
        }
        // x ∧ ¬x is false and x ∨ ¬x true: the very constants.
        let x = d.var(2);
        let not_x = d.not(x);
        assert_eq!(d.and(x, not_x), d.constant(false));
        assert_eq!(d.or(x, not_x), d.constant(true));
    }

    #[test]
    fn splitting_a_class_and_merging_classes_keep_a_partition() {
        let mut d = Diagram::new();
        for table in random_tables(5, 100) {
            let classes = from_table(&mut d, &table);
            // Algorithm 5.1: class 3 splits on variable 1; where it fails, the percept goes to
            // the new class 5. Every other class keeps its inputs.
            let renamed = d.map_leaves(classes, &|c| if c == 3 { 5 } else { c });
            let split = d.select(1, classes, renamed);
            for b in 0..1 << VARS {
                let before = table[b as usize];
                let expected = if before == 3 && !holds(b)(1) {
                    5
                } else {
                    before
                };
                assert_eq!(d.eval(split, holds(b)), expected);
            }
            // Each class's Boolean function: the classes partition the inputs.
            let members: Vec<Ref> = (0..6)
                .map(|c| d.map_leaves(split, &|v| u32::from(v == c)))
                .collect();
            for b in 0..1 << VARS {
                let owners = members
                    .iter()
                    .filter(|&&m| d.eval(m, holds(b)) == 1)
                    .count();
                assert_eq!(owners, 1);
            }
            // Merging every class into one leaves nothing to test.
            let merged = d.map_leaves(split, &|_| 0);
            assert_eq!(d.as_leaf(merged), Some(0));
            assert!(d.support(merged).is_empty());
        }
    }

    #[test]
    fn merging_two_classes_drops_the_variable_that_told_them_apart() {
        let mut d = Diagram::new();
        // Classes 0 and 1 differ only by variable 2; class 2 is where variable 0 holds.
        let (zero, one, two) = (d.leaf(0), d.leaf(1), d.leaf(2));
        let inner = d.select(2, one, zero);
        let classes = d.select(0, two, inner);
        assert_eq!(d.support(classes), vec![0, 2]);
        assert_eq!(d.leaves(classes), vec![0, 1, 2]);
        let merged = d.map_leaves(classes, &|c| if c == 1 { 0 } else { c });
        assert_eq!(d.support(merged), vec![0]);
        assert_eq!(merged, d.select(0, two, zero));
    }

    #[test]
    fn a_stored_diagram_reads_back_the_same_and_a_damaged_one_is_refused() {
        let mut d = Diagram::new();
        for table in random_tables(4, 50) {
            let f = from_table(&mut d, &table);
            let stored = d.export(f);
            let (read, root) = Diagram::import(&stored).unwrap();
            assert_eq!(read.export(root), stored);
            for b in 0..1 << VARS {
                assert_eq!(read.eval(root, holds(b)), table[b as usize]);
            }
        }
        let leaf = |value| DiagramNode::Leaf { value };
        let test = |var, lo, hi| DiagramNode::Test { var, lo, hi };
        let refused = |nodes: &[DiagramNode]| Diagram::import(nodes).unwrap_err();
        assert_eq!(refused(&[]), DiagramError::Empty);
        assert_eq!(
            refused(&[leaf(0), test(0, 0, 2)]),
            DiagramError::ForwardChild { node: 1, child: 2 }
        );
        assert_eq!(
            refused(&[leaf(0), test(0, 0, 0)]),
            DiagramError::EqualChildren { node: 1 }
        );
        assert_eq!(
            refused(&[leaf(0), leaf(1), test(1, 0, 1), test(1, 2, 1)]),
            DiagramError::Unordered { node: 3, var: 1 }
        );
        assert_eq!(
            refused(&[leaf(0), leaf(0)]),
            DiagramError::Duplicate { node: 1 }
        );
        assert_eq!(
            refused(&[leaf(0), leaf(1), leaf(2), test(0, 0, 1)]),
            DiagramError::Unreachable {
                nodes: 4,
                reached: 3
            }
        );
    }
}
