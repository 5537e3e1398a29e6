//! Every key of a job file, by kind, with its type, default and meaning: what `vcp keys`
//! prints, and the one place those keys are documented for users.
//!
//! The meanings are written here; the defaults are not. They are read from the parser itself:
//! a job of the kind with only its required keys is parsed and validated by
//! [`vcp_core::job::parse_job`] and written back as TOML, so a printed default is
//! always the value an unset key takes. The tests check the other direction: the keys listed
//! here are exactly those the parser accepts, table by table.

use serde::Serialize;
use std::path::Path;
use vcp_core::job::{JOB_KINDS, Job, parse_job};

/// Every job kind `vcp run` accepts.
pub fn job_kinds() -> Vec<&'static str> {
    JOB_KINDS.to_vec()
}

/// One documented key: its dotted path below the job's root, its type as a user writes it,
/// whether it must be given, and what it means.
struct KeyDoc {
    key: &'static str,
    ty: &'static str,
    required: bool,
    meaning: &'static str,
}

const fn key(key: &'static str, ty: &'static str, meaning: &'static str) -> KeyDoc {
    KeyDoc {
        key,
        ty,
        required: false,
        meaning,
    }
}

const fn required(key: &'static str, ty: &'static str, meaning: &'static str) -> KeyDoc {
    KeyDoc {
        key,
        ty,
        required: true,
        meaning,
    }
}

/// The keys every job kind starts with.
const HEADER: &[KeyDoc] = &[
    required(
        "name",
        "string",
        "the job's name, its run directory's prefix: letters, digits, '-', '_', '.'",
    ),
    required(
        "kind",
        "string",
        "the job kind: q-learning, rlvc, vapi, rljc or extra-trees",
    ),
    required(
        "seed",
        "integer",
        "the job's root seed: every random choice of the job derives from it",
    ),
];

const Q_LEARNING_TASK: KeyDoc = required(
    "task",
    "table",
    "the task, [task.gridworld] (tabular Q-learning needs discrete observations); `vcp tasks` lists its keys",
);

const VISUAL_TASK: KeyDoc = required(
    "task",
    "table",
    "the task, [task.NAME]: any built-in task but gridworld and continuous-navigation; `vcp tasks` lists them and their keys",
);

const CONTINUOUS_TASK: KeyDoc = required(
    "task",
    "table",
    "the task, [task.NAME], with continuous actions: continuous-navigation, or car-on-the-hill with forces = \"continuous\"",
);

// Keys that mean the same in several learners' sections.
const MAX_EPISODE_STEPS: KeyDoc = key(
    "max_episode_steps",
    "integer",
    "step cap of an exploration episode (a truncation)",
);
const MAX_STAGES: KeyDoc = key(
    "max_stages",
    "integer",
    "stop after this many refinement stages",
);
const CANDIDATES_PER_TASK: KeyDoc = key(
    "candidates_per_task",
    "integer",
    "candidates per scoring task",
);
const EXPLORING_STARTS: KeyDoc = key(
    "exploring_starts",
    "bool",
    "explore from every state (cell, place, point), not the task's starts (evaluation keeps its starts)",
);
const DISCOUNT: KeyDoc = key("discount", "float", "discount γ, in [0, 1)");

const Q_LEARNING: &[KeyDoc] = &[
    key("episodes", "integer", "training episodes"),
    key(
        "max_steps",
        "integer",
        "step cap of a training episode (a truncation: the last state still bootstraps)",
    ),
    key("discount", "float", "discount factor γ, in [0, 1)"),
    key(
        "epsilon",
        "float",
        "exploration rate ε at the first episode",
    ),
    key(
        "epsilon_final",
        "float",
        "ε reached after epsilon_decay_episodes (linear decay, then constant)",
    ),
    key(
        "epsilon_decay_episodes",
        "integer",
        "episodes over which ε decays from epsilon to epsilon_final (0: no decay)",
    ),
    key(
        "step_size",
        "\"constant\" | \"visits\"",
        "α = alpha, or α = alpha / n(s,a)^step_size_exponent",
    ),
    key(
        "alpha",
        "float",
        "the step size α, or its initial value for \"visits\"; in (0, 1]",
    ),
    key(
        "step_size_exponent",
        "float",
        "ω of the \"visits\" schedule, in (0.5, 1] for the Robbins–Monro conditions",
    ),
    key("initial_q", "float", "initial value of every Q(s, a)"),
];

