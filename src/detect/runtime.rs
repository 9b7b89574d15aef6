//! The inference runtimes behind `ort`: tract (pure Rust, the default) and ONNX Runtime loaded at run
//! time from a shared library. `ort`'s API table and its environment are process-global, so the
//! first detector of a process fixes the runtime for the rest of that process.

#[cfg(feature = "onnx")]
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};
#[cfg(feature = "onnx")]
use std::sync::Mutex;

/// Which inference engine runs the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum Runtime {
    /// tract through `ort-tract`: pure Rust, nothing to install, CPU only.
    Tract,
    /// Microsoft ONNX Runtime, loaded from a shared library (`--ort-lib` or `ORT_DYLIB_PATH`).
    #[cfg_attr(feature = "cli", value(name = "onnxruntime"))]
    #[serde(rename = "onnxruntime")]
    OnnxRuntime,
}

impl Runtime {
    /// The name used on the command line and in JSON.
    pub fn name(self) -> &'static str {
        match self {
            Runtime::Tract => "tract",
            Runtime::OnnxRuntime => "onnxruntime",
        }
    }
}

/// The execution provider of ONNX Runtime. One that was asked for and cannot be registered is an error.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "cli", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum ExecutionProvider {
    /// The CPU (both runtimes).
    Cpu,
    /// NVIDIA CUDA (ONNX Runtime built with CUDA, e.g. the `onnxruntime-gpu` wheel).
    Cuda,
    /// NVIDIA TensorRT (ONNX Runtime built with TensorRT).
    #[cfg_attr(feature = "cli", value(name = "tensorrt"))]
    #[serde(rename = "tensorrt")]
    TensorRt,
}

/// The environment variable naming the ONNX Runtime shared library.
pub const ORT_DYLIB_ENV: &str = "ORT_DYLIB_PATH";

#[cfg(feature = "onnx")]
struct Active {
    runtime: Runtime,
    lib: Option<PathBuf>,
    env: ort::environment::Environment,
}

// `ort` allows one environment per process, ever: it is kept for the life of the process.
#[cfg(feature = "onnx")]
static ACTIVE: Mutex<Option<Active>> = Mutex::new(None);

/// The ONNX Runtime library that `lib` or `ORT_DYLIB_PATH` names, else the system's `libonnxruntime`.
pub fn ort_library(lib: Option<&Path>) -> PathBuf {
    match lib {
        Some(p) => p.to_path_buf(),
        None => match std::env::var_os(ORT_DYLIB_ENV) {
            Some(p) if !p.is_empty() => PathBuf::from(p),
            _ => PathBuf::from(format!("{}onnxruntime{}", std::env::consts::DLL_PREFIX, std::env::consts::DLL_SUFFIX)),
        },
    }
}

/// The process's runtime, if a detector has already fixed it.
#[cfg(feature = "onnx")]
pub fn active_runtime() -> Option<Runtime> {
    ACTIVE.lock().ok().and_then(|a| a.as_ref().map(|a| a.runtime))
}

/// The environment of `runtime`, set up on first use; an error when the process already uses the
/// other runtime or another ONNX Runtime library.
#[cfg(feature = "onnx")]
pub(crate) fn environment(runtime: Runtime, lib: Option<&Path>) -> Result<ort::environment::Environment> {
    let mut guard = ACTIVE.lock().map_err(|_| Error::invalid("runtime lock poisoned by an earlier panic"))?;
    let want_lib = (runtime == Runtime::OnnxRuntime).then(|| ort_library(lib));
    if let Some(a) = guard.as_ref() {
        if a.runtime != runtime {
            return Err(Error::invalid(format!(
                "this process already runs models on {}; {} cannot join it because ort's API is process-global (use another process)",
                a.runtime.name(),
                runtime.name()
            )));
        }
        if a.lib != want_lib {
            return Err(Error::invalid(format!(
                "this process already loaded ONNX Runtime from {}; cannot load {} too",
                a.lib.as_deref().unwrap_or(Path::new("?")).display(),
                want_lib.as_deref().unwrap_or(Path::new("?")).display()
            )));
        }
        return Ok(a.env.clone());
    }
    let env = match runtime {
        Runtime::Tract => {
            if !ort::set_api(ort_tract::api()) {
                return Err(Error::invalid("ort's API was already set by other code in this process"));
            }
            ort::init()
                .with_name("citrus-loc")
                .build()
                .map_err(|e| Error::invalid(format!("tract environment: {e}")))?
        }
        Runtime::OnnxRuntime => {
            let path = want_lib.clone().unwrap_or_default();
            if path.is_absolute() && !path.exists() {
                return Err(Error::file(
                    &path,
                    "ONNX Runtime library not found (give --ort-lib or ORT_DYLIB_PATH, e.g. site-packages/onnxruntime/capi/libonnxruntime.so.1.*)",
                ));
            }
            let builder =
                ort::init_from(&path).map_err(|e| Error::file(&path, format!("cannot load ONNX Runtime: {e}")))?;
            builder
                .with_name("citrus-loc")
                .build()
                .map_err(|e| Error::file(&path, format!("ONNX Runtime environment: {e}")))?
        }
    };
    *guard = Some(Active { runtime, lib: want_lib, env: env.clone() });
    Ok(env)
}

/// The execution provider dispatch of `ep`, registration failures turned into errors; a provider
/// this build left out is an error naming its cargo feature.
#[cfg(feature = "onnx")]
pub(crate) fn ep_dispatch(ep: ExecutionProvider) -> Result<Option<ort::ep::ExecutionProviderDispatch>> {
    #[cfg(not(all(feature = "cuda", feature = "tensorrt")))]
    let disabled = |feature| Error::FeatureDisabled { feature, what: format!("execution provider {ep:?}") };
    match ep {
        ExecutionProvider::Cpu => Ok(None),
        #[cfg(feature = "cuda")]
        ExecutionProvider::Cuda => Ok(Some(ort::ep::CUDA::default().build().error_on_failure())),
        #[cfg(not(feature = "cuda"))]
        ExecutionProvider::Cuda => Err(disabled("cuda")),
        #[cfg(feature = "tensorrt")]
        ExecutionProvider::TensorRt => Ok(Some(ort::ep::TensorRT::default().build().error_on_failure())),
        #[cfg(not(feature = "tensorrt"))]
        ExecutionProvider::TensorRt => Err(disabled("tensorrt")),
    }
}
