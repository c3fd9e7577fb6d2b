//! How the process's allocator keeps freed memory.
//!
//! A planning step allocates and frees KV-cache buffers of megabytes many times (a gather where
//! the prefix tree branches, every re-fill, ONNX Runtime's outputs). With glibc's defaults, such
//! blocks come from fresh `mmap`s or a heap top that is trimmed back on free, so every reuse
//! page-faults its memory in again: measured with `perf record` on `cargo bench --bench
//! decoders`, the kernel's page-fault and page-freeing paths under `memmove` were several percent
//! of the bench, and the host side of a hopper step (`model host`) fell from 0.35-0.41 s to
//! 0.13 s with the settings below (docs/model-performance.md). Only where memory comes from
//! changes, never a computed value.

/// Keeps blocks up to 32 MiB on the heap (glibc's largest `M_MMAP_THRESHOLD` on 64-bit) and
/// freed heap memory in the process (trim threshold 1 GiB). A no-op on other C libraries.
/// Called by [`crate::cli::main`] before anything is allocated in bulk.
///
/// Both are needed: the mmap threshold alone, with glibc's 128 KiB trim threshold, was slower
/// than the defaults everywhere in the bench; adding 64 MiB of `M_TOP_PAD` slowed the small
/// halfcheetah model's step by 30-45% (docs/model-performance.md).
pub fn keep_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator parameters; it is called before other threads run.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 32 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}
