//! Test support: naga's reflection of the embedded shaders, to hold the Rust side of each
//! interface (the `#[repr(C)]` structs and the bind-group layouts) to what the shader declares.

use super::BindKind;
use super::shaders;

fn module(shader: &str) -> naga::Module {
    let src = shaders::source(shader).unwrap_or_else(|| panic!("no shader {shader}"));
    naga::front::wgsl::parse_str(src).unwrap_or_else(|e| panic!("{shader}: {}", e.emit_to_string(src)))
}

/// The entry points of `shader`.
pub(crate) fn entry_points(shader: &str) -> Vec<String> {
    module(shader).entry_points.iter().map(|e| e.name.clone()).collect()
}

/// Asserts that WGSL struct `name` of `shader` has `size` bytes (its array stride, as a Rust
/// `size_of`) and each `(member, offset)` of `fields` at that byte offset; every WGSL member must
/// be listed, so a member added on one side only fails.
pub(crate) fn assert_struct(shader: &str, name: &str, size: usize, fields: &[(&str, usize)]) {
    let m = module(shader);
    let mut layouter = naga::proc::Layouter::default();
    layouter.update(m.to_ctx()).expect("layout");
    let (h, ty) = m
        .types
        .iter()
        .find(|(_, t)| t.name.as_deref() == Some(name))
        .unwrap_or_else(|| panic!("{shader}: no struct {name}"));
    let naga::TypeInner::Struct { members, .. } = &ty.inner else { panic!("{shader}: {name} is not a struct") };
    assert_eq!(layouter[h].to_stride() as usize, size, "{shader}: size of {name}");
    let wgsl: Vec<(&str, usize)> =
        members.iter().map(|mb| (mb.name.as_deref().unwrap_or(""), mb.offset as usize)).collect();
    assert_eq!(wgsl, fields, "{shader}: members and offsets of {name} (WGSL left, Rust right)");
}

/// Asserts that `layout[i]` is the kind of `@group(0) @binding(i)` of `shader` for every binding the
/// shader declares, and that it declares no other.
pub(crate) fn assert_layout(shader: &str, layout: &[BindKind]) {
    let m = module(shader);
    let mut found: Vec<(u32, BindKind, String)> = m
        .global_variables
        .iter()
        .filter_map(|(_, g)| {
            let b = g.binding.as_ref()?;
            assert_eq!(b.group, 0, "{shader}: {:?} outside group 0", g.name);
            let kind = match g.space {
                naga::AddressSpace::Uniform => BindKind::Uniform,
                naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE) => {
                    BindKind::Storage
                }
                naga::AddressSpace::Storage { .. } => BindKind::ReadOnly,
                other => panic!("{shader}: binding {} in {other:?}", b.binding),
            };
            Some((b.binding, kind, g.name.clone().unwrap_or_default()))
        })
        .collect();
    found.sort_by_key(|f| f.0);
    let kinds: Vec<(u32, BindKind)> = found.iter().map(|f| (f.0, f.1)).collect();
    let want: Vec<(u32, BindKind)> = layout.iter().enumerate().map(|(i, k)| (i as u32, *k)).collect();
    assert_eq!(kinds, want, "{shader}: bindings {:?} (WGSL left, Rust layout right)", found);
}

/// Asserts that `@group(0) @binding(binding)` of `shader` is a variable of WGSL struct `name` (a
/// kernel's own uniform struct, not another kernel's).
pub(crate) fn assert_uniform(shader: &str, binding: u32, name: &str) {
    let m = module(shader);
    let g = m
        .global_variables
        .iter()
        .map(|(_, g)| g)
        .find(|g| g.binding.as_ref().is_some_and(|b| b.group == 0 && b.binding == binding))
        .unwrap_or_else(|| panic!("{shader}: no binding {binding}"));
    let ty = m.types[g.ty].name.as_deref().unwrap_or("");
    assert_eq!(ty, name, "{shader}: binding {binding} binds {ty}, the Rust side {name}");
}

/// Every `read_write` storage binding of `shader` is written by some entry point, so that a binding
/// only read is declared `read` (a store or an atomic through it counts as a write).
pub(crate) fn assert_written(shader: &str) {
    let m = module(shader);
    let writable: Vec<(naga::Handle<naga::GlobalVariable>, String)> = m
        .global_variables
        .iter()
        .filter(|(_, g)| {
            matches!(g.space, naga::AddressSpace::Storage { access } if access.contains(naga::StorageAccess::STORE))
        })
        .map(|(h, g)| (h, g.name.clone().unwrap_or_default()))
        .collect();
    let info = naga::valid::Validator::new(naga::valid::ValidationFlags::all(), naga::valid::Capabilities::empty())
        .validate(&m)
        .expect("valid");
    for (h, name) in writable {
        let written = (0..m.entry_points.len())
            .any(|i| info.get_entry_point(i)[h].contains(naga::valid::GlobalUse::WRITE))
            || m.functions.iter().any(|(fh, _)| info[fh][h].contains(naga::valid::GlobalUse::WRITE));
        assert!(written, "{shader}: `{name}` is read_write but never written: declare it var<storage, read>");
    }
}

/// `[("a", offset_of!(T, a)), ("b", ...)]` for the named fields of `T`, as [`assert_struct`] takes them.
macro_rules! offsets {
    ($t:ty; $($f:ident),* $(,)?) => { [$((stringify!($f), std::mem::offset_of!($t, $f))),*] };
}
pub(crate) use offsets;

/// Every named `const` of `shader` (with its preludes) and its value as f64, for constants whose
/// value is a plain number.
pub(crate) fn constants(shader: &str) -> Vec<(String, f64)> {
    use naga::{Expression, Literal};
    let m = module(shader);
    m.constants
        .iter()
        .filter_map(|(_, c)| {
            let v = match m.global_expressions[c.init] {
                Expression::Literal(Literal::U32(v)) => v as f64,
                Expression::Literal(Literal::I32(v)) => v as f64,
                Expression::Literal(Literal::F32(v)) => v as f64,
                Expression::Literal(Literal::AbstractInt(v)) => v as f64,
                Expression::Literal(Literal::AbstractFloat(v)) => v,
                _ => return None,
            };
            Some((c.name.clone()?, v))
        })
        .collect()
}

/// The names of the global variables of `shader`.
pub(crate) fn globals(shader: &str) -> Vec<String> {
    module(shader).global_variables.iter().filter_map(|(_, v)| v.name.clone()).collect()
}

/// The number of scalar `u32` slots of global `var_name` of `shader`, a fixed-size array (of
/// structs: its length; of `vec4<u32>`: four a vector).
pub(crate) fn array_slots(shader: &str, var_name: &str) -> u32 {
    use naga::{ArraySize, TypeInner};
    let m = module(shader);
    let (_, var) = m
        .global_variables
        .iter()
        .find(|(_, v)| v.name.as_deref() == Some(var_name))
        .unwrap_or_else(|| panic!("{shader}: no global {var_name}"));
    let TypeInner::Array { base, size: ArraySize::Constant(n), .. } = m.types[var.ty].inner else {
        panic!("{shader}: {var_name} is not a fixed-size array")
    };
    match m.types[base].inner {
        TypeInner::Vector { size, .. } => n.get() * size as u32,
        _ => n.get(),
    }
}
