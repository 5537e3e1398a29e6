//! The bounds on every count and size a job file, a model file or an image may ask for: one
//! home, so that `vcp run`, `vcp submit` and a coordinator's `SubmitJob` (which all read jobs
//! through [`crate::job::parse_job`]) refuse the same jobs, and the README can list them.
//!
//! Each bound is generous for the thesis's tasks (every example stays well inside them) but
//! keeps one job from exhausting a machine by one allocation or from running on for ever: a job
//! within all of them never asks for a single buffer beyond a few GiB. A refusal names the key,
//! the value, the bound and why it exists ([`at_most`]).

use crate::param_error::ParamError;
use std::io::Read;
use std::path::Path;

/// Training episodes of Q-learning: each one keeps a summary for the learning curve.
pub const MAX_EPISODES: u64 = 10_000_000;
/// Evaluation (and V-API selection) episodes: each one keeps its outcome for the report.
pub const MAX_EVALUATION_EPISODES: u64 = 1_000_000;
/// Step cap of any episode (training, exploration, evaluation): the thesis's tasks end in
/// hundreds of steps, and a longer cap only makes failing episodes run longer.
pub const MAX_EPISODE_STEPS: usize = 1_000_000;
/// Episodes × step cap of one loop: beyond this a job would run for days.
pub const MAX_TOTAL_STEPS: u64 = 10_000_000_000;
/// Interactions in one RLVC or V-API database: each one is kept in memory with its percept.
pub const MAX_INTERACTIONS: usize = 2_000_000;
/// RLVC refinement stages.
pub const MAX_STAGES: usize = 100_000;
/// RLVC visual classes: Q and the per-(class, action) sample lists grow with classes × actions.
pub const MAX_CLASSES: usize = 1_000_000;
/// Candidate features scored per (class, action), and per scoring task.
pub const MAX_CANDIDATES: usize = 1_000_000;
/// Trees of a forest (Extra-Trees jobs, V-API): each is one task and one section of the model.
pub const MAX_TREES: usize = 100_000;
/// V-API policy iterations and fitted backups per evaluation: each backup fits a forest per action.
pub const MAX_ITERATIONS: usize = 10_000;
/// Keypoints kept per image: descriptors are stored per percept (a SIFT row is 512 bytes).
pub const MAX_KEYPOINTS: usize = 100_000;
/// Octaves and intervals of the Gaussian pyramid: each level is a full-size copy of the image.
pub const MAX_SCALE_LEVELS: usize = 32;
/// Actions of a learned model (the thesis's tasks have two to four).
pub const MAX_ACTIONS: usize = 1_000_000;
/// Worker threads of `vcp run` and `vcp worker`: more than any machine's cores.
pub const MAX_THREADS: usize = 1024;
/// Observations `vcp render` samples (episodes × steps): each one is an image file written.
pub const MAX_RENDER_OBSERVATIONS: u64 = 100_000;
/// Random distractor bits of the binary gridworld's percepts.
pub const MAX_DISTRACTOR_BITS: usize = 1024;
/// Cells of a gridworld layout: the exact solver and the tabular learner keep arrays per cell.
pub const MAX_LAYOUT_CELLS: usize = 1_000_000;
/// Places of a campus task: each holds four views.
pub const MAX_PLACES: usize = 10_000;
/// Training or test views of each (place, heading) of a campus: all are drawn and held when the
/// task is built (256 views of 64 × 48 pixels are 2.3 MiB a pose).
pub const MAX_VIEWS_PER_POSE: usize = 256;
/// Pixel bytes of one set of a campus's views (places × 4 × views per pose × width × height ×
/// 3): every task built from the campus, each evaluation task's included, holds them.
pub const MAX_CAMPUS_VIEW_BYTES: u64 = 1024 * 1024 * 1024;
/// Side of an image a task shows (views, windows, rendered cars), in pixels.
pub const MAX_VIEW_SIDE: u32 = 1024;
/// Side of a photograph (decoded or resampled), in pixels.
pub const MAX_IMAGE_SIDE: u32 = 16_384;
/// Pixels of a photograph (decoded or resampled): 64 Mpx is 192 MiB of RGB and 256 MiB as grey
/// floats; checked from the header before anything is decoded (decompression bombs).
pub const MAX_IMAGE_PIXELS: u64 = 64 * 1024 * 1024;
/// Size of an image file.
pub const MAX_IMAGE_FILE_BYTES: u64 = 256 * 1024 * 1024;
/// Size of a job file (a resolved job carries its photos and CSV inline).
pub const MAX_JOB_FILE_BYTES: u64 = 1024 * 1024 * 1024;
/// Size of a gridworld layout file.
pub const MAX_LAYOUT_FILE_BYTES: u64 = 16 * 1024 * 1024;
/// Size of a CSV file.
pub const MAX_CSV_BYTES: u64 = 1024 * 1024 * 1024;
/// Columns of a CSV file.
pub const MAX_CSV_COLUMNS: usize = 100_000;
/// Cells (rows × attributes) of a learning set, read or generated: 200 MiB of `f32`, which
/// every tree task then reads.
pub const MAX_LEARNING_SET_CELLS: usize = 50_000_000;
/// Size of a model file (`model.json` or a forest file).
pub const MAX_MODEL_FILE_BYTES: u64 = 4 * 1024 * 1024 * 1024;

