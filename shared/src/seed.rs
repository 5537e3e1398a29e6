//! Seeds derived from identities: the only source of randomness in vcp.
//!
//! There is no global or shared random number generator anywhere in `vcp-core`. Every random
//! choice draws from an RNG built from a [`Seed`], and every seed is derived from the job's seed
//! and a *path of identifiers* naming the task or node that draws it, for example
//! `job seed / "eval" / episode 17` or `job seed / iteration 3 / forest 1 / tree 12 / node path`.
//! Because a seed depends only on that identity, a task gives the same result on any machine, in
//! any order, however often it is retried.
//!
//! # The derivation (stable; changing it changes every model's bytes)
//!
//! `child(parent, part) = u64::from_le_bytes(BLAKE3_derive_key("vcp seed v1", parent_le8 ‖ enc(part))[0..8])`
//! where `enc(Index(n)) = 0x00 ‖ n_le8` and `enc(Label(s)) = 0x01 ‖ len(s)_le4 ‖ utf8(s)`.
//! An RNG is `Xoshiro256PlusPlus::seed_from_u64(seed)` (SplitMix64 expansion), both fixed by
//! their published definitions.

use rand::rngs::Xoshiro256PlusPlus;
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

/// The pseudo-random generator every vcp computation uses.
pub type Rng = Xoshiro256PlusPlus;

/// One identifier in a seed path: a numeric index or a short label.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum SeedPart {
    /// A number: an iteration, a tree index, an episode, a node's child index.
    Index(u64),
    /// A name: a stage of the algorithm ("eval", "explore", "forest").
    Label(String),
}

impl From<u64> for SeedPart {
    fn from(n: u64) -> Self {
        SeedPart::Index(n)
    }
}
impl From<usize> for SeedPart {
    fn from(n: usize) -> Self {
        SeedPart::Index(n as u64)
    }
}
impl From<u32> for SeedPart {
    fn from(n: u32) -> Self {
        SeedPart::Index(u64::from(n))
    }
}
impl From<&str> for SeedPart {
    fn from(s: &str) -> Self {
        SeedPart::Label(s.to_owned())
    }
}

/// A 64-bit seed that names where it came from only through its value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct Seed(pub u64);

impl Seed {
    /// The root seed of a job, as written in its job file.
    pub fn job(seed: u64) -> Self {
        Seed(seed)
    }

    /// The seed of the child identified by `part` (see the module docs for the exact formula).
    pub fn child(self, part: impl Into<SeedPart>) -> Self {
        // Deriving the context key is half the cost of a child seed: derive it once.
        static KEYED: std::sync::OnceLock<blake3::Hasher> = std::sync::OnceLock::new();
        let mut hasher = KEYED
            .get_or_init(|| blake3::Hasher::new_derive_key("vcp seed v1"))
            .clone();
        hasher.update(&self.0.to_le_bytes());
        match part.into() {
            SeedPart::Index(n) => {
                hasher.update(&[0u8]);
                hasher.update(&n.to_le_bytes());
            }
            SeedPart::Label(s) => {
                hasher.update(&[1u8]);
                let len = u32::try_from(s.len()).unwrap_or(u32::MAX);
                hasher.update(&len.to_le_bytes());
                hasher.update(s.as_bytes());
            }
        }
        let digest = hasher.finalize();
        let mut first = [0u8; 8];
        first.copy_from_slice(&digest.as_bytes()[..8]);
        Seed(u64::from_le_bytes(first))
    }

    /// The seed at the end of a whole path below this one.
    pub fn path<P: Into<SeedPart>>(self, parts: impl IntoIterator<Item = P>) -> Self {
        parts.into_iter().fold(self, |seed, part| seed.child(part))
    }

    /// A fresh generator for this seed.
    pub fn rng(self) -> Rng {
        Rng::seed_from_u64(self.0)
    }
}

/// One standard normal draw by Box–Muller from two uniform draws of `rng` (1 − u keeps the
/// logarithm finite). Navigation's motion noise and generated learning sets use it: changing
/// its draws or arithmetic changes their models' bytes.
pub fn standard_normal(rng: &mut Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derivation_is_pinned() {
        // These values are part of every model's bytes: if this test fails, the seed formula
        // changed and every stored model would come out different.
        let s = Seed::job(42).child("eval").child(7u64);
        assert_eq!(s, Seed(14_303_011_331_184_955_214));
        assert_eq!(s.rng().random::<u64>(), 11_947_409_374_316_599_459);
        assert_eq!(s, Seed::job(42).path(["eval"]).child(7u64));
    }

    #[test]
    fn standard_normal_draws_are_pinned() {
        // Part of the bytes of navigation models and generated learning sets.
        let mut rng = Seed::job(42).rng();
        let draws: Vec<u64> = (0..3)
            .map(|_| standard_normal(&mut rng).to_bits())
            .collect();
        assert_eq!(
            draws,
            [
                13828473730061329790,
                13829369523532040934,
                13832855682397830682
            ]
        );
    }

    #[test]
    fn labels_and_indices_do_not_collide() {
        let root = Seed::job(1);
        assert_ne!(root.child(0u64), root.child("0"));
        assert_ne!(root.child(1u64).child(2u64), root.child(2u64).child(1u64));
        assert_ne!(root.child("ab").child("c"), root.child("a").child("bc"));
    }
}
