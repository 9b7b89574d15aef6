//! The WGSL sources, embedded at build time from `shaders/` (see `build.rs`).

/// A kernel: a shader (the file name without `.wgsl`) and one of its compute entry points. The
/// handles of every kernel are the constants of [`kernels`], generated from the shaders at build
/// time, so a renamed or removed entry point fails to compile where it is used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct KernelId {
    /// The shader file's stem.
    pub shader: &'static str,
    /// The entry point.
    pub entry: &'static str,
}

include!(concat!(env!("OUT_DIR"), "/shaders.rs"));

/// The source of shader `name` (the file name without `.wgsl`).
pub fn source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}
