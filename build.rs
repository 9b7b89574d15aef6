//! Embeds every `shaders/*.wgsl` file, so a new shader needs no registration by hand.

use std::fmt::Write;

fn main() {
    println!("cargo:rerun-if-changed=shaders");
    let mut names: Vec<String> = std::fs::read_dir("shaders")
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".wgsl"))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    let mut src =
        String::from("/// `(name, source)` of every shader in `shaders/`.\npub const SHADERS: &[(&str, &str)] = &[\n");
    for n in &names {
        let stem = n.trim_end_matches(".wgsl");
        let path =
            std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default()).join("shaders").join(n);
        println!("cargo:rerun-if-changed={}", path.display());
        let _ = writeln!(src, "    ({stem:?}, include_str!({:?})),", path.display().to_string());
    }
    src.push_str("];\n");
    let out = std::path::Path::new(&std::env::var("OUT_DIR").expect("OUT_DIR")).join("shaders.rs");
    std::fs::write(out, src).expect("write shaders.rs");
}
