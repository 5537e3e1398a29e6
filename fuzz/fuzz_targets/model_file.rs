//! Model files through the loaders of `vcp act` (model.json, with the forest files a V-API model
//! names beside it) and `vcp predict` (a forest file). An accepted model then acts on an image,
//! an accepted forest predicts a row.
//!
//! An input starting with the forest magic (`VCPTREES`) is a forest file without its checksum:
//! the target appends the right one, else nearly every input would stop at the checksum and the
//! trees behind it would never be read. Any other input is model.json's text; the bytes after a
//! NUL byte, if any, are the forest file `q-action-0.forest` beside it, taken as they are.
#![no_main]

use libfuzzer_sys::fuzz_target;
use std::path::PathBuf;
use std::sync::OnceLock;
use vcp_core::env::Observation;
use vcp_core::policy::load_model;
use vcp_core::trees::format::MAGIC;
use vcp_core::trees::{Forest, ForestKind};

/// A folder of this process's own for the model's files.
fn folder() -> &'static PathBuf {
    static FOLDER: OnceLock<PathBuf> = OnceLock::new();
    FOLDER.get_or_init(|| {
        let dir = std::env::temp_dir().join(format!("vcp-fuzz-model-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("a temporary folder for the model files");
        dir
    })
}

/// An image with features under the default settings: a bright square on grey.
fn percept() -> &'static Observation {
    static PERCEPT: OnceLock<Observation> = OnceLock::new();
    PERCEPT.get_or_init(|| {
        Observation::Image(image::RgbImage::from_fn(64, 64, |x, y| {
            let inside = (20..44).contains(&x) && (20..44).contains(&y);
            image::Rgb(if inside { [230; 3] } else { [40; 3] })
        }))
    })
}

fuzz_target!(|bytes: &[u8]| {
    if bytes.starts_with(&MAGIC) {
        let mut file = bytes.to_vec();
        file.extend_from_slice(blake3::hash(bytes).as_bytes());
        if let Ok(forest) = Forest::from_bytes(&file) {
            let row = vec![0.5f32; forest.n_features()];
            match forest.kind() {
                ForestKind::Regression => drop(forest.predict_row(&row)),
                ForestKind::Classification { .. } => drop(forest.predict_class_row(&row)),
            }
        }
        return;
    }
    let (model, forest) = match bytes.iter().position(|&b| b == 0) {
        Some(at) => (&bytes[..at], Some(&bytes[at + 1..])),
        None => (bytes, None),
    };
    let dir = folder();
    std::fs::write(dir.join("model.json"), model).expect("writing model.json");
    let forest_path = dir.join("q-action-0.forest");
    match forest {
        Some(forest) => std::fs::write(&forest_path, forest).expect("writing the forest file"),
        None => drop(std::fs::remove_file(&forest_path)),
    }
    if let Ok(policy) = load_model(&dir.join("model.json")) {
        let _ = policy.act(percept());
    }
});