const RLVC: &[KeyDoc] = &[
    key("interactions", "integer", "interactions per database"),
    MAX_EPISODE_STEPS,
    key(
        "refresh",
        "\"once\" | \"each-stage\"",
        "collect the database once, or anew at every stage",
    ),
    key(
        "exploration",
        "\"uniform\" | \"balanced\" | \"epsilon-greedy\"",
        "how exploration chooses actions: uniform, the least-tried of the view, or ε-greedy",
    ),
    key("epsilon", "float", "ε of ε-greedy exploration"),
    EXPLORING_STARTS,
    key(
        "discount",
        "float",
        "discount γ of the MDP over visual classes, in [0, 1)",
    ),
    MAX_STAGES,
    key(
        "max_classes",
        "integer",
        "stop refining once there are this many visual classes",
    ),
    key(
        "alpha",
        "float",
        "significance level of the test that accepts a split, in (0, 1)",
    ),
    key(
        "test",
        "\"welch\" | \"student\" | \"f-test\"",
        "a t-test per (class, action), or one F-test per class over all its actions",
    ),
    key(
        "min_samples",
        "integer",
        "fewest samples of a (class, action) to test it, and of each side of a split",
    ),
    key(
        "alias_variance",
        "float",
        "a (class, action) is aliased when the variance of its residuals exceeds this",
    ),
    key(
        "candidate_budget",
        "integer",
        "most candidate features scored per class (per (class, action) with a t-test)",
    ),
    key(
        "thresholds_per_value",
        "integer",
        "threshold tests [x_i < t] per real value (colour layout, vector components); 0: none",
    ),
    CANDIDATES_PER_TASK,
    key(
        "compaction",
        "bool",
        "merge the classes whose Q agree after every stage (a decision-diagram classifier)",
    ),
    key(
        "merge_tolerance",
        "float",
        "compaction merges classes whose Q differ by at most this for every action",
    ),
    key(
        "composites",
        "bool",
        "composite features (image percepts): where no primitive feature is significant in an aliased class, score pairs of features at a given offset from each other",
    ),
    key(
        "composite_pairs",
        "integer",
        "composites drawn per scoring unit ((class, action), or class with the F-test) when a class needs them",
    ),
    key(
        "composite_tolerance",
        "float",
        "τ of the composites drawn: how far, in pixels, an observed offset may be from the composite's",
    ),
];

const VAPI: &[KeyDoc] = &[
    key(
        "interactions",
        "integer",
        "interactions of the batch, collected once before any policy exists",
    ),
    key(
        "exploration",
        "\"uniform\" | \"balanced\"",
        "how the batch chooses actions: uniform, or the least-tried of the view",
    ),
    MAX_EPISODE_STEPS,
    EXPLORING_STARTS,
    DISCOUNT,
    key(
        "iterations",
        "integer",
        "K_max: most policy-iteration steps",
    ),
    key(
        "backups",
        "integer",
        "H: fitted backups per policy evaluation",
    ),
    key(
        "warm_start",
        "bool",
        "start each policy evaluation from the previous iteration's Q instead of 0",
    ),
    key("trees", "integer", "M: trees per forest"),
    key(
        "k",
        "integer",
        "K: attributes drawn per node (unset: all, Geurts's regression default)",
    ),
    key(
        "n_min",
        "integer",
        "n_min: a node with fewer samples is a leaf",
    ),
    key(
        "max_depth",
        "integer",
        "depth bound of the trees (unset: fully grown)",
    ),
    key(
        "selection_episodes",
        "integer",
        "episodes that measure each iteration's policy to keep the best (0: keep the last)",
    ),
    key(
        "selection_max_steps",
        "integer",
        "step cap of a selection episode",
    ),
];

