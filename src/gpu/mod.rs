//! The GPU context: one wgpu device, its pipelines built once, and buffers reused from call to call.
//!
//! The instance honours `WGPU_BACKEND` (e.g. `vulkan`) and the adapter `WGPU_ADAPTER_NAME` (a
//! case-insensitive substring of the adapter's name, e.g. `llvmpipe`). Validation and out-of-memory
//! errors are caught with error scopes and come back as [`Error::Gpu`]. When the shared context's
//! device is lost, the call that finds it lost opens a new one ([`GpuContext::shared`]); a call
//! already under way when the device goes comes back as [`Error::DeviceLost`].
//!
//! An application that owns a wgpu device (a robot's renderer, say) hands it over with
//! [`GpuContext::from_device`] and [`GpuContext::install`]; every `Backend::Gpu` / `Backend::Auto`
//! stage then runs on it.

pub(crate) mod batch;
pub(crate) mod chain;
#[cfg(test)]
mod consts_tests;
mod disk_cache;
mod probe;
#[cfg(test)]
pub(crate) mod reflect;
pub mod shaders;

pub use disk_cache::{PIPELINE_CACHE_ENV, pipeline_cache_dir};
pub use probe::hardware_may_exist;

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};

/// The process-wide context and, once opening one has failed (no adapter), why.
static SHARED: Mutex<Option<&'static GpuContext>> = Mutex::new(None);
static OPEN_FAILED: OnceLock<OpenFailure> = OnceLock::new();

/// Why the shared context could not be opened, kept to be returned again as the same variant
/// (its message not wrapped once more).
enum OpenFailure {
    NoAdapter(String),
    Invalid(String),
    Other(String),
}

impl OpenFailure {
    fn of(e: &Error) -> Self {
        match e {
            Error::NoAdapter(m) => OpenFailure::NoAdapter(m.clone()),
            Error::InvalidInput(m) => OpenFailure::Invalid(m.clone()),
            e => OpenFailure::Other(e.to_string()),
        }
    }

    fn to_error(&self) -> Error {
        match self {
            OpenFailure::NoAdapter(m) => Error::NoAdapter(m.clone()),
            OpenFailure::Invalid(m) => Error::InvalidInput(m.clone()),
            OpenFailure::Other(m) => Error::Gpu(m.clone()),
        }
    }
}

/// A wgpu device and queue with a pipeline cache and a pool of reusable buffers.
pub struct GpuContext {
    /// The device.
    pub device: wgpu::Device,
    /// Its queue.
    pub queue: wgpu::Queue,
    info: wgpu::AdapterInfo,
    limits: wgpu::Limits,
    lost: Arc<Mutex<Option<String>>>,
    uncaptured: Arc<Mutex<Vec<String>>>,
    pipelines: Mutex<HashMap<String, Arc<Kernel>>>,
    modules: Mutex<HashMap<String, wgpu::ShaderModule>>,
    /// `CITRUS_GPU_PASS_TIMES` is set: each pipeline's build time goes to stderr.
    print_times: bool,
    buffers: Mutex<HashMap<String, wgpu::Buffer>>,
    busy: Mutex<()>,
    submissions: AtomicU64,
    upload_bytes: AtomicU64,
    download_bytes: AtomicU64,
    /// Timestamp queries around every compute pass, where the device has them.
    timer: Option<Timer>,
    /// The pipeline cache kept on disk, where the device has one.
    disk: Option<disk_cache::DiskCache>,
}

/// Pass timestamps: a query pair per compute pass of the encoder being recorded, resolved and read
/// back with the submission's own reads.
struct Timer {
    set: wgpu::QuerySet,
    /// Pairs used by the encoder being recorded.
    used: Mutex<u32>,
    /// ns per timestamp tick.
    period_ns: f64,
    device_ns: AtomicU64,
    /// The entry point of each timed pass of the encoder being recorded.
    labels: Mutex<Vec<String>>,
    /// `CITRUS_GPU_PASS_TIMES` is set: each pass's device time goes to stderr (a profiling aid).
    print: bool,
}

/// Query pairs per submission; passes beyond it go untimed (and `device_ms` undercounts).
const TIMED_PASSES: u32 = 1024;

/// What a context has moved since it was opened: read [`GpuContext::counters`] before and after a
/// call and take [`GpuCounters::since`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GpuCounters {
    /// Queue submissions.
    pub submissions: u64,
    /// Bytes written to device buffers with `Queue::write_buffer` (uniforms included).
    pub upload_bytes: u64,
    /// Bytes read back from the device (the timestamps included).
    pub download_bytes: u64,
    /// Device time of the compute passes (ns, from timestamp queries); `None` where the device has
    /// no timestamp queries.
    pub device_ns: Option<u64>,
}

thread_local! {
    /// What this thread's calls moved, on any context.
    static THREAD_COUNTERS: std::cell::Cell<GpuCounters> = const {
        std::cell::Cell::new(GpuCounters { submissions: 0, upload_bytes: 0, download_bytes: 0, device_ns: None })
    };
}

thread_local! {
    /// Pipelines this thread's calls built (not found in a context's cache).
    static THREAD_PIPELINES: std::cell::Cell<u64> = const { std::cell::Cell::new(0) };
}

