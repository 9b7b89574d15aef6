//! Every file in shaders/ parses and validates with naga; the folder is listed, so a new shader is
//! covered without editing this test.

#[test]
fn every_shader_parses_and_validates() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).expect("shaders/ exists") {
        let path = entry.expect("dir entry").path();
        if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
            continue;
        }
        let src = std::fs::read_to_string(&path).expect("readable shader");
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
        // The shader is embedded in the library under its file stem.
        let stem = path.file_stem().and_then(|s| s.to_str()).expect("utf-8 name");
        assert!(citrus_loc::gpu::shaders::source(stem).is_some(), "{stem} not embedded");
        n += 1;
    }
    assert!(n >= 7, "expected the segmentation shaders, found {n}");
    println!("{n} shaders validated");
}