const RLJC: &[KeyDoc] = &[
    key(
        "interactions",
        "integer",
        "interactions of the database, collected once with actions drawn uniformly from the box",
    ),
    MAX_EPISODE_STEPS,
    EXPLORING_STARTS,
    DISCOUNT,
    MAX_STAGES,
    key(
        "max_classes",
        "integer",
        "stop refining once there are this many joint classes",
    ),
    key(
        "alpha",
        "float",
        "significance level of the t-test that accepts a split, in (0, 1)",
    ),
    key(
        "test",
        "\"welch\" | \"student\"",
        "the two-sample t-test per joint class",
    ),
    key(
        "min_samples",
        "integer",
        "fewest samples of a joint class to test it, and of each side of a split",
    ),
    key(
        "alias_variance",
        "float",
        "a joint class is aliased when the variance of its residuals exceeds this",
    ),
    key(
        "candidate_budget",
        "integer",
        "most perceptual candidates (descriptors, bits) scored per joint class",
    ),
    key(
        "thresholds_per_value",
        "integer",
        "threshold tests [x_i < t] per real value of the percept; 0: none",
    ),
    key(
        "action_thresholds",
        "integer",
        "threshold tests [a_i < t] per action component, at midpoints of the class's actions; 0: none",
    ),
    key(
        "initial_action_parts",
        "list of integers",
        "the first joint classes cut action component i into [i] equal parts (as RLVC's finite actions); []: one class",
    ),
    key(
        "shared_percept_splits",
        "bool",
        "a perceptual split divides a joint class's whole percept region, with all its action boxes (as RLVC's split holds for every action)",
    ),
    CANDIDATES_PER_TASK,
];

/// `[rlvc.features]`, `[vapi.features]` and `[rljc.features]`: how image percepts are described.
const FEATURES: &[KeyDoc] = &[
    key(
        "detector",
        "\"auto\" | \"dog\" | \"harris\" | \"dense\" | \"none\"",
        "interest points: calibrated DoG, DoG, Harris, a grid, or none (the colour layout alone)",
    ),
    key(
        "descriptor",
        "\"sift\" | \"jet\"",
        "local descriptor: 128-d SIFT or 5-d local-jet invariants",
    ),
    key(
        "max_keypoints",
        "integer",
        "keep at most this many keypoints per image, the strongest first (0: all)",
    ),
    key(
        "epsilon",
        "float",
        "presence threshold ε, a Euclidean distance (unset: the descriptor's calibrated default)",
    ),
    key(
        "colour_weight",
        "float",
        "weight of the colour moments appended to each descriptor (0: none)",
    ),
    key(
        "position_weight",
        "float",
        "weight of each keypoint's place in the view, appended to its descriptor (0: none)",
    ),
    key(
        "scale_space.sigma0",
        "float",
        "blur of each octave's first level, in its pixels (Lowe: 1.6)",
    ),
    key(
        "scale_space.intervals",
        "integer",
        "intervals per octave (Lowe: 3)",
    ),
    key(
        "scale_space.upsample",
        "bool",
        "double the image first: about four times more small keypoints",
    ),
    key(
        "scale_space.assumed_blur",
        "float",
        "blur the camera already applied, in input pixels (Lowe: 0.5)",
    ),
    key(
        "scale_space.max_octaves",
        "integer",
        "at most this many octaves (0: as many as fit)",
    ),
    key(
        "dog.contrast_threshold",
        "float",
        "least |DoG| contrast of a keypoint, for intensities in [0, 1] and 3 intervals",
    ),
    key(
        "dog.edge_ratio",
        "float",
        "largest ratio of principal curvatures: beyond it a point lies on an edge",
    ),
    key(
        "harris.sigma_d",
        "float",
        "differentiation scale σ_D, in pixels",
    ),
    key(
        "harris.sigma_i",
        "float",
        "integration scale σ_I, in pixels, also the keypoints' scale",
    ),
    key("harris.kappa", "float", "κ in det − κ·trace² (0.04–0.06)"),
    key(
        "harris.relative_threshold",
        "float",
        "keep maxima above this fraction of the image's strongest cornerness",
    ),
    key(
        "dense.sigma",
        "float",
        "scale σ of the finest grid, in input pixels",
    ),
    key(
        "dense.scales",
        "integer",
        "grid scales, each twice the previous one",
    ),
    key(
        "dense.spacing",
        "float",
        "distance between grid points, in units of their σ",
    ),
    key(
        "dense.fill_below",
        "integer",
        "with a detector: fill an image's budget from the grid when it finds fewer (0: never)",
    ),
    key(
        "auto.target_keypoints",
        "integer",
        "keypoints the median sampled view keeps at the calibrated threshold (0: max_keypoints)",
    ),
    key("auto.sample", "integer", "views sampled to calibrate"),
    key(
        "auto.min_contrast",
        "float",
        "lowest contrast threshold the calibration may choose",
    ),
    key(
        "auto.max_contrast",
        "float",
        "highest contrast threshold the calibration may choose",
    ),
    key(
        "appearance.enabled",
        "bool",
        "give every view its global colour layout beside its local descriptors",
    ),
    key(
        "appearance.grid",
        "integer",
        "cells per side of the colour layout's grid",
    ),
    key(
        "appearance.colour",
        "\"opponent\" | \"rgb\"",
        "the colour coordinates of the layout",
    ),
];

