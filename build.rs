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
    src.push_str(&kernel_handles(&dir, &names));
    std::fs::write(out_dir.join("shaders.rs"), src).expect("write shaders.rs");
}

/// The compute entry points of a shader file (its own text, not its preludes): each `fn` after an
/// `@compute` attribute.
fn entry_points(text: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut armed = false;
    for line in text.lines() {
        let l = line.trim();
        if l.starts_with("//") {
            continue;
        }
        armed |= l.contains("@compute");
        if armed && let Some(rest) = l.split("fn ").nth(1) {
            out.push(rest.split('(').next().unwrap_or_default().trim().to_string());
            armed = false;
        }
    }
    out
}

/// `pub mod kernels`: a typed handle ([`KernelId`]) for every entry point of every shader, so that
/// code names kernels by constants the compiler checks, not by strings.
fn kernel_handles(dir: &std::path::Path, names: &[String]) -> String {
    let mut src = String::from(
        "/// A typed handle for every compute entry point: `kernels::<shader>::<ENTRY>`.\npub mod kernels {\n",
    );
    let mut all = Vec::new();
    for n in names {
        let stem = n.trim_end_matches(".wgsl");
        let text = std::fs::read_to_string(dir.join(n)).unwrap_or_default();
        let _ = writeln!(src, "    /// The entry points of `shaders/{n}`.\n    pub mod {stem} {{");
        let (composed, _) = compose(dir, &text).unwrap_or_else(|e| panic!("{n}: {e}"));
        let _ = writeln!(
            src,
            "        /// The `@group(0)` layout of `shaders/{n}`, read from its declarations.\n        \
             pub(crate) const LAYOUT: &[crate::gpu::BindKind] = &[{}];",
            bind_layout(&composed).unwrap_or_else(|e| panic!("{n}: {e}")).join(", ")
        );
        for e in entry_points(&text) {
            let c = e.to_uppercase();
            let _ = writeln!(
                src,
                "        /// Entry point `{e}` of `shaders/{n}`.\n        pub const {c}: crate::gpu::shaders::KernelId = \
                 crate::gpu::shaders::KernelId {{ shader: {stem:?}, entry: {e:?} }};"
            );
            all.push(format!("{stem}::{c}"));
        }
        src.push_str("    }\n");
    }
    let _ = writeln!(
        src,
        "    /// Every kernel of every shader.\n    pub const ALL: &[crate::gpu::shaders::KernelId] = &[{}];\n}}",
        all.join(", ")
    );
    src
}

/// The kinds of `@group(0) @binding(0..n)` of a composed shader, from its `var` declarations
/// (`var<uniform>`: Uniform, `var<storage, read>` or `var<storage>`: ReadOnly, `var<storage,
/// read_write>`: Storage), which must number 0..n without a gap.
fn bind_layout(src: &str) -> Result<Vec<&'static str>, String> {
    let mut found: Vec<(u32, &'static str)> = Vec::new();
    for line in src.lines() {
        let code = line.split("//").next().unwrap_or_default();
        let Some(at) = code.find("@binding(") else { continue };
        if !code.contains("@group(0)") {
            return Err(format!("a binding outside group 0: {line}"));
        }
        let rest = &code[at + "@binding(".len()..];
        let n: u32 =
            rest.split(')').next().unwrap_or_default().trim().parse().map_err(|_| format!("binding number: {line}"))?;
        let decl: String =
            code.split("var").nth(1).unwrap_or_default().chars().filter(|c| !c.is_whitespace()).collect();
        let kind = if decl.starts_with("<uniform>") {
            "crate::gpu::BindKind::Uniform"
        } else if decl.starts_with("<storage,read_write>") {
            "crate::gpu::BindKind::Storage"
        } else if decl.starts_with("<storage,read>") || decl.starts_with("<storage>") {
            "crate::gpu::BindKind::ReadOnly"
        } else {
            return Err(format!("a binding of a kind the layouts do not know: {line}"));
        };
        found.push((n, kind));
    }
    found.sort();
    for (i, (n, _)) in found.iter().enumerate() {
        if *n as usize != i {
            return Err(format!("bindings must be 0..{} without gaps or repeats, found {n} at {i}", found.len()));
        }
    }
    Ok(found.into_iter().map(|(_, k)| k).collect())
}
