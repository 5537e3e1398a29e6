//! A worker's content-addressed cache of blobs and pieces, and the pieces it serves to peers.

use super::{PieceLookup, PieceSource};
use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use vcp_core::exec::{Blob, BlobId, Manifest};
use vcp_core::limits::try_filled_vec;

/// A blob in the cache: complete, or being fetched piece by piece.
enum Slot {
    /// The pieces held so far, each at its place in a buffer of the blob's size (so the
    /// whole blob needs no copy when its last piece arrives).
    Partial {
        manifest: Manifest,
        buffer: Vec<u8>,
        held: Vec<bool>,
    },
    Complete {
        blob: Arc<Blob>,
        last_used: u64,
    },
}

#[derive(Default)]
struct CacheState {
    slots: HashMap<BlobId, Slot>,
    bytes: u64,
    clock: u64,
}

/// A worker's content-addressed cache of blobs and pieces: in memory up to a byte bound
/// (least recently used whole blobs go first), optionally backed by a directory that survives
/// restarts. Only verified pieces enter it.
pub struct PieceCache {
    state: Mutex<CacheState>,
    limit: u64,
    dir: Option<PathBuf>,
    served: AtomicU64,
}

/// What completing a blob did to the cache.
pub struct Completed {
    /// The blob, whole.
    pub blob: Arc<Blob>,
    /// Blobs evicted from memory to stay under the bound.
    pub evicted: Vec<BlobId>,
}

impl PieceCache {
    /// A cache of at most `limit` bytes in memory, backed by `dir` if given (created here).
    pub fn new(limit: u64, dir: Option<PathBuf>) -> std::io::Result<Self> {
        if let Some(dir) = &dir {
            std::fs::create_dir_all(dir)?;
        }
        Ok(PieceCache {
            state: Mutex::new(CacheState::default()),
            limit,
            dir,
            served: AtomicU64::new(0),
        })
    }

    fn lock(&self) -> MutexGuard<'_, CacheState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Piece bytes this cache served to peers.
    pub fn served_bytes(&self) -> u64 {
        self.served.load(Ordering::Relaxed)
    }

    /// The whole blob, if it is in memory.
    pub fn get(&self, id: &BlobId) -> Option<Arc<Blob>> {
        let mut state = self.lock();
        state.clock += 1;
        let now = state.clock;
        match state.slots.get_mut(id) {
            Some(Slot::Complete { blob, last_used }) => {
                *last_used = now;
                Some(Arc::clone(blob))
            }
            _ => None,
        }
    }

    /// The pieces of blob `id` not held yet (`None`: the blob is not being fetched).
    pub fn missing(&self, id: &BlobId) -> Option<Vec<u32>> {
        match self.lock().slots.get(id)? {
            Slot::Partial { held, .. } => Some(
                (0..held.len() as u32)
                    .filter(|&i| !held[i as usize])
                    .collect(),
            ),
            Slot::Complete { .. } => Some(Vec::new()),
        }
    }

    /// Starts fetching a blob (nothing if it is known already). Its buffer is the size its
    /// manifest declares (up to 4 GiB): a machine without the memory gets an error, not an abort.
    pub fn start(&self, manifest: Manifest) -> Result<(), String> {
        let mut state = self.lock();
        let id = manifest.id();
        if let std::collections::hash_map::Entry::Vacant(slot) = state.slots.entry(id) {
            let buffer = try_filled_vec(manifest.total_len as usize, 0, &format!("blob {id}"))?;
            let held = vec![false; manifest.pieces.len()];
            slot.insert(Slot::Partial {
                buffer,
                held,
                manifest,
            });
        }
        Ok(())
    }

    /// Stores piece `index` of blob `id` after checking it against the manifest; returns the
    /// whole blob once this was its last missing piece.
    pub fn put_piece(
        &self,
        id: &BlobId,
        index: u32,
        bytes: Vec<u8>,
    ) -> Result<Option<Completed>, String> {
        self.store_piece(id, index, bytes, false)
    }

    /// [`PieceCache::put_piece`] of a piece the caller checked with
    /// [`vcp_core::exec::Manifest::verify_piece`] against this blob's manifest.
    pub(crate) fn put_verified_piece(
        &self,
        id: &BlobId,
        index: u32,
        bytes: Vec<u8>,
    ) -> Result<Option<Completed>, String> {
        self.store_piece(id, index, bytes, true)
    }

