//! Getting the blobs a task names: from the cache, the cache directory, peers or the
//! coordinator.
//!
//! For a blob it lacks, a worker asks the coordinator for the manifest (checked against the
//! blob's id) and keeps asking the tracker, while it fetches, who holds which piece and which
//! pieces the coordinator grants it; [`PiecePlan`] chooses each request (peers first, rarest
//! first; the coordinator for its grants and as the fallback). Up to
//! [`plan::IN_FLIGHT`](crate::pieces::plan::IN_FLIGHT) requests are in flight at once. Every
//! piece is verified before it is stored; a bad one is thrown away, reported to the tracker
//! (which stops sending others to that peer for it) and fetched elsewhere. Each stored piece
//! is announced at once, so other workers fetch it from here while this worker still fetches
//! the rest.

use crate::pieces::plan::{Outcome, PiecePlan, Source};
use crate::pieces::{PieceCache, manifest_from_proto};
use crate::remote::Session;
use futures_util::StreamExt as _;
use futures_util::stream::FuturesUnordered;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use vcp_core::exec::{Blob, BlobId, Manifest};
use vcp_proto::connect::{BearerToken, ConnectOptions, endpoint};
use vcp_proto::v1::piece_service_client::PieceServiceClient;
use vcp_proto::v1::worker_service_client::WorkerServiceClient;
use vcp_proto::v1::{
    AnnouncePiecesRequest, CorruptPiece, GetManifestRequest, GetPieceRequest, LocatePiecesReply,
    LocatePiecesRequest,
};
use vcp_proto::{MAX_MESSAGE_BYTES, PROTOCOL_VERSION};

pub(crate) type Authed = InterceptedService<Channel, BearerToken>;
type PieceClient = PieceServiceClient<Authed>;

/// How long a piece request to the coordinator may take.
const PIECE_TIMEOUT: Duration = Duration::from_secs(30);

/// How long a piece request to a peer may take before the peer is taken to be stalled (and
/// avoided): a peer is one of many sources, so it gets less patience than the coordinator.
const PEER_PIECE_TIMEOUT: Duration = Duration::from_secs(10);

/// How often a worker waiting for pieces to appear at peers asks the tracker again.
const LOCATE_AGAIN: Duration = Duration::from_millis(50);

/// What to announce about one piece: held pieces, bytes from peers and from the coordinator,
/// corrupt pieces seen.
type Announce = (Vec<u32>, u64, u64, Vec<CorruptPiece>);

