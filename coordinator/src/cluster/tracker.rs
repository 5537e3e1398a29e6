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
//! - **Seed once.** `locate` also *grants* the asking worker pieces to take from the
//!   coordinator: pieces no serving worker holds and none is fetching from the coordinator. A
//!   piece is granted to one serving worker at a time (until it announces the piece, leaves, or
//!   [`GRANT_TIMEOUT`] passes), so workers asking at the same moment get disjoint slices and
//!   take the rest from each other: the coordinator uploads about one copy of a blob whatever
//!   the number of workers. A worker that serves no pieces is granted pieces too, but its
//!   grant holds nobody back (it cannot pass them on).
//!
//! One `std::sync::Mutex`, never held across I/O, and never taken while the scheduler's lock
//! is held (nor the other way round).

use std::collections::{BTreeMap, BTreeSet, HashMap, HashSet};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};
use vcp_core::exec::{Blob, BlobId, Manifest};
use vcp_proto::PROTOCOL_VERSION;
use vcp_proto::v1::{LocatePiecesReply, Peer, PieceHolders};
use vcp_worker::pieces::{PieceLookup, PieceSource};

/// The most pieces a worker may announce for a blob the coordinator does not serve.
pub const MAX_PIECES: u32 =
    (vcp_core::exec::blob::MAX_BLOB_BYTES / vcp_core::exec::blob::MIN_PIECE_BYTES as u64) as u32;

/// How long a piece stays granted to a worker that has not announced it: past this, the
/// worker is taken to be stalled and the piece is granted to the next one who asks.
pub const GRANT_TIMEOUT: Duration = Duration::from_secs(10);

/// The most peers one [`Tracker::locate`] reply names (each asker sees another sample), so a
/// reply stays small however many workers hold the blob.
pub const MAX_LOCATED_PEERS: usize = 64;

/// The most pieces granted to one worker at a time.
pub const MAX_GRANTED: u32 = 16;

struct Published {
    blob: Arc<Blob>,
    /// Batches that publish it now.
    batches: usize,
    /// Piece index → the serving worker fetching it from the coordinator, and since when.
    grants: HashMap<u32, (String, Instant)>,
    /// Where the next grant's search starts, so successive askers get successive slices.
    cursor: u32,
}

#[derive(Default)]
struct Holder {
    url: String,
    pieces: HashMap<BlobId, BTreeSet<u32>>,
    from_peers: u64,
    from_coordinator: u64,
    corrupt_served: u64,
}

impl Holder {
    fn serves(&self) -> bool {
        !self.url.is_empty()
    }
}

#[derive(Default)]
struct State {
    blobs: HashMap<BlobId, Published>,
    /// Ordered by id, so replies do not depend on a hash map's order.
    workers: BTreeMap<String, Holder>,
    /// Per blob, how many serving workers hold each piece (grown as indices are announced).
    serving_holders: HashMap<BlobId, Vec<u32>>,
}

impl State {
    /// Counts `worker`'s pieces of `blob` in or out of [`State::serving_holders`].
    fn count(&mut self, blob: &BlobId, pieces: impl Iterator<Item = u32>, add: bool) {
        let counts = self.serving_holders.entry(*blob).or_default();
        for index in pieces {
            let index = index as usize;
            if counts.len() <= index {
                counts.resize(index + 1, 0);
            }
            counts[index] = if add {
                counts[index] + 1
            } else {
                counts[index].saturating_sub(1)
            };
        }
        if counts.iter().all(|&c| c == 0) {
            self.serving_holders.remove(blob);
        }
    }

    fn has_serving_holder(&self, blob: &BlobId, index: u32) -> bool {
        self.serving_holders
            .get(blob)
            .and_then(|c| c.get(index as usize))
            .is_some_and(|&c| c > 0)
    }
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
    /// Pieces the asking worker is to take from the coordinator.
    pub from_coordinator: Vec<u32>,
}

