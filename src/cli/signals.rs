//! SIGINT and SIGTERM during a batch run: the first one asks the run to stop (no new frame is
//! read, the frames in flight finish and are written, the lock and temporary files go, the summary
//! says `stopped: "interrupted"`), and the process exits 128 + the signal's number (130, 143).
//! The handler puts the default action back, so a second signal kills at once.

use std::sync::atomic::{AtomicI32, Ordering};

/// The first signal received (0: none).
static RECEIVED: AtomicI32 = AtomicI32::new(0);

/// What `summary.json`'s `stopped` says after a signal.
pub const INTERRUPTED: &str = "interrupted";

extern "C" fn on_signal(sig: libc::c_int) {
    // Async-signal-safe only: an atomic store and signal(2).
    let _ = RECEIVED.compare_exchange(0, sig, Ordering::SeqCst, Ordering::SeqCst);
    // SAFETY: resetting a disposition to the default is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, libc::SIG_DFL);
        libc::signal(libc::SIGTERM, libc::SIG_DFL);
    }
}

/// Catches SIGINT and SIGTERM from now on (a batch command calls it once, at its start).
pub fn install() {
    let handler = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only stores an atomic and resets the dispositions.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// The signal that asked the run to stop, if any.
pub fn received() -> Option<i32> {
    match RECEIVED.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The signal's name for messages.
pub fn name(sig: i32) -> &'static str {
    match sig {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        _ => "a signal",
    }
}
