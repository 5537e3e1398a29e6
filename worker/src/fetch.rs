//! Getting the blobs a task names: from the cache, the cache directory, peers or the
//! coordinator.
//!
//! For a blob it lacks, a worker asks the coordinator for the manifest (checked against the
//! blob's id) and, as tracker, for who holds which piece; it fetches the missing pieces rarest
//! first, each from a holder (spread over holders by the worker's id) and from the coordinator
//! when no peer can give it. Every piece is verified before it is stored; a bad one is thrown
//! away, reported to the tracker (which stops sending others to that peer for it) and fetched
//! elsewhere. Each stored piece is announced at once, so other workers can fetch it from here
//! while this worker still fetches the rest. Up to [`PIECES_IN_FLIGHT`] pieces of a blob are
//! requested at once, so a transfer is not a sequence of round trips.

use crate::pieces::{PieceCache, manifest_from_proto};
use crate::remote::Session;
use futures_util::StreamExt as _;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use vcp_proto::connect::{BearerToken, ConnectOptions, endpoint};
use vcp_proto::v1::piece_service_client::PieceServiceClient;
use vcp_proto::v1::worker_service_client::WorkerServiceClient;
use vcp_proto::v1::{
    AnnouncePiecesRequest, CorruptPiece, GetManifestRequest, GetPieceRequest, LocatePiecesReply,
    LocatePiecesRequest,
};
use vcp_proto::{MAX_MESSAGE_BYTES, PROTOCOL_VERSION};
use vcp_shared::exec::{Blob, BlobId, Manifest};

pub(crate) type Authed = InterceptedService<Channel, BearerToken>;
type PieceClient = PieceServiceClient<Authed>;

/// How long one piece request may take before the next source is tried.
const PIECE_TIMEOUT: Duration = Duration::from_secs(30);

/// Piece requests of one blob in flight at once: a piece's round trips (request, reply,
/// announcement) overlap the next pieces' transfers.
const PIECES_IN_FLIGHT: usize = 4;

/// What to announce about one piece: held pieces, bytes from peers and from the coordinator,
/// corrupt pieces seen.
type Announce = (Vec<u32>, u64, u64, Vec<CorruptPiece>);

/// One piece as [`Fetcher::fetch_piece`] got it: the bytes with how many came from peers and
/// from the coordinator, or the last source's error; and the peers that served it corrupt.
struct FetchedPiece {
    index: u32,
    bytes: Result<(Vec<u8>, u64, u64), String>,
    corrupt: Vec<CorruptPiece>,
}

/// One place a piece can come from.
#[derive(Clone)]
enum Source {
    Peer { worker_id: String, url: String },
    Coordinator,
}

/// Fetches, verifies and caches blobs for one worker process.
pub(crate) struct Fetcher {
    cache: Arc<PieceCache>,
    coordinator: WorkerServiceClient<Authed>,
    coordinator_pieces: PieceClient,
    connect: ConnectOptions,
    token: BearerToken,
    peers: Mutex<HashMap<String, PieceClient>>,
    /// One fetch per blob at a time; the others wait for it and find the blob cached.
    fetching: Mutex<HashMap<BlobId, Arc<tokio::sync::Mutex<()>>>>,
}

impl Fetcher {
    pub(crate) fn new(
        cache: Arc<PieceCache>,
        coordinator: WorkerServiceClient<Authed>,
        channel: Channel,
        connect: ConnectOptions,
        token: BearerToken,
    ) -> Self {
        let coordinator_pieces = PieceServiceClient::with_interceptor(channel, token.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES);
        Fetcher {
            cache,
            coordinator,
            coordinator_pieces,
            connect,
            token,
            peers: Mutex::new(HashMap::new()),
            fetching: Mutex::new(HashMap::new()),
        }
    }

    /// The blobs named by `ids` (an assignment's `blobs`), in that order.
    pub(crate) async fn blobs(
        &self,
        session: &Session,
        ids: &[Vec<u8>],
    ) -> Result<Vec<Arc<Blob>>, String> {
        let mut blobs = Vec::with_capacity(ids.len());
        for raw in ids {
            let id = BlobId::from_slice(raw)
                .ok_or_else(|| format!("a blob id of {} bytes (expected 32)", raw.len()))?;
            blobs.push(self.blob(session, id).await?);
        }
        Ok(blobs)
    }

    async fn blob(&self, session: &Session, id: BlobId) -> Result<Arc<Blob>, String> {
        if let Some(blob) = self.cache.get(&id) {
            return Ok(blob);
        }
        let gate = {
            let mut fetching = self.fetching.lock().unwrap_or_else(|p| p.into_inner());
            Arc::clone(fetching.entry(id).or_default())
        };
        let _turn = gate.lock().await;
        let fetched = self.fetch(session, id).await;
        self.fetching
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .remove(&id);
        fetched.map_err(|e| format!("cannot get blob {id}: {e}"))
    }

