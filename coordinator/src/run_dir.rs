//! The output directory of a run: created fresh, never overwriting an earlier run's files.

use anyhow::Context;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// A directory that holds one run's outputs.
///
/// A coordinator's driver runs with a *holding* run directory: the files given to
/// [`RunDir::write`] stay in memory until the coordinator stores them as artefacts (so a model
/// file is written once, durably, not to a scratch file first); files that renderers write
/// into [`RunDir::path`] (images) are on disk as usual.
pub struct RunDir {
    path: PathBuf,
    held: Option<Mutex<BTreeMap<String, Vec<u8>>>>,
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
            held: None,
        })
    }

    /// Like [`RunDir::create`], but [`RunDir::write`] keeps the files in memory, for
    /// [`RunDir::take_held`].
    pub fn create_holding(path: &Path) -> anyhow::Result<Self> {
        let mut dir = Self::create(path)?;
        dir.held = Some(Mutex::new(BTreeMap::new()));
        Ok(dir)
    }

    /// The files written with [`RunDir::write`] to a holding directory, by name (none for a
    /// plain one); they are not held any more.
    pub fn take_held(&self) -> BTreeMap<String, Vec<u8>> {
        match &self.held {
            Some(held) => std::mem::take(&mut *held.lock().unwrap_or_else(|p| p.into_inner())),
            None => BTreeMap::new(),
        }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one output file atomically (temporary file, then rename), or holds it in memory
    /// (a holding directory).
    pub fn write(&self, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
        if let Some(held) = &self.held {
            held.lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert(name.to_owned(), bytes.to_vec());
            return Ok(());
        }
        let target = self.path.join(name);
        let partial = self.path.join(format!(".{name}.partial"));
        std::fs::write(&partial, bytes)
            .with_context(|| format!("cannot write {}", partial.display()))?;
        std::fs::rename(&partial, &target)
            .with_context(|| format!("cannot write {}", target.display()))?;
        Ok(())
    }
}
