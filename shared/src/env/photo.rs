//! Photographs that visual tasks show their agents: bundled ones, or any PNG/JPEG a user names.
//!
//! In a job file a photo is a string: the name of a bundled photograph ([`bundled_photos`]:
//! `"coffee"`, `"hubble"`, ...) or a path relative to the job file. Loading a job resolves it
//! into content, so a task never carries a path a worker could not open: in human-readable
//! formats (TOML, JSON) a bundled photo is its name and a file is `{ path, bytes_base64 }` (what
//! `vcp submit` sends to a coordinator); on the wire (postcard) it is the bundled name or the
//! file's bytes.

use super::EnvError;
use crate::files::FileError;
use image::RgbImage;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The bundled photographs (`assets/README.md` records each one's source and licence).
const BUNDLED: &[(&str, &[u8])] = &[
    ("coffee", include_bytes!("../../../assets/coffee.png")),
    ("chelsea", include_bytes!("../../../assets/chelsea.png")),
    ("astronaut", include_bytes!("../../../assets/astronaut.png")),
    ("rocket", include_bytes!("../../../assets/rocket.jpg")),
    ("camera", include_bytes!("../../../assets/camera.png")),
    (
        "hubble",
        include_bytes!("../../../assets/hubble_deep_field.jpg"),
    ),
];

/// The names of the bundled photographs.
pub fn bundled_photos() -> Vec<&'static str> {
    BUNDLED.iter().map(|(name, _)| *name).collect()
}

/// A photo a job names that cannot be shown. Its `Display` is what the job file's key expected.
#[derive(Debug, thiserror::Error)]
pub enum PhotoError {
    /// Neither a bundled name nor a readable file.
    #[error("a bundled photo ({}) or an image file: {}", bundled_photos().join(", "), .0)]
    Unreadable(FileError),
    /// The file's bytes are not a PNG or JPEG image.
    #[error("{0}")]
    NotAnImage(String),
}

/// A photograph as a task refers to it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Photo {
    /// A bundled photograph, by name.
    Bundled(String),
    /// A user's file: its path as written in the job file, and its bytes.
    File {
        /// The path as the job file gives it (for messages).
        path: String,
        /// The encoded image.
        bytes: Vec<u8>,
    },
    /// A path not yet read (only between parsing and [`Photo::resolve`]).
    Unresolved(String),
}

impl Photo {
    /// Reads a user's file from `files`; bundled names need nothing.
    pub fn resolve<'a>(
        &mut self,
        files: impl Into<crate::files::JobFiles<'a>>,
    ) -> Result<(), PhotoError> {
        let Photo::Unresolved(name) = self else {
            return Ok(());
        };
        if BUNDLED.iter().any(|(b, _)| b == name) {
            *self = Photo::Bundled(name.clone());
            return Ok(());
        }
        let bytes = files
            .into()
            .read(
                std::path::Path::new(name.as_str()),
                crate::limits::MAX_IMAGE_FILE_BYTES,
            )
            .map_err(PhotoError::Unreadable)?;
        // Decode once now so that a corrupt file is refused at load time, naming it.
        decode(&bytes, name).map_err(PhotoError::NotAnImage)?;
        *self = Photo::File {
            path: name.clone(),
            bytes,
        };
        Ok(())
    }

    /// The name or path, for messages.
    pub fn label(&self) -> &str {
        match self {
            Photo::Bundled(name) | Photo::Unresolved(name) => name,
            Photo::File { path, .. } => path,
        }
    }

    /// Decodes the photograph to RGB.
    pub fn load(&self) -> Result<RgbImage, EnvError> {
        match self {
            Photo::Bundled(name) => {
                let (_, bytes) = BUNDLED
                    .iter()
                    .find(|(b, _)| b == name)
                    .ok_or_else(|| EnvError::Config(format!("no bundled photo named {name:?}")))?;
                decode(bytes, name).map_err(EnvError::Config)
            }
            Photo::File { path, bytes } => decode(bytes, path).map_err(EnvError::Config),
            Photo::Unresolved(path) => Err(EnvError::Config(format!(
                "photo {path:?} was never read (the job was not loaded through load_job)"
            ))),
        }
    }

    /// A photograph given as pixels rather than read from a file: `image` encoded as PNG,
    /// named `path` in messages.
    pub fn of_image(path: &str, image: &RgbImage) -> Photo {
        let mut bytes = Vec::new();
        image
            .write_to(
                &mut std::io::Cursor::new(&mut bytes),
                image::ImageFormat::Png,
            )
            .expect("PNG encoding into memory cannot fail for an RGB image");
        Photo::File {
            path: path.to_owned(),
            bytes,
        }
    }
}

fn decode(bytes: &[u8], label: &str) -> Result<RgbImage, String> {
    use crate::vision::VisionError;
    crate::vision::decode_image(bytes, std::path::Path::new(label))
        .map(|img| img.to_rgb8())
        .map_err(|e| match e {
            VisionError::Decode { reason, .. } => {
                format!("{label} is not a readable PNG or JPEG image: {reason}")
            }
            other => other.to_string(),
        })
}

/// The human-readable forms: a name or path, or a file with its content.
#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum HumanPhoto {
    Name(String),
    Embedded { path: String, bytes_base64: String },
}

impl Serialize for Photo {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        if serializer.is_human_readable() {
            use base64::Engine;
            return match self {
                Photo::File { path, bytes } => HumanPhoto::Embedded {
                    path: path.clone(),
                    bytes_base64: base64::engine::general_purpose::STANDARD.encode(bytes),
                }
                .serialize(serializer),
                other => serializer.serialize_str(other.label()),
            };
        }
        match self {
            Photo::Bundled(name) => WirePhoto::Bundled(name.clone()).serialize(serializer),
            Photo::File { path, bytes } => WirePhoto::File {
                path: path.clone(),
                bytes: bytes.clone(),
            }
            .serialize(serializer),
            Photo::Unresolved(path) => Err(serde::ser::Error::custom(format!(
                "photo {path:?} must be resolved before it is sent"
            ))),
        }
    }
}

impl<'de> Deserialize<'de> for Photo {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        if deserializer.is_human_readable() {
            use base64::Engine;
            return match HumanPhoto::deserialize(deserializer)? {
                HumanPhoto::Name(name) => Ok(Photo::Unresolved(name)),
                HumanPhoto::Embedded { path, bytes_base64 } => {
                    let bytes = base64::engine::general_purpose::STANDARD
                        .decode(bytes_base64.as_bytes())
                        .map_err(|e| {
                            serde::de::Error::custom(format!(
                                "photo {path:?}: bytes_base64 is not base64: {e}"
                            ))
                        })?;
                    Ok(Photo::File { path, bytes })
                }
            };
        }
        Ok(match WirePhoto::deserialize(deserializer)? {
            WirePhoto::Bundled(name) => Photo::Bundled(name),
            WirePhoto::File { path, bytes } => Photo::File { path, bytes },
        })
    }
}

#[derive(Serialize, Deserialize)]
enum WirePhoto {
    Bundled(String),
    File { path: String, bytes: Vec<u8> },
}

/// The `w`×`h` crop of `image` whose top-left corner is (`x`, `y`), clamped inside the image.
pub fn crop(image: &RgbImage, x: i64, y: i64, w: u32, h: u32) -> RgbImage {
    let max_x = i64::from(image.width().saturating_sub(w));
    let max_y = i64::from(image.height().saturating_sub(h));
    let x = x.clamp(0, max_x) as u32;
    let y = y.clamp(0, max_y) as u32;
    image::imageops::crop_imm(image, x, y, w.min(image.width()), h.min(image.height())).to_image()
}
