//! The work pool: items of uneven cost spread over the cores by rayon, largest first, with the
//! results back in input order.

use rayon::prelude::*;
use std::cell::RefCell;
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::thread::ThreadId;

/// CPU time of the calling thread (ns), `CLOCK_THREAD_CPUTIME_ID`; `None` where it is not available.
pub(crate) fn thread_cpu_ns() -> Option<u64> {
    #[cfg(unix)]
    {
        let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
        // SAFETY: `ts` is a valid timespec to write to.
        let rc = unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
        (rc == 0).then(|| ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64)
    }
    #[cfg(not(unix))]
    None
}

thread_local! {
    /// The meter of the call running on this thread: its thread and the workers' CPU time (ns).
    static METER: RefCell<Option<(ThreadId, Arc<AtomicU64>)>> = const { RefCell::new(None) };
}

/// Runs `f` and returns its result with the CPU time (ms) that it took on this thread and on the
/// pool's threads that ran its [`map_by_cost`] jobs; `None` where thread CPU time is unavailable.
pub(crate) fn cpu_metered<T>(f: impl FnOnce() -> T) -> (T, Option<f64>) {
    let workers = Arc::new(AtomicU64::new(0));
    let prev = METER.with(|m| m.replace(Some((std::thread::current().id(), workers.clone()))));
    let t0 = thread_cpu_ns();
    let out = f();
    let t1 = thread_cpu_ns();
    METER.with(|m| *m.borrow_mut() = prev);
    let ms = t0.zip(t1).map(|(a, b)| (b.saturating_sub(a) + workers.load(Ordering::Relaxed)) as f64 / 1e6);
    (out, ms)
}

/// `f`, with its CPU time added to `meter` when it runs on a thread other than the meter's own.
fn metered<T>(meter: &Option<(ThreadId, Arc<AtomicU64>)>, f: impl FnOnce() -> T) -> T {
    match meter {
        Some((caller, acc)) if *caller != std::thread::current().id() => {
            let t0 = thread_cpu_ns();
            let out = f();
            if let (Some(a), Some(b)) = (t0, thread_cpu_ns()) {
                acc.fetch_add(b.saturating_sub(a), Ordering::Relaxed);
            }
            out
        }
        _ => f(),
    }
}

/// `f(i)` for i in 0..n on up to `threads` threads (0 = all cores), items queued in decreasing
/// `cost(i)`; returns the results in index order. With one thread (or one item) it runs inline.
pub(crate) fn map_by_cost<T: Send>(
    n: usize,
    threads: usize,
    cost: impl Fn(usize) -> usize,
    f: impl Fn(usize) -> T + Sync + Send,
) -> Vec<T> {
    let threads = resolve_threads(threads).min(n);
    if threads <= 1 {
        return (0..n).map(f).collect();
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(cost(i)));
    let meter = METER.with(|m| m.borrow().clone());
    // One job per item, so that a large fruit never waits behind a batch of small ones.
    let run = || order.par_iter().with_max_len(1).map(|&i| (i, metered(&meter, || f(i)))).collect::<Vec<(usize, T)>>();
    let done = match pool(threads) {
        Some(p) => p.install(run),
        None => run(),
    };
    let mut out: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for (i, r) in done {
        out[i] = Some(r);
    }
    out.into_iter().map(|r| r.expect("every item ran")).collect()
}

/// A pool of `threads` threads, built once per size; `None` = rayon's global pool, which has that size.
fn pool(threads: usize) -> Option<Arc<rayon::ThreadPool>> {
    if threads == rayon::current_num_threads() {
        return None;
    }
    static POOLS: OnceLock<Mutex<HashMap<usize, Arc<rayon::ThreadPool>>>> = OnceLock::new();
    let mut pools = POOLS.get_or_init(Default::default).lock().unwrap_or_else(|e| e.into_inner());
    if let Some(p) = pools.get(&threads) {
        return Some(p.clone());
    }
    // A pool that cannot be built (thread limit) leaves the work to the global pool.
    let p = Arc::new(rayon::ThreadPoolBuilder::new().num_threads(threads).build().ok()?);
    pools.insert(threads, p.clone());
    Some(p)
}

/// `0` = all available cores.
pub(crate) fn resolve_threads(threads: usize) -> usize {
    if threads > 0 { threads } else { std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1) }
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_meter_counts_the_workers() {
        let spin = |i: usize| {
            let n = std::hint::black_box(3_000_000u64 + i as u64);
            std::hint::black_box((0..n).fold(0u64, |a, x| a.wrapping_mul(31).wrapping_add(x)))
        };
        let (_, alone) = super::cpu_metered(|| spin(0));
        let (_, both) = super::cpu_metered(|| super::map_by_cost(8, 2, |_| 1, spin));
        let (alone, both) = (alone.expect("thread CPU time"), both.expect("thread CPU time"));
        // Eight spins on two threads: the meter sees about eight times one spin, not the caller's share.
        assert!(both > 5.0 * alone, "alone {alone} ms, 8 on 2 threads {both} ms");
    }

    #[test]
    fn results_keep_input_order_for_any_thread_count() {
        for threads in [1, 2, 3, 8] {
            let v = super::map_by_cost(37, threads, |i| (i * 7919) % 13, |i| i * i);
            assert_eq!(v, (0..37).map(|i| i * i).collect::<Vec<_>>(), "{threads} threads");
        }
        assert!(super::map_by_cost(0, 2, |_| 0, |i| i).is_empty());
    }
}
