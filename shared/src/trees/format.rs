//! The model file: a versioned, checksummed, little-endian encoding of a [`Forest`].
//!
//! Every field is written explicitly (never struct memory), so the bytes are the same on every
//! machine and a forest's bytes are a function of its content alone. The layout is described
//! field by field in `docs/trees.md`; in short:
//!
//! ```text
//! header   "VCPTREES" · version u32 · kind u32 · n_features u32 · n_classes u32 · n_trees u32
//! tree ×n  n_nodes u32 · n_distributions u32 · node (12 bytes) ×n_nodes · f64 ×(n_distributions·n_classes)
//! trailer  BLAKE3-256 of every byte before it
//! node     split: feature u32 · threshold f32 · right u32
//!          leaf:  0xFFFFFFFF · value f64  |  0xFFFFFFFE · class u32 · 0 u32  |  0xFFFFFFFD · row u32 · 0 u32
//! ```
//!
//! Reading checks, in order: the magic, the version (a newer one is refused by name), the
//! checksum (which catches truncation and corruption), then every count and node; a file that
//! fails any check is refused with a [`FormatError`] and never panics.

use std::path::Path;
use std::sync::Arc;

use crate::exec::{Blob, Shared};

use super::data::MAX_FEATURES;
use super::forest::{Forest, ForestKind};
use super::tree::{Node, Tree};

/// The first eight bytes of every model file.
pub const MAGIC: [u8; 8] = *b"VCPTREES";

/// The format version this build writes and the newest it reads.
pub const FORMAT_VERSION: u32 = 1;

const HEADER_BYTES: usize = 28;
const CHECKSUM_BYTES: usize = 32;
/// Bytes of one encoded node.
pub const NODE_BYTES: usize = 12;

const TAG_VALUE: u32 = 0xFFFF_FFFF;
const TAG_CLASS: u32 = 0xFFFF_FFFE;
const TAG_DISTRIBUTION: u32 = 0xFFFF_FFFD;
const _: () = assert!(MAX_FEATURES as u64 <= TAG_DISTRIBUTION as u64);

/// Why a model file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FormatError {
    /// The bytes do not start with [`MAGIC`].
    #[error("not a vcp Extra-Trees model (the file does not start with \"VCPTREES\")")]
    NotAModel,
    /// The file was written by a newer vcp.
    #[error(
        "model format version {found} is newer than this build of vcp reads (version {supported}); upgrade vcp"
    )]
    NewerVersion {
        /// The version in the file.
        found: u32,
        /// [`FORMAT_VERSION`].
        supported: u32,
    },
    /// The version field is not one vcp ever wrote.
    #[error("model format version {0} is not a version vcp ever wrote")]
    UnknownVersion(u32),
    /// The file is shorter than its header and checksum.
    #[error("model file is truncated: {len} bytes is shorter than the smallest model")]
    Truncated {
        /// The file's length.
        len: usize,
    },
    /// The checksum does not match the content.
    #[error("model file is corrupted or truncated: its BLAKE3 checksum does not match its content")]
    Checksum,
    /// The checksum matches but the content is not a valid forest.
    #[error("model file is malformed: {0}")]
    Malformed(String),
    /// The file could not be read or written.
    #[error("cannot {action} model file {path}: {source}")]
    Io {
        /// "read" or "write".
        action: &'static str,
        /// The file.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
}

impl Forest {
    /// The model file bytes of this forest (see the module docs).
    pub fn to_bytes(&self) -> Vec<u8> {
        self.encode(false).0
    }

