//! Drawing keypoints onto a colour image, so that a user can see what the learner sees: a circle
//! of radius 2σ around each keypoint and a tick from its centre along its orientation.

use std::path::Path;

use image::{ImageFormat, Rgb, RgbImage};

use super::error::VisionError;
use super::keypoint::Keypoint;

/// Circle radius in keypoint σ's.
const RADIUS_FACTOR: f32 = 2.0;
/// Smallest radius drawn, in pixels, so that fine-scale keypoints stay visible.
const MIN_RADIUS: f32 = 3.0;
/// Colours cycled over keypoints so that overlapping circles stay distinguishable.
const PALETTE: [[u8; 3]; 6] = [
    [0, 255, 0],
    [255, 64, 64],
    [64, 160, 255],
    [255, 220, 0],
    [255, 0, 255],
    [0, 255, 255],
];

/// Draws every keypoint of `keypoints` onto `image` (coordinates in the image's pixels).
pub fn draw_keypoints(image: &mut RgbImage, keypoints: &[Keypoint]) {
    for (i, kp) in keypoints.iter().enumerate() {
        let colour = Rgb(PALETTE[i % PALETTE.len()]);
        let radius = (RADIUS_FACTOR * kp.scale).max(MIN_RADIUS);
        // Enough steps that neighbouring dots touch.
        let steps = ((2.0 * std::f32::consts::PI * radius).ceil() as usize).max(16);
        for s in 0..steps {
            let t = s as f32 * 2.0 * std::f32::consts::PI / steps as f32;
            plot(
                image,
                kp.x + radius * t.cos(),
                kp.y + radius * t.sin(),
                colour,
            );
        }
        let length = radius.ceil() as usize;
        for s in 0..=length {
            let r = s as f32;
            plot(
                image,
                kp.x + r * kp.angle.cos(),
                kp.y + r * kp.angle.sin(),
                colour,
            );
        }
    }
}

/// Draws a circle of `radius` pixels around `(x, y)`.
pub fn draw_circle(image: &mut RgbImage, x: f32, y: f32, radius: f32, colour: Rgb<u8>) {
    let steps = ((2.0 * std::f32::consts::PI * radius).ceil() as usize).max(16);
    for s in 0..steps {
        let t = s as f32 * 2.0 * std::f32::consts::PI / steps as f32;
        plot(image, x + radius * t.cos(), y + radius * t.sin(), colour);
    }
}

/// Draws the segment from `from` to `to` (`[x, y]` in pixels).
pub fn draw_segment(image: &mut RgbImage, from: [f32; 2], to: [f32; 2], colour: Rgb<u8>) {
    let length = (to[0] - from[0]).hypot(to[1] - from[1]);
    let steps = (length.ceil() as usize).max(1);
    for s in 0..=steps {
        let t = s as f32 / steps as f32;
        plot(
            image,
            from[0] + t * (to[0] - from[0]),
            from[1] + t * (to[1] - from[1]),
            colour,
        );
    }
}

/// The colour [`draw_keypoints`] gives its `i`-th item, for pictures that tell items apart.
pub fn palette_colour(i: usize) -> Rgb<u8> {
    Rgb(PALETTE[i % PALETTE.len()])
}

fn plot(image: &mut RgbImage, x: f32, y: f32, colour: Rgb<u8>) {
    let (x, y) = (x.round(), y.round());
    if x >= 0.0 && y >= 0.0 && (x as u32) < image.width() && (y as u32) < image.height() {
        image.put_pixel(x as u32, y as u32, colour);
    }
}

/// Writes `image` as a PNG file; the error names `path`.
pub fn save_png(image: &RgbImage, path: &Path) -> Result<(), VisionError> {
    image
        .save_with_format(path, ImageFormat::Png)
        .map_err(|e| VisionError::Write {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
}
