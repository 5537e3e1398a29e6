//! CSV text through the dataset readers of extra-trees jobs and `vcp predict`.
#![no_main]

use libfuzzer_sys::fuzz_target;
use vcp_core::trees::{features_from_csv, learning_set_from_csv};

fuzz_target!(|text: &str| {
    for target in ["label", "target", "y"] {
        let _ = learning_set_from_csv(text, target, false);
        let _ = learning_set_from_csv(text, target, true);
    }
    let _ = features_from_csv(text, &["x".to_owned(), "a".to_owned()]);
});