    /// The model file bytes, after the length prefix postcard writes before a byte string
    /// when `prefixed` (so the buffer is this forest's postcard encoding); returns the buffer
    /// and where the model starts in it.
    fn encode(&self, prefixed: bool) -> (Vec<u8>, usize) {
        let sizes: Vec<usize> = self
            .trees()
            .iter()
            .map(|t| 8 + t.n_nodes() * NODE_BYTES + t.distributions().len() * 8)
            .collect();
        let model_len = HEADER_BYTES + CHECKSUM_BYTES + sizes.iter().sum::<usize>();
        let mut out = Vec::with_capacity(model_len + 10);
        if prefixed {
            // postcard's length of a byte string: an unsigned LEB128 varint.
            let mut len = model_len;
            while len >= 0x80 {
                out.push((len as u8 & 0x7f) | 0x80);
                len >>= 7;
            }
            out.push(len as u8);
        }
        let start = out.len();
        out.extend_from_slice(&MAGIC);
        let (kind, n_classes) = match self.kind() {
            ForestKind::Regression => (0u32, 0u32),
            ForestKind::Classification { n_classes } => (1, n_classes),
        };
        for word in [
            FORMAT_VERSION,
            kind,
            self.n_features() as u32,
            n_classes,
            self.trees().len() as u32,
        ] {
            out.extend_from_slice(&word.to_le_bytes());
        }
        // Each tree's section is written in place, in parallel (a model can hold millions of
        // nodes): its size is known beforehand.
        let header = out.len();
        out.resize(header + sizes.iter().sum::<usize>(), 0);
        let mut sections = Vec::with_capacity(sizes.len());
        let mut rest = &mut out[header..];
        for &size in &sizes {
            let (section, after) = rest.split_at_mut(size);
            sections.push(section);
            rest = after;
        }
        {
            use rayon::prelude::*;
            sections
                .into_par_iter()
                .zip(self.trees().par_iter())
                .for_each(|(section, tree)| write_tree(tree, section));
        }
        let checksum = checksum(&out[start..]);
        out.extend_from_slice(checksum.as_bytes());
        (out, start)
    }

    /// Reads a forest from model file bytes, refusing anything but a complete, intact file of
    /// a version this build reads.
    pub fn from_bytes(bytes: &[u8]) -> Result<Forest, FormatError> {
        if bytes.len() < MAGIC.len() || bytes[..MAGIC.len()] != MAGIC {
            return Err(FormatError::NotAModel);
        }
        let mut header = Reader {
            bytes,
            at: MAGIC.len(),
        };
        let version = header
            .u32()
            .map_err(|_| FormatError::Truncated { len: bytes.len() })?;
        if version > FORMAT_VERSION {
            return Err(FormatError::NewerVersion {
                found: version,
                supported: FORMAT_VERSION,
            });
        }
        if version == 0 {
            return Err(FormatError::UnknownVersion(version));
        }
        if bytes.len() < HEADER_BYTES + CHECKSUM_BYTES {
            return Err(FormatError::Truncated { len: bytes.len() });
        }
        let (content, checksum) = bytes.split_at(bytes.len() - CHECKSUM_BYTES);
        if self::checksum(content).as_bytes() != checksum {
            return Err(FormatError::Checksum);
        }
        let mut reader = Reader {
            bytes: content,
            at: header.at,
        };
        let kind = reader.u32()?;
        let n_features = reader.u32()?;
        let n_classes = reader.u32()?;
        let n_trees = reader.u32()?;
        let kind = match (kind, n_classes) {
            (0, 0) => ForestKind::Regression,
            (1, n) if n > 0 => ForestKind::Classification { n_classes: n },
            _ => {
                return Err(FormatError::Malformed(format!(
                    "forest kind {kind} with {n_classes} classes"
                )));
            }
        };
        if n_features as usize > MAX_FEATURES {
            return Err(FormatError::Malformed(format!("{n_features} attributes")));
        }
        let in_tree = |t: usize| {
            move |e| match e {
                FormatError::Malformed(why) => FormatError::Malformed(format!("tree {t}: {why}")),
                other => other,
            }
        };
        // The trees' byte ranges in order, then the trees parsed and checked in parallel (a
        // model can hold millions of nodes); the first error in tree order is the one reported.
        let mut sections = Vec::new();
        for t in 0..n_trees as usize {
            sections.push(reader.tree_section(n_classes).map_err(in_tree(t))?);
        }
        let parsed: Vec<Result<Tree, FormatError>> = {
            use rayon::prelude::*;
            sections.par_iter().map(|s| s.parse(n_classes)).collect()
        };
        let mut trees = Vec::with_capacity(parsed.len());
        for (t, tree) in parsed.into_iter().enumerate() {
            trees.push(tree.map_err(in_tree(t))?);
        }
        if reader.at != content.len() {
            return Err(FormatError::Malformed(format!(
                "{} unexpected bytes after the last tree",
                content.len() - reader.at
            )));
        }
        Forest::new(kind, n_features as usize, trees)
            .map_err(|e| FormatError::Malformed(e.to_string()))
    }