/// Why step caps are bounded.
pub const STEPS_WHY: &str =
    "the thesis's tasks end in hundreds of steps; a longer cap only lengthens failing episodes";
/// Why forests are bounded.
pub const TREES_WHY: &str = "each tree is one task and one section of the model";

/// Checks a loop of episodes: at least one episode and one step each, `(episodes, their
/// bound)`, the step cap, and the steps in all. `keys` name the episodes' and the step cap's
/// keys in messages.
pub fn check_episodes(
    keys: [&'static str; 2],
    (episodes, max_episodes): (u64, u64),
    max_steps: usize,
    why: &str,
) -> Result<(), ParamError> {
    if episodes == 0 {
        return Err(ParamError::new(keys[0], "at least 1"));
    }
    if max_steps == 0 {
        return Err(ParamError::new(keys[1], "at least 1"));
    }
    at_most(episodes, max_episodes, why).map_err(|e| ParamError::new(keys[0], e))?;
    at_most(max_steps, MAX_EPISODE_STEPS, STEPS_WHY).map_err(|e| ParamError::new(keys[1], e))?;
    let total = episodes.saturating_mul(max_steps as u64);
    if total > MAX_TOTAL_STEPS {
        return Err(ParamError::new(
            keys[1],
            format!(
                "{} × {} at most {MAX_TOTAL_STEPS} steps in all (beyond, the job would run for \
                 days), but it is {total}",
                keys[0], keys[1]
            ),
        ));
    }
    Ok(())
}

/// A side of an image a task shows: `min` to [`MAX_VIEW_SIDE`] pixels; `key` names it.
pub fn check_view_side(key: &'static str, side: u32, min: u32) -> Result<(), ParamError> {
    if (min..=MAX_VIEW_SIDE).contains(&side) {
        Ok(())
    } else {
        Err(ParamError::new(
            key,
            format!("a side between {min} and {MAX_VIEW_SIDE} pixels, not {side}"),
        ))
    }
}

/// Checks an interaction database's size and its episodes' step cap: at least 1 each, and bounded.
pub fn check_interactions(interactions: usize, max_episode_steps: usize) -> Result<(), ParamError> {
    if interactions == 0 {
        return Err(ParamError::new("interactions", "at least 1"));
    }
    if max_episode_steps == 0 {
        return Err(ParamError::new("max_episode_steps", "at least 1"));
    }
    at_most(
        interactions,
        MAX_INTERACTIONS,
        "each interaction is kept in memory with its percept",
    )
    .map_err(|e| ParamError::new("interactions", e))?;
    at_most(max_episode_steps, MAX_EPISODE_STEPS, STEPS_WHY)
        .map_err(|e| ParamError::new("max_episode_steps", e))
}

/// `--memory-mb 0`: a budget that would refuse every job.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("{flag} must be at least 1 (MiB)")]
pub struct ZeroBudget {
    /// The flag, e.g. `vcp run --memory-mb`.
    pub flag: &'static str,
}

/// A machine's memory budget: what `vcp run`, a coordinator (`SubmitJob`) and a worker check a
/// job's or a task's estimate against, and the flag that sets it (for messages).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MemoryBudget {
    /// Bytes.
    pub bytes: u64,
    /// The flag that sets it, e.g. `vcp run --memory-mb`.
    pub flag: &'static str,
}

impl MemoryBudget {
    /// `--memory-mb` of the command `flag` names: that many MiB, or [`default_memory_budget`];
    /// 0 is refused (it would refuse every job).
    pub fn from_flag(mb: Option<u64>, flag: &'static str) -> Result<MemoryBudget, ZeroBudget> {
        let bytes = match mb {
            None => default_memory_budget(),
            Some(0) => return Err(ZeroBudget { flag }),
            Some(mb) => mb.saturating_mul(1 << 20),
        };
        Ok(MemoryBudget { bytes, flag })
    }

    /// How a refusal names the budget: its size and the flag that sets it.
    pub fn describe(&self) -> String {
        format!(
            "the budget of {} MiB ({}, by default three quarters of the machine's memory)",
            self.bytes >> 20,
            self.flag
        )
    }
}

/// A buffer sized from input could not be allocated: a machine with more memory may succeed
/// (a retry elsewhere, not the input's fault).
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("cannot allocate {} for {what}: the machine is out of memory", human_size(*.bytes))]
pub struct OutOfMemory {
    /// What the buffer was for.
    pub what: String,
    /// Its size.
    pub bytes: u64,
}

