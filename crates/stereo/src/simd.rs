//! The hot loops compiled twice: for the baseline of the target (SSE2 on x86-64) and, on
//! x86-64, for AVX2 (with POPCNT), chosen once per call by run-time feature detection. Both
//! copies are the same Rust code over integers, so they give identical results; the AVX2
//! one processes 16 disparities per instruction instead of 8. (An AVX-512 copy, 32 a
//! time, was slower on the Xeon VM: 0.50 s a frame against 0.40 s at 1226 x 370 x 160.)

use crate::aggregate::{Penalties, Row, horizontal_row_impl, vertical_chunk_impl};
use crate::census::census_row_impl;
use crate::cost::cost_row_impl;
use crate::select::{Checks, Window, select_row_impl};

#[cfg(test)]
static BASELINE: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Tests: run the baseline copies even where AVX2 is available.
#[cfg(test)]
pub(crate) fn force_baseline(on: bool) {
    BASELINE.store(on, std::sync::atomic::Ordering::SeqCst);
}

/// True when the AVX2 copies can run on this CPU.
#[cfg(target_arch = "x86_64")]
#[inline]
fn avx2() -> bool {
    #[cfg(test)]
    if BASELINE.load(std::sync::atomic::Ordering::SeqCst) {
        return false;
    }
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("popcnt")
}

macro_rules! multiversion {
    ($(#[$m:meta])* fn $name:ident($($arg:ident : $ty:ty),* $(,)?) => $imp:ident;) => {
        $(#[$m])*
        pub(crate) fn $name($($arg: $ty),*) {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx2,popcnt")]
                fn with_avx2($($arg: $ty),*) {
                    $imp($($arg),*)
                }
                if avx2() {
                    // SAFETY: the CPU supports AVX2 and POPCNT, checked just above.
                    return unsafe { with_avx2($($arg),*) };
                }
            }
            $imp($($arg),*)
        }
    };
}

multiversion! {
    /// See [`crate::census`].
    fn census_row(pad: &[u8], pw: usize, w: usize, row: &mut [u64]) => census_row_impl;
}

multiversion! {
    /// See [`crate::cost`].
    fn cost_row(left: &[u64], right: &[u64], d_n: usize, out: &mut [u8]) => cost_row_impl;
}

multiversion! {
    /// See [`crate::aggregate`].
    fn horizontal_row(cost: &[u8], gray: &[u8], d_n: usize, pen: Penalties, a: &mut [i16], b: &mut [i16], sum: &mut [i16]) => horizontal_row_impl;
}

multiversion! {
    /// See [`crate::aggregate`].
    fn vertical_chunk(r: &Row<'_>, x0: usize, cost: &[u8], cur: &mut [i16], cur_min: &mut [i16], sum: &mut [i16]) => vertical_chunk_impl;
}

multiversion! {
    /// See [`crate::select`].
    fn select_row(sum: &[i16], d_n: usize, checks: Checks, win: &Window<'_>, best: &mut [i16], arg: &mut [u16], out: &mut [f32]) => select_row_impl;
}
