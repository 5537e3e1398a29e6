//! Features are computed once per distinct image (thesis §2.6 pitfall: the same percept recurs
//! across interactions): [`FeatureGenerator`] keys them by the image's content hash, in memory
//! and, optionally, in a directory on disk that survives the process.
//!
//! Disk layout: `DIR/<config digest, 16 hex>/<image hash, 64 hex>.feat`, each a postcard-encoded
//! [`Features`] behind a version tag. A corrupt or foreign entry is recomputed and overwritten,
//! never trusted.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use serde::{Deserialize, Serialize};

use super::error::VisionError;
use super::features::{FeatureConfig, Features, Workspace, extract_picture_with, extract_with};
use super::raster::{GrayF32, Picture, decode};

const ENTRY_VERSION: u32 = 2;

/// The content hash of an image: BLAKE3 of its encoded file bytes, or of its pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct ContentHash(pub [u8; 32]);

impl ContentHash {
    /// Hash of an encoded file (PNG/JPEG bytes).
    pub fn of_bytes(bytes: &[u8]) -> Self {
        ContentHash(
            *blake3::Hasher::new_derive_key("vcp image file v1")
                .update(bytes)
                .finalize()
                .as_bytes(),
        )
    }

    /// Hash of a decoded grey image (dimensions and the bits of every pixel).
    pub fn of_gray(image: &GrayF32) -> Self {
        let mut hasher = blake3::Hasher::new_derive_key("vcp gray image v1");
        hasher.update(&(image.width as u64).to_le_bytes());
        hasher.update(&(image.height as u64).to_le_bytes());
        for p in &image.pixels {
            hasher.update(&p.to_bits().to_le_bytes());
        }
        ContentHash(*hasher.finalize().as_bytes())
    }

    /// Lower-case hexadecimal.
    pub fn to_hex(&self) -> String {
        self.0.iter().map(|b| format!("{b:02x}")).collect()
    }
}

#[derive(Serialize, Deserialize)]
struct Entry {
    version: u32,
    features: Features,
}

/// A configured feature generator with its cache.
#[derive(Debug)]
pub struct FeatureGenerator {
    config: FeatureConfig,
    memory: Mutex<HashMap<ContentHash, Arc<Features>>>,
    disk: Option<PathBuf>,
    /// Idle workspaces: a thread takes one (or makes one) per image and puts it back.
    workspaces: Mutex<Vec<Workspace>>,
}

impl FeatureGenerator {
    /// A generator that caches in memory only.
    pub fn new(config: FeatureConfig) -> Self {
        FeatureGenerator {
            config,
            memory: Mutex::new(HashMap::new()),
            disk: None,
            workspaces: Mutex::default(),
        }
    }

    /// A generator that also keeps its features under `dir` (created when first written).
    pub fn with_disk_cache(config: FeatureConfig, dir: impl Into<PathBuf>) -> Self {
        let digest = config.digest().to_hex();
        let dir = dir.into().join(&digest.as_str()[..16]);
        FeatureGenerator {
            config,
            memory: Mutex::new(HashMap::new()),
            disk: Some(dir),
            workspaces: Mutex::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &FeatureConfig {
        &self.config
    }

    /// Number of images held in memory.
    pub fn cached(&self) -> usize {
        self.memory.lock().map(|m| m.len()).unwrap_or(0)
    }

    /// Features of the PNG/JPEG file at `path` (errors name the path).
    pub fn features_of_file(&self, path: &Path) -> Result<Arc<Features>, VisionError> {
        let bytes = std::fs::read(path).map_err(|source| VisionError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        let key = ContentHash::of_bytes(&bytes);
        self.get_or_compute(key, |config, workspace| {
            let picture: Picture = decode(&bytes, path)?;
            Ok(extract_picture_with(&picture, config, workspace))
        })
    }

    /// Features of a grey image already in memory (a rendered percept).
    pub fn features_of_gray(&self, image: &GrayF32) -> Result<Arc<Features>, VisionError> {
        self.get_or_compute(ContentHash::of_gray(image), |config, workspace| {
            Ok(extract_with(image, config, workspace))
        })
    }

    fn get_or_compute(
        &self,
        key: ContentHash,
        compute: impl FnOnce(&FeatureConfig, &mut Workspace) -> Result<Features, VisionError>,
    ) -> Result<Arc<Features>, VisionError> {
        if let Some(hit) = self.memory.lock().ok().and_then(|m| m.get(&key).cloned()) {
            return Ok(hit);
        }
        let features = match self.read_disk(&key) {
            Some(f) => f,
            None => {
                let mut workspace = self
                    .workspaces
                    .lock()
                    .ok()
                    .and_then(|mut w| w.pop())
                    .unwrap_or_default();
                let computed = compute(&self.config, &mut workspace);
                if let Ok(mut idle) = self.workspaces.lock() {
                    idle.push(workspace);
                }
                let computed = computed?;
                self.write_disk(&key, &computed)?;
                computed
            }
        };
        let features = Arc::new(features);
        if let Ok(mut m) = self.memory.lock() {
            m.entry(key).or_insert_with(|| features.clone());
        }
        Ok(features)
    }

    fn entry_path(&self, key: &ContentHash) -> Option<PathBuf> {
        self.disk
            .as_ref()
            .map(|d| d.join(format!("{}.feat", key.to_hex())))
    }

    fn read_disk(&self, key: &ContentHash) -> Option<Features> {
        let bytes = std::fs::read(self.entry_path(key)?).ok()?;
        let entry: Entry = postcard::from_bytes(&bytes).ok()?;
        let f = entry.features;
        let consistent = entry.version == ENTRY_VERSION
            && f.dim == self.config.feature_dim()
            && f.descriptors.len() == f.keypoints.len() * f.dim;
        consistent.then_some(f)
    }

    fn write_disk(&self, key: &ContentHash, features: &Features) -> Result<(), VisionError> {
        let Some(path) = self.entry_path(key) else {
            return Ok(());
        };
        let io = |source| VisionError::CacheWrite {
            path: path.clone(),
            source,
        };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let entry = Entry {
            version: ENTRY_VERSION,
            features: features.clone(),
        };
        let bytes =
            postcard::to_stdvec(&entry).map_err(|e| io(std::io::Error::other(e.to_string())))?;
        // Write then rename, so that a crash never leaves a half-written entry under the final name.
        let partial = path.with_extension(format!("feat.{}.partial", std::process::id()));
        std::fs::write(&partial, bytes).map_err(io)?;
        std::fs::rename(&partial, &path).map_err(io)
    }
}