/// One request's end: the piece, where it was asked, and its bytes or why not.
struct Reply {
    index: u32,
    source: Source,
    bytes: Result<Vec<u8>, PieceError>,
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
        // instead of two; unused when the cache directory has the blob, whose announcement
        // then hands back the grants).
        let known = crate::pieces::PieceSource::manifest(&*self.cache, &id);
        let (manifest, located) = tokio::join!(
            async {
                match known {
                    Some(manifest) => Ok(manifest),
                    None => self.manifest(id).await,
                }
            },
            self.locate(
                session,
                id,
                crate::pieces::plan::COORDINATOR_IN_FLIGHT as u32
            )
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
        let mut plan = PiecePlan::new(
            manifest.piece_count(),
            &missing,
            &session.worker_id,
            Instant::now(),
        );
        plan.located(located);
        // Requests and tracker calls run side by side; each stored piece is announced by a
        // second loop, so announcements never hold back the next requests, and every
        // announcement is sent before the blob is returned.
        let (announcements, mut to_announce) = tokio::sync::mpsc::unbounded_channel::<Announce>();
        let pump = async move {
            let mut requests = FuturesUnordered::new();
            let mut locating = None;
            let mut locate_soon = false;
            let mut completed = None;
            while !plan.is_complete() || !requests.is_empty() {
                for (index, source) in plan.next_requests(Instant::now()) {
                    requests.push(self.request(&manifest, id, index, source));
                }
                if locate_soon && locating.is_none() && !plan.is_complete() {
                    let want = plan.want_from_coordinator();
                    locating = Some(Box::pin(self.locate(session, id, want)));
                    locate_soon = false;
                }
                tokio::select! {
                    Some(reply) = requests.next(), if !requests.is_empty() => {
                        let Reply { index, source, bytes } = reply;
                        locate_soon = true;
                        let mut corrupt = Vec::new();
                        let outcome = match bytes {
                            Ok(bytes) => {
                                let len = bytes.len() as u64;
                                // `request` verified it against the manifest.
                                if let Some(done) = self.cache.put_verified_piece(&id, index, bytes)? {
                                    completed = Some(done);
                                }
                                let (peers, coordinator) = match source {
                                    Source::Peer { .. } => (len, 0),
                                    Source::Coordinator => (0, len),
                                };
                                let _ = announcements.send((vec![index], peers, coordinator, Vec::new()));
                                Outcome::Stored
                            }
                            Err(error) => {
                                let failed = self.failed(id, index, &source, error, &mut corrupt)?;
                                if !corrupt.is_empty() {
                                    let _ = announcements.send((Vec::new(), 0, 0, corrupt));
                                }
                                failed
                            }
                        };
                        plan.done(index, outcome, Instant::now());
                    }
                    reply = async {
                        match locating.as_mut() {
                            Some(locate) => locate.await,
                            None => std::future::pending().await,
                        }
                    }, if locating.is_some() => {
                        locating = None;
                        plan.located(reply);
                    }
                    () = tokio::time::sleep(LOCATE_AGAIN), if locating.is_none() => {
                        locate_soon = true;
                    }
                }
            }
            Ok::<_, String>(completed.map(|done| (done, manifest.total_len)))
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

    /// One request for piece `index` of `id` at `source`.
    async fn request(&self, manifest: &Manifest, id: BlobId, index: u32, source: Source) -> Reply {
        let bytes = self.piece(&source, manifest, id, index).await;
        Reply {
            index,
            source,
            bytes,
        }
    }

    /// A request that failed: logged, a corrupt peer's piece noted for the tracker; the
    /// coordinator failing is the fetch's end (nothing else can serve the piece).
    fn failed(
        &self,
        id: BlobId,
        index: u32,
        source: &Source,
        error: PieceError,
        corrupt: &mut Vec<CorruptPiece>,
    ) -> Result<Outcome, String> {
        let (outcome, reason) = match error {
            PieceError::Corrupt(reason) => {
                tracing::warn!(blob = %id, piece = index, source = %source.name(), %reason,
                    "corrupt piece thrown away; fetching it elsewhere");
                if let Source::Peer { worker_id, .. } = source {
                    corrupt.push(CorruptPiece {
                        worker_id: worker_id.clone(),
                        index,
                    });
                }
                (Outcome::Corrupt, reason)
            }
            PieceError::Unavailable(reason) => {
                tracing::debug!(blob = %id, piece = index, source = %source.name(), %reason,
                    "piece unavailable there; fetching it elsewhere");
                (Outcome::Unavailable, reason)
            }
        };
        match source {
            Source::Coordinator => Err(format!("piece {index}: {reason}")),
            Source::Peer { .. } => Ok(outcome),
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

    async fn locate(&self, session: &Session, id: BlobId, want: u32) -> Option<LocatePiecesReply> {
        let request = LocatePiecesRequest {
            protocol_version: PROTOCOL_VERSION,
            worker_id: session.worker_id.clone(),
            blob: id.0.to_vec(),
            session_secret: session.secret.clone(),
            want_from_coordinator: want,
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
        let timeout = match source {
            Source::Peer { .. } => PEER_PIECE_TIMEOUT,
            Source::Coordinator => PIECE_TIMEOUT,
        };
        let reply = tokio::time::timeout(timeout, client.get_piece(request))
            .await
            .map_err(|_| PieceError::Unavailable(format!("no answer within {timeout:?}")))?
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
