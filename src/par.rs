//! The work pool: items of uneven cost spread over the cores by rayon, largest first, with the
//! results back in input order.

use rayon::prelude::*;
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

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
    // One job per item, so that a large fruit never waits behind a batch of small ones.
    let run = || order.par_iter().with_max_len(1).map(|&i| (i, f(i))).collect::<Vec<(usize, T)>>();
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
    fn results_keep_input_order_for_any_thread_count() {
        for threads in [1, 2, 3, 8] {
            let v = super::map_by_cost(37, threads, |i| (i * 7919) % 13, |i| i * i);
            assert_eq!(v, (0..37).map(|i| i * i).collect::<Vec<_>>(), "{threads} threads");
        }
        assert!(super::map_by_cost(0, 2, |_| 0, |i| i).is_empty());
    }
}
