//! Every job kind the `vcp` command runs: those of `vcp_shared::job` plus `extra-trees`, whose
//! job file (a dataset and forest parameters) is defined here next to its driver.
//!
//! A job crosses to a coordinator *resolved*: every file it names is read into it, so the
//! coordinator never opens a path of the client's machine. [`JobSpec::to_resolved_toml`] writes
//! that form; [`parse_job_spec`] reads both forms and validates every key.

use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use vcp_shared::files::JobFiles;
use vcp_shared::job::{Job, JobError};
use vcp_shared::limits;
use vcp_shared::trees::ExtraTreesParams;

/// A parsed, validated job of any kind.
// One per run, matched on by value in many places: a box would buy nothing but indirection.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum JobSpec {
    /// A kind defined by `vcp_shared::job` (`q-learning`, ...).
    Shared(Job),
    /// `kind = "extra-trees"`: fit a forest on a dataset.
    ExtraTrees(ExtraTreesJob),
}

impl JobSpec {
    /// The job's name.
    pub fn name(&self) -> &str {
        match self {
            JobSpec::Shared(job) => job.name(),
            JobSpec::ExtraTrees(job) => &job.name,
        }
    }

    /// The job's kind, as written in `kind = "..."`.
    pub fn kind(&self) -> &'static str {
        match self {
            JobSpec::Shared(job) => job.kind(),
            JobSpec::ExtraTrees(_) => "extra-trees",
        }
    }

    /// Refuses a job whose memory estimate ([`Job::memory_estimate`]) exceeds `budget`: the one
    /// check of `vcp run` and of a coordinator's `SubmitJob`, naming the estimate, what drives
    /// it, the budget and its flag. Jobs without an estimate pass.
    pub fn check_memory(&self, budget: &limits::MemoryBudget) -> Result<(), String> {
        let JobSpec::Shared(job) = self else {
            return Ok(());
        };
        let Some(estimate) = job.memory_estimate() else {
            return Ok(());
        };
        if estimate.bytes <= budget.bytes {
            return Ok(());
        }
        Err(format!(
            "job {} needs about {} MiB by its counts ({}), more than {}: lower {}, or raise {}",
            self.name(),
            estimate.bytes >> 20,
            estimate.drivers,
            budget.describe(),
            estimate.keys,
            budget.flag
        ))
    }

    /// The job with every referenced file read into it, as TOML.
    pub fn to_resolved_toml(&self) -> anyhow::Result<String> {
        let text = match self {
            JobSpec::Shared(Job::QLearning(job)) => toml::to_string(job)?,
            JobSpec::Shared(Job::Rlvc(job)) => toml::to_string(job)?,
            JobSpec::Shared(Job::Vapi(job)) => toml::to_string(job)?,
            JobSpec::ExtraTrees(job) => toml::to_string(job)?,
        };
        Ok(text)
    }
}

/// `kind = "extra-trees"`: fit an Extra-Trees forest on a dataset and write the model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExtraTreesJob {
    /// Name of the job.
    pub name: String,
    /// Always `"extra-trees"`.
    pub kind: String,
    /// The job's root seed: the forest and any synthetic data derive from it.
    pub seed: u64,
    /// Where the learning set comes from.
    pub data: DataSpec,
    /// The forest's parameters.
    #[serde(default)]
    pub forest: ForestSpec,
}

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

impl DataSpec {
    /// The held-out fraction of a CSV learning set (default 0.2).
    pub fn holdout_fraction(&self) -> f64 {
        self.holdout.unwrap_or(0.2)
    }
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
}

