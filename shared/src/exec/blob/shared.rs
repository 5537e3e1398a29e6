//! Values that many tasks share ([`Shared<T>`]), written once per batch as a [`Blob`].
//!
//! When a task is encoded for the wire ([`crate::exec::EncodedTask::encode`]), a `Shared` value
//! of at least [`INLINE_LIMIT`] bytes is written **once** as a [`Blob`] (its postcard bytes,
//! cached in the `Shared`), and the task's payload holds only the blob's id; the blob travels
//! beside the task ([`crate::exec::EncodedTask::blobs`]). Decoding ([`crate::exec::decode_task`])
//! resolves the id from the blobs given with the task and decodes each blob once
//! ([`Blob::decode`] caches the value), so a worker running 64 tree tasks over one learning set
//! receives, verifies and decodes it once. Smaller values stay inline: a round trip for a few
//! kilobytes would cost more than it saves.
//!
//! Outside an encode or decode (e.g. `serde_json`), and nested inside another blob, a `Shared`
//! is always written inline, so the representation never depends on where a value is written
//! except through those two functions.

use super::cache::Blob;
use super::manifest::{BlobId, MAX_BLOB_BYTES};
use serde::de::{DeserializeOwned, Error as _};
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use std::cell::RefCell;
use std::fmt;
use std::ops::Deref;
use std::sync::{Arc, OnceLock};

/// Shared values that encode to fewer bytes than this stay inline in the task payload.
pub const INLINE_LIMIT: usize = 16 * 1024;

/// What an encode or decode in progress on this thread does with [`Shared`] values.
enum Context {
    /// Encoding a task: large values become blobs, collected here.
    Encoding(Vec<Arc<Blob>>),
    /// Decoding a task: blob ids resolve from these.
    Decoding(Vec<Arc<Blob>>),
}

thread_local! {
    static CONTEXT: RefCell<Option<Context>> = const { RefCell::new(None) };
}

/// Runs `f` with `context` installed on this thread; returns `f`'s result and the context.
fn with_context<R>(context: Context, f: impl FnOnce() -> R) -> (R, Option<Context>) {
    let previous = CONTEXT.with(|c| c.replace(Some(context)));
    let result = f();
    let context = CONTEXT.with(|c| c.replace(previous));
    (result, context)
}

/// Runs `f` with no context: values nested in a blob are inline.
pub(super) fn without_context<R>(f: impl FnOnce() -> R) -> R {
    let previous = CONTEXT.with(|c| c.replace(None));
    let result = f();
    CONTEXT.with(|c| c.replace(previous));
    result
}

/// Serialises `value` with large [`Shared`] fields as blob references; returns the bytes and
/// the blobs they refer to (each once).
pub(in crate::exec) fn encode_with_blobs<T: Serialize>(
    value: &T,
) -> (Result<Vec<u8>, postcard::Error>, Vec<Arc<Blob>>) {
    let (bytes, context) =
        with_context(Context::Encoding(Vec::new()), || postcard::to_stdvec(value));
    let blobs = match context {
        Some(Context::Encoding(blobs)) => blobs,
        _ => Vec::new(),
    };
    (bytes, blobs)
}

/// Deserialises `bytes`, resolving blob references from `blobs`.
pub(in crate::exec) fn decode_with_blobs<T: DeserializeOwned>(
    bytes: &[u8],
    blobs: &[Arc<Blob>],
) -> Result<T, postcard::Error> {
    with_context(Context::Decoding(blobs.to_vec()), || {
        postcard::from_bytes(bytes)
    })
    .0
}

/// An `Arc<T>` that tasks share; on the wire, a blob reference when it is large (see the
/// module documentation). Clones share the value and its encoded blob.
pub struct Shared<T> {
    value: Arc<T>,
    /// The encoded form, computed at the first encode (`Err`: it cannot be encoded).
    encoded: Arc<OnceLock<Result<Encoded, String>>>,
}

#[derive(Clone)]
enum Encoded {
    Inline,
    Blob(Arc<Blob>),
}

impl<T> Shared<T> {
    /// Shares `value`.
    pub fn new(value: Arc<T>) -> Self {
        Shared {
            value,
            encoded: Arc::new(OnceLock::new()),
        }
    }

    /// The shared value.
    pub fn arc(&self) -> &Arc<T> {
        &self.value
    }
}

impl<T> From<Arc<T>> for Shared<T> {
    fn from(value: Arc<T>) -> Self {
        Shared::new(value)
    }
}

impl<T> From<T> for Shared<T> {
    fn from(value: T) -> Self {
        Shared::new(Arc::new(value))
    }
}

impl<T> Clone for Shared<T> {
    fn clone(&self) -> Self {
        Shared {
            value: Arc::clone(&self.value),
            encoded: Arc::clone(&self.encoded),
        }
    }
}

