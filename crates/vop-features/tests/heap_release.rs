//! `heap::release_freed` returns freed heap memory to the operating system (its own process, so
//! that no other test's allocations move the resident set it reads).

#[cfg(all(target_os = "linux", target_env = "gnu"))]
#[test]
fn freed_heap_blocks_leave_the_resident_set() {
    use std::hint::black_box;
    fn rss_anon_mib() -> usize {
        let s = std::fs::read_to_string("/proc/self/status").unwrap();
        let line = s.lines().find(|l| l.starts_with("RssAnon:")).unwrap();
        line.split_whitespace()
            .nth(1)
            .unwrap()
            .parse::<usize>()
            .unwrap()
            / 1024
    }
    // Freeing an 8 MiB mapped block raises glibc's mmap threshold past it, so the 4 MiB blocks
    // below come from the heap, as a run's feature buffers do.
    drop(black_box(vec![1u8; 8 << 20]));
    let mut blocks = Vec::new();
    let mut pins = Vec::new();
    for i in 0..64u8 {
        blocks.push(black_box(vec![i | 1; 4 << 20]));
        // A small live allocation after each block keeps the freed ones from merging into the
        // top of the heap, where free() alone would trim them.
        pins.push(black_box(vec![i; 64]));
    }
    drop(blocks);
    let freed = rss_anon_mib();
    vop_features::heap::release_freed();
    let released = rss_anon_mib();
    assert!(
        released + 128 <= freed,
        "256 MiB freed: resident {freed} MiB before the release, {released} MiB after"
    );
    black_box(pins);
}
