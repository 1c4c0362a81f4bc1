//! Worker threads for batches of independent work (the offline runs of
//! `sim` and `sweep`): a rayon pool of a chosen size, or rayon's global one.

/// Run `work` on a rayon pool of `threads` workers (0 = rayon's global
/// pool, one worker per core). A pool the OS refuses to start runs `work`
/// on this thread instead: slower, same results.
pub fn in_pool<R: Send>(threads: usize, work: impl FnOnce() -> R + Send) -> R {
    if threads == 0 {
        return work();
    }
    match rayon::ThreadPoolBuilder::new().num_threads(threads).build() {
        Ok(pool) => pool.install(work),
        Err(e) => {
            tracing::warn!("cannot start {threads} worker threads ({e}); running on one");
            work()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn work_runs_on_a_pool_of_the_size_asked() {
        assert_eq!(in_pool(3, rayon::current_num_threads), 3);
        assert_eq!(in_pool(0, rayon::current_num_threads), rayon::current_num_threads());
        assert_eq!(in_pool(2, || 40 + 2), 42);
    }
}
