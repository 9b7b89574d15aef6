//! Whether a hardware adapter could exist here, answered without opening a Vulkan instance: what
//! `Backend::Auto` asks first. Opening one costs about 50 ms where lavapipe is installed (more than
//! a whole CPU `restore` run), only to find the software adapter that `Auto` leaves alone.
//!
//! On Linux the answer comes from the Vulkan loader's driver manifests (`VK_DRIVER_FILES` /
//! `VK_ICD_FILENAMES`, else the loader's search folders and `VK_ADD_DRIVER_FILES`) and the device
//! nodes the drivers open: a software driver (lavapipe, SwiftShader) never counts; a Mesa or AMDVLK
//! driver needs a DRM render node (`/dev/dri/renderD*`), NVIDIA's a `/dev/nvidia*` node, Dozen
//! `/dev/dxg`. Any driver it does not know, a manifest it cannot read, another `WGPU_BACKEND` than
//! Vulkan, or another OS: "possible", and the adapter is opened to find out.

use std::path::{Path, PathBuf};

/// What a driver manifest names.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) enum Driver {
    /// A CPU implementation (lavapipe, SwiftShader): never a hardware adapter.
    Software,
    /// A driver of DRM devices (Mesa's, AMDVLK): needs a render node.
    Drm,
    /// NVIDIA's driver: needs `/dev/nvidia*`.
    Nvidia,
    /// Dozen (Vulkan on D3D12 under WSL): needs `/dev/dxg`.
    Dozen,
    /// Unknown, or a manifest that could not be read: may be anything.
    Unknown,
}

/// The device nodes present.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct Nodes {
    /// A `/dev/dri/renderD*` node.
    pub render: bool,
    /// A `/dev/nvidia*` node.
    pub nvidia: bool,
    /// `/dev/dxg`.
    pub dxg: bool,
}

/// The driver a manifest's `library_path` names (its file name decides).
pub(crate) fn classify(library_path: &str) -> Driver {
    let name = Path::new(library_path).file_name().map(|n| n.to_string_lossy().to_lowercase()).unwrap_or_default();
    if name.contains("lvp") || name.contains("swiftshader") || name.contains("llvmpipe") {
        Driver::Software
    } else if name.contains("dzn") {
        Driver::Dozen
    } else if name.contains("nvidia") {
        Driver::Nvidia
    } else if name.starts_with("libvulkan_") || name.starts_with("amdvlk") {
        Driver::Drm
    } else {
        Driver::Unknown
    }
}

/// The driver of one manifest's text (`{"ICD": {"library_path": ...}}`).
pub(crate) fn manifest_driver(text: &str) -> Driver {
    let v: serde_json::Value = match serde_json::from_str(text) {
        Ok(v) => v,
        Err(_) => return Driver::Unknown,
    };
    match v.get("ICD").and_then(|i| i.get("library_path")).and_then(|p| p.as_str()) {
        Some(p) => classify(p),
        None => Driver::Unknown,
    }
}

/// Whether any of `drivers` could open a hardware device with `nodes` present.
pub(crate) fn any_hardware(drivers: &[Driver], nodes: Nodes) -> bool {
    drivers.iter().any(|d| match d {
        Driver::Software => false,
        Driver::Drm => nodes.render,
        Driver::Nvidia => nodes.nvidia,
        Driver::Dozen => nodes.dxg,
        Driver::Unknown => true,
    })
}

/// Whether a hardware adapter could exist on this machine (see the module docs); `false` only when
/// none can. Computed once per process.
pub fn hardware_may_exist() -> bool {
    static ANSWER: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *ANSWER.get_or_init(probe)
}

#[cfg(target_os = "linux")]
fn probe() -> bool {
    // wgpu opens Vulkan only on Linux unless WGPU_BACKEND names another backend (GL, say).
    if let Ok(b) = std::env::var("WGPU_BACKEND")
        && !b.trim().is_empty()
        && !b.split(',').all(|n| matches!(n.trim().to_lowercase().as_str(), "vulkan" | "vk"))
    {
        return true;
    }
    let drivers: Vec<Driver> = manifests()
        .iter()
        .map(|p| std::fs::read_to_string(p).map_or(Driver::Unknown, |t| manifest_driver(&t)))
        .collect();
    let possible = any_hardware(&drivers, nodes());
    log::debug!("hardware adapter possible: {possible} (Vulkan drivers {drivers:?})");
    possible
}

#[cfg(not(target_os = "linux"))]
fn probe() -> bool {
    true
}

/// The device nodes of this machine.
#[cfg(target_os = "linux")]
fn nodes() -> Nodes {
    let has = |dir: &str, prefix: &str| {
        std::fs::read_dir(dir)
            .map(|d| d.filter_map(|e| e.ok()).any(|e| e.file_name().to_string_lossy().starts_with(prefix)))
            .unwrap_or(false)
    };
    Nodes { render: has("/dev/dri", "renderD"), nvidia: has("/dev", "nvidia"), dxg: Path::new("/dev/dxg").exists() }
}

