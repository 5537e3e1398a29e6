//! Job files as the `vcp` command reads them: `--set KEY=VALUE` overrides applied to the
//! file's TOML, then parsed and validated by [`vcp_core::job`], which knows every job kind.

use std::path::{Path, PathBuf};
use vcp_core::job::{Job, JobError, parse_job};
use vcp_core::param_error::ParamError;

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
    fn apply(&self, job: &mut toml::Table) -> Result<(), ParamError> {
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
                    return Err(ParamError::new(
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

/// A job file as `vcp run` and `vcp submit` take it: parsed with the command line's overrides.
#[derive(Debug)]
pub struct LoadedJob {
    /// The parsed, validated job.
    pub spec: Job,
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
    let text = vcp_core::job::read_job_text(path)?;
    let base = path.parent().unwrap_or(Path::new("."));
    if overrides.is_empty() {
        let spec = parse_job(&text, path, base)?;
        return Ok(LoadedJob { spec, text });
    }
    let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| JobError::Parse {
        path: path.to_owned(),
        message: e.to_string(),
    })?;
    for change in overrides {
        change
            .apply(&mut table)
            .map_err(|error| JobError::invalid(path, error))?;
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
    let spec = parse_job(&changed, &named, base)?;
    Ok(LoadedJob {
        spec,
        text: changed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An extra-trees example, whose CSV is read relative to the examples' folder.
    fn iris() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/iris-species.toml")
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
        let file = iris();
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
        let Job::ExtraTrees(job) = &loaded.spec else {
            panic!("not an extra-trees job")
        };
        assert_eq!(
            (job.forest.n_trees, job.forest.max_depth, job.seed),
            (7, Some(3), 9)
        );
        // The changed text is itself the job: a run directory's job.toml.
        let examples = file.parent().unwrap();
        let again = parse_job(&loaded.text, Path::new("job.toml"), examples).unwrap();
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
}
