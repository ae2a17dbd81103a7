//! The process's allocator: mimalloc, and how it gives freed memory back to the OS.

/// mimalloc instead of glibc's allocator: the actors' rounds, the advisor's answers and burn's
/// updates allocate small buffers by the million, and glibc's spent a quarter of those threads'
/// time (`perf`). `cartpole-paper.toml` 58.9/60.5 -> 51.9/54.8 s with the same episodes;
/// docs/ARCHITECTURE.md, "Advice", has the figures.
#[global_allocator]
static ALLOCATOR: mimalloc::MiMalloc = mimalloc::MiMalloc;

/// `mi_option_purge_decommits` in mimalloc 3's `mimalloc.h` (libmimalloc-sys names no
/// constant for it); the test below checks the index against the option's default.
const PURGE_DECOMMITS: libmimalloc_sys::mi_option_t = 5;

/// The environment variable that sets the same option by hand; a user's value wins.
const PURGE_DECOMMITS_ENV: &str = "MIMALLOC_PURGE_DECOMMITS";

/// Freed memory that mimalloc purges (1 s after it was freed, its default) is reset with
/// `MADV_FREE`, not decommitted with `MADV_DONTNEED`: the kernel takes those pages back only
/// when it needs memory, so the next large buffer a learner allocates in the same place does not
/// fault in and zero every page again. The image network's batches (frames, convolution outputs,
/// pool winners: megabytes each, allocated every fit) had the kernel zeroing pages for 8.6 % of
/// the navigation grid's samples (`perf`); the grid took 268.7 s against 281.8 s back to back,
/// with the same episodes (deploy/experiments/README.md, "The code's memory, and the allocator").
/// The resident size the OS reports then counts such pages until it reclaims them.
pub fn configure() {
    if std::env::var_os(PURGE_DECOMMITS_ENV).is_none() {
        // SAFETY: mimalloc's options are plain integers it reads atomically; setting one is
        // allowed at any time.
        unsafe { libmimalloc_sys::mi_option_set(PURGE_DECOMMITS, 0) };
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_purge_option_index_is_mimallocs_purge_decommits() {
        // The defaults of mimalloc 3 (`src/options.c`) tell the options around it apart:
        // arena_eager_commit 2, purge_decommits 1, allow_large_os_pages 0, purge_delay 1000 ms.
        const PURGE_DELAY: libmimalloc_sys::mi_option_t = 15;
        // SAFETY: reading options is allowed at any time.
        let get = |o| unsafe { libmimalloc_sys::mi_option_get(o) };
        assert_eq!(get(PURGE_DECOMMITS - 1), 2, "arena_eager_commit");
        assert_eq!(get(PURGE_DECOMMITS + 1), 0, "allow_large_os_pages");
        assert_eq!(get(PURGE_DELAY), 1000, "purge_delay");
        let by_hand = std::env::var_os(PURGE_DECOMMITS_ENV).is_some();
        if !by_hand {
            assert_eq!(get(PURGE_DECOMMITS), 1, "purge_decommits before");
        }
        configure();
        if !by_hand {
            assert_eq!(get(PURGE_DECOMMITS), 0, "purge_decommits after");
        }
    }
}