const EVALUATION: &[KeyDoc] = &[
    key(
        "episodes",
        "integer",
        "episodes of the learned greedy policy, after learning",
    ),
    key(
        "max_steps",
        "integer",
        "step cap of an evaluation episode (reaching it counts as a failure)",
    ),
    key(
        "during_learning",
        "bool",
        "rlvc, vapi, rljc: also evaluate every stage's (iteration's) policy on the same episodes",
    ),
];

const EXTRA_TREES: &[KeyDoc] = &[
    required(
        "data",
        "table",
        "the learning set: a CSV file (csv, target) or [data.synthetic]",
    ),
    key(
        "data.csv",
        "string",
        "a CSV file relative to the job file: a header row, numeric attribute columns",
    ),
    key(
        "data.csv_inline",
        "string",
        "the CSV text itself instead of csv (what vcp submit sends)",
    ),
    key(
        "data.target",
        "string",
        "the CSV column to predict (required with a CSV)",
    ),
    key(
        "data.classification",
        "bool",
        "the target is a class label, not a number",
    ),
    key(
        "data.holdout",
        "float",
        "fraction of a CSV's rows held out, by the seed, to score the forest (unset: 0.2; 0: none)",
    ),
    required(
        "data.synthetic.generator",
        "\"friedman1\"",
        "in [data.synthetic], generated data instead of a CSV: Friedman's regression problem #1",
    ),
    required(
        "data.synthetic.rows",
        "integer",
        "in [data.synthetic]: rows of the learning set",
    ),
    key(
        "data.synthetic.features",
        "integer",
        "attributes, at least 5 (those beyond the fifth are noise)",
    ),
    key(
        "data.synthetic.noise",
        "float",
        "standard deviation of the output noise",
    ),
    key(
        "data.synthetic.test_rows",
        "integer",
        "rows of an independent test set scored in the report (0: none)",
    ),
    key("forest.n_trees", "integer", "M: the number of trees"),
    key(
        "forest.k",
        "integer",
        "K: attributes drawn at each node (unset: Geurts's default)",
    ),
    key(
        "forest.n_min",
        "integer",
        "n_min: nodes with fewer samples become leaves",
    ),
    key(
        "forest.max_depth",
        "integer",
        "depth bound (unset: fully grown)",
    ),
    key(
        "forest.split_depth",
        "integer",
        "0: one task per tree; d > 0: a task per tree top of depth d, then one per subtree",
    ),
];

/// A job of the kind with its required keys only: what [`keys`] reads the defaults from. The
/// tasks are ones that need no file.
fn minimal_job(kind: &str) -> Option<&'static str> {
    Some(match kind {
        "q-learning" => {
            "name = \"defaults\"\nkind = \"q-learning\"\nseed = 0\n\
             [task.gridworld]\nlayout = \"#####\\n#S.G#\\n#####\"\n"
        }
        "rlvc" => "name = \"defaults\"\nkind = \"rlvc\"\nseed = 0\n[task.binary-gridworld]\n",
        "vapi" => "name = \"defaults\"\nkind = \"vapi\"\nseed = 0\n[task.binary-gridworld]\n",
        "rljc" => {
            "name = \"defaults\"\nkind = \"rljc\"\nseed = 0\n\
             [task.car-on-the-hill]\nobservation = \"state\"\nforces = \"continuous\"\n"
        }
        "extra-trees" => {
            "name = \"defaults\"\nkind = \"extra-trees\"\nseed = 0\n\
             [data.synthetic]\ngenerator = \"friedman1\"\nrows = 2\n"
        }
        _ => return None,
    })
}

