//! What the `vcp` command's integration tests share: the built binary, the bundled examples,
//! and a user's own photograph and layout for the learners' tests.
// Each test file is its own crate and uses a part of this module.
#![allow(dead_code)]

use assert_cmd::Command;
use std::path::{Path, PathBuf};

/// The `vcp` binary cargo built for these tests.
pub fn vcp() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vcp"))
}

/// A bundled example job file, by file name.
pub fn example(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../examples")
        .join(name)
}

/// A photograph of one's own, 320×200: smooth colour gradients with a grid of dark dots.
pub fn users_photo() -> image::RgbImage {
    image::RgbImage::from_fn(320, 200, |x, y| {
        let dot = (x % 23 < 4 && y % 19 < 4) || ((x + 2 * y) % 41 < 3);
        if dot {
            image::Rgb([20, 20, 30])
        } else {
            image::Rgb([
                (x * 255 / 320) as u8,
                (y * 255 / 200) as u8,
                ((x * y) % 256) as u8,
            ])
        }
    })
}

/// The layout both tests learn on: the start at row 1, column 1 of a 6×4 grid.
pub const LAYOUT: &str = "######\n#S..G#\n#.#..#\n######\n";

/// The 64-pixel view of the start cell of [`LAYOUT`] over [`users_photo`]: the crop at its
/// column and row, views spread evenly over the photograph.
pub fn start_view(photo: &image::RgbImage) -> image::RgbImage {
    let (sx, sy) = ((320 - 64) as f64 / 5.0, (200 - 64) as f64 / 3.0);
    image::imageops::crop_imm(photo, sx.round() as u32, sy.round() as u32, 64, 64).to_image()
}
