//! Handing freed memory back to the OS.
//!
//! Why: glibc keeps freed heap memory for reuse. A session's weights are freed
//! into malloc's arenas (its dynamic mmap threshold grows past them after the
//! first large free), so without a trim the RSS stays at its peak after the
//! sessions are gone: 1.5 GB resident after a 2.06 GB load peak, measured.
//! `malloc_trim` walks every arena and returns its free pages; it runs after a
//! delete and after a round replaced a session's state, the two places where
//! large blocks are freed. After rounds it runs at most once a second: each
//! trim takes the arenas' locks, and pages returned are faulted in again by the
//! next round's copy.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::LazyLock;
use std::time::Instant;

/// The monotonic clock's origin for [`LAST_TRIM_MS`] (a wall clock can step back).
static ORIGIN: LazyLock<Instant> = LazyLock::new(Instant::now);
/// Milliseconds after [`ORIGIN`] of the latest rate-limited trim (0: none yet).
static LAST_TRIM_MS: AtomicU64 = AtomicU64::new(0);

/// [`trim`], unless one ran in the last second.
pub fn trim_at_most_every_second() {
    // Offset by a second, so that the first call trims.
    let now = ORIGIN.elapsed().as_millis() as u64 + 1000;
    let last = LAST_TRIM_MS.load(Ordering::Relaxed);
    if now.saturating_sub(last) >= 1000 && LAST_TRIM_MS.compare_exchange(last, now, Ordering::Relaxed, Ordering::Relaxed).is_ok()
    {
        trim();
    }
}

/// Blocks from this size up are mmapped by malloc, and so go back to the OS as soon as
/// they are freed.
const MMAP_THRESHOLD: i32 = 1 << 20;

/// Makes malloc mmap large blocks (a session's weights, a round's copy of them) at a
/// fixed threshold. Why: glibc raises its mmap threshold after the first large free
/// (up to 32 MiB), so later weights land in the threads' arenas, and `malloc_trim`
/// does not shrink a thread arena's top chunk: 60-90 MiB of six deleted sessions'
/// 1536x1536 critics stayed resident in about a third of the runs of the faults
/// test. A fixed threshold also ends the dynamic adjustment (and the trim threshold's
/// with it). Called once, before the first session is built.
pub fn mmap_large_blocks() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only sets malloc's own parameters.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, MMAP_THRESHOLD);
    }
}

/// Returns free heap pages to the OS (a no-op where the allocator is not glibc's).
pub fn trim() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only takes malloc's own locks and touches no memory of ours.
    unsafe {
        libc::malloc_trim(0);
    }
}
