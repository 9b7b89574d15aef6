//! The WGSL sources, embedded at build time from `shaders/` (see `build.rs`).

include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// The source of shader `name` (the file name without `.wgsl`).
pub fn source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}