impl ExtraTreesJob {
    fn resolve_and_validate(&mut self, files: JobFiles) -> Result<(), (String, String)> {
        let data = &mut self.data;
        if let Some(file) = data.csv.take() {
            if data.csv_inline.is_some() {
                return Err((
                    "data.csv".into(),
                    "either `csv` or `csv_inline`, not both".into(),
                ));
            }
            let text = files
                .read_to_string(&file, limits::MAX_CSV_BYTES)
                .map_err(|e| ("data.csv".into(), e))?;
            data.csv_inline = Some(text);
        }
        let n_features = match (&data.csv_inline, &data.synthetic) {
            (Some(_), Some(_)) => {
                return Err((
                    "data".into(),
                    "either a CSV (`csv`) or `[data.synthetic]`, not both".into(),
                ));
            }
            (None, None) => {
                return Err((
                    "data".into(),
                    "a CSV file (`csv = \"file.csv\"` with `target`) or `[data.synthetic]`".into(),
                ));
            }
            (Some(text), None) => {
                let Some(target) = &data.target else {
                    return Err((
                        "data.target".into(),
                        "the name of the CSV column to predict".into(),
                    ));
                };
                let csv =
                    vcp_shared::trees::learning_set_from_csv(text, target, data.classification)
                        .map_err(|e| ("data.csv".into(), format!("a usable CSV file, but {e}")))?;
                let fraction = data.holdout_fraction();
                if !(0.0..0.9).contains(&fraction) {
                    return Err(("data.holdout".into(), "a fraction in [0, 0.9)".into()));
                }
                let held = (csv.learning_set.n_rows() as f64 * fraction).round() as usize;
                if fraction > 0.0 && (held == 0 || held + 2 > csv.learning_set.n_rows()) {
                    return Err((
                        "data.holdout".into(),
                        format!(
                            "a fraction leaving at least one held-out and two training rows of {}",
                            csv.learning_set.n_rows()
                        ),
                    ));
                }
                csv.learning_set.n_features()
            }
            (None, Some(synthetic)) => {
                if synthetic.generator != "friedman1" {
                    return Err((
                        "data.synthetic.generator".into(),
                        format!("\"friedman1\", but found {:?}", synthetic.generator),
                    ));
                }
                if synthetic.features < 5 {
                    return Err((
                        "data.synthetic.features".into(),
                        "at least 5 (friedman1 uses five attributes)".into(),
                    ));
                }
                if synthetic.rows < 2 {
                    return Err(("data.synthetic.rows".into(), "at least 2".into()));
                }
                let cells = (synthetic.rows.saturating_add(synthetic.test_rows))
                    .saturating_mul(synthetic.features);
                if cells > limits::MAX_LEARNING_SET_CELLS {
                    return Err((
                        "data.synthetic.rows".into(),
                        format!(
                            "(rows + test_rows) × features at most {} (the learning set is held in \
                             memory and read by every tree task), but it is {cells}",
                            limits::MAX_LEARNING_SET_CELLS
                        ),
                    ));
                }
                if !synthetic.noise.is_finite() || synthetic.noise < 0.0 {
                    return Err(("data.synthetic.noise".into(), "a finite number ≥ 0".into()));
                }
                if data.holdout.is_some() {
                    return Err((
                        "data.holdout".into(),
                        "no holdout with synthetic data (use `test_rows`)".into(),
                    ));
                }
                if data.classification || data.target.is_some() {
                    return Err((
                        "data".into(),
                        "no `target` or `classification` with synthetic data (friedman1 is a regression)"
                            .into(),
                    ));
                }
                synthetic.features
            }
        };
        let forest = &self.forest;
        forest
            .params()
            .validate()
            .map_err(|e| ("forest".into(), format!("usable parameters, but {e}")))?;
        limits::at_most(forest.n_trees, limits::MAX_TREES, limits::TREES_WHY)
            .map_err(|e| ("forest.n_trees".into(), e))?;
        if let Some(k) = forest.k {
            limits::at_most(
                k,
                n_features,
                "K attributes are drawn among the learning set's attributes",
            )
            .map_err(|e| ("forest.k".into(), e))?;
        }
        if forest.split_depth > 20 {
            return Err(("forest.split_depth".into(), "at most 20".into()));
        }
        Ok(())
    }
}

