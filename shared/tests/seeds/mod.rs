//! Seeds of the cargo-fuzz targets (`fuzz/`): with `VCP_FUZZ_CORPUS=DIR`, which `bench/fuzz.sh`
//! sets, the tests that check their valid inputs are accepted also write those inputs to
//! `DIR/<target>/<name>`, where the fuzzer starts from them. Without it they write nothing.

use std::path::Path;

/// Writes `bytes` as the seed `name` of fuzz target `target`, if a corpus is being gathered.
pub fn write(target: &str, name: &str, bytes: &[u8]) {
    let Some(dir) = std::env::var_os("VCP_FUZZ_CORPUS") else {
        return;
    };
    let dir = Path::new(&dir).join(target);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display()));
    let path = dir.join(name);
    std::fs::write(&path, bytes).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
}
