//! Large task inputs as content-addressed blobs cut into pieces (the design's "Data" section).
//!
//! Many tasks of a batch read the same large input: every tree task of a forest reads the whole
//! learning set. Such a field is a [`Shared<T>`] (an `Arc<T>` for the code that uses it). When a
//! task is encoded for the wire ([`super::EncodedTask::encode`]), a `Shared` value of at least
//! [`INLINE_LIMIT`] bytes is written **once** as a [`Blob`] (its postcard bytes, cached in the
//! `Shared`), and the task's payload holds only the blob's id; the blob travels beside the task
//! ([`super::EncodedTask::blobs`]). Decoding ([`super::decode_task`]) resolves the id from the
//! blobs given with the task and decodes each blob once ([`Blob::decode`] caches the value), so
//! a worker running 64 tree tasks over one learning set receives, verifies and decodes it once.
//! Smaller values stay inline: a round trip for a few kilobytes would cost more than it saves.
//!
//! A blob is cut into pieces of [`PIECE_BYTES`] (the last one shorter), each named by its BLAKE3
//! hash; its [`Manifest`] (total length, piece length, piece hashes, like a torrent's info
//! dictionary) is hashed again to give the blob's id, [`BlobId`]. So pieces can move between any
//! nodes by hash, and a receiver verifies each one ([`Manifest::verify_piece`]) before using it.
//!
//! Outside an encode or decode (e.g. `serde_json`), and nested inside another blob, a `Shared`
//! is always written inline, so the representation never depends on where a value is written
//! except through those two functions.

use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::any::Any;
use std::cell::RefCell;
use std::fmt;
use std::ops::{Deref, Range};
use std::sync::{Arc, Mutex, OnceLock};

/// Bytes of every piece but the last (1 MiB).
pub const PIECE_BYTES: u32 = 1 << 20;
/// Shared values that encode to fewer bytes than this stay inline in the task payload.
pub const INLINE_LIMIT: usize = 16 * 1024;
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

/// A blob: its bytes, its manifest, and (once decoded) the value they encode.
pub struct Blob {
    id: BlobId,
    manifest: Manifest,
    bytes: Vec<u8>,
    /// The decoded value, so the tasks sharing this blob decode it once.
    decoded: Mutex<Option<Arc<dyn Any + Send + Sync>>>,
}

impl fmt::Debug for Blob {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Blob")
            .field("id", &self.id)
            .field("len", &self.bytes.len())
            .field("pieces", &self.manifest.pieces.len())
            .finish()
    }
}

impl Blob {
    /// A blob of `bytes`, cut into pieces of [`PIECE_BYTES`].
    pub fn new(bytes: Vec<u8>) -> Blob {
        Self::with_piece_len(bytes, PIECE_BYTES)
    }

    /// A blob of `bytes` cut into pieces of `piece_len`.
    pub fn with_piece_len(bytes: Vec<u8>, piece_len: u32) -> Blob {
        let manifest = Manifest::split(&bytes, piece_len);
        Blob {
            id: manifest.id(),
            manifest,
            bytes,
            decoded: Mutex::new(None),
        }
    }

    /// Reassembles a blob from its pieces, verifying every one against `manifest`.
    pub fn from_pieces(manifest: Manifest, pieces: &[&[u8]]) -> Result<Blob, BlobError> {
        manifest.check()?;
        if pieces.len() != manifest.pieces.len() {
            return Err(BlobError::Manifest(format!(
                "{} pieces given for a manifest of {}",
                pieces.len(),
                manifest.pieces.len()
            )));
        }
        let mut bytes = Vec::with_capacity(manifest.total_len as usize);
        for (index, piece) in pieces.iter().enumerate() {
            manifest.verify_piece(index as u32, piece)?;
            bytes.extend_from_slice(piece);
        }
        Ok(Blob {
            id: manifest.id(),
            manifest,
            bytes,
            decoded: Mutex::new(None),
        })
    }

    /// A blob of `bytes` whose pieces were each checked against `manifest` as they arrived
    /// ([`Manifest::verify_piece`]): only the manifest and the length are checked again.
    pub fn from_verified_bytes(manifest: Manifest, bytes: Vec<u8>) -> Result<Blob, BlobError> {
        manifest.check()?;
        if bytes.len() as u64 != manifest.total_len {
            return Err(BlobError::Manifest(format!(
                "{} bytes for a manifest of {}",
                bytes.len(),
                manifest.total_len
            )));
        }
        Ok(Blob {
            id: manifest.id(),
            manifest,
            bytes,
            decoded: Mutex::new(None),
        })
    }

    /// Its id (the manifest's hash).
    pub fn id(&self) -> BlobId {
        self.id
    }

