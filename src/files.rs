//! Writing output files atomically: a reader never sees half a file, and a failed write leaves
//! nothing behind (the temporary file is removed).

use crate::error::{Error, Result};
use std::io::Write;
use std::path::Path;

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, synced, then renamed over
/// `path`. The folder is created when missing. On any failure the temporary file is removed.
///
/// ```
/// let dir = std::env::temp_dir().join(format!("citrus-files-doc-{}", std::process::id()));
/// let path = dir.join("a.txt");
/// citrus_loc::files::write_atomic(&path, b"hello").unwrap();
/// assert_eq!(std::fs::read(&path).unwrap(), b"hello");
/// # std::fs::remove_dir_all(&dir).unwrap();
/// ```
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    // tempfile removes the file when `tmp` is dropped on an error path.
    let mut b = tempfile::Builder::new();
    let prefix = format!(".{name}.");
    b.prefix(&prefix).suffix(".tmp");
    // 0666 less the umask, as any file a program creates (tempfile's own default is 0600).
    #[cfg(unix)]
    b.permissions(<std::fs::Permissions as std::os::unix::fs::PermissionsExt>::from_mode(0o666));
    let mut tmp = b.tempfile_in(dir).map_err(|e| Error::io(dir, e))?;
    tmp.write_all(bytes).map_err(|e| Error::io(path, e))?;
    tmp.as_file().sync_data().map_err(|e| Error::io(path, e))?;
    tmp.persist(path).map_err(|e| Error::io(path, e.error))?;
    Ok(())
}

/// Writes `value` as pretty JSON to `path` atomically (see [`write_atomic`]).
///
/// ```
/// let path = std::env::temp_dir().join(format!("citrus-files-json-{}.json", std::process::id()));
/// citrus_loc::files::write_json(&path, &[1, 2, 3]).unwrap();
/// assert_eq!(std::fs::read_to_string(&path).unwrap().split_whitespace().collect::<String>(), "[1,2,3]");
/// # std::fs::remove_file(&path).unwrap();
/// ```
pub fn write_json<T: serde::Serialize>(path: &Path, value: &T) -> Result<()> {
    let s = serde_json::to_vec_pretty(value).map_err(|e| Error::file(path, format!("JSON: {e}")))?;
    write_atomic(path, &s)
}

/// Size cap for small text inputs: camera files, boxes JSON, label files, models (bytes).
pub const MAX_TEXT_BYTES: u64 = 8 << 20;
/// Size cap for an image or depth file (bytes); decoders have their own pixel limits on top.
pub const MAX_IMAGE_BYTES: u64 = 1 << 30;
/// Largest number of pixels of a decoded image or depth map (a 16384 x 16384 frame).
pub const MAX_PIXELS: u64 = 1 << 28;

/// Reads the whole of `path`, refusing what is not a regular file (a folder, a FIFO, a device, also
/// through a symlink) and a file larger than `max_bytes`. `what` says what the file was meant to be
/// ("camera file", "boxes JSON"); every error names the file.
///
/// The type is checked before opening (opening a FIFO would block), and the read is bounded with
/// `take`, so a file that grows while it is read cannot exceed the cap either.
///
/// ```
/// let path = std::env::temp_dir().join(format!("citrus-capped-doc-{}.txt", std::process::id()));
/// std::fs::write(&path, b"0123456789").unwrap();
/// assert_eq!(citrus_loc::files::read_capped(&path, 100, "text").unwrap(), b"0123456789");
/// assert!(citrus_loc::files::read_capped(&path, 4, "text").is_err());
/// assert!(citrus_loc::files::read_capped(std::path::Path::new("/dev/zero"), 100, "text").is_err());
/// # std::fs::remove_file(&path).unwrap();
/// ```
pub fn read_capped(path: &Path, max_bytes: u64, what: &str) -> Result<Vec<u8>> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let ft = meta.file_type();
    if !ft.is_file() {
        let kind = if ft.is_dir() { "a folder" } else { "not a regular file (a FIFO, socket or device)" };
        return Err(Error::file(path, format!("{what}: is {kind}; expected a regular file")));
    }
    if meta.len() > max_bytes {
        return Err(Error::file(path, format!("{what}: {} bytes, more than the limit of {max_bytes}", meta.len())));
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut buf = Vec::with_capacity(meta.len() as usize);
    f.take(max_bytes + 1).read_to_end(&mut buf).map_err(|e| Error::io(path, e))?;
    if buf.len() as u64 > max_bytes {
        return Err(Error::file(path, format!("{what}: grew past the limit of {max_bytes} bytes while read")));
    }
    Ok(buf)
}