    async fn fetch(&self, session: &Session, id: BlobId) -> Result<Arc<Blob>, String> {
        if let Some(blob) = self.cache.get(&id) {
            return Ok(blob); // fetched while we waited for our turn
        }
        // Who holds which piece is asked at the same time as the manifest (one round trip
        // instead of two; unused when the cache directory has the blob).
        let known = crate::pieces::PieceSource::manifest(&*self.cache, &id);
        let (manifest, located) = tokio::join!(
            async {
                match known {
                    Some(manifest) => Ok(manifest),
                    None => self.manifest(id).await,
                }
            },
            self.locate(session, id)
        );
        let manifest = manifest?;
        // The cache directory first: a restarted worker fetches nothing it had.
        let cache = Arc::clone(&self.cache);
        let on_disk = {
            let manifest = manifest.clone();
            tokio::task::spawn_blocking(move || cache.load(&manifest))
                .await
                .map_err(|e| e.to_string())?
        };
        if let Some(done) = on_disk {
            let all: Vec<u32> = (0..manifest.piece_count()).collect();
            self.announce(session, id, all, 0, 0, Vec::new()).await;
            self.announce_evicted(session, &done.evicted).await;
            tracing::info!(blob = %id, bytes = manifest.total_len, "blob loaded from the cache directory");
            return Ok(done.blob);
        }
        self.cache.start(manifest.clone())?;
        let missing = self.cache.missing(&id).unwrap_or_default();
        let order = fetch_order(
            &missing,
            located.as_ref(),
            manifest.piece_count(),
            &session.worker_id,
        );
        // Up to PIECES_IN_FLIGHT requests at once (in fetch order), each piece stored as it
        // completes in that order and announced by a second loop, so announcements never hold
        // back the next requests; every announcement is sent before the blob is returned.
        let (announcements, mut to_announce) = tokio::sync::mpsc::unbounded_channel::<Announce>();
        let pump = async move {
            let mut fetches = futures_util::stream::iter(order)
                .map(|(index, sources)| self.fetch_piece(&manifest, id, index, sources))
                .buffered(PIECES_IN_FLIGHT);
            while let Some(fetched) = fetches.next().await {
                let index = fetched.index;
                let (bytes, from_peers, from_coordinator) = match fetched.bytes {
                    Ok(found) => found,
                    Err(last_error) => {
                        let _ = announcements.send((Vec::new(), 0, 0, fetched.corrupt));
                        return Err(format!("piece {index}: {last_error}"));
                    }
                };
                // `piece` verified it against the manifest.
                let completed = self.cache.put_verified_piece(&id, index, bytes)?;
                let _ = announcements.send((
                    vec![index],
                    from_peers,
                    from_coordinator,
                    fetched.corrupt,
                ));
                if let Some(done) = completed {
                    return Ok(Some((done, manifest.total_len)));
                }
            }
            Ok(None)
        };
        let announce = async {
            while let Some((held, from_peers, from_coordinator, corrupt)) = to_announce.recv().await
            {
                self.announce(session, id, held, from_peers, from_coordinator, corrupt)
                    .await;
            }
        };
        let (fetched, ()) = tokio::join!(pump, announce);
        if let Some((done, total_len)) = fetched? {
            self.announce_evicted(session, &done.evicted).await;
            let cache = Arc::clone(&self.cache);
            let blob = Arc::clone(&done.blob);
            let _ = tokio::task::spawn_blocking(move || cache.persist(&blob)).await;
            tracing::debug!(blob = %id, bytes = total_len, "blob complete");
            return Ok(done.blob);
        }
        // Every piece was there already (another fetch stored them) but the blob was not whole.
        self.cache
            .get(&id)
            .ok_or_else(|| "the blob is incomplete after fetching every piece".into())
    }