/// How many shader pipelines this library's calls on the calling thread have built so far, on any
/// context (a pipeline found already built is not counted): a frame after [`Pipeline::new`]
/// builds none.
///
/// [`Pipeline::new`]: crate::pipeline::Pipeline::new
pub fn thread_pipelines_built() -> u64 {
    THREAD_PIPELINES.with(|c| c.get())
}

fn on_this_thread(f: impl FnOnce(&mut GpuCounters)) {
    THREAD_COUNTERS.with(|c| {
        let mut v = c.get();
        f(&mut v);
        c.set(v);
    });
}

/// What this library's calls on the calling thread have moved so far, on any context: unlike
/// [`GpuContext::counters`], calls of other threads at the same time are not included. `device_ns`
/// is `None` until a timed submission ran on this thread.
pub fn thread_counters() -> GpuCounters {
    THREAD_COUNTERS.with(|c| c.get())
}

impl GpuCounters {
    /// The counts from `earlier` to `self`.
    pub fn since(&self, earlier: &GpuCounters) -> GpuCounters {
        GpuCounters {
            submissions: self.submissions - earlier.submissions,
            upload_bytes: self.upload_bytes - earlier.upload_bytes,
            download_bytes: self.download_bytes - earlier.download_bytes,
            device_ns: self.device_ns.map(|a| a - earlier.device_ns.unwrap_or(0)),
        }
    }
}

/// Environment variable that turns "no adapter" from a SKIP into a test failure (CI sets it).
pub const REQUIRE_GPU_ENV: &str = "CITRUS_REQUIRE_GPU";

/// The names `WGPU_BACKEND` accepts (a comma-separated list of them), as wgpu parses it.
pub const WGPU_BACKEND_NAMES: &[&str] =
    &["vulkan", "vk", "dx12", "d3d12", "metal", "mtl", "opengl", "gles", "gl", "webgpu", "noop"];

/// Checks a `WGPU_BACKEND` value: every comma-separated name must be one of [`WGPU_BACKEND_NAMES`]
/// (case-insensitive). wgpu itself skips unknown names with only a log line; a typo would then pick
/// another backend without a word. `None` (unset) and an empty value are fine.
///
/// ```
/// use citrus_loc::gpu::check_backend_env;
/// assert!(check_backend_env(Some("Vulkan,gl")).is_ok());
/// assert!(check_backend_env(None).is_ok());
/// let e = check_backend_env(Some("bogus")).unwrap_err().to_string();
/// assert!(e.contains("WGPU_BACKEND") && e.contains("vulkan"), "{e}");
/// ```
pub fn check_backend_env(value: Option<&str>) -> Result<()> {
    let Some(v) = value.filter(|v| !v.trim().is_empty()) else {
        return Ok(());
    };
    for name in v.split(',') {
        let n = name.trim().to_lowercase();
        if !WGPU_BACKEND_NAMES.contains(&n.as_str()) {
            return Err(Error::invalid(format!(
                "WGPU_BACKEND={v}: '{}' is not a wgpu backend; expected a comma-separated list of {}",
                name.trim(),
                WGPU_BACKEND_NAMES.join(", ")
            )));
        }
    }
    Ok(())
}

impl GpuContext {
    /// Opens the adapter chosen by the environment (see the module docs).
    pub fn new() -> Result<Self> {
        pollster::block_on(Self::new_async())
    }

