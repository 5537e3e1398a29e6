//! A blob's name and the list its pieces are checked against.
//!
//! A blob is cut into pieces of [`PIECE_BYTES`] (the last one shorter), each named by its BLAKE3
//! hash; its [`Manifest`] (total length, piece length, piece hashes, like a torrent's info
//! dictionary) is hashed again to give the blob's id, [`BlobId`]. So pieces can move between any
//! nodes by hash, and a receiver verifies each one ([`Manifest::verify_piece`]) before using it.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::Range;

/// Bytes of every piece but the last (1 MiB).
pub const PIECE_BYTES: u32 = 1 << 20;
/// The largest blob a node builds or accepts (4 GiB).
pub const MAX_BLOB_BYTES: u64 = 4 << 30;
/// The smallest piece length a manifest may declare (BitTorrent's block size).
pub const MIN_PIECE_BYTES: u32 = 16 * 1024;
/// The smallest and largest piece length a manifest may declare.
pub const PIECE_BYTES_RANGE: std::ops::RangeInclusive<u32> = MIN_PIECE_BYTES..=(16 << 20);

/// A blob's name: BLAKE3 (derive-key `"vcp manifest v1"`) of its manifest.
#[derive(Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct BlobId(pub [u8; 32]);

impl BlobId {
    /// Reads an id from the wire: exactly 32 bytes.
    pub fn from_slice(bytes: &[u8]) -> Option<BlobId> {
        <[u8; 32]>::try_from(bytes).ok().map(BlobId)
    }
}

impl fmt::Display for BlobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // 16 hex digits name a blob in messages well enough.
        for byte in &self.0[..8] {
            write!(f, "{byte:02x}")?;
        }
        Ok(())
    }
}

impl fmt::Debug for BlobId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "BlobId({self})")
    }
}

/// What is wrong with a manifest, a piece or a blob's bytes.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BlobError {
    /// The manifest is inconsistent or out of bounds.
    #[error("invalid manifest: {0}")]
    Manifest(String),
    /// A piece does not match its manifest entry (size or hash).
    #[error("piece {index} of blob {blob} is corrupt: {reason}")]
    Piece {
        /// The blob.
        blob: BlobId,
        /// Which piece.
        index: u32,
        /// Size or hash.
        reason: String,
    },
    /// The blob's bytes do not decode as the expected value.
    #[error("blob {blob} does not decode: {reason}")]
    Decode {
        /// The blob.
        blob: BlobId,
        /// postcard's message.
        reason: String,
    },
}

/// The list of a blob's piece hashes and its length: what a receiver checks pieces against.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Manifest {
    /// Bytes of the whole blob.
    pub total_len: u64,
    /// Bytes of every piece but the last.
    pub piece_len: u32,
    /// BLAKE3 of each piece, in order.
    pub pieces: Vec<[u8; 32]>,
}

impl Manifest {
    /// Cuts `bytes` into pieces of `piece_len` bytes and hashes each (in parallel: a model
    /// of hundreds of megabytes is hashed while the cluster waits for it).
    pub fn split(bytes: &[u8], piece_len: u32) -> Manifest {
        use rayon::prelude::*;
        Manifest {
            total_len: bytes.len() as u64,
            piece_len,
            pieces: bytes
                .par_chunks(piece_len.max(1) as usize)
                .map(|piece| *blake3::hash(piece).as_bytes())
                .collect(),
        }
    }

    /// The blob's id: the hash of this manifest.
    pub fn id(&self) -> BlobId {
        let mut hasher = blake3::Hasher::new_derive_key("vcp manifest v1");
        hasher.update(&self.total_len.to_le_bytes());
        hasher.update(&self.piece_len.to_le_bytes());
        hasher.update(&(self.pieces.len() as u64).to_le_bytes());
        for piece in &self.pieces {
            hasher.update(piece);
        }
        BlobId(*hasher.finalize().as_bytes())
    }

    /// Checks that the piece count matches the lengths and that every bound holds; run on any
    /// manifest that arrives from the network.
    pub fn check(&self) -> Result<(), BlobError> {
        let invalid = |message: String| Err(BlobError::Manifest(message));
        if !PIECE_BYTES_RANGE.contains(&self.piece_len) || !self.piece_len.is_power_of_two() {
            return invalid(format!(
                "piece length {} is not a power of two between {} and {}",
                self.piece_len,
                PIECE_BYTES_RANGE.start(),
                PIECE_BYTES_RANGE.end()
            ));
        }
        if self.total_len > MAX_BLOB_BYTES {
            return invalid(format!(
                "{} bytes is more than the {MAX_BLOB_BYTES}-byte limit",
                self.total_len
            ));
        }
        let expected = self.total_len.div_ceil(u64::from(self.piece_len));
        if self.pieces.len() as u64 != expected {
            return invalid(format!(
                "{} piece hashes for {} bytes in pieces of {} (expected {expected})",
                self.pieces.len(),
                self.total_len,
                self.piece_len
            ));
        }
        Ok(())
    }

    /// How many pieces the blob has.
    pub fn piece_count(&self) -> u32 {
        self.pieces.len() as u32
    }

    /// The byte range of piece `index` within the blob (`None` past the last piece).
    pub fn piece_range(&self, index: u32) -> Option<Range<usize>> {
        if index as usize >= self.pieces.len() {
            return None;
        }
        let start = u64::from(index) * u64::from(self.piece_len);
        let end = (start + u64::from(self.piece_len)).min(self.total_len);
        Some(start as usize..end as usize)
    }

    /// Checks one received piece: its index, its size and its hash.
    pub fn verify_piece(&self, index: u32, bytes: &[u8]) -> Result<(), BlobError> {
        let corrupt = |reason: String| BlobError::Piece {
            blob: self.id(),
            index,
            reason,
        };
        let range = self.piece_range(index).ok_or_else(|| {
            corrupt(format!(
                "there is no such piece (the blob has {})",
                self.pieces.len()
            ))
        })?;
        if bytes.len() != range.len() {
            return Err(corrupt(format!(
                "{} bytes, expected {}",
                bytes.len(),
                range.len()
            )));
        }
        if blake3::hash(bytes).as_bytes() != &self.pieces[index as usize] {
            return Err(corrupt("its BLAKE3 hash is not the manifest's".into()));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::blob::sample_bytes as bytes;

    #[test]
    fn inconsistent_manifests_are_refused_and_ids_cover_every_field() {
        let good = Manifest::split(&bytes(40_000), 16 * 1024);
        let mut missing = good.clone();
        missing.pieces.pop();
        assert!(missing.check().is_err());
        let mut odd = good.clone();
        odd.piece_len = 20_000;
        assert!(odd.check().is_err());
        let mut huge = good.clone();
        huge.total_len = MAX_BLOB_BYTES + 1;
        assert!(huge.check().is_err());
        let mut longer = good.clone();
        longer.total_len += 1;
        assert_ne!(longer.id(), good.id());
        let mut other = good.clone();
        other.pieces[0][0] ^= 1;
        assert_ne!(other.id(), good.id());
    }
}
