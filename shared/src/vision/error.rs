//! The one error type of [`crate::vision`]: what can go wrong when reading images or features.

use std::path::PathBuf;

/// Why an image or a feature file could not be used. Every variant about a file names its path,
/// so a user who mistyped a job file sees which image is at fault.
#[derive(Debug, thiserror::Error)]
pub enum VisionError {
    /// The file could not be read at all (missing, unreadable, a directory...).
    #[error("cannot read image {path}: {source}")]
    Read {
        /// The file that was asked for.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// The bytes are not a PNG or JPEG image, or the image is truncated or corrupt.
    #[error("cannot decode image {path}: {reason}")]
    Decode {
        /// The file (or a label for in-memory bytes) that failed to decode.
        path: PathBuf,
        /// The decoder's explanation.
        reason: String,
    },
    /// The image decoded but has no pixels, or more than vcp will process.
    #[error(
        "image {path} has unusable dimensions {width}x{height}: vcp decodes images of 1 to \
         {side} pixels a side and at most {mpx} Mpx",
        side = crate::limits::MAX_IMAGE_SIDE,
        mpx = crate::limits::MAX_IMAGE_PIXELS >> 20
    )]
    Dimensions {
        /// The offending image.
        path: PathBuf,
        /// Its width in pixels.
        width: u32,
        /// Its height in pixels.
        height: u32,
    },
    /// An on-disk feature cache entry could not be written.
    #[error("cannot write feature cache entry {path}: {source}")]
    CacheWrite {
        /// The cache file.
        path: PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Descriptors of different dimensions were mixed in one set or query.
    #[error("descriptor dimension mismatch: expected {expected}, got {got}")]
    DimensionMismatch {
        /// The dimension of the set.
        expected: usize,
        /// The dimension that was offered.
        got: usize,
    },
    /// Drawn keypoints could not be encoded or written.
    #[error("cannot write image {path}: {reason}")]
    Write {
        /// The output file.
        path: PathBuf,
        /// The encoder's explanation.
        reason: String,
    },
}