    /// Its manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// All its bytes.
    pub fn bytes(&self) -> &[u8] {
        &self.bytes
    }

    /// Piece `index` (`None` past the last piece).
    pub fn piece(&self, index: u32) -> Option<&[u8]> {
        self.manifest.piece_range(index).map(|r| &self.bytes[r])
    }

    /// The value these bytes encode, decoded at the first call and shared afterwards.
    pub fn decode<T: DeserializeOwned + Send + Sync + 'static>(&self) -> Result<Arc<T>, BlobError> {
        let parse = || {
            without_context(|| postcard::from_bytes::<T>(&self.bytes)).map_err(|e| {
                BlobError::Decode {
                    blob: self.id,
                    reason: e.to_string(),
                }
            })
        };
        // A decode can run rayon work (a forest's trees are parsed in parallel); a pool thread
        // waiting for it may run another task of the pool meanwhile, and that task may want
        // this very blob. It must not wait for the lock its own thread holds: it decodes a
        // copy of its own.
        if DECODING.with(|d| d.borrow().contains(&self.id)) {
            return parse().map(Arc::new);
        }
        // Held while decoding: concurrent tasks wait for the one decode instead of repeating it.
        let mut decoded = self.decoded.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(value) = decoded.as_ref()
            && let Ok(value) = Arc::clone(value).downcast::<T>()
        {
            return Ok(value);
        }
        let value = {
            let _marked = DecodingMark::new(self.id);
            Arc::new(parse()?)
        };
        *decoded = Some(Arc::clone(&value) as Arc<dyn Any + Send + Sync>);
        Ok(value)
    }
}

thread_local! {
    /// The blobs this thread is decoding under their lock ([`Blob::decode`]).
    static DECODING: std::cell::RefCell<Vec<BlobId>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Marks a blob as being decoded by this thread for as long as it lives.
struct DecodingMark(BlobId);

impl DecodingMark {
    fn new(id: BlobId) -> Self {
        DECODING.with(|d| d.borrow_mut().push(id));
        DecodingMark(id)
    }
}

impl Drop for DecodingMark {
    fn drop(&mut self) {
        DECODING.with(|d| {
            let mut d = d.borrow_mut();
            if let Some(at) = d.iter().rposition(|id| *id == self.0) {
                d.remove(at);
            }
        });
    }
}

/// What an encode or decode in progress on this thread does with [`Shared`] values.
enum Context {
    /// Encoding a task: large values become blobs, collected here.
    Encoding(Vec<Arc<Blob>>),
    /// Decoding a task: blob ids resolve from these.
    Decoding(Vec<Arc<Blob>>),
}

thread_local! {
    static CONTEXT: RefCell<Option<Context>> = const { RefCell::new(None) };
}

/// Runs `f` with `context` installed on this thread; returns `f`'s result and the context.
fn with_context<R>(context: Context, f: impl FnOnce() -> R) -> (R, Option<Context>) {
    let previous = CONTEXT.with(|c| c.replace(Some(context)));
    let result = f();
    let context = CONTEXT.with(|c| c.replace(previous));
    (result, context)
}

/// Runs `f` with no context: values nested in a blob are inline.
fn without_context<R>(f: impl FnOnce() -> R) -> R {
    let previous = CONTEXT.with(|c| c.replace(None));
    let result = f();
    CONTEXT.with(|c| c.replace(previous));
    result
}

/// Serialises `value` with large [`Shared`] fields as blob references; returns the bytes and
/// the blobs they refer to (each once).
pub(super) fn encode_with_blobs<T: Serialize>(
    value: &T,
) -> (Result<Vec<u8>, postcard::Error>, Vec<Arc<Blob>>) {
    let (bytes, context) =
        with_context(Context::Encoding(Vec::new()), || postcard::to_stdvec(value));
    let blobs = match context {
        Some(Context::Encoding(blobs)) => blobs,
        _ => Vec::new(),
    };
    (bytes, blobs)
}

/// Deserialises `bytes`, resolving blob references from `blobs`.
pub(super) fn decode_with_blobs<T: DeserializeOwned>(
    bytes: &[u8],
    blobs: &[Arc<Blob>],
) -> Result<T, postcard::Error> {
    with_context(Context::Decoding(blobs.to_vec()), || {
        postcard::from_bytes(bytes)
    })
    .0
}

/// An `Arc<T>` that tasks share; on the wire, a blob reference when it is large (see the
/// module documentation). Clones share the value and its encoded blob.
pub struct Shared<T> {
    value: Arc<T>,
    /// The encoded form, computed at the first encode (`Err`: it cannot be encoded).
    encoded: Arc<OnceLock<Result<Encoded, String>>>,
}

#[derive(Clone)]
enum Encoded {
    Inline,
    Blob(Arc<Blob>),
}

impl<T> Shared<T> {
    /// Shares `value`.
    pub fn new(value: Arc<T>) -> Self {
        Shared {
            value,
            encoded: Arc::new(OnceLock::new()),
        }
    }

    /// The shared value.
    pub fn arc(&self) -> &Arc<T> {
        &self.value
    }
}

impl<T> From<Arc<T>> for Shared<T> {
    fn from(value: Arc<T>) -> Self {
        Shared::new(value)
    }
}

impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        Shared {
            value: Arc::clone(&self.value),
            encoded: Arc::clone(&self.encoded),
        }
    }
}