/// [`read_capped`] for text: the bytes must be UTF-8.
pub fn read_capped_string(path: &Path, max_bytes: u64, what: &str) -> Result<String> {
    let bytes = read_capped(path, max_bytes, what)?;
    String::from_utf8(bytes).map_err(|e| Error::file(path, format!("{what}: not UTF-8 text ({e})")))
}

/// The lock a run holds on its output folder: the file `.citrus-loc.lock` holding the process id,
/// with an OS lock (`flock`) on it while the run lives. A second run on the same folder refuses to
/// start while the first one lives; a lock left by a process that is gone (killed) is taken over.
/// The file is removed when the lock is dropped.
///
/// The file comes into place with its owner already in it (written to a file of its own, then
/// linked, or renamed over a stale lock), so that no reader ever sees an empty lock; the `flock`
/// makes two runs that find a stale lock at the same instant take it one at a time.
#[derive(Debug)]
pub struct DirLock {
    path: std::path::PathBuf,
    /// Open, with the `flock` held, until the lock is dropped.
    _file: std::fs::File,
}

/// Name of the lock file in an output folder.
pub const LOCK_FILE: &str = ".citrus-loc.lock";

/// Whether `pid` is a live process (without /proc it cannot be checked: taken to be alive).
fn alive(pid: u32) -> bool {
    pid == std::process::id() || !Path::new("/proc/self").exists() || Path::new(&format!("/proc/{pid}")).exists()
}

/// Takes `f`'s `flock` without waiting; false when another open file holds it.
#[cfg(unix)]
fn flock_now(f: &std::fs::File) -> bool {
    use std::os::fd::AsRawFd;
    // SAFETY: a valid descriptor for the life of `f`.
    unsafe { libc::flock(f.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) == 0 }
}

#[cfg(not(unix))]
fn flock_now(_: &std::fs::File) -> bool {
    true
}

/// Whether the open `f` is still the file at `path` (not removed or replaced meanwhile).
#[cfg(unix)]
fn same_file(f: &std::fs::File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (f.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => (a.dev(), a.ino()) == (b.dev(), b.ino()),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_: &std::fs::File, path: &Path) -> bool {
    path.exists()
}

impl DirLock {
    /// Takes the lock on `dir` (which must exist), or says which process holds it.
    ///
    /// ```
    /// let dir = tempfile::tempdir().unwrap();
    /// let lock = citrus_loc::files::DirLock::acquire(dir.path()).unwrap();
    /// // This process holds it: a second lock on the same folder is refused.
    /// assert!(citrus_loc::files::DirLock::acquire(dir.path()).is_err());
    /// drop(lock);
    /// assert!(citrus_loc::files::DirLock::acquire(dir.path()).is_ok());
    /// ```
    pub fn acquire(dir: &Path) -> Result<DirLock> {
        let path = dir.join(LOCK_FILE);
        // Not a name `remove_stale_temporaries` takes: another run may be about to link it.
        let mine = dir.join(format!("{LOCK_FILE}.new{}", std::process::id()));
        for _ in 0..8 {
            let file = Self::own_file(&mine)?;
            let taken = Self::take(dir, &path, &mine, &file);
            let _ = std::fs::remove_file(&mine);
            match taken {
                Ok(true) => return Ok(DirLock { path, _file: file }),
                Ok(false) => continue, // the lock file changed meanwhile: look again
                Err(e) => return Err(e),
            }
        }
        Err(Error::invalid(format!("{}: could not take the lock file {LOCK_FILE}", dir.display())))
    }

    /// A file at `mine` holding this process id, its `flock` held.
    fn own_file(mine: &Path) -> Result<std::fs::File> {
        let mut f = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(true)
            .open(mine)
            .map_err(|e| Error::io(mine, e))?;
        f.write_all(std::process::id().to_string().as_bytes()).map_err(|e| Error::io(mine, e))?;
        if !flock_now(&f) {
            return Err(Error::file(mine, "cannot lock this process's own lock file"));
        }
        Ok(f)
    }

    /// Puts `mine` (open as `file`) in place of the lock: true when done, false when the lock file
    /// changed while looked at, an error when a live process holds it.
    fn take(dir: &Path, path: &Path, mine: &Path, file: &std::fs::File) -> Result<bool> {
        match std::fs::hard_link(mine, path) {
            Ok(()) => return Ok(true),
            Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
            Err(e) => return Err(Error::io(path, e)),
        }
        let existing = match std::fs::File::open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(false),
            Err(e) => return Err(Error::io(path, e)),
        };
        let holder = std::fs::read_to_string(path).ok().and_then(|t| t.trim().parse::<u32>().ok());
        // Held: its flock is taken, or a live process wrote it (a run that predates the flock).
        if !flock_now(&existing) || holder.is_some_and(alive) {
            return Err(Error::invalid(format!(
                "{} is in use by citrus-loc process {} (lock file {}); wait for it to finish, or remove the lock file if that process is gone",
                dir.display(),
                holder.map(|p| p.to_string()).unwrap_or_else(|| "(unknown)".into()),
                path.display()
            )));
        }
        if !same_file(&existing, path) {
            return Ok(false);
        }
        // A lock left by a killed run, its flock ours now: ours replaces it in one rename.
        std::fs::rename(mine, path).map_err(|e| Error::io(path, e))?;
        Ok(same_file(file, path))
    }
}

