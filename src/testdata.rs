//! Locating the real test material of `../shared/data` (not part of the repository).

use std::path::PathBuf;

/// Environment variable that turns a missing data set from a SKIP into a failure (CI sets it).
pub const REQUIRE_DATA_ENV: &str = "CITRUS_REQUIRE_DATA";

/// The folder of the shared data: `$CITRUS_DATA`, else `../shared/data` beside the crate.
pub fn data_root() -> PathBuf {
    match std::env::var_os("CITRUS_DATA") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join("shared").join("data"),
    }
}

/// The path of `rel` under the shared data, or `None` after printing `SKIP <test>: ...` when it is
/// absent; panics instead when `CITRUS_REQUIRE_DATA` is set.
pub fn shared_data(test: &str, rel: &str) -> Option<PathBuf> {
    let p = data_root().join(rel);
    if p.exists() {
        return Some(p);
    }
    if std::env::var_os(REQUIRE_DATA_ENV).is_some() {
        panic!("{test}: {REQUIRE_DATA_ENV} is set but {} is missing", p.display());
    }
    println!("SKIP {test}: {} is absent", p.display());
    None
}
