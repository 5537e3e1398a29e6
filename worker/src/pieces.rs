//! Pieces of blobs on the wire: the piece service every node serves ([`PieceApi`], over a
//! [`PieceSource`]: the coordinator's published blobs or a worker's [`PieceCache`]), the
//! conversions of manifests and ids; the worker's content-addressed cache (`cache`), the
//! choice of which piece to fetch from where ([`plan`]) and the benchmarks' bandwidth limit
//! ([`Throttle`]).
//!
//! Everything that arrives is checked: ids are 32 bytes, manifests hash to the id asked for and
//! are consistent ([`Manifest::check`]), pieces are verified against their manifest before they
//! are stored or served.

use crate::wire::blob_id_field;
use std::sync::Arc;
use tonic::{Request, Response, Status};
use vcp_core::exec::{BlobId, Manifest};
use vcp_proto::v1::piece_service_server::PieceService;
use vcp_proto::v1::{
    BlobManifest, GetManifestReply, GetManifestRequest, GetPieceReply, GetPieceRequest,
};
use vcp_proto::{ErrorKind, PROTOCOL_VERSION, check_version};

mod cache;
pub mod plan;
pub mod throttle;

pub use cache::{Completed, PieceCache};
pub use throttle::Throttle;

/// A manifest as the wire carries it.
pub fn manifest_to_proto(manifest: &Manifest) -> BlobManifest {
    BlobManifest {
        total_len: manifest.total_len,
        piece_len: manifest.piece_len,
        pieces: manifest.pieces.iter().map(|h| h.to_vec()).collect(),
    }
}

/// A manifest from the wire: every hash 32 bytes, consistent, and hashing to `expected`.
pub fn manifest_from_proto(proto: BlobManifest, expected: &BlobId) -> Result<Manifest, String> {
    let pieces = proto
        .pieces
        .iter()
        .enumerate()
        .map(|(i, h)| {
            <[u8; 32]>::try_from(h.as_slice())
                .map_err(|_| format!("piece hash {i} is {} bytes, not 32", h.len()))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let manifest = Manifest {
        total_len: proto.total_len,
        piece_len: proto.piece_len,
        pieces,
    };
    manifest.check().map_err(|e| e.to_string())?;
    if manifest.id() != *expected {
        return Err(format!(
            "the manifest received hashes to {}, not to the blob {expected} asked for",
            manifest.id()
        ));
    }
    Ok(manifest)
}

/// What a node holds of one piece.
pub enum PieceLookup {
    /// The verified bytes.
    Piece(Vec<u8>),
    /// This node does not know the blob.
    UnknownBlob,
    /// The blob has only this many pieces.
    OutOfRange(u32),
    /// The blob is known but this piece is not here (yet).
    NotHeld,
}

/// Where a piece server's pieces come from.
pub trait PieceSource: Send + Sync + 'static {
    /// The manifest of blob `id`, if this node knows it.
    fn manifest(&self, id: &BlobId) -> Option<Manifest>;
    /// Piece `index` of blob `id`.
    fn piece(&self, id: &BlobId, index: u32) -> PieceLookup;
    /// `bytes` of pieces were just served (for the node's counters).
    fn served(&self, bytes: u64);
}

impl<S: PieceSource> PieceSource for Arc<S> {
    fn manifest(&self, id: &BlobId) -> Option<Manifest> {
        (**self).manifest(id)
    }
    fn piece(&self, id: &BlobId, index: u32) -> PieceLookup {
        (**self).piece(id, index)
    }
    fn served(&self, bytes: u64) {
        (**self).served(bytes)
    }
}

/// The piece service over `S`, optionally held to a bandwidth limit (benchmarks only).
pub struct PieceApi<S> {
    source: S,
    throttle: Option<Throttle>,
}

impl<S: PieceSource> PieceApi<S> {
    /// Serves the pieces of `source`, at the rate of `throttle` if given.
    pub fn new(source: S, throttle: Option<Throttle>) -> Self {
        PieceApi { source, throttle }
    }
}

#[tonic::async_trait]
impl<S: PieceSource> PieceService for PieceApi<S> {
    async fn get_manifest(
        &self,
        request: Request<GetManifestRequest>,
    ) -> Result<Response<GetManifestReply>, Status> {
        let request = request.into_inner();
        check_version(request.protocol_version)?;
        let id = blob_id_field(&request.blob, "blob")?;
        let manifest = self
            .source
            .manifest(&id)
            .ok_or_else(|| ErrorKind::NotFound.status(format!("blob {id} is not known here")))?;
        Ok(Response::new(GetManifestReply {
            protocol_version: PROTOCOL_VERSION,
            manifest: Some(manifest_to_proto(&manifest)),
        }))
    }

    async fn get_piece(
        &self,
        request: Request<GetPieceRequest>,
    ) -> Result<Response<GetPieceReply>, Status> {
        let request = request.into_inner();
        check_version(request.protocol_version)?;
        let id = blob_id_field(&request.blob, "blob")?;
        let index = request.index;
        match self.source.piece(&id, index) {
            PieceLookup::Piece(data) => {
                if let Some(throttle) = &self.throttle {
                    throttle.take(data.len() as u64).await;
                }
                self.source.served(data.len() as u64);
                Ok(Response::new(GetPieceReply {
                    protocol_version: PROTOCOL_VERSION,
                    data,
                }))
            }
            PieceLookup::UnknownBlob => {
                Err(ErrorKind::NotFound.status(format!("blob {id} is not known here")))
            }
            PieceLookup::OutOfRange(count) => Err(ErrorKind::OutOfRange.status(format!(
                "piece {index} does not exist: blob {id} has {count} pieces"
            ))),
            PieceLookup::NotHeld => {
                Err(ErrorKind::NotFound
                    .status(format!("piece {index} of blob {id} is not held here")))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use vcp_core::exec::Blob;

    /// A blob of `n` bytes in 16 KiB pieces, its content set by `seed` (the cache's tests too).
    pub(super) fn blob(n: usize, seed: u8) -> Blob {
        Blob::with_piece_len(
            (0..n).map(|i| (i as u8).wrapping_mul(seed)).collect(),
            16 * 1024,
        )
    }

    #[test]
    fn manifests_from_the_wire_must_hash_to_the_id_asked_for() {
        let source = blob(40_000, 7);
        let proto = manifest_to_proto(source.manifest());
        let id = source.id();
        assert_eq!(
            manifest_from_proto(proto.clone(), &id).unwrap(),
            *source.manifest()
        );
        let other = blob(40_000, 9).id();
        assert!(manifest_from_proto(proto.clone(), &other).is_err());
        let mut short = proto;
        short.pieces[0].pop();
        assert!(
            manifest_from_proto(short, &id)
                .unwrap_err()
                .contains("31 bytes")
        );
        assert_eq!(
            blob_id_field(&[1; 31], "blob").unwrap_err().code(),
            tonic::Code::InvalidArgument
        );
    }
}
