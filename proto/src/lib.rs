//! vcp's wire contract, generated from `proto/vcp.proto` at build time; the checks every
//! message passes whoever receives it (protocol version, 32-byte hash fields, sizes); the one
//! table from vcp's errors to gRPC codes ([`errors`]); and the client side of connecting to a
//! coordinator (TLS, bearer token) that workers and the CLI share.

/// The messages and services of `package vcp.v1`.
#[allow(missing_docs, clippy::all)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/vcp.v1.rs"));
}

pub mod connect;
pub mod errors;

pub use errors::{ErrorKind, WireError};
use tonic::Status;

/// The protocol version this build speaks; carried by every message.
pub const PROTOCOL_VERSION: u32 = 6;

/// The largest message a vcp process sends or accepts (64 MiB): larger ones are refused with
/// OUT_OF_RANGE instead of exhausting memory.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// The largest request a piece server accepts (requests are an id and an index).
pub const MAX_PIECE_REQUEST_BYTES: usize = 4096;

/// The metadata key of the bearer token.
pub const AUTHORIZATION: &str = "authorization";

/// Refuses a message of another protocol version.
pub fn check_version(version: u32) -> Result<(), Status> {
    if version == PROTOCOL_VERSION {
        Ok(())
    } else {
        Err(ErrorKind::OtherVersion.status(format!(
            "protocol version {version} is not supported (this node speaks version {PROTOCOL_VERSION}); \
             use the same vcp release everywhere"
        )))
    }
}

/// A hash field of a message (a blob id, a task hash): exactly 32 bytes, else INVALID_ARGUMENT
/// naming the field.
pub fn hash_field(bytes: &[u8], field: &str) -> Result<[u8; 32], Status> {
    <[u8; 32]>::try_from(bytes).map_err(|_| {
        ErrorKind::InvalidRequest.status(format!("`{field}` must be 32 bytes, got {}", bytes.len()))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn another_protocol_version_is_refused_naming_both() {
        assert!(check_version(PROTOCOL_VERSION).is_ok());
        let refused = check_version(PROTOCOL_VERSION + 1).unwrap_err();
        assert_eq!(ErrorKind::of(&refused), Some(ErrorKind::OtherVersion));
        let both = format!(
            "protocol version {} is not supported (this node speaks version {PROTOCOL_VERSION})",
            PROTOCOL_VERSION + 1
        );
        assert!(refused.message().contains(&both), "{}", refused.message());
    }

    #[test]
    fn a_hash_field_of_another_length_is_refused_naming_the_field() {
        assert_eq!(hash_field(&[7; 32], "blob").unwrap(), [7; 32]);
        let short = hash_field(&[1; 31], "result.task_hash").unwrap_err();
        assert_eq!(ErrorKind::of(&short), Some(ErrorKind::InvalidRequest));
        assert_eq!(
            short.message(),
            "`result.task_hash` must be 32 bytes, got 31"
        );
    }
}
