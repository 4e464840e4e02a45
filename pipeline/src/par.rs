//! The same work over many items (drones, chunks of a file) on every core.
//!
//! Scoped threads over contiguous blocks, results in the items' order: the answer never depends
//! on how many cores there are.

/// How many threads [`map`] uses at most: the cores this process may run on.
pub(crate) fn cores() -> usize {
    #[cfg(test)]
    if let Some(n) = CORES.with(std::cell::Cell::get) {
        return n;
    }
    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
}

#[cfg(test)]
thread_local! {
    /// A test's number of cores for the work this thread starts.
    static CORES: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

/// `f` run as if this process had `n` cores (for the work started on this thread).
#[cfg(test)]
pub(crate) fn with_cores<R>(n: usize, f: impl FnOnce() -> R) -> R {
    let before = CORES.with(|c| c.replace(Some(n)));
    let out = f();
    CORES.with(|c| c.set(before));
    out
}

/// Fewest units of work (turns, for the cascade's tables) worth a thread of their own: below
/// twice this, starting threads costs more than it saves.
const MIN_WORK_PER_THREAD: usize = 1000;

/// The threads for `work` units: one below twice [`MIN_WORK_PER_THREAD`], else every core.
pub(crate) fn cores_for(work: usize) -> usize {
    #[cfg(test)]
    if let Some(n) = CORES.with(std::cell::Cell::get) {
        return n;
    }
    if work < 2 * MIN_WORK_PER_THREAD {
        1
    } else {
        cores()
    }
}

/// `f` of every item, in order, the items cut into one block per core.
pub(crate) fn map<T: Sync, R: Send>(items: &[T], f: impl Fn(&T) -> R + Sync) -> Vec<R> {
    map_on(cores(), items, f)
}

/// [`map`] on at most `threads` threads.
pub(crate) fn map_on<T: Sync, R: Send>(
    threads: usize,
    items: &[T],
    f: impl Fn(&T) -> R + Sync,
) -> Vec<R> {
    let threads = threads.min(items.len());
    if threads <= 1 {
        return items.iter().map(f).collect();
    }
    let block = items.len().div_ceil(threads);
    let f = &f;
    std::thread::scope(|scope| {
        let mut blocks = items.chunks(block);
        let first = blocks.next().unwrap_or_default();
        let handles: Vec<_> = blocks
            .map(|b| scope.spawn(move || b.iter().map(f).collect::<Vec<R>>()))
            .collect();
        let mut out: Vec<R> = first.iter().map(f).collect();
        for h in handles {
            // `f` does not panic on input; if it ever did, the panic goes on here.
            out.extend(h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)));
        }
        out
    })
}

#[cfg(test)]
mod tests {
    #[test]
    fn results_keep_the_items_order() {
        let items: Vec<u32> = (0..1001).collect();
        assert_eq!(
            super::map(&items, |x| x * 2),
            items.iter().map(|x| x * 2).collect::<Vec<_>>()
        );
        assert!(super::map(&[] as &[u32], |x| *x).is_empty());
    }
}
