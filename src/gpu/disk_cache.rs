//! wgpu's pipeline cache kept on disk (Vulkan: `wgpu::Features::PIPELINE_CACHE`), so that a second
//! process builds its pipelines from the driver's cached work.
//!
//! One file per adapter (`wgpu::util::pipeline_cache_key`: backend, vendor and device) in
//! `$CITRUS_PIPELINE_CACHE`, else `$XDG_CACHE_HOME/citrus-loc`, else `~/.cache/citrus-loc`;
//! `CITRUS_PIPELINE_CACHE=0` (or `off`) turns it off. The file is written atomically (a temporary
//! file renamed over it) and carries a length and checksum of the driver's data, so that a torn or
//! foreign file is ignored rather than handed to the driver; wgpu checks in turn that the data came
//! from the same adapter and driver. Nothing here is fatal: a cache that cannot be read or written
//! only costs the compile it would have saved, with a log line.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};

/// Environment variable naming the cache folder, or `0` / `off` for none.
pub const PIPELINE_CACHE_ENV: &str = "CITRUS_PIPELINE_CACHE";

/// The first bytes of a cache file (then the data's length and FNV-1a hash, u64 LE each).
const MAGIC: &[u8; 16] = b"citrus-loc pc 1\n";

/// A device's pipeline cache and the file it is kept in.
pub(crate) struct DiskCache {
    cache: wgpu::PipelineCache,
    path: PathBuf,
    /// Pipelines were created since the file was read or written.
    dirty: AtomicBool,
}

/// The folder of the cache files, `None` when turned off or no folder is known.
pub fn pipeline_cache_dir() -> Option<PathBuf> {
    let var = |n: &str| std::env::var_os(n).filter(|v| !v.is_empty()).map(PathBuf::from);
    if let Some(v) = var(PIPELINE_CACHE_ENV) {
        let s = v.to_string_lossy().to_lowercase();
        return (!matches!(s.as_str(), "0" | "off" | "false" | "no")).then_some(v);
    }
    var("XDG_CACHE_HOME").or_else(|| var("HOME").map(|h| h.join(".cache"))).map(|d| d.join("citrus-loc"))
}

impl DiskCache {
    /// The cache of `device`, filled from its file where one is valid; `None` where the device lacks
    /// `PIPELINE_CACHE`, the adapter has no cache key, or the cache is turned off.
    pub fn open(device: &wgpu::Device, info: &wgpu::AdapterInfo) -> Option<Self> {
        if !device.features().contains(wgpu::Features::PIPELINE_CACHE) {
            return None;
        }
        Some(Self::open_at(device, pipeline_cache_dir()?.join(wgpu::util::pipeline_cache_key(info)?)))
    }

    /// The cache of `device` (which has `PIPELINE_CACHE`) kept in the file `path`.
    pub fn open_at(device: &wgpu::Device, path: PathBuf) -> Self {
        let data = match std::fs::read(&path) {
            Ok(bytes) => unwrap_file(&bytes).map(<[u8]>::to_vec).or_else(|| {
                log::warn!("pipeline cache {}: not a valid cache file; starting afresh", path.display());
                None
            }),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
            Err(e) => {
                log::warn!("pipeline cache {}: {e}; starting afresh", path.display());
                None
            }
        };
        // SAFETY: `data` is what `PipelineCache::get_data` gave for this cache key (the file's
        // checksum holds), and `fallback` makes wgpu start empty where the driver refuses it.
        let cache = unsafe {
            device.create_pipeline_cache(&wgpu::PipelineCacheDescriptor {
                label: Some("citrus-loc"),
                data: data.as_deref(),
                fallback: true,
            })
        };
        log::debug!("pipeline cache {} ({} bytes read)", path.display(), data.as_ref().map_or(0, Vec::len));
        DiskCache { cache, path, dirty: AtomicBool::new(false) }
    }

    /// The cache, for a pipeline descriptor.
    pub fn cache(&self) -> &wgpu::PipelineCache {
        &self.cache
    }