    async fn new_async() -> Result<Self> {
        check_backend_env(std::env::var("WGPU_BACKEND").ok().as_deref())?;
        // Vulkan, Metal or DX12 unless WGPU_BACKEND says otherwise (GL needs a display).
        let desc = wgpu::InstanceDescriptor {
            backends: wgpu::Backends::PRIMARY,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        };
        let instance = wgpu::Instance::new(desc.with_env());
        let adapters = instance.enumerate_adapters(wgpu::Backends::all()).await;
        let adapter = match std::env::var("WGPU_ADAPTER_NAME") {
            Ok(want) if !want.is_empty() => {
                let want = want.to_lowercase();
                let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
                adapters.into_iter().find(|a| a.get_info().name.to_lowercase().contains(&want)).ok_or_else(|| {
                    Error::NoAdapter(format!("WGPU_ADAPTER_NAME={want} matches none of the adapters {names:?}"))
                })?
            }
            _ => instance
                .request_adapter(&wgpu::RequestAdapterOptions {
                    power_preference: wgpu::PowerPreference::from_env()
                        .unwrap_or(wgpu::PowerPreference::HighPerformance),
                    force_fallback_adapter: false,
                    compatible_surface: None,
                    ..Default::default()
                })
                .await
                .map_err(|e| Error::NoAdapter(format!("{e} (install a Vulkan driver, e.g. mesa-vulkan-drivers)")))?,
        };
        let info = adapter.get_info();
        let alimits = adapter.limits();
        // Ask for the largest storage buffers the adapter allows: crops of whole frames are large.
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: alimits.max_storage_buffer_binding_size,
            max_buffer_size: alimits.max_buffer_size,
            max_storage_buffers_per_shader_stage: alimits.max_storage_buffers_per_shader_stage.min(16),
            max_compute_workgroups_per_dimension: alimits.max_compute_workgroups_per_dimension,
            ..Default::default()
        };
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("citrus-loc"),
                required_features: adapter.features()
                    & (wgpu::Features::TIMESTAMP_QUERY | wgpu::Features::PIPELINE_CACHE),
                required_limits: limits.clone(),
                ..Default::default()
            })
            .await
            .map_err(|e| Error::Gpu(format!("request_device on {}: {e}", info.name)))?;
        Ok(Self::wrap(device, queue, info, limits))
    }

    /// Runs the chain on the application's own device and queue (the robot case: one device for
    /// rendering, inference and this library). The adapter's name comes from the device. The context
    /// sets the device's lost callback and its uncaptured-error handler (it reports both as
    /// [`Error`]s); an application that needs its own handlers must not hand its device over.
    /// Install it with [`GpuContext::install`] to have the pipeline's stages use it.
    ///
    /// ```
    /// use citrus_loc::gpu::GpuContext;
    /// use citrus_loc::segment::{BoxItem, PixelBox, SegmentParams, Segmenter};
    /// use citrus_loc::Backend;
    /// # fn main() -> Result<(), Box<dyn std::error::Error>> {
    /// // The application's own device.
    /// let desc = wgpu::InstanceDescriptor {
    ///     backends: wgpu::Backends::PRIMARY,
    ///     ..wgpu::InstanceDescriptor::new_without_display_handle()
    /// };
    /// let instance = wgpu::Instance::new(desc);
    /// let Ok(adapter) = pollster::block_on(instance.request_adapter(&wgpu::RequestAdapterOptions::default()))
    /// else {
    ///     println!("SKIP: no wgpu adapter here");
    ///     return Ok(());
    /// };
    /// let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor::default()))?;
    /// let ctx = GpuContext::install(GpuContext::from_device(device, queue));
    /// assert_eq!(ctx.adapter_info().name, adapter.get_info().name);
    ///
    /// // Backend::Gpu now runs on it, with the CPU path's integer results.
    /// let frame = image::RgbImage::from_fn(64, 48, |x, y| {
    ///     let (dx, dy) = (x as i32 - 30, y as i32 - 22);
    ///     if dx * dx + dy * dy <= 144 { image::Rgb([240, 130, 20]) } else { image::Rgb([40, 120, 40]) }
    /// });
    /// let boxes = [BoxItem { frame: 0, bbox: PixelBox { x: 16.0, y: 8.0, w: 28.0, h: 28.0 } }];
    /// let gpu = Segmenter::new(Backend::Gpu)?;
    /// assert_eq!(gpu.backend().adapter, ctx.adapter_name());
    /// let on_gpu = gpu.run(&[&frame], &boxes, &SegmentParams::default())?;
    /// let on_cpu = Segmenter::new(Backend::Cpu)?.run(&[&frame], &boxes, &SegmentParams::default())?;
    /// assert_eq!(on_gpu.boxes[0].region_area, on_cpu.boxes[0].region_area);
    /// println!("{}: I_O {} px", ctx.adapter_name(), on_gpu.boxes[0].region_area);
    /// # Ok(())
    /// # }
    /// ```
    pub fn from_device(device: wgpu::Device, queue: wgpu::Queue) -> Self {
        let info = device.adapter_info();
        let limits = device.limits();
        Self::wrap(device, queue, info, limits)
    }

    fn wrap(device: wgpu::Device, queue: wgpu::Queue, info: wgpu::AdapterInfo, limits: wgpu::Limits) -> Self {
        let lost = Arc::new(Mutex::new(None));
        let lost2 = lost.clone();
        device.set_device_lost_callback(move |reason, msg| {
            if let Ok(mut l) = lost2.lock() {
                *l = Some(format!("{reason:?}: {msg}"));
            }
        });
        let uncaptured = Arc::new(Mutex::new(Vec::new()));
        let unc2 = uncaptured.clone();
        device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
            if let Ok(mut u) = unc2.lock() {
                u.push(e.to_string());
            }
        }));
        log::info!("GPU adapter: {} ({:?}, {})", info.name, info.backend, info.driver);
        let timer = device.features().contains(wgpu::Features::TIMESTAMP_QUERY).then(|| Timer {
            set: device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("citrus-loc.timestamps"),
                ty: wgpu::QueryType::Timestamp,
                count: 2 * TIMED_PASSES,
            }),
            used: Mutex::new(0),
            period_ns: queue.get_timestamp_period() as f64,
            device_ns: AtomicU64::new(0),
            labels: Mutex::new(Vec::new()),
            print: pass_times_env(),
        });
        GpuContext {
            timer,
            disk: disk_cache::DiskCache::open(&device, &info),
            device,
            queue,
            info,
            limits,
            lost,
            uncaptured,
            pipelines: Mutex::new(HashMap::new()),
            modules: Mutex::new(HashMap::new()),
            print_times: pass_times_env(),
            buffers: Mutex::new(HashMap::new()),
            busy: Mutex::new(()),
            submissions: AtomicU64::new(0),
            upload_bytes: AtomicU64::new(0),
            download_bytes: AtomicU64::new(0),
        }
    }

    /// The process-wide context (the robot-loop case: one device, reused), opened on first use as
    /// [`GpuContext::new`] opens one, unless one was [installed](GpuContext::install). When its
    /// device has been lost, a new one is opened the same way. A first open that finds no adapter
    /// is remembered: later calls give the same error without searching again.
    pub fn shared() -> Result<&'static GpuContext> {
        let mut slot = SHARED.lock().unwrap_or_else(|p| p.into_inner());
        match *slot {
            Some(c) => match c.check_alive() {
                Ok(()) => return Ok(c),
                Err(e) => log::warn!("GPU context on {}: {e}; opening the adapter again", c.adapter_name()),
            },
            None => {
                if let Some(e) = OPEN_FAILED.get() {
                    return Err(e.to_error());
                }
            }
        }
        match GpuContext::new() {
            Ok(c) => Ok(Self::put(&mut slot, c)),
            Err(e) => {
                if slot.is_none() {
                    let _ = OPEN_FAILED.set(OpenFailure::of(&e));
                }
                Err(e)
            }
        }
    }

    /// Makes `ctx` the process-wide context that every GPU stage runs on from now on (see
    /// [`GpuContext::from_device`]), in place of any earlier one; returns it.
    ///
    /// Contexts handed out live as long as the process: a replaced or lost one is kept (not
    /// dropped), since calls under way may still hold it.
    pub fn install(ctx: GpuContext) -> &'static GpuContext {
        let mut slot = SHARED.lock().unwrap_or_else(|p| p.into_inner());
        Self::put(&mut slot, ctx)
    }

    fn put(slot: &mut Option<&'static GpuContext>, ctx: GpuContext) -> &'static GpuContext {
        let c: &'static GpuContext = Box::leak(Box::new(ctx));
        *slot = Some(c);
        c
    }

    /// This context while its device lives, else the shared one (opened again if need be).
    pub(crate) fn current(&'static self) -> Result<&'static GpuContext> {
        match self.check_alive() {
            Ok(()) => Ok(self),
            Err(_) => GpuContext::shared(),
        }
    }

    /// Whether the device has been lost (its lost callback ran); such a context only gives
    /// [`Error::DeviceLost`].
    pub fn is_lost(&self) -> bool {
        self.check_alive().is_err()
    }

    /// Exclusive use of the context's pooled buffers for one batch: hold the guard while a batch's
    /// buffers are written, dispatched and read back, so that threads sharing the context queue up.
    pub(crate) fn exclusive(&self) -> std::sync::MutexGuard<'_, ()> {
        self.busy.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The process-wide context when a hardware adapter exists: what `Backend::Auto` runs on. A
    /// software adapter (lavapipe, WARP, SwiftShader) is slower than the CPU path on the same cores,
    /// so `Auto` leaves it to `Backend::Gpu`, which takes any adapter.
    ///
    /// Before opening one, it asks [`hardware_may_exist`] (the driver manifests and device nodes):
    /// where no hardware adapter can exist it answers `None` without opening a Vulkan instance. A
    /// context already open or [installed](GpuContext::install) is used as it is.
    pub fn shared_hardware() -> Option<&'static GpuContext> {
        let opened = SHARED.lock().unwrap_or_else(|p| p.into_inner()).is_some();
        if !opened && !hardware_may_exist() {
            return None;
        }
        GpuContext::shared().ok().filter(|c| c.info.device_type != wgpu::DeviceType::Cpu)
    }

    /// The adapter's description.
    pub fn adapter_info(&self) -> &wgpu::AdapterInfo {
        &self.info
    }

    /// `name (backend, driver)` of the adapter, for logs and outputs.
    pub fn adapter_name(&self) -> String {
        format!("{} ({:?}, {})", self.info.name, self.info.backend, self.info.driver)
    }

    /// The alignment (bytes) of a storage binding's offset.
    pub(crate) fn storage_offset_alignment(&self) -> u64 {
        self.limits.min_storage_buffer_offset_alignment as u64
    }

    /// The device limits in force.
    pub fn limits(&self) -> &wgpu::Limits {
        &self.limits
    }

    /// Largest storage buffer binding in bytes.
    pub(crate) fn max_binding_bytes(&self) -> u64 {
        self.limits.max_storage_buffer_binding_size.min(self.limits.max_buffer_size)
    }

    /// Errors out when the device was lost.
    pub(crate) fn check_alive(&self) -> Result<()> {
        if let Some(msg) = self.lost.lock().ok().and_then(|l| l.clone()) {
            return Err(Error::DeviceLost(msg));
        }
        Ok(())
    }

    /// The kernel `id` (a handle of [`shaders::kernels`]), built once and cached. `layout[i]` is the
    /// kind of `@binding(i)` of `@group(0)`; `constants` set the shader's `override` constants.
    pub(crate) fn kernel(
        &self,
        id: shaders::KernelId,
        layout: &[BindKind],
        constants: &[(&str, f64)],
    ) -> Result<Arc<Kernel>> {
        let source = shaders::source(id.shader).ok_or_else(|| Error::Gpu(format!("unknown shader {}", id.shader)))?;
        self.kernel_from(id.shader, || Ok(source.to_string()), id.entry, layout, constants)
    }

    /// As [`kernel`](Self::kernel), from the source that `source` makes (called only when the
    /// kernel is not cached yet); `name` tells variants of one shader apart.
    pub(crate) fn kernel_from(
        &self,
        name: &str,
        source: impl FnOnce() -> Result<String>,
        entry: &str,
        layout: &[BindKind],
        constants: &[(&str, f64)],
    ) -> Result<Arc<Kernel>> {
        let key = format!("{name}:{entry}:{layout:?}:{constants:?}");
        if let Some(p) = self.pipelines.lock().map_err(poisoned)?.get(&key) {
            return Ok(p.clone());
        }
        let t0 = std::time::Instant::now();
        let module = self.module(name, source)?;
        let kernel = Arc::new(self.scoped(|| self.build_kernel(&key, &module, entry, layout, constants))?);
        THREAD_PIPELINES.with(|c| c.set(c.get() + 1));
        if self.print_times {
            eprintln!("citrus-loc gpu pipeline {key} {:.3} ms", t0.elapsed().as_secs_f64() * 1e3);
        }
        self.pipelines.lock().map_err(poisoned)?.insert(key, kernel.clone());
        Ok(kernel)
    }

    /// The shader module `name` (from `source`, parsed and validated once for all its entry points
    /// and `override` constants).
    fn module(&self, name: &str, source: impl FnOnce() -> Result<String>) -> Result<wgpu::ShaderModule> {
        if let Some(m) = self.modules.lock().map_err(poisoned)?.get(name) {
            return Ok(m.clone());
        }
        let source = source()?;
        let module = self.scoped(|| {
            self.device.create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(name),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            })
        })?;
        self.modules.lock().map_err(poisoned)?.insert(name.to_string(), module.clone());
        Ok(module)
    }

    /// The pipeline of `entry` of `module` with an explicit layout of `layout`, through the
    /// pipeline cache (inside an error scope of the caller's).
    fn build_kernel(
        &self,
        key: &str,
        module: &wgpu::ShaderModule,
        entry: &str,
        layout: &[BindKind],
        constants: &[(&str, f64)],
    ) -> Kernel {
        let entries: Vec<wgpu::BindGroupLayoutEntry> = layout
            .iter()
            .enumerate()
            .map(|(i, k)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match k {
                        BindKind::Uniform => wgpu::BufferBindingType::Uniform,
                        BindKind::ReadOnly => wgpu::BufferBindingType::Storage { read_only: true },
                        BindKind::Storage => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let bgl = self
            .device
            .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor { label: Some(key), entries: &entries });
        let pl = self.device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(key),
            bind_group_layouts: &[Some(&bgl)],
            immediate_size: 0,
        });
        let pipeline = self.device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(key),
            layout: Some(&pl),
            module,
            entry_point: Some(entry),
            compilation_options: wgpu::PipelineCompilationOptions { constants, ..Default::default() },
            cache: self.disk.as_ref().map(|d| d.cache()),
        });
        if let Some(d) = &self.disk {
            d.touch();
        }
        Kernel { pipeline, layout: bgl, name: entry.to_string(), kinds: layout.to_vec() }
    }

    /// Runs one workgroup of each of `kernels` on zeroed buffers, in one submission, and waits: a
    /// driver that compiles a pipeline's machine code at its first dispatch (lavapipe does) does it
    /// now rather than in a batch. Each kernel's uniform at `@binding(0)` holds its bytes (zeros
    /// after them): lavapipe builds variants of a shader for values of that uniform, so the bytes
    /// are the options the batches will use, on a batch with nothing to do (no tiles or pixels;
    /// zeroed boxes), on which every kernel of the chain returns at once.
    pub(crate) fn prime(&self, kernels: &[(Arc<Kernel>, Vec<u8>)]) -> Result<()> {
        const BYTES: u64 = TABLE_BYTES;
        let make = |label: &str, usage| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size: BYTES,
                usage,
                mapped_at_creation: false,
            })
        };
        let most = kernels.iter().map(|(k, _)| k.kinds.len()).max().unwrap_or(0);
        let (read, written, firsts) = self.scoped(|| {
            let read = make("citrus-loc.prime.read", wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::STORAGE);
            let written: Vec<wgpu::Buffer> =
                (0..most).map(|_| make("citrus-loc.prime.written", wgpu::BufferUsages::STORAGE)).collect();
            let uniform = wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST;
            let firsts: Vec<Option<wgpu::Buffer>> = kernels
                .iter()
                .map(|(_, bytes)| {
                    (!bytes.is_empty() && bytes.len() as u64 <= BYTES).then(|| {
                        let b = make("citrus-loc.prime.uniform", uniform);
                        self.write(&b, 0, bytes);
                        b
                    })
                })
                .collect();
            (read, written, firsts)
        })?;
        let mut enc = self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None });
        self.scoped(|| {
            for ((k, _), first) in kernels.iter().zip(&firsts) {
                let res: Vec<wgpu::BindingResource> = k
                    .kinds
                    .iter()
                    .enumerate()
                    .map(|(i, kind)| match (kind, first) {
                        (BindKind::Uniform, Some(f)) if i == 0 => f.as_entire_binding(),
                        (BindKind::Storage, _) => written[i].as_entire_binding(),
                        (BindKind::Uniform | BindKind::ReadOnly, _) => read.as_entire_binding(),
                    })
                    .collect();
                let bind = self.bind(k, &res);
                let mut pass =
                    enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes: None });
                pass.set_pipeline(&k.pipeline);
                pass.set_bind_group(0, &bind, &[]);
                pass.dispatch_workgroups(1, 1, 1);
            }
        })?;
        self.scoped(|| self.queue.submit(Some(enc.finish())))?;
        self.submissions.fetch_add(1, Ordering::Relaxed);
        on_this_thread(|c| c.submissions += 1);
        self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| Error::Gpu(format!("poll: {e}")))?;
        self.check_alive()
    }

    /// Writes the pipeline cache to disk when pipelines were built since it was last written
    /// (see [`pipeline_cache_dir`]); a failure is logged, not returned.
    pub fn save_pipeline_cache(&self) {
        if let Some(d) = &self.disk {
            d.save();
        }
    }

    /// Whether this context keeps a pipeline cache on disk (the device has `PIPELINE_CACHE` and the
    /// cache is not turned off).
    pub fn has_pipeline_cache(&self) -> bool {
        self.disk.is_some()
    }

    /// The 64 KiB uniform table `key` ([`TABLE_BYTES`]) holding `data` at its start: the `tiles`
    /// prelude's boxes and tile map, which every invocation of a workgroup reads at the same index
    /// (one scalar load on a SIMD device such as lavapipe, which reads storage lane by lane).
    pub(crate) fn uniform_table(&self, key: &str, data: &[u8]) -> Result<wgpu::Buffer> {
        if data.len() as u64 > TABLE_BYTES {
            return Err(Error::Gpu(format!("{key}: {} bytes exceed its {TABLE_BYTES}-byte uniform table", data.len())));
        }
        if self.limits.max_uniform_buffer_binding_size < TABLE_BYTES {
            return Err(Error::Gpu(format!(
                "the device allows {}-byte uniform bindings; the GPU chain needs {TABLE_BYTES} (wgpu's default limits)",
                self.limits.max_uniform_buffer_binding_size
            )));
        }
        let buf = self.buffer(key, TABLE_BYTES, wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST)?;
        if !data.is_empty() {
            self.write(&buf, 0, data);
        }
        Ok(buf)
    }

    /// A buffer named `key` of at least `size` bytes, reused while it is big enough; grown (to the next
    /// power of two) when not. Contents are unspecified.
    pub(crate) fn buffer(&self, key: &str, size: u64, usage: wgpu::BufferUsages) -> Result<wgpu::Buffer> {
        let size = size.max(16).next_multiple_of(16);
        let mut pool = self.buffers.lock().map_err(poisoned)?;
        if let Some(b) = pool.get(key)
            && b.size() >= size
            && b.usage().contains(usage)
        {
            return Ok(b.clone());
        }
        let cap = size.next_power_of_two().min(self.limits.max_buffer_size.max(size));
        let buf = self.scoped(|| {
            self.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(key),
                size: cap,
                usage,
                mapped_at_creation: false,
            })
        })?;
        pool.insert(key.to_string(), buf.clone());
        Ok(buf)
    }

    /// `Queue::write_buffer`, counted in [`GpuContext::counters`].
    pub(crate) fn write(&self, buf: &wgpu::Buffer, offset: u64, data: &[u8]) {
        self.queue.write_buffer(buf, offset, data);
        self.upload_bytes.fetch_add(data.len() as u64, Ordering::Relaxed);
        on_this_thread(|c| c.upload_bytes += data.len() as u64);
    }

    /// Submissions and bytes moved so far by this library's calls on this context (an
    /// application's own use of an installed device is not counted).
    pub fn counters(&self) -> GpuCounters {
        GpuCounters {
            submissions: self.submissions.load(Ordering::Relaxed),
            upload_bytes: self.upload_bytes.load(Ordering::Relaxed),
            download_bytes: self.download_bytes.load(Ordering::Relaxed),
            device_ns: self.timer.as_ref().map(|t| t.device_ns.load(Ordering::Relaxed)),
        }
    }

    /// A storage buffer (`STORAGE | COPY_SRC | COPY_DST`) from the pool, filled with `data`.
    pub(crate) fn storage_with<T: bytemuck::Pod>(&self, key: &str, data: &[T]) -> Result<wgpu::Buffer> {
        let bytes: &[u8] = bytemuck::cast_slice(data);
        let buf = self.storage(key, bytes.len() as u64)?;
        if !bytes.is_empty() {
            let n = bytes.len() & !3;
            self.write(&buf, 0, &bytes[..n]);
            if n < bytes.len() {
                let mut tail = [0u8; 4];
                tail[..bytes.len() - n].copy_from_slice(&bytes[n..]);
                self.write(&buf, n as u64, &tail);
            }
        }
        Ok(buf)
    }

    /// A storage buffer (`STORAGE | COPY_SRC | COPY_DST`) from the pool.
    pub(crate) fn storage(&self, key: &str, size: u64) -> Result<wgpu::Buffer> {
        self.buffer(
            key,
            size,
            wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_SRC | wgpu::BufferUsages::COPY_DST,
        )
    }

    /// Runs `f` inside validation and out-of-memory error scopes; an error caught there, an
    /// uncaptured error or a lost device becomes an [`Error`].
    pub(crate) fn scoped<T>(&self, f: impl FnOnce() -> T) -> Result<T> {
        self.check_alive()?;
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let verr = pollster::block_on(val.pop());
        let oerr = pollster::block_on(oom.pop());
        if let Some(e) = verr.or(oerr) {
            return Err(Error::Gpu(e.to_string()));
        }
        if let Some(e) = self.uncaptured.lock().ok().and_then(|mut u| u.pop()) {
            return Err(Error::Gpu(e));
        }
        self.check_alive()?;
        Ok(out)
    }

    /// Bind group for `kernel` with `resources[i]` at `@binding(i)` (whole buffers or ranges).
    pub(crate) fn bind(&self, kernel: &Kernel, resources: &[wgpu::BindingResource]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = resources
            .iter()
            .enumerate()
            .map(|(i, r)| wgpu::BindGroupEntry { binding: i as u32, resource: r.clone() })
            .collect();
        self.device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: None,
            layout: &kernel.layout,
            entries: &entries,
        })
    }

    /// Records a dispatch of `groups` workgroups (split over y when over the per-dimension limit).
    pub(crate) fn dispatch(
        &self,
        enc: &mut wgpu::CommandEncoder,
        kernel: &Kernel,
        bind: &wgpu::BindGroup,
        groups: u32,
    ) {
        if groups == 0 {
            return;
        }
        let (x, y) = split_groups(groups, self.limits.max_compute_workgroups_per_dimension);
        let pair = self.timer.as_ref().and_then(|t| {
            let mut used = t.used.lock().ok()?;
            (*used < TIMED_PASSES).then(|| {
                *used += 1;
                // The names only where they are printed: no allocation per dispatch otherwise.
                if t.print
                    && let Ok(mut l) = t.labels.lock()
                {
                    l.truncate((*used - 1) as usize);
                    l.push(kernel.name.clone());
                }
                (&t.set, *used - 1)
            })
        });
        let timestamp_writes = pair.map(|(set, i)| wgpu::ComputePassTimestampWrites {
            query_set: set,
            beginning_of_pass_write_index: Some(2 * i),
            end_of_pass_write_index: Some(2 * i + 1),
        });
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor { label: None, timestamp_writes });
        pass.set_pipeline(&kernel.pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(x, y, 1);
    }

    /// Submits `enc`, copies the first `size` bytes of `src` into a mapped staging buffer and returns
    /// them. Waits for the GPU.
    pub(crate) fn submit_and_read(
        &self,
        mut enc: wgpu::CommandEncoder,
        reads: &[(&wgpu::Buffer, u64)],
    ) -> Result<Vec<Vec<u8>>> {
        // The pass timestamps of this encoder, resolved after its passes.
        let timed = self.timer.as_ref().map_or(0, |t| t.used.lock().map(|mut u| std::mem::take(&mut *u)).unwrap_or(0));
        let resolved = match (&self.timer, timed) {
            (Some(t), n) if n > 0 => {
                let bytes = n as u64 * 16;
                let buf =
                    self.buffer("timestamps", bytes, wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC)?;
                enc.resolve_query_set(&t.set, 0..2 * n, &buf, 0);
                Some((buf, bytes))
            }
            _ => None,
        };
        let mut reads: Vec<(&wgpu::Buffer, u64)> = reads.to_vec();
        if let Some((buf, bytes)) = &resolved {
            reads.push((buf, *bytes));
        }
        let mut staging = Vec::new();
        for (i, (src, size)) in reads.iter().enumerate() {
            let size = size.next_multiple_of(4).max(4);
            let st =
                self.buffer(&format!("staging{i}"), size, wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST)?;
            enc.copy_buffer_to_buffer(src, 0, &st, 0, size);
            staging.push((st, size));
        }
        self.scoped(|| self.queue.submit(Some(enc.finish())))?;
        self.submissions.fetch_add(1, Ordering::Relaxed);
        on_this_thread(|c| c.submissions += 1);
        let mut out = Vec::new();
        for ((st, size), (_, want)) in staging.iter().zip(&reads) {
            let (tx, rx) = std::sync::mpsc::channel();
            st.slice(..*size).map_async(wgpu::MapMode::Read, move |r| {
                let _ = tx.send(r);
            });
            self.device.poll(wgpu::PollType::wait_indefinitely()).map_err(|e| Error::Gpu(format!("poll: {e}")))?;
            rx.recv()
                .map_err(|e| Error::Gpu(format!("map_async: {e}")))?
                .map_err(|e| Error::Gpu(format!("map_async: {e}")))?;
            {
                let view = st.get_mapped_range(..*size).map_err(|e| Error::Gpu(format!("get_mapped_range: {e}")))?;
                out.push(view[..*want as usize].to_vec());
                self.download_bytes.fetch_add(*size, Ordering::Relaxed);
                on_this_thread(|c| c.download_bytes += *size);
            }
            st.unmap();
        }
        self.check_alive()?;
        if let (Some(t), Some(_)) = (&self.timer, &resolved) {
            let ticks: Vec<u64> = out.pop().map(|b| bytemuck::pod_collect_to_vec(&b)).unwrap_or_default();
            if t.print
                && let Ok(labels) = t.labels.lock()
            {
                for (i, p) in ticks.chunks_exact(2).enumerate() {
                    let ms = p[1].saturating_sub(p[0]) as f64 * t.period_ns / 1e6;
                    eprintln!("citrus-loc gpu pass {} {ms:.3} ms", labels.get(i).map_or("?", |s| s.as_str()));
                }
            }
            let ns: f64 = ticks.chunks_exact(2).map(|p| p[1].saturating_sub(p[0]) as f64 * t.period_ns).sum();
            t.device_ns.fetch_add(ns as u64, Ordering::Relaxed);
            on_this_thread(|c| c.device_ns = Some(c.device_ns.unwrap_or(0) + ns as u64));
        }
        Ok(out)
    }

    /// A new command encoder (its passes are timed from the first query pair on).
    pub(crate) fn encoder(&self) -> wgpu::CommandEncoder {
        if let Some(Ok(mut u)) = self.timer.as_ref().map(|t| t.used.lock()) {
            *u = 0;
        }
        self.device.create_command_encoder(&wgpu::CommandEncoderDescriptor { label: None })
    }
}

