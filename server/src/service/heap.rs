//! Handing freed memory back to the OS.
//!
//! Why: glibc keeps freed heap memory for reuse. A session's weights are freed
//! into malloc's arenas (its dynamic mmap threshold grows past them after the
//! first large free), so without a trim the RSS stays at its peak after the
//! sessions are gone: 1.5 GB resident after a 2.06 GB load peak, measured.
//! `malloc_trim` walks every arena and returns its free pages; it runs after a
//! delete and after a round replaced a session's state, the two places where
//! large blocks are freed, and costs well under a millisecond on an idle heap.

/// Returns free heap pages to the OS (a no-op where the allocator is not glibc's).
pub fn trim() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only takes malloc's own locks and touches no memory of ours.
    unsafe {
        libc::malloc_trim(0);
    }
}