impl<T> Deref for Shared<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.value
    }
}

impl<T: PartialEq> PartialEq for Shared<T> {
    fn eq(&self, other: &Self) -> bool {
        self.value == other.value
    }
}

impl<T: fmt::Debug> fmt::Debug for Shared<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.value.fmt(f)
    }
}

/// The wire form of a [`Shared`] (postcard: a variant index, then the value or the id).
#[derive(Serialize)]
enum WireRef<'a, T> {
    Inline(&'a T),
    Blob(BlobId),
}

#[derive(Deserialize)]
enum Wire<T> {
    Inline(T),
    Blob(BlobId),
}

impl<T: Serialize> Serialize for Shared<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let encoding = CONTEXT.with(|c| matches!(&*c.borrow(), Some(Context::Encoding(_))));
        if !encoding {
            return WireRef::Inline(&*self.value).serialize(serializer);
        }
        let encoded = self.encoded.get_or_init(|| {
            let bytes =
                without_context(|| postcard::to_stdvec(&*self.value)).map_err(|e| e.to_string())?;
            if bytes.len() < INLINE_LIMIT {
                Ok(Encoded::Inline)
            } else if bytes.len() as u64 > MAX_BLOB_BYTES {
                Err(format!(
                    "a shared input of {} bytes is over the {MAX_BLOB_BYTES}-byte limit",
                    bytes.len()
                ))
            } else {
                Ok(Encoded::Blob(Arc::new(Blob::new(bytes))))
            }
        });
        match encoded.clone().map_err(serde::ser::Error::custom)? {
            Encoded::Inline => WireRef::Inline(&*self.value).serialize(serializer),
            Encoded::Blob(blob) => {
                let id = blob.id();
                CONTEXT.with(|c| {
                    if let Some(Context::Encoding(blobs)) = &mut *c.borrow_mut()
                        && !blobs.iter().any(|b| b.id() == id)
                    {
                        blobs.push(blob);
                    }
                });
                WireRef::<T>::Blob(id).serialize(serializer)
            }
        }
    }
}