/// The kind of one `@group(0)` binding of a kernel, as the shader declares it (each shader's table
/// is checked against naga's reflection of the shader by the `layout` tests).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum BindKind {
    /// `var<uniform>`.
    Uniform,
    /// `var<storage, read>`: the module only reads it.
    ReadOnly,
    /// `var<storage, read_write>`.
    Storage,
}

/// A compute pipeline with its explicit bind group layout.
pub(crate) struct Kernel {
    /// The pipeline.
    pub pipeline: wgpu::ComputePipeline,
    /// Its group-0 layout.
    pub layout: wgpu::BindGroupLayout,
    /// Its entry point (named in the pass timings).
    pub name: String,
    /// The kind of each binding.
    pub kinds: Vec<BindKind>,
}

/// `bytes` of `buf` from `offset` as a binding (pooled buffers can be larger than the data, or than
/// the binding limit).
pub(crate) fn binding(buf: &wgpu::Buffer, offset: u64, bytes: u64) -> wgpu::BindingResource<'_> {
    wgpu::BindingResource::Buffer(wgpu::BufferBinding { buffer: buf, offset, size: wgpu::BufferSize::new(bytes) })
}

/// Boxes one chunk of the chain may hold: the `tiles` prelude's uniform `boxes` array (64 bytes a
/// box in a 64 KiB binding).
pub(crate) const BOX_SLOTS: u64 = 1024;
/// Pixel tiles (256 pixels) or row tiles (64 rows) one chunk may hold: the uniform `tile_box` array
/// (4 bytes a tile in a 64 KiB binding).
pub(crate) const TILE_SLOTS: u64 = 16384;
/// Bytes of each of those uniform tables as bound.
pub(crate) const TABLE_BYTES: u64 = 65536;

