//! Random edits of a text input (job files, CSV, model JSON) for the property tests: cuts,
//! insertions of values a careless or hostile user writes, numbers replaced, truncation.

use proptest::prelude::*;

/// Values a careless or hostile user writes where a number, a path or a section belongs.
const TOKENS: &[&str] = &[
    "18446744073709551615",
    "1000000000000",
    "-1",
    "0",
    "1e308",
    "nan",
    "inf",
    "\"/dev/zero\"",
    "\"../../../../etc/passwd\"",
    "[task.gridworld]",
    "[rlvc.features.scale_space]\nintervals = 0",
    "[[task.campus.places]]",
    "\n",
    "=",
    ",",
    "\"\"\"",
    "#",
    "[",
    "{",
    "×",
];

/// One random edit of a text.
#[derive(Debug, Clone)]
pub enum Edit {
    /// Removes up to `len` bytes at a position.
    Cut(usize, usize),
    /// Inserts a token at a position.
    Token(usize, usize),
    /// Inserts printable bytes at a position.
    Bytes(usize, Vec<u8>),
    /// Replaces the digits of a number with a token.
    Number(usize, usize),
    /// Keeps only a prefix.
    Truncate(usize),
}

pub fn edit() -> impl Strategy<Value = Edit> {
    prop_oneof![
        (any::<usize>(), 1..64usize).prop_map(|(at, len)| Edit::Cut(at, len)),
        (any::<usize>(), any::<usize>()).prop_map(|(at, t)| Edit::Token(at, t)),
        (any::<usize>(), prop::collection::vec(0x20u8..0x7F, 1..8))
            .prop_map(|(at, b)| Edit::Bytes(at, b)),
        (any::<usize>(), any::<usize>()).prop_map(|(n, t)| Edit::Number(n, t)),
        any::<usize>().prop_map(Edit::Truncate),
    ]
}

pub fn apply(text: &str, edits: &[Edit]) -> String {
    let mut bytes = text.as_bytes().to_vec();
    for edit in edits {
        let at = |i: usize| i % (bytes.len() + 1);
        match edit {
            Edit::Cut(i, len) => {
                let start = at(*i);
                let end = (start + len).min(bytes.len());
                bytes.drain(start..end);
            }
            Edit::Token(i, t) => {
                let start = at(*i);
                let token = TOKENS[t % TOKENS.len()].as_bytes();
                bytes.splice(start..start, token.iter().copied());
            }
            Edit::Bytes(i, b) => {
                let start = at(*i);
                bytes.splice(start..start, b.iter().copied());
            }
            Edit::Number(n, t) => {
                let starts: Vec<usize> = (0..bytes.len())
                    .filter(|&i| {
                        bytes[i].is_ascii_digit() && (i == 0 || !bytes[i - 1].is_ascii_digit())
                    })
                    .collect();
                if !starts.is_empty() {
                    let start = starts[n % starts.len()];
                    let end = (start..bytes.len())
                        .find(|&i| !bytes[i].is_ascii_digit())
                        .unwrap_or(bytes.len());
                    let token = TOKENS[t % 8].as_bytes();
                    bytes.splice(start..end, token.iter().copied());
                }
            }
            Edit::Truncate(i) => bytes.truncate(at(*i)),
        }
    }
    String::from_utf8_lossy(&bytes).into_owned()
}

/// The property tests' configuration: 96 cases from a fixed seed, so a run is reproducible;
/// `VCP_FUZZ_CASES` and `VCP_FUZZ_SEED` (what `bench/fuzz.sh` sets) run more, or others.
pub fn config() -> ProptestConfig {
    fn var<T: std::str::FromStr>(name: &str) -> Option<T> {
        std::env::var(name).ok().and_then(|v| v.parse().ok())
    }
    ProptestConfig {
        cases: var("VCP_FUZZ_CASES").unwrap_or(96),
        rng_seed: proptest::test_runner::RngSeed::Fixed(var("VCP_FUZZ_SEED").unwrap_or(17)),
        failure_persistence: None,
        ..ProptestConfig::default()
    }
}