impl From<Locations> for LocatePiecesReply {
    fn from(found: Locations) -> Self {
        LocatePiecesReply {
            protocol_version: PROTOCOL_VERSION,
            peers: found
                .peers
                .into_iter()
                .map(|(worker_id, url)| Peer { worker_id, url })
                .collect(),
            pieces: found
                .pieces
                .into_iter()
                .map(|peers| PieceHolders { peers })
                .collect(),
            from_coordinator: found.from_coordinator,
        }
    }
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
                grants: HashMap::new(),
                cursor: 0,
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
        self.forget(&[worker_id.to_owned()]);
        self.lock().workers.insert(
            worker_id.to_owned(),
            Holder {
                url: url.to_owned(),
                ..Holder::default()
            },
        );
    }

    /// Workers the scheduler forgot: their pieces are no longer given out, and the pieces
    /// granted to them go to the next worker who asks.
    pub fn forget(&self, worker_ids: &[String]) {
        let mut state = self.lock();
        for id in worker_ids {
            let Some(holder) = state.workers.remove(id) else {
                continue;
            };
            if holder.serves() {
                for (blob, pieces) in &holder.pieces {
                    state.count(blob, pieces.iter().copied(), false);
                }
            }
            for published in state.blobs.values_mut() {
                published.grants.retain(|_, (grantee, _)| grantee != id);
            }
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
        if !state.workers.contains_key(worker_id) {
            return Err(format!("unknown worker {worker_id}"));
        }
        for (peer, index) in &news.corrupt {
            let Some(holder) = state.workers.get_mut(peer) else {
                continue;
            };
            holder.corrupt_served += 1;
            // Never again sent there for this piece (it would have to announce it anew).
            let removed = holder
                .pieces
                .get_mut(&news.blob)
                .is_some_and(|pieces| pieces.remove(index));
            if removed && holder.serves() {
                state.count(&news.blob, std::iter::once(*index), false);
            }
        }
        let Some(holder) = state.workers.get_mut(worker_id) else {
            return Err(format!("unknown worker {worker_id}"));
        };
        holder.from_peers += news.from_peers;
        holder.from_coordinator += news.from_coordinator;
        let serves = holder.serves();
        let (gone, new): (Vec<u32>, Vec<u32>) = if news.dropped {
            let gone = holder.pieces.remove(&news.blob).unwrap_or_default();
            (gone.into_iter().collect(), Vec::new())
        } else if news.held.is_empty() {
            (Vec::new(), Vec::new())
        } else {
            let pieces = holder.pieces.entry(news.blob).or_default();
            let new = news.held.iter().copied().filter(|&i| pieces.insert(i));
            (Vec::new(), new.collect())
        };
        if serves {
            state.count(&news.blob, gone.into_iter(), false);
            state.count(&news.blob, new.iter().copied(), true);
        }
        if let Some(published) = state.blobs.get_mut(&news.blob) {
            // A granted piece it now holds is seeded: the grant has done its work.
            for index in &news.held {
                if published
                    .grants
                    .get(index)
                    .is_some_and(|(grantee, _)| grantee == worker_id)
                {
                    published.grants.remove(index);
                }
            }
        }
        Ok(())
    }

    /// Whether `worker_id` is known.
    pub fn knows(&self, worker_id: &str) -> bool {
        self.lock().workers.contains_key(worker_id)
    }

    /// Who (other than `asking`) holds each piece of `blob` (at most [`MAX_LOCATED_PEERS`]
    /// peers, a sample that depends on who asks), and up to `want` pieces (at most
    /// [`MAX_GRANTED`]) that `asking` is to take from the coordinator; `None` when nobody, the
    /// coordinator included, has the blob. `now` dates the grants.
    pub fn locate(
        &self,
        asking: &str,
        blob: &BlobId,
        want: u32,
        now: Instant,
    ) -> Option<Locations> {
        let mut state = self.lock();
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
            from_coordinator: Vec::new(),
        };
        let holders: Vec<(&String, &BTreeSet<u32>, &str)> = state
            .workers
            .iter()
            .filter(|(id, h)| id.as_str() != asking && h.serves())
            .filter_map(|(id, h)| Some((id, h.pieces.get(blob)?, h.url.as_str())))
            .collect();
        // Each asker sees its own window of the (id-ordered) holders.
        let start = if holders.len() > MAX_LOCATED_PEERS {
            (spread(asking) % holders.len() as u64) as usize
        } else {
            0
        };
        for k in 0..holders.len().min(MAX_LOCATED_PEERS) {
            let (id, pieces, url) = holders[(start + k) % holders.len()];
            let peer = locations.peers.len() as u32;
            locations.peers.push((id.clone(), url.to_owned()));
            for &index in pieces.iter().filter(|&&i| i < count) {
                locations.pieces[index as usize].push(peer);
            }
        }
        locations.from_coordinator = grant(&mut state, asking, blob, want, now);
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

/// A number from a worker id, to spread workers over holders and samples.
fn spread(worker_id: &str) -> u64 {
    let hash = blake3::hash(worker_id.as_bytes());
    let mut first = [0; 8];
    first.copy_from_slice(&hash.as_bytes()[..8]);
    u64::from_le_bytes(first)
}

/// The pieces of published `blob` that `asking` is to take from the coordinator: those
/// granted to it already and not yet announced, then new ones, up to `want`. A new grant is a
/// piece `asking` lacks, that no serving worker holds, and whose grant to another serving
/// worker is absent or older than [`GRANT_TIMEOUT`]; it is recorded only for a worker that
/// serves (one that does not cannot pass it on, so it must not hold the others back).
fn grant(state: &mut State, asking: &str, blob: &BlobId, want: u32, now: Instant) -> Vec<u32> {
    let want = want.min(MAX_GRANTED);
    let Some(holder) = state.workers.get(asking) else {
        return Vec::new();
    };
    let serves = holder.serves();
    let held = holder.pieces.get(blob);
    let holds = |index: u32| held.is_some_and(|pieces| pieces.contains(&index));
    let Some(published) = state.blobs.get(blob) else {
        return Vec::new();
    };
    let count = published.blob.manifest().piece_count();
    let mut granted: Vec<u32> = published
        .grants
        .iter()
        .filter(|&(&index, (grantee, at))| {
            grantee == asking && now.duration_since(*at) < GRANT_TIMEOUT && !holds(index)
        })
        .map(|(&index, _)| index)
        .collect();
    granted.sort_unstable();
    granted.truncate(want as usize);
    let mut fresh = Vec::new();
    let mut scanned = 0;
    let cursor = published.cursor;
    while (granted.len() + fresh.len()) < want as usize && scanned < count {
        let index = (cursor + scanned) % count;
        scanned += 1;
        let taken = published.grants.get(&index).is_some_and(|(grantee, at)| {
            grantee == asking || now.duration_since(*at) < GRANT_TIMEOUT
        });
        if !taken && !holds(index) && !state.has_serving_holder(blob, index) {
            fresh.push(index);
        }
    }
    let Some(published) = state.blobs.get_mut(blob) else {
        return granted;
    };
    if let Some(&last) = fresh.last() {
        published.cursor = (last + 1) % count;
    }
    if serves {
        for &index in &fresh {
            published.grants.insert(index, (asking.to_owned(), now));
        }
    }
    granted.extend(fresh);
    granted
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
        assert!(
            tracker.locate("x", &id, 0, Instant::now()).is_none(),
            "nobody has it"
        );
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
        let found = tracker.locate("b", &id, 0, Instant::now()).unwrap();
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
        let found = tracker.locate("c", &id, 0, Instant::now()).unwrap();
        assert_eq!(found.pieces[1], vec![1], "only b, index 1 of [a, b]");
        assert_eq!(tracker.stats("a").corrupt_served, 1);
        assert_eq!(tracker.stats("c").from_peers, 100);
        // Unpublished with the batch; held pieces are still located.
        drop(publication);
        assert!(tracker.held_blobs("a").is_empty());
        assert_eq!(
            tracker
                .locate("x", &id, 0, Instant::now())
                .unwrap()
                .pieces
                .len(),
            3
        );
        tracker.forget(&["a".into(), "b".into(), "c".into()]);
        assert!(tracker.locate("x", &id, 0, Instant::now()).is_none());
    }

    fn held_by(tracker: &Tracker, worker: &str, id: &BlobId, want: u32, now: Instant) -> Vec<u32> {
        let mut granted = tracker
            .locate(worker, id, want, now)
            .unwrap()
            .from_coordinator;
        granted.sort_unstable();
        granted
    }

    #[test]
    fn the_coordinator_grants_each_piece_to_one_serving_worker_at_a_time() {
        let tracker = Arc::new(Tracker::default());
        // 40,000 bytes in 16 KiB pieces: 3 pieces.
        let b = blob(4);
        let id = b.id();
        let mut publication = tracker.publication();
        publication.add(&b);
        for w in ["a", "b", "c"] {
            tracker.register(w, &format!("http://{w}"));
        }
        tracker.register("quiet", "");
        let now = Instant::now();
        // Asking together, serving workers get disjoint slices; asking again repeats a grant.
        assert_eq!(held_by(&tracker, "a", &id, 2, now), vec![0, 1]);
        assert_eq!(held_by(&tracker, "a", &id, 2, now), vec![0, 1]);
        assert_eq!(held_by(&tracker, "b", &id, 2, now), vec![2]);
        assert!(held_by(&tracker, "c", &id, 2, now).is_empty());
        // A worker that serves nothing may take an ungranted piece, holding nobody back.
        tracker.announce("b", holding(id, vec![2])).unwrap();
        assert!(held_by(&tracker, "quiet", &id, 4, now).is_empty());
        // Once a piece is announced it comes from its holder, never again the coordinator.
        tracker.announce("a", holding(id, vec![0])).unwrap();
        let located = tracker.locate("c", &id, 4, now).unwrap();
        assert!(located.from_coordinator.is_empty());
        assert_eq!(located.pieces, vec![vec![0], vec![], vec![1]]);
        // A stalled grantee loses its grant: piece 1 goes to the next one who asks.
        let later = now + GRANT_TIMEOUT;
        assert_eq!(held_by(&tracker, "c", &id, 4, later), vec![1]);
        assert!(held_by(&tracker, "a", &id, 4, later).is_empty());
        // A grantee that leaves frees its grants at once.
        tracker.forget(&["c".into()]);
        assert_eq!(held_by(&tracker, "b", &id, 4, later), vec![1]);
        // The only holder of piece 2 found corrupt: the piece is the coordinator's to give again.
        let mut news = holding(id, vec![]);
        news.corrupt = vec![("b".into(), 2)];
        tracker.announce("a", news).unwrap();
        assert_eq!(held_by(&tracker, "a", &id, 4, later), vec![2]);
        // A worker that drops the blob is no longer counted as a holder of its pieces.
        let mut dropped = holding(id, vec![]);
        dropped.dropped = true;
        tracker.announce("a", dropped).unwrap();
        tracker.forget(&["b".into()]);
        assert_eq!(held_by(&tracker, "quiet", &id, 4, later), vec![0, 1]);
    }

    #[test]
    fn a_locate_reply_names_a_bounded_sample_of_peers_that_depends_on_who_asks() {
        let tracker = Arc::new(Tracker::default());
        let b = blob(6);
        let id = b.id();
        let mut publication = tracker.publication();
        publication.add(&b);
        let workers: Vec<String> = (0..MAX_LOCATED_PEERS * 2)
            .map(|i| format!("w{i:03}"))
            .collect();
        for w in &workers {
            tracker.register(w, &format!("http://{w}"));
            tracker.announce(w, holding(id, vec![0])).unwrap();
        }
        let sample = |asking: &str| -> Vec<String> {
            let found = tracker.locate(asking, &id, 0, Instant::now()).unwrap();
            assert_eq!(found.pieces[0].len(), MAX_LOCATED_PEERS);
            found.peers.into_iter().map(|(w, _)| w).collect()
        };
        let one = sample("w000");
        assert_eq!(one.len(), MAX_LOCATED_PEERS);
        assert!(!one.contains(&"w000".to_owned()), "never the asker");
        assert_ne!(one, sample("w001"), "another asker, another sample");
    }
}
