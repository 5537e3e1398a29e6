//! Large task inputs as content-addressed blobs cut into pieces (the design's "Data" section).
//!
//! Many tasks of a batch read the same large input: every tree task of a forest reads the whole
//! learning set. Such a field is a [`Shared<T>`] (an `Arc<T>` for the code that uses it), which
//! travels as a [`Blob`] named by the hash of its [`Manifest`]. Three parts:
//! - `manifest`: a blob's id, its pieces and how a receiver checks them;
//! - `cache`: a blob's bytes and the value decoded from them, decoded once;
//! - `shared`: `Shared<T>`, and the encode and decode that turn it into a blob reference.

mod cache;
mod manifest;
mod shared;

pub use cache::Blob;
pub use manifest::{
    BlobError, BlobId, MAX_BLOB_BYTES, MIN_PIECE_BYTES, Manifest, PIECE_BYTES, PIECE_BYTES_RANGE,
};
pub use shared::{INLINE_LIMIT, Shared};
pub(super) use shared::{decode_with_blobs, encode_with_blobs};

/// Deterministic bytes for the tests of the blob modules.
#[cfg(test)]
fn sample_bytes(n: usize) -> Vec<u8> {
    (0..n).map(|i| (i * 31 % 251) as u8).collect()
}
