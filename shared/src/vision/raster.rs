//! Images as vcp sees them (thesis §3.1): a floating-point grey-level raster in [0, 1], with the
//! decoded colour kept beside it for drawing and for colour descriptors.
//!
//! Only the PNG and JPEG decoders of the `image` crate are compiled in; anything else, and any
//! missing, truncated or corrupt file, is a [`VisionError`] that names the path.

use std::path::{Path, PathBuf};

use image::{DynamicImage, ImageFormat, ImageReader, Limits, RgbImage};

use super::error::VisionError;

/// A row-major single-channel `f32` image. Intensities of loaded images are in [0, 1].
#[derive(Debug, Clone, PartialEq, Default)]
pub struct GrayF32 {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `width * height` intensities, row after row.
    pub pixels: Vec<f32>,
}

impl GrayF32 {
    /// A `width × height` image filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Self {
        GrayF32 {
            width,
            height,
            pixels: vec![value; width * height],
        }
    }

    /// Wraps raw row-major pixels; `None` when `pixels.len() != width * height`.
    pub fn from_pixels(width: usize, height: usize, pixels: Vec<f32>) -> Option<Self> {
        (pixels.len() == width * height).then_some(GrayF32 {
            width,
            height,
            pixels,
        })
    }

    /// An image whose pixel `(x, y)` is `f(x, y)`: the way tests build synthetic scenes.
    pub fn from_fn(width: usize, height: usize, mut f: impl FnMut(usize, usize) -> f32) -> Self {
        let mut pixels = Vec::with_capacity(width * height);
        for y in 0..height {
            for x in 0..width {
                pixels.push(f(x, y));
            }
        }
        GrayF32 {
            width,
            height,
            pixels,
        }
    }

    /// The pixel at `(x, y)`; panics outside the image (an internal indexing bug, not user data).
    #[inline]
    pub fn at(&self, x: usize, y: usize) -> f32 {
        self.pixels[y * self.width + x]
    }

    /// One row of pixels.
    #[inline]
    pub fn row(&self, y: usize) -> &[f32] {
        &self.pixels[y * self.width..(y + 1) * self.width]
    }

    /// Bilinear interpolation at a real position, clamped to the image.
    pub fn sample(&self, x: f32, y: f32) -> f32 {
        let x = x.clamp(0.0, (self.width - 1) as f32);
        let y = y.clamp(0.0, (self.height - 1) as f32);
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f32, y - y0 as f32);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bottom = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        top * (1.0 - fy) + bottom * fy
    }

    /// Converts 8-bit luma, mapping 0..=255 to 0..=1.
    pub fn from_luma8(image: &image::GrayImage) -> Self {
        let pixels = image
            .as_raw()
            .iter()
            .map(|&v| f32::from(v) / 255.0)
            .collect();
        GrayF32 {
            width: image.width() as usize,
            height: image.height() as usize,
            pixels,
        }
    }

    /// Back to 8-bit luma (rounded, clamped), for writing and for comparison with other tools.
    pub fn to_luma8(&self) -> image::GrayImage {
        let raw = self
            .pixels
            .iter()
            .map(|&v| (v * 255.0).round().clamp(0.0, 255.0) as u8)
            .collect();
        image::GrayImage::from_raw(self.width as u32, self.height as u32, raw)
            .expect("GrayF32 invariant: pixels.len() == width * height")
    }
}

/// A decoded image: its grey levels for the detectors and its colour for drawing.
#[derive(Debug, Clone)]
pub struct Picture {
    /// Grey levels in [0, 1] (ITU-R BT.601 luma of the colour image).
    pub gray: GrayF32,
    /// The colour image as decoded (grey images are replicated to three channels).
    pub rgb: RgbImage,
}

impl Picture {
    /// Builds a picture from an already decoded image.
    pub fn from_dynamic(image: DynamicImage) -> Self {
        let gray = GrayF32::from_luma8(&image.to_luma8());
        Picture {
            gray,
            rgb: image.into_rgb8(),
        }
    }
}