/// The documented keys of a kind, as (table prefix, keys of that table).
fn sections(kind: &str) -> Vec<(&'static str, &'static [KeyDoc])> {
    let task: &'static [KeyDoc] = match kind {
        "q-learning" => std::slice::from_ref(&Q_LEARNING_TASK),
        "rljc" => std::slice::from_ref(&CONTINUOUS_TASK),
        _ => std::slice::from_ref(&VISUAL_TASK),
    };
    match kind {
        "q-learning" => vec![
            ("", HEADER),
            ("", task),
            ("q_learning", Q_LEARNING),
            ("evaluation", EVALUATION),
        ],
        "rlvc" => vec![
            ("", HEADER),
            ("", task),
            ("rlvc", RLVC),
            ("rlvc.features", FEATURES),
            ("evaluation", EVALUATION),
        ],
        "vapi" => vec![
            ("", HEADER),
            ("", task),
            ("vapi", VAPI),
            ("vapi.features", FEATURES),
            ("evaluation", EVALUATION),
        ],
        "rljc" => vec![
            ("", HEADER),
            ("", task),
            ("rljc", RLJC),
            ("rljc.features", FEATURES),
            ("evaluation", EVALUATION),
        ],
        "extra-trees" => vec![("", HEADER), ("", EXTRA_TREES)],
        _ => Vec::new(),
    }
}

/// One key of a job file as `vcp keys` prints it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KeyInfo {
    /// The full dotted path, e.g. `rlvc.features.detector`.
    pub key: String,
    /// Its type as written in the file: `integer`, `float`, `bool`, `string`, `table`, or the
    /// strings it may be (`"once" | "each-stage"`).
    #[serde(rename = "type")]
    pub ty: &'static str,
    /// Whether the job must give it.
    pub required: bool,
    /// The value an unset key takes; `None` for a required key and for one whose absence is
    /// its own meaning (its `meaning` says what).
    pub default: Option<toml::Value>,
    /// One line.
    pub meaning: &'static str,
}

impl KeyInfo {
    /// The default as the table prints it.
    pub fn default_text(&self) -> String {
        match (&self.default, self.required) {
            (_, true) => "(required)".into(),
            // Rust's shortest form, a TOML float too: 1e-12 rather than 0.000000000001.
            (Some(toml::Value::Float(v)), false) => format!("{v:?}"),
            (Some(value), false) => value.to_string(),
            (None, false) => "(unset)".into(),
        }
    }
}

/// Every key of a `kind` job file, in the order of the file's sections; `None` for a kind vcp
/// does not run.
pub fn keys(kind: &str) -> Option<anyhow::Result<Vec<KeyInfo>>> {
    let minimal = minimal_job(kind)?;
    Some(defaults_of(minimal).map(|defaults| {
        sections(kind)
            .into_iter()
            .flat_map(|(prefix, docs)| docs.iter().map(move |doc| (prefix, doc)))
            .map(|(prefix, doc)| {
                let key = if prefix.is_empty() {
                    doc.key.to_owned()
                } else {
                    format!("{prefix}.{}", doc.key)
                };
                let default = if doc.required {
                    None
                } else {
                    lookup(&defaults, &key).map(as_written)
                };
                KeyInfo {
                    key,
                    ty: doc.ty,
                    required: doc.required,
                    default,
                    meaning: doc.meaning,
                }
            })
            .collect()
    }))
}

/// The job parsed as `vcp run` parses it and written back as a TOML table: every key the
/// parser filled in is there with the value it took.
fn defaults_of(minimal: &str) -> anyhow::Result<toml::Table> {
    let spec: Job = parse_job(minimal, Path::new("(defaults)"), Path::new("."))?;
    Ok(spec.to_resolved_toml()?.parse()?)
}

