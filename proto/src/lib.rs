//! vcp's wire contract, generated from `proto/vcp.proto` at build time, and the client side of
//! connecting to a coordinator (TLS, bearer token) that workers and the CLI share.

/// The messages and services of `package vcp.v1`.
#[allow(missing_docs, clippy::all)]
pub mod v1 {
    include!(concat!(env!("OUT_DIR"), "/vcp.v1.rs"));
}

pub mod connect;

/// The protocol version this build speaks; carried by every message.
pub const PROTOCOL_VERSION: u32 = 6;

/// The largest message a vcp process sends or accepts (64 MiB): larger ones are refused with
/// OUT_OF_RANGE instead of exhausting memory.
pub const MAX_MESSAGE_BYTES: usize = 64 * 1024 * 1024;

/// The metadata key of the bearer token.
pub const AUTHORIZATION: &str = "authorization";
