//! Protobuf bytes of each request the coordinator checks at its edge (the first byte picks the
//! RPC), decoded and checked as its handler does before acting.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vcp_coordinator::cluster::requests::{Rpc, check_encoded};

fuzz_target!(|bytes: &[u8]| {
    if let Some((&pick, message)) = bytes.split_first() {
        let _ = check_encoded(Rpc::ALL[pick as usize % Rpc::ALL.len()], message);
    }
});