    /// Writes the model file to `path`.
    pub fn save(&self, path: &Path) -> Result<(), FormatError> {
        std::fs::write(path, self.to_bytes()).map_err(|source| FormatError::Io {
            action: "write",
            path: path.display().to_string(),
            source,
        })
    }

    /// Reads the model file at `path`.
    pub fn load(path: &Path) -> Result<Forest, FormatError> {
        let bytes = std::fs::read(path).map_err(|source| FormatError::Io {
            action: "read",
            path: path.display().to_string(),
            source,
        })?;
        Forest::from_bytes(&bytes)
    }
}

impl Forest {
    /// This forest as a [`Shared`] task input together with its model file bytes, encoded
    /// once: a large forest's blob is its model bytes behind postcard's length prefix, and
    /// the returned [`ModelFile`] reads them from the blob (no copy).
    pub fn into_shared_with_model(self) -> (Shared<Forest>, ModelFile) {
        let (encoded, start) = self.encode(true);
        let shared = Shared::with_encoding(Arc::new(self), encoded);
        let model = match shared.blob() {
            Some(blob) => ModelFile::InBlob { blob, start },
            // Small enough to travel inline: nothing to share.
            None => ModelFile::Owned(shared.to_bytes()),
        };
        (shared, model)
    }
}

/// The model file bytes of a forest, as [`Forest::into_shared_with_model`] gives them.
#[derive(Debug, Clone)]
pub enum ModelFile {
    /// Inside the forest's blob, from `start` on.
    InBlob {
        /// The blob (the forest's postcard encoding).
        blob: Arc<Blob>,
        /// Where the model bytes start.
        start: usize,
    },
    /// On their own.
    Owned(Vec<u8>),
}

impl AsRef<[u8]> for ModelFile {
    fn as_ref(&self) -> &[u8] {
        match self {
            ModelFile::InBlob { blob, start } => &blob.bytes()[*start..],
            ModelFile::Owned(bytes) => bytes,
        }
    }
}

/// A forest travels inside tasks and outputs as its model file bytes, so whatever receives one
/// gets the same checks as [`Forest::load`].
impl serde::Serialize for Forest {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        serializer.serialize_bytes(&self.to_bytes())
    }
}

impl<'de> serde::Deserialize<'de> for Forest {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Forest, D::Error> {
        // As bytes, not as a sequence of u8 (which serde's Vec<u8> asks for: one call per
        // byte of a model that can weigh hundreds of megabytes).
        struct ModelVisitor;
        impl<'de> serde::de::Visitor<'de> for ModelVisitor {
            type Value = Forest;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("the bytes of a model file")
            }
            fn visit_bytes<E: serde::de::Error>(self, bytes: &[u8]) -> Result<Forest, E> {
                Forest::from_bytes(bytes).map_err(E::custom)
            }
            fn visit_seq<A: serde::de::SeqAccess<'de>>(
                self,
                mut seq: A,
            ) -> Result<Forest, A::Error> {
                let mut bytes = Vec::with_capacity(seq.size_hint().unwrap_or(0).min(1 << 20));
                while let Some(byte) = seq.next_element::<u8>()? {
                    bytes.push(byte);
                }
                self.visit_bytes(&bytes)
            }
        }
        deserializer.deserialize_bytes(ModelVisitor)
    }
}

/// Writes one tree's section of a model file into `out`, which has exactly its size.
fn write_tree(tree: &Tree, out: &mut [u8]) {
    let stride = (tree.n_classes() as usize).max(1);
    let (counts, rest) = out.split_at_mut(8);
    counts[..4].copy_from_slice(&(tree.n_nodes() as u32).to_le_bytes());
    counts[4..].copy_from_slice(&((tree.distributions().len() / stride) as u32).to_le_bytes());
    let (records, values) = rest.split_at_mut(tree.n_nodes() * NODE_BYTES);
    for (record, node) in records.chunks_exact_mut(NODE_BYTES).zip(tree.nodes()) {
        let (a, b, c) = match *node {
            Node::Split {
                feature,
                threshold,
                right,
            } => (feature, threshold.to_bits(), right),
            Node::Value(v) => {
                let bits = v.to_bits();
                (TAG_VALUE, bits as u32, (bits >> 32) as u32)
            }
            Node::Class(class) => (TAG_CLASS, class, 0),
            Node::Distribution(row) => (TAG_DISTRIBUTION, row, 0),
        };
        record[..4].copy_from_slice(&a.to_le_bytes());
        record[4..8].copy_from_slice(&b.to_le_bytes());
        record[8..].copy_from_slice(&c.to_le_bytes());
    }
    for (slot, p) in values.chunks_exact_mut(8).zip(tree.distributions()) {
        slot.copy_from_slice(&p.to_le_bytes());
    }
}