    /// One piece from the first of `sources` that serves it intact.
    async fn fetch_piece(
        &self,
        manifest: &Manifest,
        id: BlobId,
        index: u32,
        sources: Vec<Source>,
    ) -> FetchedPiece {
        let mut corrupt = Vec::new();
        let mut last_error = String::from("no source");
        for source in sources {
            match self.piece(&source, manifest, id, index).await {
                Ok(bytes) => {
                    let len = bytes.len() as u64;
                    let (from_peers, from_coordinator) = match &source {
                        Source::Peer { .. } => (len, 0),
                        Source::Coordinator => (0, len),
                    };
                    return FetchedPiece {
                        index,
                        bytes: Ok((bytes, from_peers, from_coordinator)),
                        corrupt,
                    };
                }
                Err(PieceError::Corrupt(reason)) => {
                    tracing::warn!(blob = %id, piece = index, source = %source.name(), %reason,
                        "corrupt piece thrown away; fetching it elsewhere");
                    if let Source::Peer { worker_id, .. } = &source {
                        corrupt.push(CorruptPiece {
                            worker_id: worker_id.clone(),
                            index,
                        });
                    }
                    last_error = reason;
                }
                Err(PieceError::Unavailable(reason)) => {
                    tracing::debug!(blob = %id, piece = index, source = %source.name(), %reason, "piece unavailable there");
                    last_error = reason;
                }
            }
        }
        FetchedPiece {
            index,
            bytes: Err(last_error),
            corrupt,
        }
    }

    async fn manifest(&self, id: BlobId) -> Result<Manifest, String> {
        let reply = self
            .coordinator_pieces
            .clone()
            .get_manifest(GetManifestRequest {
                protocol_version: PROTOCOL_VERSION,
                blob: id.0.to_vec(),
            })
            .await
            .map_err(|s| format!("the coordinator gives no manifest: {}", s.message()))?
            .into_inner();
        let proto = reply
            .manifest
            .ok_or("the coordinator's manifest reply is empty")?;
        manifest_from_proto(proto, &id)
    }

    async fn locate(&self, session: &Session, id: BlobId) -> Option<LocatePiecesReply> {
        let request = LocatePiecesRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: session.worker_id.clone(),
            blob: id.0.to_vec(),
            session_secret: session.secret.clone(),
        };
        match self.coordinator.clone().locate_pieces(request).await {
            Ok(reply) => Some(reply.into_inner()),
            Err(status) => {
                tracing::debug!(blob = %id, error = %status.message(), "no piece locations");
                None
            }
        }
    }

    fn peer(&self, url: &str) -> Result<PieceClient, String> {
        let mut peers = self.peers.lock().unwrap_or_else(|p| p.into_inner());
        if let Some(client) = peers.get(url) {
            return Ok(client.clone());
        }
        let mut options = ConnectOptions {
            url: url.to_owned(),
            tls_domain: None,
            ..self.connect.clone()
        };
        if !url.starts_with("https://") {
            // A peer that serves plain HTTP: the TLS settings are for https peers only.
            options.tls_ca = None;
            options.tls_identity = None;
        }
        let channel = endpoint(&options)
            .map_err(|e| e.to_string())?
            .connect_lazy();
        let client = PieceServiceClient::with_interceptor(channel, self.token.clone())
            .max_decoding_message_size(MAX_MESSAGE_BYTES);
        peers.insert(url.to_owned(), client.clone());
        Ok(client)
    }

    async fn piece(
        &self,
        source: &Source,
        manifest: &Manifest,
        id: BlobId,
        index: u32,
    ) -> Result<Vec<u8>, PieceError> {
        let mut client = match source {
            Source::Peer { url, .. } => self.peer(url).map_err(PieceError::Unavailable)?,
            Source::Coordinator => self.coordinator_pieces.clone(),
        };
        let request = GetPieceRequest {
            protocol_version: PROTOCOL_VERSION,
            blob: id.0.to_vec(),
            index,
        };
        let reply = tokio::time::timeout(PIECE_TIMEOUT, client.get_piece(request))
            .await
            .map_err(|_| PieceError::Unavailable(format!("no answer within {PIECE_TIMEOUT:?}")))?
            .map_err(|s| PieceError::Unavailable(format!("{:?}: {}", s.code(), s.message())))?
            .into_inner();
        manifest
            .verify_piece(index, &reply.data)
            .map_err(|e| PieceError::Corrupt(e.to_string()))?;
        Ok(reply.data)
    }

    async fn announce(
        &self,
        session: &Session,
        id: BlobId,
        held: Vec<u32>,
        bytes_from_peers: u64,
        bytes_from_coordinator: u64,
        corrupt: Vec<CorruptPiece>,
    ) {
        let request = AnnouncePiecesRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: session.worker_id.clone(),
            blob: id.0.to_vec(),
            held,
            dropped: false,
            bytes_from_peers,
            bytes_from_coordinator,
            corrupt,
            session_secret: session.secret.clone(),
        };
        self.send_announcement(request).await;
    }

    async fn announce_evicted(&self, session: &Session, evicted: &[BlobId]) {
        for id in evicted {
            let request = AnnouncePiecesRequest {
                protocol_version: PROTOCOL_VERSION,
                worker_id: session.worker_id.clone(),
                blob: id.0.to_vec(),
                dropped: true,
                session_secret: session.secret.clone(),
                ..Default::default()
            };
            self.send_announcement(request).await;
        }
    }

    /// Tells the tracker about every whole blob in memory (after a new registration).
    pub(crate) async fn announce_all(&self, session: &Session) {
        for (id, count) in self.cache.complete_blobs() {
            self.announce(session, id, (0..count).collect(), 0, 0, Vec::new())
                .await;
        }
    }

    async fn send_announcement(&self, request: AnnouncePiecesRequest) {
        // Best effort: a lost announcement only makes this worker a less known source.
        if let Err(status) = self.coordinator.clone().announce_pieces(request).await {
            tracing::debug!(error = %status.message(), "announcement failed");
        }
    }
}

