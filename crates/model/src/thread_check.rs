//! Test support for the passes written in Rust over rayon: a pass run on the default pool and
//! on a pool of one thread, so that a test can check that the thread count leaves its bytes
//! unchanged.

/// `f` on the default pool, then on a pool of one thread.
pub(crate) fn on_pool_and_one_thread<R: Send>(f: impl Fn() -> R + Send + Sync) -> (R, R) {
    let many = f();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a rayon pool of one thread")
        .install(&f);
    (many, one)
}

/// The bit patterns of `v`, for comparisons that tell -0.0 from 0.0 and compare NaNs.
pub(crate) fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}