/// A default as a user would write it: an `f32` parameter (the vision ones) widened to `f64`
/// would print as 1.600000023841858, so a float that is an `f32` takes that `f32`'s shortest
/// decimal form, which parses back to the same `f32`.
fn as_written(value: &toml::Value) -> toml::Value {
    match value {
        toml::Value::Float(v) if f64::from(*v as f32) == *v => {
            let shortest = (*v as f32).to_string();
            toml::Value::Float(shortest.parse().unwrap_or(*v))
        }
        other => other.clone(),
    }
}

/// The value at a dotted path of a table.
fn lookup<'a>(table: &'a toml::Table, key: &str) -> Option<&'a toml::Value> {
    let mut parts = key.split('.');
    let mut value = table.get(parts.next()?)?;
    for part in parts {
        value = value.as_table()?.get(part)?;
    }
    Some(value)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::{BTreeMap, BTreeSet};

    /// The job's TOML with `key = value` set (tables made on the way).
    fn with_key(kind: &str, key: &str, value: toml::Value) -> String {
        let mut table: toml::Table = minimal_job(kind).unwrap().parse().unwrap();
        let (last, parents) = key.rsplit_once('.').map_or((key, ""), |(p, l)| (l, p));
        let mut inner = &mut table;
        for part in parents.split('.').filter(|p| !p.is_empty()) {
            inner = inner
                .entry(part)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .unwrap();
        }
        inner.insert(last.to_owned(), value);
        toml::to_string(&table).unwrap()
    }

    fn parse(text: &str) -> Result<Job, vcp_core::job::JobError> {
        parse_job(text, Path::new("job.toml"), Path::new("."))
    }

    /// The fields the parser accepts in the table at `prefix`, as its "unknown field" message
    /// lists them (serde names every field of a struct that refuses unknown ones).
    fn accepted_fields(kind: &str, prefix: &str) -> BTreeSet<String> {
        let probe = "not_a_vcp_key";
        let key = if prefix.is_empty() {
            probe.to_owned()
        } else {
            format!("{prefix}.{probe}")
        };
        let error = parse(&with_key(kind, &key, toml::Value::Integer(0)))
            .expect_err("an unknown key is refused")
            .to_string();
        let line = error
            .lines()
            .find_map(|l| l.split_once(&format!("unknown field `{probe}`, expected ")))
            .unwrap_or_else(|| panic!("{kind} [{prefix}]: no list of fields in {error}"))
            .1;
        line.split('`')
            .skip(1)
            .step_by(2)
            .map(str::to_owned)
            .collect()
    }

    /// Every table of a kind's file that has fields of its own, with the names listed under
    /// it: a key `a.b.c` lists `a` at the root, `b` in `a` and `c` in `a.b`.
    fn listed_fields(keys: &[KeyInfo]) -> BTreeMap<String, BTreeSet<String>> {
        let mut tables: BTreeMap<String, BTreeSet<String>> = BTreeMap::new();
        for info in keys {
            let parts: Vec<&str> = info.key.split('.').collect();
            for depth in 0..parts.len() {
                tables
                    .entry(parts[..depth].join("."))
                    .or_default()
                    .insert(parts[depth].to_owned());
            }
            if info.ty == "table" {
                tables.entry(info.key.clone()).or_default();
            }
        }
        tables
    }

    /// Every leaf of a table, by dotted path.
    fn leaves(table: &toml::Table, prefix: &str, out: &mut BTreeMap<String, toml::Value>) {
        for (name, value) in table {
            let path = if prefix.is_empty() {
                name.clone()
            } else {
                format!("{prefix}.{name}")
            };
            match value {
                toml::Value::Table(inner) => leaves(inner, &path, out),
                other => {
                    out.insert(path, other.clone());
                }
            }
        }
    }

    #[test]
    fn a_float_default_prints_as_written_and_means_the_same_number() {
        let sigma0 = toml::Value::Float(f64::from(1.6_f32));
        assert_eq!(as_written(&sigma0), toml::Value::Float(1.6));
        assert_eq!(1.6_f64 as f32, 1.6_f32);
        // An f64 parameter is left alone.
        assert_eq!(
            as_written(&toml::Value::Float(0.95)),
            toml::Value::Float(0.95)
        );
        assert_eq!(
            as_written(&toml::Value::Float(1e-12)),
            toml::Value::Float(1e-12)
        );
    }

    #[test]
    fn every_key_the_parser_accepts_is_listed_and_no_other() {
        let kind_meaning = HEADER.iter().find(|k| k.key == "kind").unwrap().meaning;
        for kind in job_kinds() {
            assert!(kind_meaning.contains(kind), "`kind` does not name {kind}");
            let keys = keys(kind).expect("a known kind").unwrap();
            for (table, listed) in listed_fields(&keys) {
                // The task's keys are `vcp tasks`'s.
                if table == "task" {
                    continue;
                }
                assert_eq!(
                    accepted_fields(kind, &table),
                    listed,
                    "{kind}: the keys of [{table}] the parser accepts (left) and those vcp keys lists (right)"
                );
            }
        }
    }

    #[test]
    fn every_listed_default_is_what_the_parser_fills_in_for_an_unset_key() {
        for kind in job_kinds() {
            let keys = keys(kind).unwrap().unwrap();
            let spec = parse(minimal_job(kind).unwrap()).unwrap();
            let table: toml::Table = spec.to_resolved_toml().unwrap().parse().unwrap();
            let mut filled = BTreeMap::new();
            leaves(&table, "", &mut filled);
            let listed: BTreeMap<&str, &KeyInfo> =
                keys.iter().map(|k| (k.key.as_str(), k)).collect();
            for (path, value) in &filled {
                if path.starts_with("task.") {
                    continue;
                }
                let info = listed
                    .get(path.as_str())
                    .unwrap_or_else(|| panic!("{kind}: the parser fills in {path}, unlisted"));
                if !info.required {
                    assert_eq!(info.default, Some(as_written(value)), "{kind}: {path}");
                }
            }
            for info in &keys {
                if info.default.is_some() {
                    assert!(filled.contains_key(&info.key), "{kind}: {}", info.key);
                }
            }
            // A key with no default the parser leaves unset.
            for info in keys.iter().filter(|k| !k.required && k.default.is_none()) {
                assert!(!filled.contains_key(&info.key), "{kind}: {}", info.key);
            }
        }
    }

    #[test]
    fn a_required_key_is_refused_when_missing() {
        for kind in job_kinds() {
            for info in keys(kind).unwrap().unwrap().iter().filter(|k| k.required) {
                let mut table: toml::Table = minimal_job(kind).unwrap().parse().unwrap();
                let (parents, last) = info.key.rsplit_once('.').unwrap_or(("", &info.key));
                let mut inner = &mut table;
                for part in parents.split('.').filter(|p| !p.is_empty()) {
                    inner = inner.get_mut(part).unwrap().as_table_mut().unwrap();
                }
                assert!(inner.remove(last).is_some(), "{kind}: {}", info.key);
                let error = parse(&toml::to_string(&table).unwrap())
                    .expect_err(&format!("{kind} without {}", info.key))
                    .to_string();
                assert!(error.contains(last), "{kind} without {}: {error}", info.key);
            }
        }
    }

    #[test]
    fn every_listed_type_is_the_parsers() {
        for kind in job_kinds() {
            for info in keys(kind).unwrap().unwrap() {
                let choices: Vec<&str> = info
                    .ty
                    .split(" | ")
                    .filter_map(|c| c.strip_prefix('"')?.strip_suffix('"'))
                    .collect();
                if let Some(default) = &info.default {
                    let expected = match info.ty {
                        "integer" => "integer",
                        "float" => "float",
                        "bool" => "boolean",
                        t if t.starts_with("list of") => "array",
                        _ => "string",
                    };
                    assert_eq!(default.type_str(), expected, "{kind}: {}", info.key);
                    if !choices.is_empty() {
                        let text = default.as_str().unwrap();
                        assert!(choices.contains(&text), "{kind}: {}", info.key);
                    }
                }
                // Each choice is a value the parser takes (validation may still refuse it
                // with the rest of the job: that is not a type error).
                for choice in choices {
                    let text = with_key(kind, &info.key, toml::Value::String(choice.into()));
                    if let Err(error @ vcp_core::job::JobError::Parse { .. }) = parse(&text) {
                        panic!("{kind}: {} = {choice:?} is refused: {error}", info.key);
                    }
                }
            }
        }
    }
}
