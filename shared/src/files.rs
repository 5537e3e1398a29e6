//! Where the files a job names (a layout, a photograph, a CSV) are read from: the one place
//! a job's path becomes bytes.
//!
//! On the user's machine paths are relative to the job file's folder. A job submitted to a
//! coordinator arrives with every file's content inside it ([`JobFiles::Embedded`]): there a
//! path reads nothing, since `Path::join` with an absolute path (or `..`) would otherwise
//! reach any file of the coordinator's disk.

use std::path::{Path, PathBuf};

/// Where a job's files come from.
#[derive(Debug, Clone, Copy)]
pub enum JobFiles<'a> {
    /// Paths relative to this folder (the job file's).
    Dir(&'a Path),
    /// Nowhere: the job must carry the content of every file it needs (a submitted job).
    Embedded,
}

impl<'a> From<&'a Path> for JobFiles<'a> {
    fn from(dir: &'a Path) -> Self {
        JobFiles::Dir(dir)
    }
}

/// A file a job names that could not be read. Its `Display` is what the job file's key expected
/// (the text after "expected" in a [`crate::job::JobError::Invalid`]).
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// A submitted job named a path instead of carrying the file's content.
    #[error(
        "no file path in a submitted job (`vcp submit` reads every file into the job it sends), \
         but found {:?}",
        .name.display().to_string()
    )]
    InSubmittedJob {
        /// The path the job named.
        name: PathBuf,
    },
    /// The file is missing, unreadable or larger than its bound.
    #[error("a readable file, but {}: {error}", .path.display())]
    Unreadable {
        /// The path, joined to the job file's folder.
        path: PathBuf,
        /// Why.
        error: std::io::Error,
    },
    /// The file should be text and is not UTF-8.
    #[error("a UTF-8 text file, but {} is not one", .path.display())]
    NotUtf8 {
        /// The path, joined to the job file's folder.
        path: PathBuf,
    },
}

impl JobFiles<'_> {
    /// The bytes of the file `name`, at most `max` of them (`crate::limits` has one bound per
    /// kind of file: `/dev/zero` is a "file" too); the error says what was expected and why it
    /// failed.
    pub fn read(&self, name: &Path, max: u64) -> Result<Vec<u8>, FileError> {
        let path = self.path(name)?;
        crate::limits::read_bounded(&path, max)
            .map_err(|error| FileError::Unreadable { path, error })
    }

    /// The file `name` as UTF-8 text, at most `max` bytes of it.
    pub fn read_to_string(&self, name: &Path, max: u64) -> Result<String, FileError> {
        let bytes = self.read(name, max)?;
        String::from_utf8(bytes).map_err(|_| FileError::NotUtf8 {
            path: self.path(name).unwrap_or_else(|_| name.to_owned()),
        })
    }

    /// Where `name` is read from; none in a submitted job.
    fn path(&self, name: &Path) -> Result<PathBuf, FileError> {
        match self {
            JobFiles::Dir(dir) => Ok(dir.join(name)),
            JobFiles::Embedded => Err(FileError::InSubmittedJob {
                name: name.to_owned(),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_submitted_job_reads_no_path_at_all() {
        for name in ["/etc/passwd", "../../etc/passwd", "layout.txt", "/dev/zero"] {
            let error = JobFiles::Embedded
                .read(Path::new(name), 1 << 20)
                .unwrap_err()
                .to_string();
            assert!(error.contains("no file path in a submitted job"), "{error}");
            assert!(error.contains(name), "{error}");
        }
    }

    #[test]
    fn a_local_job_reads_relative_to_its_folder_and_a_device_is_bounded() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join("a.txt"), "hello").unwrap();
        let files = JobFiles::Dir(dir.path());
        assert_eq!(
            files.read_to_string(Path::new("a.txt"), 10).unwrap(),
            "hello"
        );
        let missing = files.read(Path::new("b.txt"), 10).unwrap_err().to_string();
        assert!(missing.contains("b.txt"), "{missing}");
        if Path::new("/dev/zero").exists() {
            let error = files
                .read(Path::new("/dev/zero"), 1 << 20)
                .unwrap_err()
                .to_string();
            assert!(error.contains("larger than 1 MiB"), "{error}");
        }
    }
}