/// The manifests the Vulkan loader reads on Linux.
#[cfg(target_os = "linux")]
fn manifests() -> Vec<PathBuf> {
    let var = |n: &str| std::env::var(n).ok().filter(|v| !v.is_empty());
    let listed = |v: String| v.split(':').filter(|s| !s.is_empty()).map(PathBuf::from).collect::<Vec<_>>();
    let entries = match var("VK_DRIVER_FILES").or_else(|| var("VK_ICD_FILENAMES")) {
        Some(v) => listed(v),
        None => {
            let mut v = search_dirs();
            v.extend(var("VK_ADD_DRIVER_FILES").map(listed).unwrap_or_default());
            v
        }
    };
    let mut out = Vec::new();
    for e in entries {
        match std::fs::read_dir(&e) {
            Ok(d) => {
                let mut files: Vec<PathBuf> = d
                    .filter_map(|f| f.ok().map(|f| f.path()))
                    .filter(|p| p.extension().is_some_and(|x| x == "json"))
                    .collect();
                files.sort();
                out.extend(files);
            }
            // A file, or a listed path that is neither (the loader skips it too).
            Err(_) if e.is_file() => out.push(e),
            Err(_) => {}
        }
    }
    out
}

/// The loader's search folders: `vulkan/icd.d` under the XDG config and data folders and /etc.
#[cfg(target_os = "linux")]
fn search_dirs() -> Vec<PathBuf> {
    let var = |n: &str| std::env::var(n).ok().filter(|v| !v.is_empty());
    let home = var("HOME").map(PathBuf::from);
    let mut roots: Vec<PathBuf> = Vec::new();
    roots.extend(var("XDG_CONFIG_HOME").map(PathBuf::from).or_else(|| home.as_ref().map(|h| h.join(".config"))));
    roots.extend(var("XDG_CONFIG_DIRS").unwrap_or_else(|| "/etc/xdg".into()).split(':').map(PathBuf::from));
    roots.extend(["/usr/local/etc", "/etc"].map(PathBuf::from));
    roots.extend(var("XDG_DATA_HOME").map(PathBuf::from).or_else(|| home.as_ref().map(|h| h.join(".local/share"))));
    roots.extend(
        var("XDG_DATA_DIRS").unwrap_or_else(|| "/usr/local/share:/usr/share".into()).split(':').map(PathBuf::from),
    );
    roots.into_iter().filter(|r| !r.as_os_str().is_empty()).map(|r| r.join("vulkan/icd.d")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn drivers_are_told_apart_by_their_library() {
        assert_eq!(classify("/usr/lib/x86_64-linux-gnu/libvulkan_lvp.so"), Driver::Software);
        assert_eq!(classify("libvk_swiftshader.so"), Driver::Software);
        assert_eq!(classify("/usr/lib/x86_64-linux-gnu/libvulkan_intel.so"), Driver::Drm);
        assert_eq!(classify("libvulkan_radeon.so"), Driver::Drm);
        assert_eq!(classify("/usr/lib/amdvlk64.so"), Driver::Drm);
        assert_eq!(classify("libGLX_nvidia.so.0"), Driver::Nvidia);
        assert_eq!(classify("libvulkan_dzn.so"), Driver::Dozen);
        assert_eq!(classify("/opt/vendor/libvendor_vk.so"), Driver::Unknown);
        let m = r#"{"file_format_version": "1.0.0", "ICD": {"library_path": "libvulkan_lvp.so", "api_version": "1.1.230"}}"#;
        assert_eq!(manifest_driver(m), Driver::Software);
        assert_eq!(manifest_driver("{ not json"), Driver::Unknown);
        assert_eq!(manifest_driver(r#"{"ICD": {}}"#), Driver::Unknown);
    }

    /// lavapipe with Mesa's hardware manifests but no render node (this machine's case) needs no
    /// instance; a node, NVIDIA's driver with its node, or an unknown driver does.
    #[test]
    fn only_a_driver_with_its_device_can_be_hardware() {
        use Driver::*;
        let none = Nodes::default();
        let mesa = [Drm, Drm, Software, Drm];
        assert!(!any_hardware(&mesa, none));
        assert!(!any_hardware(&[], none));
        assert!(any_hardware(&mesa, Nodes { render: true, ..none }));
        assert!(!any_hardware(&[Nvidia], Nodes { render: true, ..none }));
        assert!(any_hardware(&[Nvidia, Software], Nodes { nvidia: true, ..none }));
        assert!(any_hardware(&[Dozen], Nodes { dxg: true, ..none }));
        assert!(any_hardware(&[Software, Unknown], none));
    }

    /// The probe never hides a hardware adapter that opening one finds: where it says none can
    /// exist, the adapter wgpu picks is a CPU one (or there is none).
    #[test]
    fn the_probe_agrees_with_the_adapter_found() {
        if hardware_may_exist() {
            println!("probe: a hardware adapter may exist here; nothing to hold it to");
            return;
        }
        match crate::gpu::GpuContext::new() {
            Ok(c) => assert_eq!(c.adapter_info().device_type, wgpu::DeviceType::Cpu, "{}", c.adapter_name()),
            Err(e) => println!("probe: no adapter at all ({e})"),
        }
    }
}
