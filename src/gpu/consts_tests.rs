//! The constants and structs the Rust and WGSL sides share, held together: every WGSL constant that
//! mirrors a Rust one has its value, and every WGSL struct is declared in one file only (shared
//! ones in a prelude of `shaders/common/`).

use super::reflect::constants;

/// (shader, WGSL constant, the Rust value it mirrors).
fn mirrored() -> Vec<(&'static str, &'static str, f64)> {
    use crate::restore::{chain_gpu, kriging, prep_gpu};
    use crate::segment::{components, crcb};
    let mut v = vec![
        ("knn", "MAX_K", chain_gpu::GPU_MAX_K as f64),
        ("restore_prep", "MAX_LAGS", prep_gpu::MAX_LAGS as f64),
        ("krige_chain", "ESTIMATED", kriging::ESTIMATED as f64),
        ("krige_chain", "NO_NEIGHBOURS", kriging::NO_NEIGHBOURS as f64),
        ("krige_chain", "F64_CHECK", chain_gpu::F64_CHECK as f64),
        ("crcb", "R2Y", crcb::R2Y as f64),
        ("crcb", "G2Y", crcb::G2Y as f64),
        ("crcb", "B2Y", crcb::B2Y as f64),
        ("crcb", "CR_W", crcb::CR_W as f64),
        ("crcb", "CB_W", crcb::CB_W as f64),
        ("crcb", "SHIFT", crcb::SHIFT as f64),
        ("crcb", "HALF", (1 << (crcb::SHIFT - 1)) as f64),
    ];
    // The `tiles` prelude, in every shader that takes it.
    for s in ["components", "convex_hull", "histogram", "hole_fill", "knn", "krige_chain", "morphology", "pack"] {
        v.push((s, "PIXEL_TILE", super::batch::PIXEL_TILE as f64));
        v.push((s, "ROW_TILE", super::batch::ROW_TILE as f64));
        v.push((s, "NO_LABEL", components::NO_LABEL as f64));
    }
    v
}

#[test]
fn wgsl_constants_equal_their_rust_mirrors() {
    for (shader, name, rust) in mirrored() {
        let wgsl = constants(shader);
        let found: Vec<f64> = wgsl.iter().filter(|(n, _)| n == name).map(|c| c.1).collect();
        assert_eq!(found, vec![rust], "{shader}: const {name} (WGSL left, Rust right)");
    }
}

#[test]
fn a_changed_constant_is_caught() {
    // The check above reads the values: one off by one is not found equal.
    let (shader, name, rust) = mirrored()[0];
    let wgsl = constants(shader);
    assert!(wgsl.iter().any(|(n, v)| n == name && *v == rust));
    assert!(!wgsl.iter().any(|(n, v)| n == name && *v == rust + 1.0));
}

/// `struct Name` declarations of one WGSL file.
fn structs(src: &str) -> Vec<String> {
    src.lines()
        .filter_map(|l| l.trim_start().strip_prefix("struct "))
        .filter_map(|rest| rest.split(|c: char| !c.is_alphanumeric() && c != '_').next())
        .map(str::to_string)
        .collect()
}

#[test]
fn every_wgsl_struct_is_declared_once() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("shaders");
    let mut seen: std::collections::HashMap<String, std::path::PathBuf> = Default::default();
    for dir in [root.clone(), root.join("common")] {
        for entry in std::fs::read_dir(&dir).expect("shaders/") {
            let path = entry.expect("entry").path();
            if path.extension().and_then(|e| e.to_str()) != Some("wgsl") {
                continue;
            }
            for s in structs(&std::fs::read_to_string(&path).expect("shader")) {
                if let Some(first) = seen.insert(s.clone(), path.clone()) {
                    panic!("struct {s} is declared in {} and {}", first.display(), path.display());
                }
            }
        }
    }
    assert!(seen.contains_key("BoxInfo") && seen.contains_key("PrepSummary"), "{seen:?}");
    assert_eq!(structs("struct A { x: u32 }\n  struct B_2{\n// struct C\n"), ["A", "B_2"]);
}

/// The generated handles are exactly the shaders' compute entry points, as naga reads them.
#[test]
fn kernel_handles_are_the_entry_points() {
    use super::shaders::kernels;
    let mut have: Vec<(String, String)> =
        kernels::ALL.iter().map(|k| (k.shader.to_string(), k.entry.to_string())).collect();
    have.sort();
    let mut want = Vec::new();
    for (shader, _) in super::shaders::SHADERS {
        want.extend(super::reflect::entry_points(shader).into_iter().map(|e| (shader.to_string(), e)));
    }
    want.sort();
    assert_eq!(have, want, "kernels::ALL (left), the shaders' entry points (right)");
    assert_eq!(kernels::morphology::APPLY_BITS.entry, "apply_bits");
}

/// The fixed-size tables the Rust side fills hold as many entries as the shaders declare.
#[test]
fn table_sizes_equal_their_rust_mirrors() {
    use super::reflect::array_slots;
    for shader in ["components", "knn", "krige_chain", "morphology", "pack", "restore_prep"] {
        assert_eq!(array_slots(shader, "boxes") as u64, super::BOX_SLOTS, "{shader}: boxes");
    }
    for shader in ["components", "knn", "krige_chain", "morphology", "pack"] {
        assert_eq!(array_slots(shader, "tile_box") as u64, super::TILE_SLOTS, "{shader}: tile_box");
    }
    assert_eq!(array_slots("knn", "offsets") as usize, crate::restore::knn_gpu::OFF_SLOTS, "knn: offsets");
}
