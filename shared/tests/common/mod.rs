//! Scenes shared by the learners' visual tests.

use vcp_shared::env::Photo;

/// A photograph of plain colour squares, one per cell of the small layout (7 × 6 cells of
/// `view` pixels): no texture anywhere, so no view has an interest point.
pub fn colour_squares(view: u32) -> Photo {
    let level = |i: usize| [30u8, 140, 250][i % 3];
    let photo = image::RgbImage::from_fn(7 * view, 6 * view, |x, y| {
        // Consecutive cells get consecutive base-3 digits: the 16 free cells all differ.
        let cell = (y / view * 7 + x / view) as usize;
        image::Rgb([level(cell), level(cell / 3), level(cell / 9)])
    });
    let mut bytes = Vec::new();
    photo
        .write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .unwrap();
    Photo::File {
        path: "colour-squares.png".into(),
        bytes,
    }
}
