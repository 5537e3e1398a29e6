//! vcp's wire contract, generated from `proto/vcp.proto` at build time.

/// The messages of `package vcp.v1`.
#[allow(missing_docs, clippy::all)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/vcp.v1.rs"));
}

/// The protocol version this build speaks; carried by every message.
pub const PROTOCOL_VERSION: u32 = 1;