/// Loads a PNG or JPEG file. The error names `path` whether it is missing, truncated, of another
/// format, or absurdly large.
pub fn load(path: &Path) -> Result<Picture, VisionError> {
    // Bounded: a path the user gives may be a device such as /dev/zero.
    let bytes = crate::limits::read_bounded(path, crate::limits::MAX_IMAGE_FILE_BYTES).map_err(
        |source| VisionError::Read {
            path: path.to_path_buf(),
            source,
        },
    )?;
    decode(&bytes, path)
}

/// Decodes PNG or JPEG bytes; `label` is the path (or any name) used in error messages.
pub fn decode(bytes: &[u8], label: &Path) -> Result<Picture, VisionError> {
    decode_image(bytes, label).map(Picture::from_dynamic)
}

/// Decodes PNG or JPEG bytes strictly, the one decoder of every image vcp reads: the file size
/// and the dimensions the header declares are checked against [`crate::limits`] before any
/// pixel is decoded (a decompression bomb is refused without allocating), and a file cut short
/// is an error, not an image completed with grey.
pub fn decode_image(bytes: &[u8], label: &Path) -> Result<DynamicImage, VisionError> {
    use crate::limits::{MAX_IMAGE_FILE_BYTES, MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE, human_bytes};
    let decode_error = |reason: String| VisionError::Decode {
        path: PathBuf::from(label),
        reason,
    };
    if bytes.len() as u64 > MAX_IMAGE_FILE_BYTES {
        return Err(decode_error(format!(
            "the file has {} bytes, more than the {} vcp reads",
            bytes.len(),
            human_bytes(MAX_IMAGE_FILE_BYTES)
        )));
    }
    let reader = || {
        ImageReader::new(std::io::Cursor::new(bytes))
            .with_guessed_format()
            .map_err(|e| decode_error(e.to_string()))
    };
    let format = reader()?.format();
    match format {
        Some(ImageFormat::Png) => {}
        Some(ImageFormat::Jpeg) => check_jpeg_complete(bytes).map_err(decode_error)?,
        _ => return Err(decode_error("not a PNG or JPEG file".to_owned())),
    }
    let (width, height) = reader()?
        .into_dimensions()
        .map_err(|e| decode_error(e.to_string()))?;
    let pixels = u64::from(width) * u64::from(height);
    if width == 0
        || height == 0
        || width > MAX_IMAGE_SIDE
        || height > MAX_IMAGE_SIDE
        || pixels > MAX_IMAGE_PIXELS
    {
        return Err(VisionError::Dimensions {
            path: PathBuf::from(label),
            width,
            height,
        });
    }
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_IMAGE_SIDE);
    limits.max_image_height = Some(MAX_IMAGE_SIDE);
    // 16-bit RGBA, the widest PNG, is 8 bytes a pixel.
    limits.max_alloc = Some(MAX_IMAGE_PIXELS * 8);
    let mut reader = reader()?;
    reader.limits(limits);
    reader.decode().map_err(|e| decode_error(e.to_string()))
}

/// A JPEG's last scan must be followed by its end-of-image marker (FF D9). The decoder fills a
/// truncated scan with grey without an error; inside a scan's entropy-coded data a 0xFF byte is
/// always followed by 0x00 or a restart marker, so the last FF DA (start of scan) found is the
/// real last scan, and an FF D9 after it is the end of the image.
fn check_jpeg_complete(bytes: &[u8]) -> Result<(), String> {
    let last_scan = bytes
        .windows(2)
        .rposition(|w| w == [0xFF, 0xDA])
        .ok_or("truncated JPEG: no scan (start-of-scan marker FF DA)")?;
    if bytes[last_scan..].windows(2).any(|w| w == [0xFF, 0xD9]) {
        Ok(())
    } else {
        Err(format!(
            "truncated JPEG: {} bytes with no end-of-image marker (FF D9) after the last scan",
            bytes.len()
        ))
    }
}
