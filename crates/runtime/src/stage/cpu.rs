//! CPU time (user + system) of the whole calling process, from `getrusage(RUSAGE_SELF)`:
//! with one stage per process (the shared-memory transport) it is that stage's CPU use,
//! helper threads (libtorch, rayon) included.

use std::time::Duration;

/// User + system CPU time of this process so far, or `None` if the kernel refused.
pub fn process_cpu_time() -> Option<Duration> {
    // SAFETY: getrusage only writes the struct it is given.
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    if unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) } != 0 {
        return None;
    }
    let tv = |t: libc::timeval| {
        Duration::new(
            t.tv_sec.max(0) as u64,
            (t.tv_usec.clamp(0, 999_999) as u32) * 1000,
        )
    };
    Some(tv(u.ru_utime) + tv(u.ru_stime))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_busy_loop_shows_up_as_cpu_time_and_a_sleep_does_not() {
        let t0 = process_cpu_time().unwrap();
        std::thread::sleep(Duration::from_millis(200));
        let t1 = process_cpu_time().unwrap();
        let spin = std::time::Instant::now();
        let mut x = 0u64;
        while spin.elapsed() < Duration::from_millis(300) {
            x = std::hint::black_box(x.wrapping_mul(6364136223846793005).wrapping_add(1));
        }
        let t2 = process_cpu_time().unwrap();
        assert!(
            t1 - t0 < Duration::from_millis(100),
            "sleeping used {:?}",
            t1 - t0
        );
        assert!(
            t2 - t1 >= Duration::from_millis(100),
            "spinning 300 ms used only {:?}",
            t2 - t1
        );
    }
}
