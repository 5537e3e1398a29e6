//! The output directory of a run: created fresh, never overwriting an earlier run's files.

use anyhow::Context;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where a coordinator's run directory sends the files given to [`RunDir::write`].
pub trait FileSink: Send + Sync {
    /// Takes one output file (a later file of the same name replaces it).
    fn put(&self, name: &str, bytes: Vec<u8>) -> anyhow::Result<()>;

    /// Starts one output file written piece by piece ([`RunDir::create_file`]).
    fn create(&self, name: &str) -> anyhow::Result<Box<dyn OutputFile>>;
}

/// One output file written piece by piece ([`RunDir::create_file`]): each piece goes out as it
/// comes (to disk, or to the artefact store, hashed on the way), so a large file is written
/// while the run goes on; the file exists under its name only after
/// [`OutputFile::finish`], and one dropped unfinished is no output at all.
pub trait OutputFile: Send {
    /// Appends `bytes` to the file.
    fn append(&mut self, bytes: Vec<u8>) -> anyhow::Result<()>;

    /// Completes the file.
    fn finish(self: Box<Self>) -> anyhow::Result<()>;
}

/// An [`OutputFile`] in a plain directory: a temporary file renamed on completion.
struct LocalFile {
    partial: PathBuf,
    target: PathBuf,
    file: std::io::BufWriter<std::fs::File>,
}

impl OutputFile for LocalFile {
    fn append(&mut self, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.file
            .write_all(&bytes)
            .with_context(|| format!("cannot write {}", self.partial.display()))
    }

    fn finish(mut self: Box<Self>) -> anyhow::Result<()> {
        self.file
            .flush()
            .with_context(|| format!("cannot write {}", self.partial.display()))?;
        std::fs::rename(&self.partial, &self.target)
            .with_context(|| format!("cannot write {}", self.target.display()))
    }
}

impl Drop for LocalFile {
    /// An unfinished file leaves nothing behind (after `finish`, there is nothing to remove).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.partial);
    }
}

/// A directory that holds one run's outputs.
///
/// A coordinator's driver runs with a run directory that has a [`FileSink`]: the files given
/// to [`RunDir::write`] and [`RunDir::create_file`] go straight to the artefact store (so a
/// model file is written once, durably, not to a scratch file first, and while the driver goes
/// on); files that renderers write into [`RunDir::path`] (images) are on disk as usual.
pub struct RunDir {
    path: PathBuf,
    sink: Option<Arc<dyn FileSink>>,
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
            sink: None,
        })
    }

    /// Like [`RunDir::create`], but [`RunDir::write`] hands the files to `sink`.
    pub fn create_with_sink(path: &Path, sink: Arc<dyn FileSink>) -> anyhow::Result<Self> {
        let mut dir = Self::create(path)?;
        dir.sink = Some(sink);
        Ok(dir)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes one output file atomically (temporary file, then rename), or hands it to the
    /// directory's sink.
    pub fn write(&self, name: &str, bytes: &[u8]) -> anyhow::Result<()> {
        if let Some(sink) = &self.sink {
            return sink.put(name, bytes.to_vec());
        }
        let (target, partial) = self.target_and_partial(name);
        std::fs::write(&partial, bytes)
            .with_context(|| format!("cannot write {}", partial.display()))?;
        std::fs::rename(&partial, &target)
            .with_context(|| format!("cannot write {}", target.display()))?;
        Ok(())
    }

    /// Where file `name` goes, and the temporary file it is written to first (hidden, so
    /// nothing picks up a half-written file).
    fn target_and_partial(&self, name: &str) -> (PathBuf, PathBuf) {
        (
            self.path.join(name),
            self.path.join(format!(".{name}.partial")),
        )
    }

    /// Starts the output file `name`, to be written piece by piece (see [`OutputFile`]).
    pub fn create_file(&self, name: &str) -> anyhow::Result<Box<dyn OutputFile>> {
        if let Some(sink) = &self.sink {
            return sink.create(name);
        }
        let (target, partial) = self.target_and_partial(name);
        let file = std::fs::File::create(&partial)
            .with_context(|| format!("cannot create {}", partial.display()))?;
        Ok(Box::new(LocalFile {
            partial,
            target,
            file: std::io::BufWriter::with_capacity(1 << 20, file),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_file_written_piece_by_piece_exists_only_once_finished() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(&dir.path().join("run")).unwrap();
        let mut file = run.create_file("model.bin").unwrap();
        file.append(b"head ".to_vec()).unwrap();
        file.append(b"tail".to_vec()).unwrap();
        assert!(!run.path().join("model.bin").exists());
        file.finish().unwrap();
        assert_eq!(
            std::fs::read(run.path().join("model.bin")).unwrap(),
            b"head tail"
        );
        // Dropped unfinished: no file, no temporary file.
        let mut file = run.create_file("other.bin").unwrap();
        file.append(b"half".to_vec()).unwrap();
        drop(file);
        let names: Vec<_> = std::fs::read_dir(run.path())
            .unwrap()
            .map(|e| e.unwrap().file_name())
            .collect();
        assert_eq!(names, vec![std::ffi::OsString::from("model.bin")]);
    }
}
