//! Fitness evaluation on several threads with a result independent of their number: each
//! evaluation is a pure function of its individual, and results are stored by index, so the
//! order in which threads finish never shows.

use std::sync::atomic::{AtomicUsize, Ordering};

/// `f` of every item, in item order, on up to `threads` threads (work taken one item at a time,
/// so uneven evaluation costs still balance).
pub fn map<T: Sync>(items: &[T], threads: usize, f: impl Fn(&T) -> f64 + Sync) -> Vec<f64> {
    let threads = threads.clamp(1, items.len().max(1));
    if threads == 1 {
        return items.iter().map(f).collect();
    }
    let next = AtomicUsize::new(0);
    let mut results = vec![0.0; items.len()];
    let parts: Vec<Vec<(usize, f64)>> = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(item) = items.get(i) else { break };
                        done.push((i, f(item)));
                    }
                    done
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().expect("a fitness evaluation panicked"))
            .collect()
    });
    for (i, v) in parts.into_iter().flatten() {
        results[i] = v;
    }
    results
}

/// The number of threads to use when the user does not say: every core.
pub fn default_threads() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}