/// The batch's boxes `0..n` (box i a crop of `size(i)` = (pixels, rows)) cut, in order, into runs of
/// at most `max_px` pixels, [`BOX_SLOTS`] boxes and [`TILE_SLOTS`] pixel and row tiles each, for
/// one pass of the chain each; a box alone over a limit is an error naming the box.
pub(crate) fn chunks_by_pixels(
    n: usize,
    size: impl Fn(usize) -> (u64, u64),
    max_px: u64,
) -> Result<Vec<std::ops::Range<usize>>> {
    let cost = |i: usize| {
        let (px, rows) = size(i);
        [px, px.div_ceil(256), rows.div_ceil(64)]
    };
    let max = [max_px, TILE_SLOTS, TILE_SLOTS];
    let mut out = Vec::new();
    let mut start = 0;
    while start < n {
        let (mut end, mut sum) = (start, [0u64; 3]);
        while end < n && end - start < BOX_SLOTS as usize {
            let c = cost(end);
            if end > start && (0..3).any(|j| sum[j] + c[j] > max[j]) {
                break;
            }
            (0..3).for_each(|j| sum[j] += c[j]);
            end += 1;
        }
        if sum[0] > max_px {
            return Err(Error::invalid(format!(
                "box {start}: crop of {} px exceeds the device's storage buffer limit ({max_px} px)",
                sum[0]
            )));
        }
        if sum[1] > TILE_SLOTS || sum[2] > TILE_SLOTS {
            return Err(Error::invalid(format!(
                "box {start}: crop of {} px in {} rows exceeds the GPU path's {} px and {} rows a box",
                sum[0],
                size(start).1,
                TILE_SLOTS * 256,
                TILE_SLOTS * 64
            )));
        }
        out.push(start..end);
        start = end;
    }
    Ok(out)
}

