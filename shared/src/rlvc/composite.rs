//! Composite features (thesis §5.2): spatial combinations of visual features.
//!
//! A *component* is a primitive visual feature (a descriptor, present within ε) or a composite
//! (κ1, κ2, δ, τ): two components whose occurrences lie at an offset δ from each other, within
//! a tolerance τ. Where views share the same local shapes everywhere (the car and the gauge of
//! the visual car-on-the-hill), no primitive tells them apart, but the arrangement of the shapes
//! does. A composite can contain composites: the hierarchy is unbounded.
//!
//! The occurrences of a component in a percept are the keypoint positions where it is found:
//! a descriptor's, those of the keypoints whose descriptor lies within ε of it; a composite's,
//! **the positions of its κ1 occurrences** that have a κ2 occurrence at δ ± τ. Taking κ1's
//! position (not the midpoint) keeps every occurrence on a real keypoint, so offsets up the
//! hierarchy are measured between keypoints. The occurrences of a set of percepts are memoised
//! per (component, percept) ([`OccurrenceMemo`], Algorithm 5.3): composites scored together
//! share their parts' occurrences.
//!
//! Composites are drawn (Algorithm 5.4, [`draw_composites`]) only for an aliased class in which
//! no primitive feature is significant: a percept of the class is drawn, and two occurrences in
//! it (of its own descriptors, or of composites already selected) make a composite whose δ is
//! their observed offset. They are then scored as every other candidate.

use super::percepts::{Feature, PerceptFeatures};
use crate::exec::TaskError;
use crate::policy::MalformedModel;
use crate::seed::Seed;
use crate::vision::PresenceIndex;
use rand::RngExt;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::sync::Arc;

/// Deepest nesting of composites a model file may hold (the classifier's own stay far below).
pub const MAX_COMPOSITE_DEPTH: usize = 32;

/// (κ1, κ2, δ, τ): `second` found at `offset` from `first`, within `tolerance`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Composite {
    /// κ1, a descriptor or a composite; the composite occurs where κ1 does.
    pub first: Feature,
    /// κ2, a descriptor or a composite.
    pub second: Feature,
    /// δ: κ2's position minus κ1's, `[dx, dy]` in pixels (y grows downwards).
    pub offset: [f32; 2],
    /// τ: the largest distance, in pixels, between an observed offset and δ.
    pub tolerance: f32,
}

impl Composite {
    /// Checks what a hand-edited file can get wrong: parts that are not components, an offset
    /// or a tolerance that is not a finite number, nesting past [`MAX_COMPOSITE_DEPTH`].
    pub fn validate(&self) -> Result<(), MalformedModel> {
        self.validate_at(1)
    }

    fn validate_at(&self, depth: usize) -> Result<(), MalformedModel> {
        if depth > MAX_COMPOSITE_DEPTH {
            return Err(MalformedModel(format!(
                "a composite nests more than {MAX_COMPOSITE_DEPTH} levels deep"
            )));
        }
        if !(self.offset.iter().all(|v| v.is_finite())) {
            return Err(MalformedModel(
                "a composite's offset is not a pair of finite numbers".into(),
            ));
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return Err(MalformedModel(format!(
                "a composite's tolerance is {}, not a distance ≥ 0",
                self.tolerance
            )));
        }
        for part in [&self.first, &self.second] {
            match part {
                Feature::Descriptor(_) => part.validate()?,
                Feature::Composite(c) => c.validate_at(depth + 1)?,
                Feature::Bit(_) | Feature::Below { .. } => {
                    return Err(MalformedModel(
                        "a composite's part is a bit or a threshold; only descriptors and \
                         composites have positions"
                            .into(),
                    ));
                }
            }
        }
        Ok(())
    }

    /// Calls `visit` with every descriptor of the tree, κ1's before κ2's.
    pub fn each_descriptor(&self, visit: &mut dyn FnMut(&[f32])) {
        for part in [&self.first, &self.second] {
            match part {
                Feature::Descriptor(d) => visit(d),
                Feature::Composite(c) => c.each_descriptor(visit),
                Feature::Bit(_) | Feature::Below { .. } => {}
            }
        }
    }