    fn store_piece(
        &self,
        id: &BlobId,
        index: u32,
        bytes: Vec<u8>,
        verified: bool,
    ) -> Result<Option<Completed>, String> {
        let mut state = self.lock();
        let Some(Slot::Partial {
            manifest,
            buffer,
            held,
        }) = state.slots.get_mut(id)
        else {
            return Err(format!("blob {id} is not being fetched"));
        };
        if !verified {
            manifest
                .verify_piece(index, &bytes)
                .map_err(|e| e.to_string())?;
        }
        let len = bytes.len() as u64;
        let (Some(range), Some(have)) = (manifest.piece_range(index), held.get_mut(index as usize))
        else {
            return Err(format!("blob {id} has no piece {index}"));
        };
        if *have {
            return Ok(None);
        }
        if range.len() != bytes.len() {
            return Err(format!(
                "piece {index} of blob {id} has {} bytes, expected {}",
                bytes.len(),
                range.len()
            ));
        }
        buffer[range].copy_from_slice(&bytes);
        *have = true;
        let complete = held.iter().all(|&h| h);
        state.bytes += len;
        if !complete {
            return Ok(None);
        }
        let Some(Slot::Partial {
            manifest, buffer, ..
        }) = state.slots.remove(id)
        else {
            return Err(format!("blob {id} vanished while being completed"));
        };
        // Every piece was verified on its way in.
        let blob =
            Arc::new(Blob::from_verified_bytes(manifest, buffer).map_err(|e| e.to_string())?);
        Ok(Some(self.insert_complete(&mut state, blob, false)))
    }

    /// Adds a whole blob; `count` says whether its bytes are new to the byte count.
    fn insert_complete(&self, state: &mut CacheState, blob: Arc<Blob>, count: bool) -> Completed {
        state.clock += 1;
        let id = blob.id();
        if count {
            state.bytes += blob.bytes().len() as u64;
        }
        state.slots.insert(
            id,
            Slot::Complete {
                blob: Arc::clone(&blob),
                last_used: state.clock,
            },
        );
        // Over the bound: evict whole blobs, least recently used first, never the new one.
        let mut evicted = Vec::new();
        while state.bytes > self.limit {
            let victim = state
                .slots
                .iter()
                .filter_map(|(k, slot)| match slot {
                    Slot::Complete { last_used, .. } if *k != id => Some((*last_used, *k)),
                    _ => None,
                })
                .min();
            let Some((_, victim)) = victim else { break };
            if let Some(Slot::Complete { blob, .. }) = state.slots.remove(&victim) {
                state.bytes -= blob.bytes().len() as u64;
            }
            evicted.push(victim);
        }
        Completed { blob, evicted }
    }

    /// Every whole blob in memory (to announce after registering).
    pub fn complete_blobs(&self) -> Vec<(BlobId, u32)> {
        self.lock()
            .slots
            .iter()
            .filter_map(|(id, slot)| match slot {
                Slot::Complete { blob, .. } => Some((*id, blob.manifest().piece_count())),
                Slot::Partial { .. } => None,
            })
            .collect()
    }

    fn disk_path(&self, id: &BlobId) -> Option<PathBuf> {
        let hex: String = id.0.iter().map(|b| format!("{b:02x}")).collect();
        self.dir.as_ref().map(|d| d.join(format!("{hex}.blob")))
    }

    /// Writes a whole blob to the cache directory (if any), atomically. Blocking.
    pub fn persist(&self, blob: &Blob) {
        let Some(path) = self.disk_path(&blob.id()) else {
            return;
        };
        if path.exists() {
            return;
        }
        let partial = path.with_extension("partial");
        let written =
            std::fs::write(&partial, blob.bytes()).and_then(|()| std::fs::rename(&partial, &path));
        if let Err(error) = written {
            tracing::warn!(%error, path = %path.display(), "cannot write to the cache directory");
        }
    }

    /// The blob of `manifest` from the cache directory, verified piece by piece; a file that
    /// does not match is deleted. Blocking.
    pub fn load(&self, manifest: &Manifest) -> Option<Completed> {
        let id = manifest.id();
        let path = self.disk_path(&id)?;
        let bytes = std::fs::read(&path).ok()?;
        let blob = Blob::with_piece_len(bytes, manifest.piece_len);
        if blob.id() != id {
            tracing::warn!(path = %path.display(), "cached blob is corrupt; deleting it");
            let _ = std::fs::remove_file(&path);
            return None;
        }
        let mut state = self.lock();
        if let Some(Slot::Complete { blob, .. }) = state.slots.get(&id) {
            return Some(Completed {
                blob: Arc::clone(blob),
                evicted: Vec::new(),
            });
        }
        // A partial copy in memory is superseded by the whole one.
        if let Some(Slot::Partial { manifest, held, .. }) = state.slots.remove(&id) {
            let held: u64 = (0..held.len() as u32)
                .filter(|&i| held[i as usize])
                .filter_map(|i| manifest.piece_range(i))
                .map(|r| r.len() as u64)
                .sum();
            state.bytes -= held;
        }
        Some(self.insert_complete(&mut state, Arc::new(blob), true))
    }
}

