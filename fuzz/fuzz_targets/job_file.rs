//! Job file text through the parser and validator of `vcp run` and `vcp submit` (files named
//! relative to the examples' folder) and of SubmitJob (resolved: no path may be read). An
//! accepted job is written back in its resolved form, as `vcp submit` sends it.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::Path;
use vcp_core::job::{parse_job, parse_submitted_job};

fuzz_target!(|text: &str| {
    let examples = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples"));
    if let Ok(job) = parse_job(text, Path::new("fuzz.toml"), examples) {
        let _ = job.to_resolved_toml();
    }
    let _ = parse_submitted_job(text, Path::new("submitted job"));
});
