//! Image bytes through vcp's one strict PNG/JPEG decoder (every image vcp reads).
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|bytes: &[u8]| {
    let _ = vcp_core::vision::decode(bytes, Path::new("fuzz.png"));
});