impl<T> Deref for Shared<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.value
    }
}

impl<T: PartialEq> PartialEq for Shared<T> {
    fn eq(&self, other: &Self) -> bool {
        self.value == other.value
    }
}

impl<T: fmt::Debug> fmt::Debug for Shared<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.value.fmt(f)
    }
}

/// The wire form of a [`Shared`] (postcard: a variant index, then the value or the id).
#[derive(Serialize)]
enum WireRef<'a, T> {
    Inline(&'a T),
    Blob(BlobId),
}

#[derive(Deserialize)]
enum Wire<T> {
    Inline(T),
    Blob(BlobId),
}

impl<T: Serialize> Serialize for Shared<T> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let encoding = CONTEXT.with(|c| matches!(&*c.borrow(), Some(Context::Encoding(_))));
        if !encoding {
            return WireRef::Inline(&*self.value).serialize(serializer);
        }
        let encoded = self.encoded.get_or_init(|| {
            let bytes =
                without_context(|| postcard::to_stdvec(&*self.value)).map_err(|e| e.to_string())?;
            if bytes.len() < INLINE_LIMIT {
                Ok(Encoded::Inline)
            } else if bytes.len() as u64 > MAX_BLOB_BYTES {
                Err(format!(
                    "a shared input of {} bytes is over the {MAX_BLOB_BYTES}-byte limit",
                    bytes.len()
                ))
            } else {
                Ok(Encoded::Blob(Arc::new(Blob::new(bytes))))
            }
        });
        match encoded.clone().map_err(serde::ser::Error::custom)? {
            Encoded::Inline => WireRef::Inline(&*self.value).serialize(serializer),
            Encoded::Blob(blob) => {
                let id = blob.id();
                CONTEXT.with(|c| {
                    if let Some(Context::Encoding(blobs)) = &mut *c.borrow_mut()
                        && !blobs.iter().any(|b| b.id() == id)
                    {
                        blobs.push(blob);
                    }
                });
                WireRef::<T>::Blob(id).serialize(serializer)
            }
        }
    }
}

impl<'de, T: DeserializeOwned + Send + Sync + 'static> Deserialize<'de> for Shared<T> {
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        match Wire::<T>::deserialize(deserializer)? {
            Wire::Inline(value) => Ok(Shared::new(Arc::new(value))),
            Wire::Blob(id) => {
                let blob = CONTEXT.with(|c| match &*c.borrow() {
                    Some(Context::Decoding(blobs)) => blobs.iter().find(|b| b.id() == id).cloned(),
                    _ => None,
                });
                let blob = blob.ok_or_else(|| {
                    D::Error::custom(format!("blob {id} was not given with the task"))
                })?;
                let value = blob.decode::<T>().map_err(D::Error::custom)?;
                let encoded = OnceLock::new();
                let _ = encoded.set(Ok(Encoded::Blob(blob)));
                Ok(Shared {
                    value,
                    encoded: Arc::new(encoded),
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    struct Holder {
        big: Shared<Vec<u32>>,
        small: Shared<Vec<u32>>,
        n: u8,
    }

    #[test]
    fn large_shared_values_travel_as_one_blob_and_decode_once() {
        let big = Shared::new(Arc::new((0..10_000).collect::<Vec<u32>>()));
        let tasks: Vec<Holder> = (0..3)
            .map(|n| Holder {
                big: big.clone(),
                small: Shared::new(Arc::new(vec![n.into()])),
                n,
            })
            .collect();
        let mut all_blobs = Vec::new();
        let mut payloads = Vec::new();
        for task in &tasks {
            let (payload, blobs) = encode_with_blobs(task);
            let payload = payload.unwrap();
            assert!(payload.len() < 100, "the big value is not inline");
            assert_eq!(blobs.len(), 1, "the small value is inline");
            payloads.push(payload);
            all_blobs.extend(blobs);
        }
        assert!(Arc::ptr_eq(&all_blobs[0], &all_blobs[2]), "encoded once");
        let decoded: Vec<Holder> = payloads
            .iter()
            .map(|p| decode_with_blobs(p, &all_blobs[..1]).unwrap())
            .collect();
        assert_eq!(decoded, tasks);
        assert!(
            Arc::ptr_eq(decoded[0].big.arc(), decoded[1].big.arc()),
            "decoded once"
        );
        // Without the blob, the reference cannot be resolved: an error, not a panic.
        let error = decode_with_blobs::<Holder>(&payloads[0], &[]).unwrap_err();
        assert!(!error.to_string().is_empty());
        // Outside an encode, everything is inline (and decodes without blobs).
        let plain = postcard::to_stdvec(&tasks[0]).unwrap();
        assert!(plain.len() > 10_000);
        let back: Holder = postcard::from_bytes(&plain).unwrap();
        assert_eq!(back, tasks[0]);
    }
}
