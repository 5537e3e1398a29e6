//! The tracker: the blobs the coordinator serves, and which worker holds which of their pieces.
//!
//! - A running batch *publishes* the blobs its tasks name ([`Tracker::publication`],
//!   [`Publication::add`]); the coordinator serves their pieces (it is every blob's first
//!   seed) until the last batch that names a blob ends. Nothing here is persisted: a restarted
//!   coordinator's replayed drivers publish the same blobs again (same bytes, same ids).
//! - Workers announce the pieces they hold, which they fetched from whom, and pieces a peer
//!   served corrupt (that peer is no longer given out for that piece). [`Tracker::locate`] tells
//!   a worker who holds each piece of a blob; the scheduler asks [`Tracker::held_blobs`] to hand
//!   a worker the tasks whose blobs it holds first.
//!
//! One `std::sync::Mutex`, never held across I/O, and never taken while the scheduler's lock
//! is held (nor the other way round).

use std::collections::{BTreeSet, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use vcp_shared::exec::{Blob, BlobId, Manifest};
use vcp_worker::pieces::{PieceLookup, PieceSource};

/// The most pieces a worker may announce for a blob the coordinator does not serve.
pub const MAX_PIECES: u32 = (vcp_shared::exec::blob::MAX_BLOB_BYTES
    / vcp_shared::exec::blob::MIN_PIECE_BYTES as u64) as u32;

struct Published {
    blob: Arc<Blob>,
    /// Batches that publish it now.
    batches: usize,
}

#[derive(Default)]
struct Holder {
    url: String,
    pieces: HashMap<BlobId, BTreeSet<u32>>,
    from_peers: u64,
    from_coordinator: u64,
    corrupt_served: u64,
}

#[derive(Default)]
struct State {
    blobs: HashMap<BlobId, Published>,
    workers: HashMap<String, Holder>,
}

/// A worker's piece traffic, for `vcp workers`.
#[derive(Debug, Clone, Default)]
pub struct HolderStats {
    /// Where it serves pieces.
    pub url: String,
    /// Published blobs it holds whole.
    pub blobs_held: u32,
    /// Bytes it fetched from peers.
    pub from_peers: u64,
    /// Bytes it fetched from the coordinator.
    pub from_coordinator: u64,
    /// Pieces it served that another worker found corrupt.
    pub corrupt_served: u64,
}

/// Who holds a blob's pieces: the distinct peers, and per piece the indices of its holders.
pub struct Locations {
    /// (worker id, piece URL).
    pub peers: Vec<(String, String)>,
    /// One list per piece of the blob.
    pub pieces: Vec<Vec<u32>>,
}

/// An announcement from a worker about one blob.
pub struct Announcement {
    /// The blob.
    pub blob: BlobId,
    /// Pieces it holds from now on.
    pub held: Vec<u32>,
    /// It holds none of the blob any more.
    pub dropped: bool,
    /// Bytes fetched from peers and from the coordinator.
    pub from_peers: u64,
    /// See `from_peers`.
    pub from_coordinator: u64,
    /// (peer worker id, piece index) served corrupt.
    pub corrupt: Vec<(String, u32)>,
}

/// The tracker.
#[derive(Default)]
pub struct Tracker {
    state: Mutex<State>,
    served: AtomicU64,
}

/// Blobs a batch published; unpublished when dropped.
pub struct Publication {
    tracker: Arc<Tracker>,
    ids: Vec<BlobId>,
}

impl Drop for Publication {
    fn drop(&mut self) {
        let mut state = self.tracker.lock();
        for id in &self.ids {
            if let Some(published) = state.blobs.get_mut(id) {
                published.batches -= 1;
                if published.batches == 0 {
                    state.blobs.remove(id);
                }
            }
        }
    }
}

impl Publication {
    /// Adds `blob` to this batch's publication (once per batch).
    pub fn add(&mut self, blob: &Arc<Blob>) {
        let id = blob.id();
        if self.ids.contains(&id) {
            return;
        }
        self.ids.push(id);
        let mut state = self.tracker.lock();
        state
            .blobs
            .entry(id)
            .or_insert_with(|| Published {
                blob: Arc::clone(blob),
                batches: 0,
            })
            .batches += 1;
    }
}

impl Tracker {
    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// An empty publication for one batch.
    pub fn publication(self: &Arc<Self>) -> Publication {
        Publication {
            tracker: Arc::clone(self),
            ids: Vec::new(),
        }
    }

    /// A worker registered; `url` is where it serves pieces (empty: nowhere).
    pub fn register(&self, worker_id: &str, url: &str) {
        self.lock().workers.insert(
            worker_id.to_owned(),
            Holder {
                url: url.to_owned(),
                ..Holder::default()
            },
        );
    }

    /// Workers the scheduler forgot: their pieces are no longer given out.
    pub fn forget(&self, worker_ids: &[String]) {
        let mut state = self.lock();
        for id in worker_ids {
            state.workers.remove(id);
        }
    }

    /// Records what a worker says it holds. Piece indices must exist in the blob (when the
    /// coordinator serves it) and stay under the global bound otherwise.
    pub fn announce(&self, worker_id: &str, news: Announcement) -> Result<(), String> {
        let mut state = self.lock();
        let count = state
            .blobs
            .get(&news.blob)
            .map_or(MAX_PIECES, |p| p.blob.manifest().piece_count());
        if let Some(bad) = news.held.iter().find(|&&i| i >= count) {
            return Err(format!(
                "piece {bad} does not exist: blob {} has {count} pieces",
                news.blob
            ));
        }
        for (peer, index) in &news.corrupt {
            if let Some(holder) = state.workers.get_mut(peer) {
                holder.corrupt_served += 1;
                // Never again sent there for this piece (it would have to announce it anew).
                if let Some(pieces) = holder.pieces.get_mut(&news.blob) {
                    pieces.remove(index);
                }
            }
        }
        let holder = state
            .workers
            .get_mut(worker_id)
            .ok_or_else(|| format!("unknown worker {worker_id}"))?;
        holder.from_peers += news.from_peers;
        holder.from_coordinator += news.from_coordinator;
        if news.dropped {
            holder.pieces.remove(&news.blob);
        } else if !news.held.is_empty() {
            holder
                .pieces
                .entry(news.blob)
                .or_default()
                .extend(news.held);
        }
        Ok(())
    }

    /// Whether `worker_id` is known.
    pub fn knows(&self, worker_id: &str) -> bool {
        self.lock().workers.contains_key(worker_id)
    }

    /// Who (other than `asking`) holds each piece of `blob`; `None` when nobody, the coordinator
    /// included, has the blob.
    pub fn locate(&self, asking: &str, blob: &BlobId) -> Option<Locations> {
        let state = self.lock();
        let count = match state.blobs.get(blob) {
            Some(published) => published.blob.manifest().piece_count(),
            None => state
                .workers
                .values()
                .filter_map(|h| h.pieces.get(blob)?.last().map(|&i| i + 1))
                .max()?,
        };
        let mut locations = Locations {
            peers: Vec::new(),
            pieces: vec![Vec::new(); count as usize],
        };
        let mut holders: Vec<(&String, &Holder)> = state
            .workers
            .iter()
            .filter(|(id, h)| id.as_str() != asking && !h.url.is_empty())
            .collect();
        // A stable order: the reply does not depend on the map's.
        holders.sort_by(|a, b| a.0.cmp(b.0));
        for (id, holder) in holders {
            let Some(pieces) = holder.pieces.get(blob) else {
                continue;
            };
            let peer = locations.peers.len() as u32;
            locations.peers.push((id.clone(), holder.url.clone()));
            for &index in pieces.iter().filter(|&&i| i < count) {
                locations.pieces[index as usize].push(peer);
            }
        }
        Some(locations)
    }

    /// The published blobs `worker_id` holds whole.
    pub fn held_blobs(&self, worker_id: &str) -> HashSet<BlobId> {
        let state = self.lock();
        let Some(holder) = state.workers.get(worker_id) else {
            return HashSet::new();
        };
        holder
            .pieces
            .iter()
            .filter(|(id, pieces)| {
                state
                    .blobs
                    .get(id)
                    .is_some_and(|p| pieces.len() as u32 == p.blob.manifest().piece_count())
            })
            .map(|(id, _)| *id)
            .collect()
    }

    /// A worker's piece traffic.
    pub fn stats(&self, worker_id: &str) -> HolderStats {
        let held = self.held_blobs(worker_id).len() as u32;
        let state = self.lock();
        state
            .workers
            .get(worker_id)
            .map(|h| HolderStats {
                url: h.url.clone(),
                blobs_held: held,
                from_peers: h.from_peers,
                from_coordinator: h.from_coordinator,
                corrupt_served: h.corrupt_served,
            })
            .unwrap_or_default()
    }

    /// Piece bytes the coordinator served itself.
    pub fn served_bytes(&self) -> u64 {
        self.served.load(Ordering::Relaxed)
    }
}

impl PieceSource for Tracker {
    fn manifest(&self, id: &BlobId) -> Option<Manifest> {
        Some(self.lock().blobs.get(id)?.blob.manifest().clone())
    }

    fn piece(&self, id: &BlobId, index: u32) -> PieceLookup {
        let blob = match self.lock().blobs.get(id) {
            Some(published) => Arc::clone(&published.blob),
            None => return PieceLookup::UnknownBlob,
        };
        // Copied outside the lock.
        match blob.piece(index) {
            Some(piece) => PieceLookup::Piece(piece.to_vec()),
            None => PieceLookup::OutOfRange(blob.manifest().piece_count()),
        }
    }

    fn served(&self, bytes: u64) {
        self.served.fetch_add(bytes, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(seed: u8) -> Arc<Blob> {
        Arc::new(Blob::with_piece_len(
            (0..40_000).map(|i| (i as u8).wrapping_mul(seed)).collect(),
            16 * 1024,
        ))
    }

    fn holding(blob: BlobId, held: Vec<u32>) -> Announcement {
        Announcement {
            blob,
            held,
            dropped: false,
            from_peers: 0,
            from_coordinator: 0,
            corrupt: Vec::new(),
        }
    }

    #[test]
    fn the_tracker_locates_holders_and_forgets_corrupt_sources() {
        let tracker = Arc::new(Tracker::default());
        let b = blob(3);
        let id = b.id();
        assert!(tracker.locate("x", &id).is_none(), "nobody has it");
        let mut publication = tracker.publication();
        publication.add(&b);
        publication.add(&b);
        tracker.register("a", "http://a");
        tracker.register("b", "http://b");
        tracker.register("c", "");
        tracker.announce("a", holding(id, vec![0, 1, 2])).unwrap();
        tracker.announce("b", holding(id, vec![1])).unwrap();
        tracker.announce("c", holding(id, vec![0])).unwrap();
        assert!(tracker.announce("a", holding(id, vec![3])).is_err());
        assert!(tracker.announce("nobody", holding(id, vec![0])).is_err());
        let found = tracker.locate("b", &id).unwrap();
        // b asks: only a is a source (c serves nothing).
        assert_eq!(found.peers, vec![("a".into(), "http://a".into())]);
        assert_eq!(found.pieces, vec![vec![0], vec![0], vec![0]]);
        assert_eq!(tracker.held_blobs("a"), HashSet::from([id]));
        assert!(tracker.held_blobs("b").is_empty());
        // c finds a's piece 1 corrupt: a is no longer given out for it.
        let mut news = holding(id, vec![1]);
        news.corrupt = vec![("a".into(), 1)];
        news.from_peers = 100;
        tracker.announce("c", news).unwrap();
        let found = tracker.locate("c", &id).unwrap();
        assert_eq!(found.pieces[1], vec![1], "only b, index 1 of [a, b]");
        assert_eq!(tracker.stats("a").corrupt_served, 1);
        assert_eq!(tracker.stats("c").from_peers, 100);
        // Unpublished with the batch; held pieces are still located.
        drop(publication);
        assert!(tracker.held_blobs("a").is_empty());
        assert_eq!(tracker.locate("x", &id).unwrap().pieces.len(), 3);
        tracker.forget(&["a".into(), "b".into(), "c".into()]);
        assert!(tracker.locate("x", &id).is_none());
    }
}
