// Shared by build.rs (which embeds the shaders) and tests/shaders_validate.rs (which validates what
// was embedded), so that both compose a shader the same way.

include!("krige_gen.rs");

/// A shader as embedded: the preludes its `// #prelude a b` lines name (`shaders/common/a.wgsl`, then
/// `b.wgsl`), in that order, then the file itself, with a `// #generate solve_k` line replaced by the
/// generated solve (krige_gen.rs, for its default k). Returns the source and the prelude files read.
pub fn compose(shader_dir: &std::path::Path, src: &str) -> Result<(String, Vec<std::path::PathBuf>), String> {
    let mut out = String::new();
    let mut used = Vec::new();
    for line in src.lines() {
        let Some(names) = line.trim().strip_prefix("// #prelude") else { continue };
        for name in names.split_whitespace() {
            let path = shader_dir.join("common").join(format!("{name}.wgsl"));
            let text = std::fs::read_to_string(&path).map_err(|e| format!("prelude {}: {e}", path.display()))?;
            out.push_str(&text);
            if !text.ends_with('\n') {
                out.push('\n');
            }
            used.push(path);
        }
    }
    for line in src.split_inclusive('\n') {
        if line.trim() == "// #generate solve_k" {
            out.push_str(&krige_solve_wgsl(KRIGE_GEN_DEFAULT_K));
        } else {
            out.push_str(line);
        }
    }
    Ok((out, used))
}