impl PieceSource for PieceCache {
    fn manifest(&self, id: &BlobId) -> Option<Manifest> {
        match self.lock().slots.get(id)? {
            Slot::Partial { manifest, .. } => Some(manifest.clone()),
            Slot::Complete { blob, .. } => Some(blob.manifest().clone()),
        }
    }

    fn piece(&self, id: &BlobId, index: u32) -> PieceLookup {
        let state = self.lock();
        match state.slots.get(id) {
            None => PieceLookup::UnknownBlob,
            Some(Slot::Complete { blob, .. }) => match blob.piece(index) {
                Some(piece) => PieceLookup::Piece(piece.to_vec()),
                None => PieceLookup::OutOfRange(blob.manifest().piece_count()),
            },
            Some(Slot::Partial {
                manifest,
                buffer,
                held,
            }) => match (held.get(index as usize), manifest.piece_range(index)) {
                (Some(true), Some(range)) => PieceLookup::Piece(buffer[range].to_vec()),
                (Some(_), _) => PieceLookup::NotHeld,
                (None, _) => PieceLookup::OutOfRange(held.len() as u32),
            },
        }
    }

    fn served(&self, bytes: u64) {
        self.served.fetch_add(bytes, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::blob;
    use super::*;

    #[test]
    fn pieces_enter_the_cache_only_verified_and_complete_a_blob() {
        let cache = PieceCache::new(1 << 30, None).unwrap();
        let source = blob(40_000, 3);
        let id = source.id();
        assert!(matches!(cache.piece(&id, 0), PieceLookup::UnknownBlob));
        cache.start(source.manifest().clone()).unwrap();
        assert_eq!(cache.missing(&id), Some(vec![0, 1, 2]));
        let mut bad = source.piece(1).unwrap().to_vec();
        bad[0] ^= 0xff;
        assert!(cache.put_piece(&id, 1, bad).is_err(), "a corrupt piece");
        assert!(cache.put_piece(&id, 5, vec![]).is_err(), "no such piece");
        assert!(matches!(cache.piece(&id, 1), PieceLookup::NotHeld));
        assert!(matches!(cache.piece(&id, 9), PieceLookup::OutOfRange(3)));
        for i in [2, 0] {
            let done = cache
                .put_piece(&id, i, source.piece(i).unwrap().to_vec())
                .unwrap();
            assert!(done.is_none());
        }
        // A partial blob serves the pieces it has.
        assert!(
            matches!(cache.piece(&id, 2), PieceLookup::Piece(p) if p == source.piece(2).unwrap())
        );
        let done = cache
            .put_piece(&id, 1, source.piece(1).unwrap().to_vec())
            .unwrap()
            .unwrap();
        assert_eq!(done.blob.bytes(), source.bytes());
        assert_eq!(cache.get(&id).unwrap().id(), id);
        assert_eq!(cache.complete_blobs(), vec![(id, 3)]);
    }

    #[test]
    fn the_memory_bound_evicts_the_least_recently_used_blob() {
        let cache = PieceCache::new(100_000, None).unwrap();
        let blobs: Vec<Blob> = (1..=3).map(|s| blob(40_000, s)).collect();
        let mut evicted = Vec::new();
        for (n, b) in blobs.iter().enumerate() {
            cache.start(b.manifest().clone()).unwrap();
            for i in 0..3 {
                if let Some(done) = cache
                    .put_piece(&b.id(), i, b.piece(i).unwrap().to_vec())
                    .unwrap()
                {
                    evicted.extend(done.evicted);
                }
            }
            if n == 1 {
                // Touch the first: the second is now the least recently used.
                assert!(cache.get(&blobs[0].id()).is_some());
            }
        }
        assert_eq!(evicted, vec![blobs[1].id()]);
        assert!(cache.get(&blobs[1].id()).is_none());
        assert!(cache.get(&blobs[0].id()).is_some());
        assert!(cache.get(&blobs[2].id()).is_some());
    }

    #[test]
    fn the_cache_directory_survives_and_a_corrupt_file_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let source = blob(40_000, 5);
        let manifest = source.manifest().clone();
        {
            let cache = PieceCache::new(1 << 30, Some(dir.path().to_owned())).unwrap();
            cache.persist(&source);
        }
        let cache = PieceCache::new(1 << 30, Some(dir.path().to_owned())).unwrap();
        let loaded = cache.load(&manifest).unwrap();
        assert_eq!(loaded.blob.bytes(), source.bytes());
        // Flip one byte on disk: the next process refuses the file and deletes it.
        let path = cache.disk_path(&source.id()).unwrap();
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[20_000] ^= 1;
        std::fs::write(&path, bytes).unwrap();
        let fresh = PieceCache::new(1 << 30, Some(dir.path().to_owned())).unwrap();
        assert!(fresh.load(&manifest).is_none());
        assert!(!path.exists());
    }
}
