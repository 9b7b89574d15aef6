//! Support shared by the integration tests and benches: the real data of `../shared/data`, the GPU
//! (SKIP or fail), and fixed seeds for randomised tests.
#![allow(dead_code)]

use std::path::PathBuf;

/// Environment variable that turns a missing data set from a SKIP into a failure (CI sets it).
pub const REQUIRE_DATA_ENV: &str = "CITRUS_REQUIRE_DATA";
/// Environment variable that turns "no adapter" from a SKIP into a test failure (CI sets it).
pub const REQUIRE_GPU_ENV: &str = "CITRUS_REQUIRE_GPU";
/// Environment variable that overrides the fixed seed of every randomised test.
pub const SEED_ENV: &str = "CITRUS_TEST_SEED";

/// The folder of the shared data: `$CITRUS_DATA`, else `../shared/data` beside the crate.
pub fn data_root() -> PathBuf {
    match std::env::var_os("CITRUS_DATA") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join("shared").join("data"),
    }
}

/// The path of `rel` under the shared data, or `None` after printing `SKIP <test>: ...` when it is
/// absent; panics instead when `CITRUS_REQUIRE_DATA` is set.
pub fn shared_data(test: &str, rel: &str) -> Option<PathBuf> {
    let p = data_root().join(rel);
    if p.exists() {
        return Some(p);
    }
    if std::env::var_os(REQUIRE_DATA_ENV).is_some() {
        panic!("{test}: {REQUIRE_DATA_ENV} is set but {} is missing", p.display());
    }
    println!("SKIP {test}: {} is absent", p.display());
    None
}

/// Whether the GPU backend can run for a test: true (and prints the adapter), or prints SKIP and
/// returns false; panics instead of skipping when `CITRUS_REQUIRE_GPU` is set (CI).
pub fn gpu_available(test: &str) -> bool {
    match citrus_loc::segment::Segmenter::new(citrus_loc::Backend::Gpu) {
        Ok(s) => {
            println!("{test}: GPU adapter {}", s.backend().adapter);
            true
        }
        Err(e) => {
            if std::env::var_os(REQUIRE_GPU_ENV).is_some() {
                panic!("{test}: {REQUIRE_GPU_ENV} is set but no GPU: {e}");
            }
            println!("SKIP {test}: no GPU adapter ({e})");
            false
        }
    }
}

/// The seed of a randomised test: `default`, or `$CITRUS_TEST_SEED`. Printed, so that a failing
/// test's output names the seed to rerun it with.
pub fn seed(test: &str, default: u64) -> u64 {
    let s = match std::env::var(SEED_ENV) {
        Ok(v) => v.trim().parse().unwrap_or_else(|_| panic!("{SEED_ENV}={v:?} is not an unsigned integer")),
        Err(_) => default,
    };
    println!("{test}: seed {s} (set {SEED_ENV} to change it)");
    s
}

/// A tmpfs of a fixed size mounted on a folder, for tests of a full disk (a real `ENOSPC` from the
/// kernel); unmounted when dropped.
pub struct Tmpfs {
    /// The mount point.
    pub dir: PathBuf,
}

impl Tmpfs {
    /// Mounts a tmpfs of `bytes` (rounded up to whole pages by the kernel) on `dir` (created), or
    /// prints `SKIP <test>` and returns `None` when not root. As root the mount must work (CI runs
    /// as root in a container that allows it): a refused mount fails the test.
    pub fn mount(test: &str, dir: &std::path::Path, bytes: u64) -> Option<Tmpfs> {
        let uid = std::process::Command::new("id").arg("-u").output().expect("id -u");
        if String::from_utf8_lossy(&uid.stdout).trim() != "0" {
            println!("SKIP {test}: mounting a tmpfs needs root");
            return None;
        }
        std::fs::create_dir_all(dir).expect("mount point");
        let o = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={bytes}")])
            .arg("tmpfs")
            .arg(dir)
            .output()
            .expect("mount");
        assert!(
            o.status.success(),
            "{test}: mount -t tmpfs on {}: {}",
            dir.display(),
            String::from_utf8_lossy(&o.stderr)
        );
        Some(Tmpfs { dir: dir.to_path_buf() })
    }

    /// Grows (or shrinks) the filesystem to `bytes`, keeping its files: "space freed".
    pub fn resize(&self, bytes: u64) {
        let o = std::process::Command::new("mount")
            .args(["-o", &format!("remount,size={bytes}")])
            .arg(&self.dir)
            .output()
            .expect("mount");
        assert!(o.status.success(), "remount {}: {}", self.dir.display(), String::from_utf8_lossy(&o.stderr));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = std::process::Command::new("umount").arg("-l").arg(&self.dir).status();
    }
}

/// `citrus-loc run --backend cpu` on an RGB folder (or file), its depth, a camera file, into `out`,
/// with `extra` arguments (the binary of this build).
pub fn run_command(
    rgb: &std::path::Path,
    depth: &std::path::Path,
    cam: &std::path::Path,
    out: &std::path::Path,
    extra: &[&str],
) -> std::process::Command {
    let mut c = std::process::Command::new(env!("CARGO_BIN_EXE_citrus-loc"));
    c.args(["run", "--backend", "cpu", "--rgb"])
        .arg(rgb)
        .arg("--depth")
        .arg(depth)
        .arg("--camera")
        .arg(cam)
        .arg("--out")
        .arg(out)
        .args(extra);
    c
}

/// A frame JSON's text without its `"times": { ... }` object (wall-clock, differs from run to run).
pub fn without_times(text: &str) -> String {
    let Some(a) = text.find("\"times\": {") else { return text.to_string() };
    let b = a + text[a..].find('}').expect("times object ends");
    format!("{}{}", &text[..a], &text[b + 1..])
}