/// BLAKE3 of a model's content, hashed on several threads (the same hash as `blake3::hash`:
/// a model can weigh hundreds of megabytes).
fn checksum(content: &[u8]) -> blake3::Hash {
    let mut hasher = blake3::Hasher::new();
    hasher.update_rayon(content);
    hasher.finalize()
}

/// A bounds-checked little-endian cursor over checksummed content.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], FormatError> {
        let end = self
            .at
            .checked_add(n)
            .filter(|&end| end <= self.bytes.len())
            .ok_or_else(|| {
                FormatError::Malformed(format!(
                    "a count runs past the end of the file (needs {n} bytes at offset {})",
                    self.at
                ))
            })?;
        let slice = &self.bytes[self.at..end];
        self.at = end;
        Ok(slice)
    }

    fn u32(&mut self) -> Result<u32, FormatError> {
        let mut word = [0u8; 4];
        word.copy_from_slice(self.take(4)?);
        Ok(u32::from_le_bytes(word))
    }

    /// The bytes of the next tree: its node records and its distribution values.
    fn tree_section(&mut self, n_classes: u32) -> Result<TreeSection<'a>, FormatError> {
        let n_nodes = self.u32()? as usize;
        let n_rows = self.u32()? as usize;
        if n_classes == 0 && n_rows != 0 {
            return Err(FormatError::Malformed(format!(
                "a regression tree with {n_rows} class distributions"
            )));
        }
        let nodes = self.take(n_nodes.saturating_mul(NODE_BYTES))?;
        let n_values = n_rows
            .checked_mul(n_classes as usize)
            .and_then(|n| n.checked_mul(8))
            .unwrap_or(usize::MAX);
        let distributions = self.take(n_values)?;
        Ok(TreeSection {
            nodes,
            distributions,
        })
    }
}

/// One tree's bytes in a model file.
struct TreeSection<'a> {
    nodes: &'a [u8],
    distributions: &'a [u8],
}

impl TreeSection<'_> {
    /// The tree these bytes describe, checked.
    fn parse(&self, n_classes: u32) -> Result<Tree, FormatError> {
        let node_bytes = self.nodes;
        let mut nodes = Vec::with_capacity(node_bytes.len() / NODE_BYTES);
        for record in node_bytes.chunks_exact(NODE_BYTES) {
            let word = |i: usize| {
                let mut w = [0u8; 4];
                w.copy_from_slice(&record[4 * i..4 * i + 4]);
                u32::from_le_bytes(w)
            };
            let (a, b, c) = (word(0), word(1), word(2));
            nodes.push(match a {
                TAG_VALUE => Node::Value(f64::from_bits(u64::from(b) | (u64::from(c) << 32))),
                TAG_CLASS | TAG_DISTRIBUTION if c != 0 => {
                    return Err(FormatError::Malformed(format!(
                        "leaf {} has a non-zero reserved word",
                        nodes.len()
                    )));
                }
                TAG_CLASS => Node::Class(b),
                TAG_DISTRIBUTION => Node::Distribution(b),
                feature if feature as usize <= MAX_FEATURES => Node::Split {
                    feature,
                    threshold: f32::from_bits(b),
                    right: c,
                },
                tag => {
                    return Err(FormatError::Malformed(format!(
                        "node {} has unknown tag {tag:#x}",
                        nodes.len()
                    )));
                }
            });
        }
        let distributions = self
            .distributions
            .chunks_exact(8)
            .map(|chunk| {
                let mut w = [0u8; 8];
                w.copy_from_slice(chunk);
                f64::from_le_bytes(w)
            })
            .collect();
        Tree::from_parts(nodes, distributions, n_classes)
            .map_err(|e| FormatError::Malformed(e.to_string()))
    }
}
