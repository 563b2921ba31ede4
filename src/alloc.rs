//! The process allocator: jemalloc, for Rust and for libtorch alike. Its unprefixed
//! `malloc` / `free` / `posix_memalign` in the executable take the place of glibc's for every
//! shared library, libtorch's CPU allocator included.
//!
//! Why: a full-size frame frees and reallocates tens of tensors of 10-170 MB (features,
//! logits, scores at 256 x 256 x 32). glibc serves every allocation above 32 MiB with a fresh
//! `mmap` and unmaps it on free, so each frame pays the kernel to map and zero those pages
//! again: a third of the CPU time was system time (BENCHMARKS.md, "Kernel time of large
//! tensors"). jemalloc configured never to purge freed pages (`dirty_decay_ms:-1`) reuses
//! them from frame to frame; a process's memory then stays at its peak working set, which a
//! streaming stage reaches within its first frames (BENCHMARKS.md, the `memory` section).
//! `MALLOC_CONF` in the environment still overrides this at run time.

#[global_allocator]
static GLOBAL: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

/// jemalloc's `const char *malloc_conf`, read once at start-up.
#[repr(transparent)]
pub struct MallocConf(*const u8);

// SAFETY: a pointer to an immutable, 'static, NUL-terminated string.
unsafe impl Sync for MallocConf {}

/// The built-in configuration (see the module doc).
#[unsafe(no_mangle)]
pub static malloc_conf: MallocConf = MallocConf(b"dirty_decay_ms:-1,muzzy_decay_ms:-1\0".as_ptr());
