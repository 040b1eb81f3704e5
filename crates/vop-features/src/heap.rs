//! Freed memory handed back to the operating system, so that a feature budget bounds what the
//! process keeps resident and not only what it holds.
//!
//! glibc's malloc keeps freed memory of its per-thread arenas mapped: with features of varying
//! sizes read, evicted and read again, the heaps fill with free holes, and the dynamic mmap
//! threshold (raised to 32 MiB after the first large free) puts even multi-megabyte buffers in
//! them. Measured on `vop pairs --colmap-db` at 1 000 generated views (512 MiB budget): 1.5–1.9 GiB
//! resident, 0.78 GiB with every buffer of ≥ 256 KiB mapped on its own (which costs 20–30 % more
//! time in page faults), 0.97 GiB with `malloc_trim` called after each quarter of the budget has
//! been given back (docs/benchmarks.md, "Resident memory above the feature budget"). The trim
//! releases the free pages of every arena in place, so the allocations that reuse them later are
//! the same; only their first touch faults again.

/// Returns the allocator's free pages to the operating system (glibc's `malloc_trim`); nothing
/// on other platforms, whose allocators return large blocks themselves.
pub fn release_freed() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim takes each arena's lock and only unmaps pages of free chunks.
    #[allow(unsafe_code)]
    unsafe {
        libc::malloc_trim(0);
    }
}