enum PieceError {
    /// The source answered with bytes that do not match the manifest.
    Corrupt(String),
    /// The source could not be reached or does not hold the piece.
    Unavailable(String),
}

impl Source {
    fn name(&self) -> String {
        match self {
            Source::Peer { worker_id, url } => format!("{worker_id} ({url})"),
            Source::Coordinator => "the coordinator".into(),
        }
    }
}

/// The missing pieces in fetch order, each with its sources: rarest first (fewest holders, then
/// lowest index), each piece's holders rotated by a hash of the worker's id and the index (so
/// workers spread over holders), then the coordinator. A tracker reply that does not match the
/// manifest (a piece list of the wrong length, unknown peer indices) is ignored where wrong.
fn fetch_order(
    missing: &[u32],
    located: Option<&LocatePiecesReply>,
    piece_count: u32,
    worker_id: &str,
) -> Vec<(u32, Vec<Source>)> {
    let holders = |index: u32| -> Vec<Source> {
        let Some(reply) = located.filter(|r| r.pieces.len() == piece_count as usize) else {
            return Vec::new();
        };
        reply.pieces[index as usize]
            .peers
            .iter()
            .filter_map(|&p| reply.peers.get(p as usize))
            .filter(|peer| !peer.url.is_empty() && peer.worker_id != worker_id)
            .map(|peer| Source::Peer {
                worker_id: peer.worker_id.clone(),
                url: peer.url.clone(),
            })
            .collect()
    };
    let spread = u64::from_le_bytes(
        blake3::hash(worker_id.as_bytes()).as_bytes()[..8]
            .try_into()
            .unwrap_or([0; 8]),
    );
    let mut order: Vec<(u32, Vec<Source>)> = missing
        .iter()
        .filter(|&&i| i < piece_count)
        .map(|&index| {
            let mut sources = holders(index);
            if !sources.is_empty() {
                let shift = (spread.wrapping_add(u64::from(index)) % sources.len() as u64) as usize;
                sources.rotate_left(shift);
            }
            (index, sources)
        })
        .collect();
    order.sort_by_key(|(index, sources)| (sources.len(), *index));
    for (_, sources) in &mut order {
        sources.push(Source::Coordinator);
    }
    order
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_proto::v1::{Peer, PieceHolders};

    fn names(sources: &[Source]) -> Vec<String> {
        sources
            .iter()
            .map(|s| match s {
                Source::Peer { worker_id, .. } => worker_id.clone(),
                Source::Coordinator => "coordinator".into(),
            })
            .collect()
    }

    #[test]
    fn rarest_pieces_come_first_and_the_coordinator_last() {
        let peer = |id: &str| Peer {
            worker_id: id.into(),
            url: format!("http://{id}"),
        };
        let reply = LocatePiecesReply {
            protocol_version: PROTOCOL_VERSION,
            peers: vec![peer("a"), peer("b"), peer("me")],
            pieces: vec![
                PieceHolders { peers: vec![0, 1] },
                PieceHolders { peers: vec![] },
                PieceHolders {
                    peers: vec![1, 2, 9],
                },
            ],
        };
        let order = fetch_order(&[0, 1, 2], Some(&reply), 3, "me");
        let indices: Vec<u32> = order.iter().map(|(i, _)| *i).collect();
        // Piece 1: nobody (only the coordinator); piece 2: one peer ("me" and the unknown
        // index 9 do not count); piece 0: two peers.
        assert_eq!(indices, vec![1, 2, 0]);
        assert_eq!(names(&order[0].1), vec!["coordinator"]);
        assert_eq!(names(&order[1].1), vec!["b", "coordinator"]);
        let mut first = names(&order[2].1);
        assert_eq!(first.pop().unwrap(), "coordinator");
        first.sort();
        assert_eq!(first, vec!["a", "b"]);
        // A reply for another piece count is not trusted.
        let order = fetch_order(&[0, 1], Some(&reply), 2, "me");
        assert!(order.iter().all(|(_, s)| names(s) == vec!["coordinator"]));
        assert!(fetch_order(&[5], None, 3, "me").is_empty());
    }
}