impl<'de, T: DeserializeOwned + Send + Sync + 'static> Deserialize<'de> for Shared<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        match Wire::<T>::deserialize(deserializer)? {
            Wire::Inline(value) => Ok(Shared::new(Arc::new(value))),
            Wire::Blob(id) => {
                let blob = CONTEXT.with(|c| match &*c.borrow() {
                    Some(Context::Decoding(blobs)) => blobs.iter().find(|b| b.id() == id).cloned(),
                    _ => None,
                });
                let blob = blob.ok_or_else(|| {
                    D::Error::custom(format!("blob {id} was not given with the task"))
                })?;
                let value = blob.decode::<T>().map_err(D::Error::custom)?;
                let encoded = OnceLock::new();
                let _ = encoded.set(Ok(Encoded::Blob(blob)));
                Ok(Shared {
                    value,
                    encoded: Arc::new(encoded),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bytes(n: usize) -> Vec<u8> {
        (0..n).map(|i| (i * 31 % 251) as u8).collect()
    }

    #[test]
    fn a_blob_splits_into_pieces_that_verify_and_reassemble() {
        let data = bytes(40_000);
        let blob = Blob::with_piece_len(data.clone(), 16 * 1024);
        let manifest = blob.manifest().clone();
        manifest.check().unwrap();
        assert_eq!(manifest.piece_count(), 3);
        assert_eq!(manifest.piece_range(2), Some(32_768..40_000));
        assert_eq!(manifest.piece_range(3), None);
        let pieces: Vec<&[u8]> = (0..3).map(|i| blob.piece(i).unwrap()).collect();
        assert_eq!(pieces[2].len(), 40_000 - 32_768);
        for (i, piece) in pieces.iter().enumerate() {
            manifest.verify_piece(i as u32, piece).unwrap();
        }
        let again = Blob::from_pieces(manifest.clone(), &pieces).unwrap();
        assert_eq!(again.bytes(), data.as_slice());
        assert_eq!(again.id(), blob.id());
        // An empty blob has no piece and is valid.
        let empty = Manifest::split(&[], PIECE_BYTES);
        empty.check().unwrap();
        assert_eq!(empty.piece_count(), 0);
    }

    #[test]
    fn a_corrupt_or_misplaced_piece_is_refused() {
        let blob = Blob::with_piece_len(bytes(40_000), 16 * 1024);
        let manifest = blob.manifest();
        let mut flipped = blob.piece(1).unwrap().to_vec();
        flipped[100] ^= 1;
        let error = manifest.verify_piece(1, &flipped).unwrap_err();
        assert!(error.to_string().contains("hash"), "{error}");
        // The right bytes under the wrong index, a short piece, an index past the end.
        assert!(manifest.verify_piece(0, blob.piece(1).unwrap()).is_err());
        let short = &blob.piece(2).unwrap()[1..];
        assert!(
            manifest
                .verify_piece(2, short)
                .unwrap_err()
                .to_string()
                .contains("bytes")
        );
        assert!(manifest.verify_piece(3, b"").is_err());
        let pieces = [blob.piece(0).unwrap(), &flipped, blob.piece(2).unwrap()];
        assert!(Blob::from_pieces(manifest.clone(), &pieces).is_err());
    }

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

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Holder {
        big: Shared<Vec<u32>>,
        small: Shared<Vec<u32>>,
        n: u8,
    }

    #[test]
    fn large_shared_values_travel_as_one_blob_and_decode_once() {
        let big = Shared::new(Arc::new((0..10_000).collect::<Vec<u32>>()));
        let tasks: Vec<Holder> = (0..3)
            .map(|n| Holder {
                big: big.clone(),
                small: Shared::new(Arc::new(vec![n.into()])),
                n,
            })
            .collect();
        let mut all_blobs = Vec::new();
        let mut payloads = Vec::new();
        for task in &tasks {
            let (payload, blobs) = encode_with_blobs(task);
            let payload = payload.unwrap();
            assert!(payload.len() < 100, "the big value is not inline");
            assert_eq!(blobs.len(), 1, "the small value is inline");
            payloads.push(payload);
            all_blobs.extend(blobs);
        }
        assert!(Arc::ptr_eq(&all_blobs[0], &all_blobs[2]), "encoded once");
        let decoded: Vec<Holder> = payloads
            .iter()
            .map(|p| decode_with_blobs(p, &all_blobs[..1]).unwrap())
            .collect();
        assert_eq!(decoded, tasks);
        assert!(
            Arc::ptr_eq(decoded[0].big.arc(), decoded[1].big.arc()),
            "decoded once"
        );
        // Without the blob, the reference cannot be resolved: an error, not a panic.
        let error = decode_with_blobs::<Holder>(&payloads[0], &[]).unwrap_err();
        assert!(!error.to_string().is_empty());
        // Outside an encode, everything is inline (and decodes without blobs).
        let plain = postcard::to_stdvec(&tasks[0]).unwrap();
        assert!(plain.len() > 10_000);
        let back: Holder = postcard::from_bytes(&plain).unwrap();
        assert_eq!(back, tasks[0]);
    }
}

#[cfg(test)]
mod reentrance_tests {
    use super::*;
    use std::sync::mpsc;

    /// The blob [`Reentrant`] decodes again while it is being decoded.
    static SAME: OnceLock<Arc<Blob>> = OnceLock::new();

    /// A value whose decoding decodes its own blob once more on the same thread, as a rayon
    /// pool thread does when, waiting inside a decode, it runs another task of that blob.
    struct Reentrant(u64);

    impl<'de> Deserialize<'de> for Reentrant {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let value = u64::deserialize(d)?;
            let blob = SAME
                .get()
                .ok_or_else(|| serde::de::Error::custom("no blob"))?;
            let again = blob.decode::<u64>().map_err(serde::de::Error::custom)?;
            Ok(Reentrant(value + *again))
        }
    }

    #[test]
    fn a_blob_decoded_again_by_the_thread_decoding_it_does_not_deadlock() {
        let blob = Arc::new(Blob::new(postcard::to_stdvec(&21u64).unwrap()));
        SAME.set(Arc::clone(&blob)).ok();
        let (done, finished) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = done.send(blob.decode::<Reentrant>().map(|r| r.0));
        });
        let value = finished
            .recv_timeout(std::time::Duration::from_secs(20))
            .expect("the nested decode deadlocked");
        assert_eq!(value.unwrap(), 42);
        // Both decodes finished, so the blob is marked on no thread: later ones use the cache.
        let cached = SAME.get().unwrap().decode::<u64>().unwrap();
        assert_eq!(*cached, 21);
    }
}