impl Drop for DirLock {
    fn drop(&mut self) {
        // Removed while the flock is held; the file closes after.
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether `name` is a temporary file of [`write_atomic`] (`.<name>.<random>.tmp`), or of the
/// writers before it (`.<name>.tmp<pid>`).
pub fn is_temporary(name: &str) -> bool {
    name.starts_with('.')
        && (name.ends_with(".tmp")
            || name
                .rsplit_once(".tmp")
                .is_some_and(|(_, pid)| !pid.is_empty() && pid.bytes().all(|b| b.is_ascii_digit())))
}

/// Removes the temporary files a killed run left in `dir` (see [`is_temporary`]); call it before
/// writing there, never while another writer may be working in the same folder.
pub fn remove_stale_temporaries(dir: &Path) {
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        if is_temporary(&e.file_name().to_string_lossy()) && e.file_type().is_ok_and(|t| t.is_file()) {
            let _ = std::fs::remove_file(e.path());
        }
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn temporaries_are_recognised() {
        for t in [".f1.json.Ab3dEf.tmp", ".f1.csv.tmp123"] {
            assert!(super::is_temporary(t), "{t}");
        }
        for n in ["f1.json", ".hidden", "a.tmp", ".f1.csv.tmpx"] {
            assert!(!super::is_temporary(n), "{n}");
        }
    }
}

#[cfg(test)]
mod write_tests {
    use super::*;

    #[test]
    fn a_failed_write_leaves_no_temporary_file() {
        let dir = tempfile::tempdir().unwrap();
        // The target is a folder: the rename fails, the temporary file must go.
        let target = dir.path().join("busy");
        std::fs::create_dir(&target).unwrap();
        std::fs::write(target.join("x"), b"keep").unwrap();
        assert!(write_atomic(&target, b"data").is_err());
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("busy")], "only the folder stays");
    }

    #[cfg(unix)]
    #[test]
    fn written_files_follow_the_umask() {
        use std::os::unix::fs::PermissionsExt;
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.json");
        write_json(&p, &1).unwrap();
        // SAFETY: umask(2) only reads and sets this process's mask; it is put back at once.
        let mask = unsafe {
            let m = libc::umask(0o022);
            libc::umask(m);
            m
        };
        let mode = std::fs::metadata(&p).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o666 & !(mask as u32), "mode {mode:o}, umask {mask:o}");
    }

    #[test]
    fn overwrites_atomically() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("f.json");
        write_json(&p, &1).unwrap();
        write_json(&p, &2).unwrap();
        assert_eq!(std::fs::read_to_string(&p).unwrap(), "2");
    }

    #[test]
    fn read_capped_refuses_devices_fifos_folders_and_big_files() {
        let dir = tempfile::tempdir().unwrap();
        // A symlink to /dev/zero must fail at once, not read forever.
        let zero = dir.path().join("camera.json");
        std::os::unix::fs::symlink("/dev/zero", &zero).unwrap();
        let e = read_capped(&zero, 1 << 20, "camera file").unwrap_err().to_string();
        assert!(e.contains("camera.json") && e.contains("not a regular file"), "{e}");
        // A FIFO: opening it would block; it must be refused first.
        let fifo = dir.path().join("boxes.json");
        let ok = std::process::Command::new("mkfifo").arg(&fifo).status().unwrap();
        assert!(ok.success());
        let e = read_capped(&fifo, 1 << 20, "boxes JSON").unwrap_err().to_string();
        assert!(e.contains("boxes.json") && e.contains("FIFO"), "{e}");
        let e = read_capped(dir.path(), 1 << 20, "camera file").unwrap_err().to_string();
        assert!(e.contains("a folder"), "{e}");
        let big = dir.path().join("big.json");
        std::fs::write(&big, vec![b' '; 2000]).unwrap();
        let e = read_capped(&big, 1000, "camera file").unwrap_err().to_string();
        assert!(e.contains("big.json") && e.contains("limit of 1000"), "{e}");
        assert_eq!(read_capped(&big, 2000, "camera file").unwrap().len(), 2000);
    }
}
