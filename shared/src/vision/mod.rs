//! Visual features: scale space, interest points, local descriptors and presence tests
//! (thesis ch. 3 and Def. 4.3).
//!
//! What RLVC, V-API and RLJC perceive. An image ([`raster`]) is smoothed into a Gaussian scale
//! space ([`blur`], [`scale_space`]); interest points are found by the Harris corner detector
//! ([`harris`]) or by difference-of-Gaussians extrema ([`dog`]) at a threshold [`calibrate`]
//! can choose from the task's views, and given dominant orientations ([`orientation`]), or laid
//! on a regular grid ([`dense`]); each is described by a 128-d SIFT vector ([`sift`]) or by the
//! five Gaussian-derivative invariants of its local jet ([`jet`]), with the colour moments of
//! its patch ([`colour`]) appended. [`features`] composes a detector
//! with a descriptor as a job file configures it, [`cache`] computes each distinct image once,
//! [`presence`] and [`index`] decide whether a feature is present in an image (RLVC's inner
//! loop), and [`draw`] shows the keypoints. Beside the local features, [`appearance`] gives a
//! view's global colour layout, a real-valued vector that sees every view.
//!
//! ```no_run
//! use vcp_core::vision::{self, FeatureConfig};
//! # fn main() -> Result<(), vision::VisionError> {
//! let picture = vision::load(std::path::Path::new("assets/camera.png"))?;
//! let features = vision::extract_picture(&picture, &FeatureConfig::default());
//! println!("{} keypoints", features.len());
//! let mut drawn = picture.rgb.clone();
//! vision::draw_keypoints(&mut drawn, &features.keypoints);
//! vision::save_png(&drawn, std::path::Path::new("keypoints.png"))?;
//! # Ok(()) }
//! ```

pub mod appearance;
pub mod blur;
pub mod cache;
pub mod calibrate;
pub mod colour;
pub mod dense;
pub mod dog;
pub mod draw;
pub mod error;
pub mod features;
pub mod harris;
pub mod index;
pub mod jet;
pub mod keypoint;
pub mod orientation;
pub mod presence;
pub mod raster;
pub mod scale_space;
pub mod sift;

pub use appearance::{AppearanceConfig, ColourSpace, colour_layout};
pub use cache::{ContentHash, FeatureGenerator};
pub use draw::{draw_circle, draw_keypoints, draw_segment, palette_colour, save_png};
pub use error::VisionError;
pub use features::{
    DescriptorKind, DetectorKind, FeatureConfig, Features, Workspace, extract, extract_picture,
    extract_picture_with, extract_with,
};
pub use index::PresenceIndex;
pub use keypoint::Keypoint;
pub use presence::{Bitset, DescriptorSet};
pub use raster::{GrayF32, Picture, decode, decode_image, load};
