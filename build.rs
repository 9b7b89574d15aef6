//! Embeds every `shaders/*.wgsl` file, so a new shader needs no registration by hand. Each one is
//! embedded with the preludes its `// #prelude` line names (`shaders/common/*.wgsl`, see
//! `shaders/common/compose.rs`) prepended.

use std::fmt::Write;

include!("shaders/common/compose.rs");

fn main() {
    println!("cargo:rerun-if-changed=shaders");
    let dir = std::path::Path::new(&std::env::var("CARGO_MANIFEST_DIR").unwrap_or_default()).join("shaders");
    let out_dir = std::path::PathBuf::from(std::env::var("OUT_DIR").expect("OUT_DIR"));
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.ends_with(".wgsl"))
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    std::fs::create_dir_all(out_dir.join("shaders")).expect("create OUT_DIR/shaders");
    let mut src =
        String::from("/// `(name, source)` of every shader in `shaders/`.\npub const SHADERS: &[(&str, &str)] = &[\n");
    for n in &names {
        let stem = n.trim_end_matches(".wgsl");
        let path = dir.join(n);
        println!("cargo:rerun-if-changed={}", path.display());
        let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let (full, used) = compose(&dir, &text).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        for u in used {
            println!("cargo:rerun-if-changed={}", u.display());
        }
        let composed = out_dir.join("shaders").join(n);
        std::fs::write(&composed, full).expect("write composed shader");
        let _ = writeln!(src, "    ({stem:?}, include_str!({:?})),", composed.display().to_string());
    }
    src.push_str("];\n");
    std::fs::write(out_dir.join("shaders.rs"), src).expect("write shaders.rs");
}
