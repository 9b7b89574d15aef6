//! Every file in shaders/ parses and validates with naga as the library embeds it (with its
//! preludes from shaders/common/ prepended); the folder is listed, so a new shader is covered
//! without editing this test.

include!("../shaders/common/compose.rs");

#[test]
fn every_shader_parses_and_validates() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let raw = std::fs::read_to_string(&path).expect("readable shader");
        let (src, _) = compose(&dir, &raw).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let module = naga::front::wgsl::parse_str(&src)
            .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
        naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
            .validate(&module)
            .unwrap_or_else(|e| panic!("{}: {}", path.display(), e.emit_to_string(&src)));
        assert!(
            module.entry_points.iter().all(|e| e.stage == naga::ShaderStage::Compute),
            "{}: only compute entry points",
            path.display()
        );
        // The library embeds exactly this source under the file stem.
        let stem = path.file_stem().and_then(|s| s.to_str()).expect("utf-8 name");
        assert_eq!(citrus_loc::gpu::shaders::source(stem), Some(src.as_str()), "{stem}: embedded source differs");
        n += 1;
    }
    assert!(n >= 7, "expected the segmentation shaders, found {n}");
    println!("{n} shaders validated");
}

/// A prelude is validated with the shaders that use it; each one is used by at least one shader.
#[test]
fn every_prelude_is_used() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut used = std::collections::BTreeSet::new();
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) == Some("wgsl") {
            let raw = std::fs::read_to_string(&path).expect("readable shader");
            used.extend(compose(&dir, &raw).expect("composes").1);
        }
    }
    for entry in std::fs::read_dir(dir.join("common")).expect("shaders/common/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) == Some("wgsl") {
            assert!(used.contains(&path), "{} is named by no shader's `// #prelude` line", path.display());
        }
    }
}