    /// Levels of the tree: 1 for a composite of two descriptors.
    pub fn depth(&self) -> usize {
        let depth_of = |f: &Feature| match f {
            Feature::Composite(c) => c.depth(),
            _ => 0,
        };
        1 + depth_of(&self.first).max(depth_of(&self.second))
    }

    /// The tree on one line: each descriptor by a short digest of its values, each composite
    /// as `[κ1 → κ2 at (dx, dy) ± τ]`.
    pub fn summary(&self) -> String {
        let part = |f: &Feature| match f {
            Feature::Composite(c) => c.summary(),
            Feature::Descriptor(d) => descriptor_name(d),
            other => format!("{other:?}"),
        };
        format!(
            "[{} → {} at ({:+.1}, {:+.1}) ± {:.1}]",
            part(&self.first),
            part(&self.second),
            self.offset[0],
            self.offset[1],
            self.tolerance
        )
    }

    /// The tree, one part per line, indented by level, for a reader of the model.
    pub fn tree(&self) -> String {
        let mut out = String::new();
        self.write_tree(0, &mut out);
        out
    }

    fn write_tree(&self, level: usize, out: &mut String) {
        let pad = "  ".repeat(level);
        out.push_str(&format!(
            "{pad}composite: κ2 at ({:+.1}, {:+.1}) ± {:.1} px from κ1\n",
            self.offset[0], self.offset[1], self.tolerance
        ));
        for (name, part) in [("κ1", &self.first), ("κ2", &self.second)] {
            match part {
                Feature::Composite(c) => {
                    out.push_str(&format!("{pad}  {name}:\n"));
                    c.write_tree(level + 2, out);
                }
                Feature::Descriptor(d) => out.push_str(&format!(
                    "{pad}  {name}: descriptor {}\n",
                    descriptor_name(d)
                )),
                other => out.push_str(&format!("{pad}  {name}: {other:?}\n")),
            }
        }
    }
}

/// A descriptor's short name: `d:` and the first hex digits of a digest of its values.
pub fn descriptor_name(d: &[f32]) -> String {
    let mut hasher = blake3::Hasher::new();
    for v in d {
        hasher.update(&v.to_le_bytes());
    }
    format!("d:{}", &hasher.finalize().to_hex()[..6])
}

/// Whether an observed offset `to − from` is within `tolerance` of `offset`.
fn at_offset(from: [f32; 2], to: [f32; 2], offset: [f32; 2], tolerance: f32) -> bool {
    let dx = to[0] - from[0] - offset[0];
    let dy = to[1] - from[1] - offset[1];
    dx * dx + dy * dy <= tolerance * tolerance
}

impl PerceptFeatures {
    /// The occurrences of a component in this percept, computed directly (no memo): the
    /// positions of the keypoints whose descriptor lies within ε (`eps2 = ε²`) of a descriptor,
    /// the κ1 occurrences of a composite that have a κ2 occurrence at δ ± τ; none for a bit or
    /// a threshold, or in a vector percept.
    pub fn occurrences(&self, component: &Feature, eps2: f32) -> Vec<[f32; 2]> {
        match (self, component) {
            (
                PerceptFeatures::Descriptors {
                    dim,
                    rows,
                    positions,
                    ..
                },
                Feature::Descriptor(d),
            ) if *dim > 0 && *dim == d.len() => rows
                .chunks_exact(*dim)
                .zip(positions)
                .filter(|(row, _)| crate::vision::presence::within(row, d, eps2))
                .map(|(_, &at)| at)
                .collect(),
            (_, Feature::Composite(c)) => {
                let firsts = self.occurrences(&c.first, eps2);
                if firsts.is_empty() {
                    return firsts;
                }
                let seconds = self.occurrences(&c.second, eps2);
                combine(&firsts, &seconds, c)
            }
            _ => Vec::new(),
        }
    }