    /// Notes that a pipeline was created through the cache.
    pub fn touch(&self) {
        self.dirty.store(true, Ordering::Relaxed);
    }

    /// Writes the cache's data to its file when pipelines were created since it was last written;
    /// a failure is logged, not returned.
    pub fn save(&self) {
        if !self.dirty.swap(false, Ordering::Relaxed) {
            return;
        }
        let Some(data) = self.cache.get_data() else { return };
        if let Err(e) = crate::files::write_atomic(&self.path, &wrap_file(&data)) {
            log::warn!("pipeline cache not saved: {e}");
        } else {
            log::debug!("pipeline cache {} written ({} bytes)", self.path.display(), data.len());
        }
    }
}

/// 64-bit FNV-1a of `bytes`.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325u64, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// The file's bytes for `data`.
fn wrap_file(data: &[u8]) -> Vec<u8> {
    let mut v = Vec::with_capacity(MAGIC.len() + 16 + data.len());
    v.extend_from_slice(MAGIC);
    v.extend_from_slice(&(data.len() as u64).to_le_bytes());
    v.extend_from_slice(&fnv1a(data).to_le_bytes());
    v.extend_from_slice(data);
    v
}

/// The data of a cache file, `None` unless its magic, length and checksum hold.
fn unwrap_file(bytes: &[u8]) -> Option<&[u8]> {
    let rest = bytes.strip_prefix(&MAGIC[..])?;
    let (len, rest) = rest.split_first_chunk::<8>()?;
    let (hash, data) = rest.split_first_chunk::<8>()?;
    (u64::from_le_bytes(*len) == data.len() as u64 && u64::from_le_bytes(*hash) == fnv1a(data)).then_some(data)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// On a device with `PIPELINE_CACHE`, a pipeline built through the cache is saved to its file
    /// (only then), and the file opens again.
    #[test]
    fn the_cache_is_saved_and_read_back() {
        let Some(ctx) = crate::gpu::test_context("the_cache_is_saved_and_read_back") else { return };
        if !ctx.device.features().contains(wgpu::Features::PIPELINE_CACHE) {
            println!("SKIP: {} has no PIPELINE_CACHE", ctx.adapter_name());
            return;
        }
        let dir = tempfile::tempdir().expect("temp dir");
        let path = dir.path().join("sub").join("cache");
        let c = DiskCache::open_at(&ctx.device, path.clone());
        c.save();
        assert!(!path.exists(), "nothing built, nothing written");
        let module = ctx.device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: None,
            source: wgpu::ShaderSource::Wgsl("@compute @workgroup_size(1) fn main() {}".into()),
        });
        let _p = ctx.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: None,
            layout: None,
            module: &module,
            entry_point: Some("main"),
            compilation_options: Default::default(),
            cache: Some(c.cache()),
        });
        c.touch();
        c.save();
        let bytes = std::fs::read(&path).expect("cache file written");
        let data = unwrap_file(&bytes).expect("a valid cache file");
        println!("{}: {} bytes of pipeline cache", ctx.adapter_name(), data.len());
        // Read back (the driver takes it or, with `fallback`, starts afresh; neither fails).
        let again = DiskCache::open_at(&ctx.device, path.clone());
        assert!(again.cache().get_data().is_some());
        std::fs::write(&path, b"garbage").expect("write");
        let _ = DiskCache::open_at(&ctx.device, path);
    }

    #[test]
    fn a_damaged_file_is_refused() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 % 251) as u8).collect();
        let file = wrap_file(&data);
        assert_eq!(unwrap_file(&file), Some(&data[..]));
        assert_eq!(unwrap_file(&file[..file.len() - 1]), None, "torn");
        let mut flipped = file.clone();
        flipped[MAGIC.len() + 16 + 500] ^= 1;
        assert_eq!(unwrap_file(&flipped), None, "a bit flipped");
        assert_eq!(unwrap_file(b"citrus-loc pc 1\n"), None, "header only");
        assert_eq!(unwrap_file(&data), None, "no header");
        assert_eq!(unwrap_file(&wrap_file(&[])), Some(&[][..]));
    }
}
