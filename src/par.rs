//! A small work queue over scoped threads: items of uneven cost spread over the cores, largest
//! first, with the results back in input order.

use std::sync::atomic::{AtomicUsize, Ordering};

/// `f(i)` for i in 0..n on up to `threads` threads (0 = all cores), items taken in decreasing
/// `cost(i)`; returns the results in index order. With one thread (or one item) it runs inline.
pub(crate) fn map_by_cost<T: Send>(
    n: usize,
    threads: usize,
    cost: impl Fn(usize) -> usize,
    f: impl Fn(usize) -> T + Sync,
) -> Vec<T> {
    let threads = resolve_threads(threads).min(n);
    if threads <= 1 {
        return (0..n).map(f).collect();
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by_key(|&i| std::cmp::Reverse(cost(i)));
    let next = AtomicUsize::new(0);
    let done: Vec<Vec<(usize, T)>> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                s.spawn(|| {
                    let mut mine = Vec::new();
                    while let Some(&i) = order.get(next.fetch_add(1, Ordering::Relaxed)) {
                        mine.push((i, f(i)));
                    }
                    mine
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().unwrap_or_else(|e| std::panic::resume_unwind(e))).collect()
    });
    let mut out: Vec<Option<T>> = (0..n).map(|_| None).collect();
    for (i, r) in done.into_iter().flatten() {
        out[i] = Some(r);
    }
    out.into_iter().map(|r| r.expect("every item ran")).collect()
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