/// One `--set KEY=VALUE` of `vcp run` and `vcp submit`: a dotted key of the job file and the
/// TOML value it takes, as if the line `KEY = VALUE` had been written in the file.
#[derive(Debug, Clone, PartialEq)]
pub struct JobOverride {
    /// The key's parts (`task.visual-gridworld.photo` is three).
    key: Vec<String>,
    /// The value, typed as TOML types it.
    value: toml::Value,
}

impl JobOverride {
    /// The override of the job's root seed (`--seed N`; TOML integers are `i64`).
    pub fn seed(seed: i64) -> JobOverride {
        JobOverride {
            key: vec!["seed".into()],
            value: toml::Value::Integer(seed),
        }
    }

    /// Parses `KEY=VALUE`. The value is TOML (`2000`, `0.5`, `true`, `"text"`, `[1, 2]`); one
    /// that is not, such as `kite.png` whose quotes the shell removed, is taken as a string.
    pub fn parse(text: &str) -> Result<JobOverride, String> {
        let Some((key_text, value_text)) = text.split_once('=') else {
            return Err(format!(
                "KEY=VALUE, such as rlvc.interactions=2000, not {text:?}"
            ));
        };
        let key_text = key_text.trim();
        let bad_key = || {
            format!(
                "a dotted key of the job file before '=', such as rlvc.interactions, not {key_text:?}"
            )
        };
        // The key as TOML reads it, so quoted parts work as in the file.
        let mut table: toml::Table = format!("{key_text} = 0").parse().map_err(|_| bad_key())?;
        let mut key = Vec::new();
        loop {
            let mut entries = std::mem::take(&mut table).into_iter();
            let (Some((part, value)), None) = (entries.next(), entries.next()) else {
                return Err(bad_key());
            };
            key.push(part);
            match value {
                toml::Value::Table(inner) => table = inner,
                _ => break,
            }
        }
        let value = match format!("value = {value_text}").parse::<toml::Table>() {
            Ok(mut parsed) if parsed.len() == 1 => parsed.remove("value"),
            _ => None,
        }
        .unwrap_or_else(|| toml::Value::String(value_text.trim().to_owned()));
        Ok(JobOverride { key, value })
    }

    /// The key as the user wrote it, dotted.
    fn key_text(&self) -> String {
        self.key.join(".")
    }

    /// Sets the value in the job's table, making the tables on its way.
    fn apply(&self, job: &mut toml::Table) -> Result<(), (String, String)> {
        // `parse` and `seed` never make an empty key.
        let (last, parents) = self.key.split_last().expect("a key has a part");
        let mut table = job;
        for (depth, part) in parents.iter().enumerate() {
            let entry = table
                .entry(part.clone())
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            match entry {
                toml::Value::Table(inner) => table = inner,
                other => {
                    return Err((
                        parents[..=depth].join("."),
                        format!(
                            "a table to hold `{}` (--set), but it is {} {}",
                            self.key_text(),
                            article(other.type_str()),
                            other.type_str()
                        ),
                    ));
                }
            }
        }
        table.insert(last.clone(), self.value.clone());
        Ok(())
    }
}

fn article(word: &str) -> &'static str {
    if word.starts_with(['a', 'e', 'i', 'o', 'u']) {
        "an"
    } else {
        "a"
    }
}

/// Reads, parses and validates a job file of any kind.
pub fn load_job_spec(path: &Path) -> Result<JobSpec, JobError> {
    load_job_with_overrides(path, &[]).map(|loaded| loaded.spec)
}

/// A job file as `vcp run` and `vcp submit` take it: parsed with the command line's overrides.
#[derive(Debug)]
pub struct LoadedJob {
    /// The parsed, validated job.
    pub spec: JobSpec,
    /// The job's text with the overrides in: what a run directory keeps as `job.toml` (the
    /// file's own text, comments and all, when there is none).
    pub text: String,
}

