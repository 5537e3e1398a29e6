//! The output directory of a run: created fresh, never overwriting an earlier run's files.

use anyhow::Context;
use std::path::{Path, PathBuf};

/// A directory that holds one run's outputs.
pub struct RunDir {
    path: PathBuf,
}

impl RunDir {
    /// `runs/<job-name>-<UTC timestamp>`.
    pub fn default_path(job_name: &str) -> PathBuf {
        let stamp = jiff::Timestamp::now().strftime("%Y%m%d-%H%M%S").to_string();
        PathBuf::from("runs").join(format!("{job_name}-{stamp}"))
    }

    /// Creates `path` (and its parents); refuses a directory that already holds files.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        if path.exists() {
            let mut entries = std::fs::read_dir(path).with_context(|| {
                format!("output path {} is not a readable directory", path.display())
            })?;
            if entries.next().is_some() {
                anyhow::bail!(
                    "output directory {} already holds files; choose another --out or remove it",
                    path.display()
                );
            }
        }
        std::fs::create_dir_all(path)
            .with_context(|| format!("cannot create output directory {}", path.display()))?;
        Ok(RunDir {
            path: path.to_owned(),
        })
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one output file atomically (temporary file, then rename).
    pub fn write(&self, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
        let target = self.path.join(name);
        let partial = self.path.join(format!(".{name}.partial"));
        std::fs::write(&partial, bytes)
            .with_context(|| format!("cannot write {}", partial.display()))?;
        std::fs::rename(&partial, &target)
            .with_context(|| format!("cannot write {}", target.display()))?;
        Ok(())
    }
}