/// Workgroup grid (x, y) covering `groups` groups with x at most `max`.
pub(crate) fn split_groups(groups: u32, max: u32) -> (u32, u32) {
    if groups <= max { (groups, 1) } else { (max, groups.div_ceil(max)) }
}

/// `CITRUS_GPU_PASS_TIMES` is set (not empty or `0`): pass and pipeline times go to stderr.
fn pass_times_env() -> bool {
    std::env::var_os("CITRUS_GPU_PASS_TIMES").is_some_and(|v| !v.is_empty() && v != "0")
}

fn poisoned<T>(_: T) -> Error {
    Error::Gpu("a GPU context lock was poisoned by a panic".into())
}

#[cfg(test)]
/// Opens the GPU for a test: `Some(ctx)` and prints the adapter, or prints SKIP and returns `None`;
/// panics instead of skipping when `CITRUS_REQUIRE_GPU` is set (CI).
pub(crate) fn test_context(test: &str) -> Option<&'static GpuContext> {
    match GpuContext::shared() {
        Ok(c) => {
            println!("{test}: GPU adapter {}", c.adapter_name());
            Some(c)
        }
        Err(e) => {
            if std::env::var_os(REQUIRE_GPU_ENV).is_some() {
                panic!("{test}: {REQUIRE_GPU_ENV} is set but no GPU: {e}");
            }
            println!("SKIP {test}: no GPU adapter ({e})");
            None
        }
    }
}