/// Reads a job file, applies `overrides` in order to its TOML, then parses and validates the
/// result as a job file: an override meets the same checks and messages as the file's keys.
pub fn load_job_with_overrides(
    path: &Path,
    overrides: &[JobOverride],
) -> Result<LoadedJob, JobError> {
    let text = vcp_shared::job::read_job_text(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    if overrides.is_empty() {
        let spec = parse_job_spec(&text, path, base)?;
        return Ok(LoadedJob { spec, text });
    }
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| JobError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    for change in overrides {
        change
            .apply(&mut table)
            .map_err(|(key, expected)| JobError::Invalid {
                path: path.to_owned(),
                key,
                expected,
            })?;
    }
    let settings: Vec<String> = overrides.iter().map(JobOverride::key_text).collect();
    let settings = settings.join(", ");
    let body = toml::to_string(&table).map_err(|e| JobError::Parse {
        path: path.to_owned(),
        message: format!("cannot write the job back with the overrides of {settings}: {e}"),
    })?;
    let changed = format!(
        "# {} with {settings} set on the command line\n{body}",
        path.display()
    );
    // Messages quote lines of the changed text, not of the file: say so in the name.
    let named = PathBuf::from(format!("{} (with {settings} set)", path.display()));
    let spec = parse_job_spec(&changed, &named, base)?;
    Ok(LoadedJob {
        spec,
        text: changed,
    })
}

#[derive(Deserialize)]
struct KindOnly {
    kind: Option<toml::Value>,
}

/// Parses and validates job text of any kind; `path` names it in messages, `base` resolves
/// the files it refers to.
pub fn parse_job_spec(text: &str, path: &Path, base: &Path) -> Result<JobSpec, JobError> {
    parse_job_spec_with_files(text, path, JobFiles::Dir(base))
}

/// Parses and validates a job that came over the network: it must carry the content of every
/// file it needs, and a path in it (absolute, relative or `..`) is refused, naming the key.
pub fn parse_submitted_job_spec(text: &str, path: &Path) -> Result<JobSpec, JobError> {
    parse_job_spec_with_files(text, path, JobFiles::Embedded)
}

fn parse_job_spec_with_files(
    text: &str,
    path: &Path,
    files: JobFiles,
) -> Result<JobSpec, JobError> {
    let parse_error = |message: String| JobError::Parse {
        path: path.to_owned(),
        message,
    };
    let header: KindOnly = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
    let is_extra_trees = matches!(&header.kind, Some(toml::Value::String(k)) if k == "extra-trees");
    if !is_extra_trees {
        // Every other kind (and every error about `kind`) is vcp_shared's.
        return vcp_shared::job::parse_job_with_files(text, path, files)
            .map(JobSpec::Shared)
            .map_err(|error| mention_extra_trees(error, path));
    }
    let mut job: ExtraTreesJob = toml::from_str(text).map_err(|e| parse_error(e.to_string()))?;
    let invalid = |(key, expected): (String, String)| JobError::Invalid {
        path: path.to_owned(),
        key,
        expected,
    };
    job.resolve_and_validate(files).map_err(invalid)?;
    vcp_shared::job::validate_name(&job.name)
        .map_err(|expected| invalid(("name".into(), expected)))?;
    Ok(JobSpec::ExtraTrees(job))
}

/// vcp_shared's list of kinds does not know `extra-trees`: add it to the message.
fn mention_extra_trees(error: JobError, path: &Path) -> JobError {
    match error {
        JobError::Invalid { key, expected, .. } if key == "kind" => JobError::Invalid {
            path: path.to_owned(),
            key,
            expected: format!("{expected} (or \"extra-trees\")"),
        },
        other => other,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FOREST: &str = r#"
name = "forest"
kind = "extra-trees"
seed = 3

[data.synthetic]
generator = "friedman1"
rows = 50

[forest]
n_trees = 4
"#;

    #[test]
    fn an_extra_trees_job_round_trips_through_its_resolved_form() {
        let job = parse_job_spec(FOREST, Path::new("f.toml"), Path::new(".")).unwrap();
        let resolved = job.to_resolved_toml().unwrap();
        let again = parse_job_spec(&resolved, Path::new("r.toml"), Path::new("/nonexistent"));
        assert_eq!(again.unwrap(), job);
    }

    #[test]
    fn a_q_learning_job_round_trips_through_its_resolved_form() {
        let example =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/gridworld-q-learning.toml");
        let job = load_job_with_overrides(&example, &[]).unwrap().spec;
        let resolved = job.to_resolved_toml().unwrap();
        let again = parse_job_spec(&resolved, Path::new("r.toml"), Path::new("/nonexistent"));
        assert_eq!(again.unwrap(), job);
    }

    #[test]
    fn an_override_is_typed_as_toml_types_the_value() {
        let set = |text| JobOverride::parse(text).unwrap();
        assert_eq!(
            set("rlvc.interactions=2000").value,
            toml::Value::Integer(2000)
        );
        assert_eq!(set("rlvc.discount = 0.5").value, toml::Value::Float(0.5));
        assert_eq!(set("x=\"2000\"").value, toml::Value::String("2000".into()));
        let photo = set("task.visual-gridworld.photo=kite.png");
        assert_eq!(photo.key, ["task", "visual-gridworld", "photo"]);
        assert_eq!(photo.value, toml::Value::String("kite.png".into()));
        assert_eq!(
            set("name = my run").value,
            toml::Value::String("my run".into())
        );
        // A quoted part of a key may hold a dot, as in the file.
        assert_eq!(set("a.\"b.c\"=1").key, ["a", "b.c"]);
        // A value cannot smuggle in a second key: it is taken as a string.
        assert_eq!(
            set("seed=1\nname = \"x\"").value,
            toml::Value::String("1\nname = \"x\"".into())
        );
        for bad in ["rlvc.interactions", "=3", "a..b=1", "a b=1"] {
            assert!(JobOverride::parse(bad).is_err(), "{bad:?} was accepted");
        }
    }

    #[test]
    fn overrides_go_through_the_job_files_checks() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("forest.toml");
        std::fs::write(&file, FOREST).unwrap();
        let set = |text| JobOverride::parse(text).unwrap();
        let loaded = load_job_with_overrides(
            &file,
            &[
                set("forest.n_trees=7"),
                set("forest.max_depth=3"),
                JobOverride::seed(9),
            ],
        )
        .unwrap();
        let JobSpec::ExtraTrees(job) = &loaded.spec else {
            panic!("not an extra-trees job")
        };
        assert_eq!(
            (job.forest.n_trees, job.forest.max_depth, job.seed),
            (7, Some(3), 9)
        );
        // The changed text is itself the job: a run directory's job.toml.
        let again = parse_job_spec(&loaded.text, Path::new("job.toml"), dir.path()).unwrap();
        assert_eq!(again, loaded.spec);

        let error = |text| {
            load_job_with_overrides(&file, &[set(text)])
                .unwrap_err()
                .to_string()
        };
        let unknown = error("forest.n_tree=7");
        assert!(
            unknown.contains("n_tree") && unknown.contains("forest.n_tree set"),
            "{unknown}"
        );
        let wrong_type = error("forest.n_trees=many");
        assert!(
            wrong_type.contains("\"many\"") && wrong_type.contains("invalid type"),
            "{wrong_type}"
        );
        let out_of_range = error("forest.split_depth=99");
        assert!(
            out_of_range.contains("`forest.split_depth`"),
            "{out_of_range}"
        );
        let through_a_value = error("seed.low=1");
        assert!(
            through_a_value.contains("`seed`") && through_a_value.contains("an integer"),
            "{through_a_value}"
        );
    }

    #[test]
    fn a_bad_forest_key_is_named() {
        let text = FOREST.replace("n_trees = 4", "n_tree = 4");
        let error = parse_job_spec(&text, Path::new("f.toml"), Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(error.contains("n_tree"), "{error}");
        let text = FOREST.replace("n_trees = 4", "n_min = 1");
        let error = parse_job_spec(&text, Path::new("f.toml"), Path::new("."))
            .unwrap_err()
            .to_string();
        assert!(error.contains("n_min"), "{error}");
    }
}