    /// Where a composite is found: each κ1 occurrence with the κ2 occurrences at δ ± τ from
    /// it, as `(κ1, κ2)` pairs (what a picture draws).
    pub fn composite_matches(&self, composite: &Composite, eps2: f32) -> Vec<([f32; 2], [f32; 2])> {
        let firsts = self.occurrences(&composite.first, eps2);
        let seconds = self.occurrences(&composite.second, eps2);
        let mut pairs = Vec::new();
        for &p in &firsts {
            for &q in &seconds {
                if at_offset(p, q, composite.offset, composite.tolerance) {
                    pairs.push((p, q));
                }
            }
        }
        pairs
    }

    /// The positions of this percept's keypoints (none for a vector percept).
    pub fn positions(&self) -> &[[f32; 2]] {
        match self {
            PerceptFeatures::Vector(_) => &[],
            PerceptFeatures::Descriptors { positions, .. } => positions,
        }
    }
}

/// The κ1 occurrences among `firsts` with a κ2 occurrence among `seconds` at δ ± τ.
fn combine(firsts: &[[f32; 2]], seconds: &[[f32; 2]], c: &Composite) -> Vec<[f32; 2]> {
    firsts
        .iter()
        .copied()
        .filter(|&p| {
            seconds
                .iter()
                .any(|&q| at_offset(p, q, c.offset, c.tolerance))
        })
        .collect()
}

/// The occurrences of one component in every percept of a set, flat: percept `i`'s are
/// `at[start[i]..start[i + 1]]`.
#[derive(Debug, PartialEq)]
pub struct Occurrences {
    start: Vec<u32>,
    at: Vec<[f32; 2]>,
}

impl Occurrences {
    fn from_lists(lists: impl Iterator<Item = Vec<[f32; 2]>>) -> Self {
        let mut start = vec![0u32];
        let mut at = Vec::new();
        for list in lists {
            at.extend(list);
            start.push(at.len() as u32);
        }
        Occurrences { start, at }
    }

    /// The occurrences in percept `i` (none past the set).
    pub fn of(&self, i: usize) -> &[[f32; 2]] {
        match (self.start.get(i), self.start.get(i + 1)) {
            (Some(&from), Some(&to)) => &self.at[from as usize..to as usize],
            _ => &[],
        }
    }
}

/// Algorithm 5.3: the occurrences of components in a set of percepts, each (component,
/// percept) computed once. A composite's are computed from its parts' memoised ones; a
/// descriptor's through the set's presence index when there is one (only the percepts it is
/// present in are scanned for positions).
pub struct OccurrenceMemo<'a> {
    percepts: &'a [Arc<PerceptFeatures>],
    index: Option<&'a PresenceIndex>,
    epsilon: f32,
    found: HashMap<blake3::Hash, Arc<Occurrences>>,
}

impl<'a> OccurrenceMemo<'a> {
    /// An empty memo over `percepts`, with presence threshold `epsilon` and the set's
    /// descriptor index if it has one (percept `i` of the index is `percepts[i]`).
    pub fn new(
        percepts: &'a [Arc<PerceptFeatures>],
        index: Option<&'a PresenceIndex>,
        epsilon: f32,
    ) -> Self {
        OccurrenceMemo {
            percepts,
            index,
            epsilon,
            found: HashMap::new(),
        }
    }

