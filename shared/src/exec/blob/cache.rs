//! A blob's bytes and the value decoded from them, kept so that the tasks sharing a blob decode
//! it once. Where nothing will ever read the bytes again (a blob that never leaves the process),
//! they are released once decoded ([`Blob::release_bytes`]).

use super::manifest::{BlobError, BlobId, Manifest, PIECE_BYTES};
use super::shared::without_context;
use serde::de::DeserializeOwned;
use std::any::Any;
use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, TryLockError};

/// A blob: its bytes, its manifest, and (once decoded) the value they encode.
pub struct Blob {
    id: BlobId,
    manifest: Manifest,
    /// `None` once released ([`Blob::release_bytes`]).
    bytes: Mutex<Option<Arc<Vec<u8>>>>,
    /// The decoded value, so the tasks sharing this blob decode it once.
    decoded: Mutex<Option<Arc<dyn Any + Send + Sync>>>,
    /// Free the bytes once decoded ([`Blob::release_bytes_once_decoded`]).
    release_when_decoded: AtomicBool,
}

impl fmt::Debug for Blob {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Blob")
            .field("id", &self.id)
            .field("len", &self.len())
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
        Blob::assemble(manifest, bytes)
    }

    /// A blob of `bytes` that `manifest` describes (already checked).
    fn assemble(manifest: Manifest, bytes: Vec<u8>) -> Blob {
        Blob {
            id: manifest.id(),
            manifest,
            bytes: Mutex::new(Some(Arc::new(bytes))),
            decoded: Mutex::new(None),
            release_when_decoded: AtomicBool::new(false),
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
        Ok(Blob::assemble(manifest, bytes))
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
        Ok(Blob::assemble(manifest, bytes))
    }

    /// Its id (the manifest's hash).
    pub fn id(&self) -> BlobId {
        self.id
    }

    /// Its manifest.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Its length in bytes (also once its bytes are released).
    pub fn len(&self) -> u64 {
        self.manifest.total_len
    }

    /// Whether it holds no byte.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// All its bytes; `None` once released.
    pub fn bytes(&self) -> Option<Arc<Vec<u8>>> {
        self.bytes.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }

    /// A copy of piece `index`; `None` past the last piece, or once the bytes are released.
    pub fn piece(&self, index: u32) -> Option<Vec<u8>> {
        let range = self.manifest.piece_range(index)?;
        self.bytes().map(|bytes| bytes[range].to_vec())
    }

    /// Frees its bytes as soon as they are decoded (now, if they are already), for a blob that
    /// is never served and always decoded as one type: the in-process executor's, whose bytes
    /// only prove that a task survives the wire. Later decodes get the cached value.
    ///
    /// It never waits for the decode lock: a pool thread inside this blob's decode (parsing a
    /// forest's trees in parallel) may be the one calling it, for another task it picked up
    /// meanwhile. A decode in progress frees the bytes itself when it ends; if it had looked at
    /// the flag already, the next task's call frees them.
    pub fn release_bytes_once_decoded(&self) {
        self.release_when_decoded.store(true, Ordering::SeqCst);
        let decoded_already = match self.decoded.try_lock() {
            Ok(decoded) => decoded.is_some(),
            Err(std::sync::TryLockError::Poisoned(p)) => p.into_inner().is_some(),
            Err(std::sync::TryLockError::WouldBlock) => false,
        };
        if decoded_already {
            self.bytes.lock().unwrap_or_else(|p| p.into_inner()).take();
        }
    }

    /// The value these bytes encode, decoded at the first call and shared afterwards.
    pub fn decode<T: DeserializeOwned + Send + Sync + 'static>(&self) -> Result<Arc<T>, BlobError> {
        let parse = |bytes: &[u8]| {
            without_context(|| postcard::from_bytes::<T>(bytes)).map_err(|e| BlobError::Decode {
                blob: self.id,
                reason: e.to_string(),
            })
        };
        // The thread decoding this blob, decoding it again (a value that reads its own blob):
        // it must not wait for the lock it holds.
        if DECODING.with(|d| d.borrow().contains(&self.id)) {
            let bytes = self.bytes().ok_or(BlobError::Decode {
                blob: self.id,
                reason: "its bytes were released after an earlier decode".into(),
            })?;
            return parse(&bytes).map(Arc::new);
        }
        // Concurrent tasks wait for the one decode instead of repeating it, except on a rayon
        // pool thread. A decode can run rayon work (a forest's trees are parsed in parallel), and
        // a pool thread that took a part of it may, while it waits for another part, start
        // another task that wants this very blob: waiting for the lock there would never end,
        // on this thread or on any other. Such a task decodes a copy of its own instead.
        let mut decoded = match self.decoded.try_lock() {
            Ok(decoded) => decoded,
            Err(TryLockError::Poisoned(p)) => p.into_inner(),
            Err(TryLockError::WouldBlock) => match self.bytes() {
                Some(bytes) if rayon::current_thread_index().is_some() => {
                    return parse(&bytes).map(Arc::new);
                }
                // Elsewhere, or once the decode in progress has released the bytes (it has
                // finished its rayon work then), the lock is free soon.
                _ => self.decoded.lock().unwrap_or_else(|p| p.into_inner()),
            },
        };
        if let Some(value) = decoded.as_ref()
            && let Ok(value) = Arc::clone(value).downcast::<T>()
        {
            return Ok(value);
        }
        let bytes = self.bytes().ok_or(BlobError::Decode {
            blob: self.id,
            reason: "its bytes were released after an earlier decode".into(),
        })?;
        let value = {
            let _marked = DecodingMark::new(self.id);
            Arc::new(parse(&bytes)?)
        };
        *decoded = Some(Arc::clone(&value) as Arc<dyn Any + Send + Sync>);
        if self.release_when_decoded.load(Ordering::SeqCst) {
            self.bytes.lock().unwrap_or_else(|p| p.into_inner()).take();
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::exec::blob::sample_bytes as bytes;
    use serde::Deserialize;
    use std::sync::{OnceLock, mpsc};

    #[test]
    fn a_blob_splits_into_pieces_that_verify_and_reassemble() {
        let data = bytes(40_000);
        let blob = Blob::with_piece_len(data.clone(), 16 * 1024);
        let manifest = blob.manifest().clone();
        manifest.check().unwrap();
        assert_eq!(manifest.piece_count(), 3);
        assert_eq!(manifest.piece_range(2), Some(32_768..40_000));
        assert_eq!(manifest.piece_range(3), None);
        let pieces: Vec<Vec<u8>> = (0..3).map(|i| blob.piece(i).unwrap()).collect();
        assert_eq!(pieces[2].len(), 40_000 - 32_768);
        for (i, piece) in pieces.iter().enumerate() {
            manifest.verify_piece(i as u32, piece).unwrap();
        }
        let pieces: Vec<&[u8]> = pieces.iter().map(Vec::as_slice).collect();
        let again = Blob::from_pieces(manifest.clone(), &pieces).unwrap();
        assert_eq!(again.bytes().unwrap().as_slice(), data.as_slice());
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
        let mut flipped = blob.piece(1).unwrap();
        flipped[100] ^= 1;
        let error = manifest.verify_piece(1, &flipped).unwrap_err();
        assert!(error.to_string().contains("hash"), "{error}");
        // The right bytes under the wrong index, a short piece, an index past the end.
        assert!(manifest.verify_piece(0, &blob.piece(1).unwrap()).is_err());
        let last = blob.piece(2).unwrap();
        let short = &last[1..];
        assert!(
            manifest
                .verify_piece(2, short)
                .unwrap_err()
                .to_string()
                .contains("bytes")
        );
        assert!(manifest.verify_piece(3, b"").is_err());
        let first = blob.piece(0).unwrap();
        let pieces = [first.as_slice(), &flipped, last.as_slice()];
        assert!(Blob::from_pieces(manifest.clone(), &pieces).is_err());
    }

    #[test]
    fn a_blob_released_once_decoded_keeps_its_value_and_drops_its_bytes() {
        let blob = Blob::new(postcard::to_stdvec(&vec![7u32; 1000]).unwrap());
        let len = blob.len();
        blob.release_bytes_once_decoded();
        assert!(blob.bytes().is_some(), "not decoded yet: the bytes stay");
        let first = blob.decode::<Vec<u32>>().unwrap();
        assert!(blob.bytes().is_none() && blob.piece(0).is_none());
        assert_eq!(blob.len(), len, "its length and manifest stay");
        let again = blob.decode::<Vec<u32>>().unwrap();
        assert!(
            Arc::ptr_eq(&first, &again),
            "later decodes get the cached value"
        );
        // Decoding as another type needs the bytes: a clear error, not a panic.
        let error = blob.decode::<Vec<u8>>().unwrap_err();
        assert!(error.to_string().contains("released"), "{error}");
    }

    /// The blob [`Releasing`] marks for release while it is being decoded.
    static RELEASED: OnceLock<Arc<Blob>> = OnceLock::new();

    /// A value whose decoding does what a task picked up by the decoding pool thread does: the
    /// in-process executor marks the blob for release, then the task decodes it too.
    struct Releasing(u64);

    impl<'de> Deserialize<'de> for Releasing {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let value = u64::deserialize(d)?;
            let blob = RELEASED
                .get()
                .ok_or_else(|| serde::de::Error::custom("no blob"))?;
            blob.release_bytes_once_decoded();
            let again = blob.decode::<u64>().map_err(serde::de::Error::custom)?;
            Ok(Releasing(value + *again))
        }
    }

    #[test]
    fn a_blob_marked_for_release_by_the_thread_decoding_it_does_not_deadlock_and_frees_its_bytes() {
        let blob = Arc::new(Blob::new(postcard::to_stdvec(&4u64).unwrap()));
        RELEASED.set(Arc::clone(&blob)).ok();
        let (done, finished) = mpsc::channel();
        let decoding = Arc::clone(&blob);
        std::thread::spawn(move || {
            let _ = done.send(decoding.decode::<Releasing>().map(|r| r.0));
        });
        let value = finished
            .recv_timeout(std::time::Duration::from_secs(20))
            .expect("marking the blob for release while decoding it deadlocked");
        assert_eq!(value.unwrap(), 8);
        assert!(
            blob.bytes().is_none(),
            "the decode freed the bytes when it ended"
        );
    }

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

    /// Set by [`Gated`]'s decode once it holds its blob's lock.
    static GATED_HOLDS_THE_LOCK: AtomicBool = AtomicBool::new(false);
    /// Set once the other pool thread's decode of the same blob has returned.
    static OTHER_DECODE_RETURNED: AtomicBool = AtomicBool::new(false);

    /// Waits up to 20 s for `flag`, so that a deadlock fails the test instead of hanging it.
    fn wait_for(flag: &AtomicBool) -> bool {
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while !flag.load(Ordering::SeqCst) {
            if std::time::Instant::now() > deadline {
                return false;
            }
            std::thread::sleep(std::time::Duration::from_millis(1));
        }
        true
    }

    /// A value whose decoding, under its blob's lock, waits for another pool thread to decode the
    /// same blob: what a forest's decode does when it waits for a part of its parallel parse that
    /// another pool thread took, and that thread meanwhile runs a task wanting the blob.
    struct Gated(u64);

    impl<'de> Deserialize<'de> for Gated {
        fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            let value = u64::deserialize(d)?;
            GATED_HOLDS_THE_LOCK.store(true, Ordering::SeqCst);
            if !wait_for(&OTHER_DECODE_RETURNED) {
                return Err(serde::de::Error::custom(
                    "the other pool thread's decode of this blob never returned",
                ));
            }
            Ok(Gated(value))
        }
    }

    #[test]
    fn a_pool_thread_never_waits_for_a_decode_another_thread_holds() {
        let blob = Blob::new(postcard::to_stdvec(&21u64).unwrap());
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(2)
            .build()
            .unwrap();
        let (mut holder, mut other) = (None, None);
        pool.scope(|s| {
            s.spawn(|_| holder = Some(blob.decode::<Gated>().map(|g| g.0)));
            s.spawn(|_| {
                assert!(
                    wait_for(&GATED_HOLDS_THE_LOCK),
                    "the first decode never started"
                );
                other = Some(blob.decode::<u64>().map(|v| *v));
                OTHER_DECODE_RETURNED.store(true, Ordering::SeqCst);
            });
        });
        assert_eq!(
            other.unwrap().unwrap(),
            21,
            "the pool thread decoded a copy"
        );
        assert_eq!(
            holder
                .unwrap()
                .expect("the decode under the lock waited for ever"),
            21
        );
    }
}