/// A fallible `Vec::with_capacity` for allocations sized from input (a blob's length, a
/// learning set's rows): a failure is an error naming `what` and the size, not an abort of the
/// process that would take every other task and job with it.
pub fn try_vec_with_capacity<T>(n: usize, what: &str) -> Result<Vec<T>, OutOfMemory> {
    let mut vec = Vec::new();
    vec.try_reserve_exact(n).map_err(|_| OutOfMemory {
        what: what.to_owned(),
        bytes: (n as u64).saturating_mul(std::mem::size_of::<T>() as u64),
    })?;
    Ok(vec)
}

/// [`try_vec_with_capacity`] filled with `n` copies of `value` (a fallible `vec![value; n]`).
pub fn try_filled_vec<T: Clone>(n: usize, value: T, what: &str) -> Result<Vec<T>, OutOfMemory> {
    let mut vec = try_vec_with_capacity(n, what)?;
    vec.resize(n, value);
    Ok(vec)
}

/// A byte count for messages, rounded: "3.2 GiB", "48 MiB", "512 KiB".
pub fn human_size(n: u64) -> String {
    const KIB: f64 = 1024.0;
    let n = n as f64;
    if n >= KIB * KIB * KIB {
        format!("{:.1} GiB", n / (KIB * KIB * KIB))
    } else if n >= KIB * KIB {
        format!("{:.0} MiB", n / (KIB * KIB))
    } else if n >= KIB {
        format!("{:.0} KiB", n / KIB)
    } else {
        format!("{n} bytes")
    }
}

/// The memory a job may take by default: three quarters of the machine's (`MemTotal` of
/// `/proc/meminfo`), or 16 GiB where that cannot be read.
pub fn default_memory_budget() -> u64 {
    let total = std::fs::read_to_string("/proc/meminfo")
        .ok()
        .and_then(|text| {
            let line = text.lines().find(|l| l.starts_with("MemTotal:"))?;
            let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
            Some(kib * 1024)
        });
    total.map_or(16 << 30, |bytes| bytes / 4 * 3)
}

/// `Ok` when `value ≤ max`; otherwise what a job file's key expects, naming the value, the bound
/// and why it exists (the text after "expected" in a [`crate::job::JobError::Invalid`]).
pub fn at_most<T: PartialOrd + std::fmt::Display>(
    value: T,
    max: T,
    why: &str,
) -> Result<(), String> {
    if value <= max {
        Ok(())
    } else {
        Err(format!("at most {max} ({why}), but found {value}"))
    }
}

/// Reads at most `max` bytes of the file at `path`; a longer file (or a device such as
/// `/dev/zero`) is refused after `max + 1` bytes, never read whole. The error does not repeat
/// the path: callers name it.
pub fn read_bounded(path: &Path, max: u64) -> std::io::Result<Vec<u8>> {
    let mut bytes = Vec::new();
    std::fs::File::open(path)?
        .take(max.saturating_add(1))
        .read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "the file is larger than {}, the most vcp reads for it",
                human_bytes(max)
            ),
        ));
    }
    Ok(bytes)
}

/// [`read_bounded`] for text files: the error also says when the file is not UTF-8.
pub fn read_text_bounded(path: &Path, max: u64) -> std::io::Result<String> {
    String::from_utf8(read_bounded(path, max)?).map_err(|_| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            "the file is not UTF-8 text",
        )
    })
}

/// A byte count for messages: "64 MiB", "1 GiB", or bytes.
pub fn human_bytes(n: u64) -> String {
    const GIB: u64 = 1 << 30;
    const MIB: u64 = 1 << 20;
    if n >= GIB && n.is_multiple_of(GIB) {
        format!("{} GiB", n / GIB)
    } else if n >= MIB && n.is_multiple_of(MIB) {
        format!("{} MiB", n / MIB)
    } else {
        format!("{n} bytes")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_refusal_names_the_value_the_bound_and_why() {
        assert!(at_most(3u64, 3, "why").is_ok());
        let message = at_most(1_000_000_000_000u64, MAX_EPISODES, "a reason").unwrap_err();
        assert!(message.contains("1000000000000"), "{message}");
        assert!(message.contains(&MAX_EPISODES.to_string()), "{message}");
        assert!(message.contains("a reason"), "{message}");
    }

    #[test]
    fn a_bounded_read_stops_at_the_bound() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("f");
        std::fs::write(&path, b"0123456789").unwrap();
        assert_eq!(read_bounded(&path, 10).unwrap(), b"0123456789");
        let message = read_bounded(&path, 9).unwrap_err().to_string();
        assert!(message.contains("larger than 9 bytes"), "{message}");
        if Path::new("/dev/zero").exists() {
            let message = read_bounded(Path::new("/dev/zero"), 1 << 20).unwrap_err();
            assert!(
                message.to_string().contains("larger than 1 MiB"),
                "{message}"
            );
        }
        let missing = read_bounded(&dir.path().join("missing"), 10).unwrap_err();
        assert_eq!(missing.kind(), std::io::ErrorKind::NotFound);
    }
}
