//! The constants and structs the Rust and WGSL sides share, held together: every WGSL constant that
//! mirrors a Rust one has its value, and every WGSL struct is declared in one file only (shared
//! ones in a prelude of `shaders/common/`).

use super::reflect::constants;

/// Each WGSL constant that mirrors a Rust one, and the Rust value.
fn mirrored() -> Vec<(&'static str, f64)> {
    use crate::restore::{chain_gpu, kriging, prep_gpu};
    use crate::segment::{components, crcb};
    vec![
        ("MAX_K", chain_gpu::GPU_MAX_K as f64),
        ("MAX_LAGS", prep_gpu::MAX_LAGS as f64),
        ("ESTIMATED", kriging::ESTIMATED as f64),
        ("NO_NEIGHBOURS", kriging::NO_NEIGHBOURS as f64),
        ("F64_CHECK", chain_gpu::F64_CHECK as f64),
        ("R2Y", crcb::R2Y as f64),
        ("G2Y", crcb::G2Y as f64),
        ("B2Y", crcb::B2Y as f64),
        ("CR_W", crcb::CR_W as f64),
        ("CB_W", crcb::CB_W as f64),
        ("SHIFT", crcb::SHIFT as f64),
        ("HALF", (1 << (crcb::SHIFT - 1)) as f64),
        ("SHADE_FLOOR", crcb::SHADE_FLOOR as f64),
        ("PIXEL_TILE", super::batch::PIXEL_TILE as f64),
        ("ROW_TILE", super::batch::ROW_TILE as f64),
        ("NO_LABEL", components::NO_LABEL as f64),
    ]
}

/// Every shader that declares one of the mirrored constants (with its preludes) has its Rust
/// value; each is declared by some shader.
#[test]
fn wgsl_constants_equal_their_rust_mirrors() {
    let table = mirrored();
    let mut seen = std::collections::BTreeSet::new();
    for (shader, _) in super::shaders::SHADERS {
        for (name, wgsl) in constants(shader) {
            if let Some(&(_, rust)) = table.iter().find(|(n, _)| *n == name) {
                assert_eq!(wgsl, rust, "{shader}: const {name} (WGSL left, Rust right)");
                seen.insert(name);
            }
        }
    }
    for (name, _) in &table {
        assert!(seen.contains(*name), "no shader declares {name}");
    }
}

#[test]
fn a_changed_constant_is_caught() {
    // The check above compares values: one off by one is not found equal.
    let (name, rust) = mirrored()[0];
    let wgsl = constants("knn");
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

/// The fixed-size tables the Rust side fills hold as many entries as every shader that binds them
/// declares.
#[test]
fn table_sizes_equal_their_rust_mirrors() {
    use super::reflect::{array_slots, globals};
    let tables = [
        ("boxes", super::BOX_SLOTS as u32),
        ("tile_box", super::TILE_SLOTS as u32),
        ("offsets", crate::restore::knn_gpu::OFF_SLOTS as u32),
    ];
    let mut seen = std::collections::BTreeSet::new();
    for (shader, _) in super::shaders::SHADERS {
        let vars = globals(shader);
        for (name, rust) in tables {
            if vars.iter().any(|v| v == name) {
                assert_eq!(array_slots(shader, name), rust, "{shader}: {name}");
                seen.insert(name);
            }
        }
    }
    assert_eq!(seen.len(), tables.len(), "tables bound by no shader: {seen:?}");
}