    /// The occurrences of `component` in every percept.
    pub fn occurrences(&mut self, component: &Feature) -> Result<Arc<Occurrences>, TaskError> {
        let key = component_key(component)?;
        if let Some(done) = self.found.get(&key) {
            return Ok(Arc::clone(done));
        }
        let eps2 = self.epsilon * self.epsilon;
        let computed = match component {
            Feature::Descriptor(d) => {
                let present = match self.index {
                    Some(index) => Some(
                        index
                            .presence(d, self.epsilon)
                            .map_err(|e| TaskError::InvalidInput(e.to_string()))?,
                    ),
                    None => None,
                };
                Occurrences::from_lists(self.percepts.iter().enumerate().map(
                    |(i, p)| match &present {
                        Some(bits) if !bits.get(i) => Vec::new(),
                        _ => p.occurrences(component, eps2),
                    },
                ))
            }
            Feature::Composite(c) => {
                let firsts = self.occurrences(&c.first)?;
                let seconds = self.occurrences(&c.second)?;
                Occurrences::from_lists(
                    (0..self.percepts.len()).map(|i| combine(firsts.of(i), seconds.of(i), c)),
                )
            }
            Feature::Bit(_) | Feature::Below { .. } => {
                Occurrences::from_lists(self.percepts.iter().map(|_| Vec::new()))
            }
        };
        let computed = Arc::new(computed);
        self.found.insert(key, Arc::clone(&computed));
        Ok(computed)
    }
}

fn component_key(component: &Feature) -> Result<blake3::Hash, TaskError> {
    let bytes = postcard::to_stdvec(component)
        .map_err(|e| TaskError::InvalidInput(format!("cannot encode a component: {e}")))?;
    Ok(blake3::hash(&bytes))
}

/// Algorithm 5.4's draw: up to `pairs` distinct composites from the percepts of an aliased
/// class. Each draw picks a percept, then two of its occurrences — of its own descriptors or of
/// the `selected` composites (each with its occurrences in these percepts, from an
/// [`OccurrenceMemo`]) — and makes the composite of the two at their observed offset, with
/// tolerance τ = `tolerance`. Every choice comes from `seed`.
pub fn draw_composites(
    percepts: &[&PerceptFeatures],
    selected: &[(Feature, Arc<Occurrences>)],
    pairs: usize,
    tolerance: f32,
    seed: Seed,
) -> Vec<Feature> {
    let mut rng = seed.rng();
    let mut drawn = Vec::new();
    let mut seen = HashSet::new();
    let usable: Vec<usize> = (0..percepts.len())
        .filter(|&i| {
            let composites: usize = selected.iter().map(|(_, found)| found.of(i).len()).sum();
            percepts[i].positions().len() + composites >= 2
        })
        .collect();
    if usable.is_empty() {
        return drawn;
    }
    // A few draws more than asked, for the duplicates.
    for _ in 0..pairs.saturating_mul(4) {
        if drawn.len() >= pairs {
            break;
        }
        let i = usable[rng.random_range(0..usable.len())];
        let (rows, dim, positions): (&[f32], usize, &[[f32; 2]]) = match percepts[i] {
            PerceptFeatures::Descriptors {
                dim,
                rows,
                positions,
                ..
            } => (rows, *dim, positions),
            PerceptFeatures::Vector(_) => (&[], 0, &[]),
        };
        let own = positions.len().min(rows.len() / dim.max(1));
        // Occurrences of the selected composites in this percept, after its own descriptors.
        let more: Vec<(&Feature, [f32; 2])> = selected
            .iter()
            .flat_map(|(feature, found)| found.of(i).iter().map(move |&at| (feature, at)))
            .collect();
        let total = own + more.len();
        if total < 2 {
            continue;
        }
        let a = rng.random_range(0..total);
        let mut b = rng.random_range(0..total - 1);
        if b >= a {
            b += 1;
        }
        let occurrence = |k: usize| -> (Feature, [f32; 2]) {
            if k < own {
                (
                    Feature::Descriptor(rows[k * dim..(k + 1) * dim].to_vec()),
                    positions[k],
                )
            } else {
                (more[k - own].0.clone(), more[k - own].1)
            }
        };
        let ((first, p), (second, q)) = (occurrence(a), occurrence(b));
        let composite = Feature::Composite(Box::new(Composite {
            first,
            second,
            offset: [q[0] - p[0], q[1] - p[1]],
            tolerance,
        }));
        if let Ok(key) = component_key(&composite)
            && seen.insert(key)
        {
            drawn.push(composite);
        }
    }
    drawn
}
