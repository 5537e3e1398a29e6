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

use super::data::MAX_FEATURES;
use super::forest::{Forest, ForestKind, check_tree_fits};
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
        let sizes: Vec<usize> = self.trees().iter().map(tree_section_len).collect();
        let mut out =
            Vec::with_capacity(HEADER_BYTES + CHECKSUM_BYTES + sizes.iter().sum::<usize>());
        out.extend_from_slice(&header(
            self.kind(),
            self.n_features() as u32,
            self.trees().len() as u32,
        ));
        // Each tree's section is written in place, in parallel (a model can hold millions of
        // nodes): its size is known beforehand.
        out.resize(HEADER_BYTES + sizes.iter().sum::<usize>(), 0);
        let mut sections = Vec::with_capacity(sizes.len());
        let mut rest = &mut out[HEADER_BYTES..];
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
        let checksum = checksum(&out);
        out.extend_from_slice(checksum.as_bytes());
        out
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
        let bytes = crate::limits::read_bounded(path, crate::limits::MAX_MODEL_FILE_BYTES)
            .map_err(|source| FormatError::Io {
                action: "read",
                path: path.display().to_string(),
                source,
            })?;
        Forest::from_bytes(&bytes)
    }
}

/// A model file written tree by tree, for trees that arrive one at a time: the bytes are
/// [`Forest::to_bytes`]'s for the same trees. [`ModelEncoder::new`] gives the header,
/// [`ModelEncoder::tree`] each tree's section (in tree order), [`ModelEncoder::finish`] the
/// checksum; the caller writes them out in that order.
#[derive(Debug)]
pub struct ModelEncoder {
    kind: ForestKind,
    n_features: usize,
    n_trees: usize,
    trees_encoded: usize,
    hasher: blake3::Hasher,
}

impl ModelEncoder {
    /// An encoder for a forest of `n_trees` trees over `n_features` attributes, and the
    /// file's header bytes.
    pub fn new(
        kind: ForestKind,
        n_features: usize,
        n_trees: usize,
    ) -> Result<(ModelEncoder, Vec<u8>), FormatError> {
        let (Ok(features), Ok(trees)) = (u32::try_from(n_features), u32::try_from(n_trees)) else {
            return Err(FormatError::Malformed(format!(
                "{n_trees} trees over {n_features} attributes is too many"
            )));
        };
        if n_trees == 0 {
            return Err(FormatError::Malformed(
                "a forest needs at least one tree".into(),
            ));
        }
        let header = header(kind, features, trees).to_vec();
        let mut hasher = blake3::Hasher::new();
        hasher.update(&header);
        let encoder = ModelEncoder {
            kind,
            n_features,
            n_trees,
            trees_encoded: 0,
            hasher,
        };
        Ok((encoder, header))
    }

    /// The section of the next tree, checked to fit the forest as [`Forest::new`] checks.
    pub fn tree(&mut self, tree: &Tree) -> Result<Vec<u8>, FormatError> {
        if self.trees_encoded == self.n_trees {
            return Err(FormatError::Malformed(format!(
                "more than the {} trees of the header",
                self.n_trees
            )));
        }
        check_tree_fits(self.kind, self.n_features, self.trees_encoded, tree)
            .map_err(|e| FormatError::Malformed(e.to_string()))?;
        let mut section = vec![0; tree_section_len(tree)];
        write_tree(tree, &mut section);
        self.hasher.update(&section);
        self.trees_encoded += 1;
        Ok(section)
    }

    /// The file's last bytes (its checksum), once every tree is encoded.
    pub fn finish(self) -> Result<Vec<u8>, FormatError> {
        if self.trees_encoded != self.n_trees {
            return Err(FormatError::Malformed(format!(
                "{} of the header's {} trees were encoded",
                self.trees_encoded, self.n_trees
            )));
        }
        Ok(self.hasher.finalize().as_bytes().to_vec())
    }
}

/// The header of a model file.
fn header(kind: ForestKind, n_features: u32, n_trees: u32) -> [u8; HEADER_BYTES] {
    let mut out = [0u8; HEADER_BYTES];
    out[..MAGIC.len()].copy_from_slice(&MAGIC);
    let (kind, n_classes) = match kind {
        ForestKind::Regression => (0u32, 0u32),
        ForestKind::Classification { n_classes } => (1, n_classes),
    };
    let words = [FORMAT_VERSION, kind, n_features, n_classes, n_trees];
    for (slot, word) in out[MAGIC.len()..].chunks_exact_mut(4).zip(words) {
        slot.copy_from_slice(&word.to_le_bytes());
    }
    out
}

/// The bytes of one tree's section.
fn tree_section_len(tree: &Tree) -> usize {
    8 + tree.n_nodes() * NODE_BYTES + tree.distributions().len() * 8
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
