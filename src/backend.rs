//! Which path runs a stage: the WGSL shaders on a wgpu adapter, or their CPU mirrors.

use serde::{Deserialize, Serialize};

/// The backend a user asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Backend {
    /// The GPU when a hardware adapter exists, else the CPU path (a software adapter such as lavapipe
    /// is slower than the CPU path); the result says which ran.
    #[default]
    Auto,
    /// The GPU, any adapter (software Vulkan included); an error when none exists.
    Gpu,
    /// The CPU reference path.
    Cpu,
}

/// The backend that actually ran, with the adapter's name for the GPU.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct BackendUsed {
    /// `"gpu"` or `"cpu"`.
    pub backend: String,
    /// The adapter's name and driver (GPU), or `"cpu"`.
    pub adapter: String,
}

impl BackendUsed {
    /// The CPU path.
    pub fn cpu() -> Self {
        BackendUsed { backend: "cpu".into(), adapter: "cpu".into() }
    }
}

impl std::fmt::Display for BackendUsed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.backend == "cpu" { write!(f, "cpu") } else { write!(f, "gpu ({})", self.adapter) }
    }
}
