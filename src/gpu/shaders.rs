//! The WGSL sources, embedded at build time from `shaders/`.

/// `(name, source)` of every shader; the name is the file name without `.wgsl`.
pub const SHADERS: &[(&str, &str)] = &[];

/// The source of shader `name`.
pub fn source(name: &str) -> Option<&'static str> {
    SHADERS.iter().find(|(n, _)| *n == name).map(|(_, s)| *s)
}
