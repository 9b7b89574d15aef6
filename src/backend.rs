//! Which path runs a stage: the WGSL shaders on a wgpu adapter, or their CPU mirrors.

use serde::{Deserialize, Serialize};

/// The backend a user asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The GPU when a hardware adapter exists, else the CPU path (a software adapter such as lavapipe
    /// is slower than the CPU path); the result says which ran. Without the `gpu` feature: the CPU.
    #[default]
    Auto,
    /// The GPU, any adapter (software Vulkan included); an error when none exists, or when this build
    /// has no `gpu` feature.
    Gpu,
    /// The CPU reference path.
    Cpu,
}

/// Which kind of path ran.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendKind {
    /// The WGSL shaders on a wgpu adapter.
    Gpu,
    /// The CPU mirrors.
    Cpu,
}

/// The backend that actually ran, with the adapter's name for the GPU.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BackendUsed {
    /// The GPU or the CPU (serialised as `"gpu"` / `"cpu"`).
    pub backend: BackendKind,
    /// The adapter's name and driver (GPU), or `"cpu"`.
    pub adapter: String,
}

impl BackendUsed {
    /// The CPU path.
    pub fn cpu() -> Self {
        BackendUsed { backend: BackendKind::Cpu, adapter: "cpu".into() }
    }

    /// The GPU path on the named adapter.
    pub fn gpu(adapter: impl Into<String>) -> Self {
        BackendUsed { backend: BackendKind::Gpu, adapter: adapter.into() }
    }

    /// Whether the CPU path ran.
    pub fn is_cpu(&self) -> bool {
        self.backend == BackendKind::Cpu
    }
}

impl std::fmt::Display for BackendUsed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.is_cpu() { write!(f, "cpu") } else { write!(f, "gpu ({})", self.adapter) }
    }
}

/// The GPU context a backend asks for: `None` for the CPU path.
#[cfg(feature = "gpu")]
pub(crate) fn gpu_context(backend: Backend) -> crate::Result<Option<&'static crate::gpu::GpuContext>> {
    Ok(match backend {
        Backend::Cpu => None,
        Backend::Gpu => Some(crate::gpu::GpuContext::shared()?),
        Backend::Auto => crate::gpu::GpuContext::shared_hardware(),
    })
}

/// Without the `gpu` feature, `Gpu` is an error naming the feature and `Auto` is the CPU.
#[cfg(not(feature = "gpu"))]
pub(crate) fn check_available(backend: Backend) -> crate::Result<()> {
    match backend {
        Backend::Gpu => Err(crate::Error::FeatureDisabled { feature: "gpu", what: "the GPU backend".into() }),
        Backend::Auto | Backend::Cpu => Ok(()),
    }
}
