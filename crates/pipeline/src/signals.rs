//! SIGINT / SIGTERM to the orchestrator: instead of dying at once (and leaving stage
//! processes and shared memory behind), the orchestrator records the signal, stops the
//! stages, removes the run's shared memory and says how to resume.

use std::sync::atomic::{AtomicI32, Ordering};

static RECEIVED: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    RECEIVED.store(sig, Ordering::SeqCst);
}

/// A handle on the recorded signal.
#[derive(Debug, Clone, Copy, Default)]
pub struct Interrupt {
    armed: bool,
}

impl Interrupt {
    /// Installs the handlers for SIGINT and SIGTERM (process-wide).
    pub fn install() -> Interrupt {
        for sig in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: a zeroed sigaction with a plain handler that only stores an atomic.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as usize;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(sig, &action, std::ptr::null_mut());
            }
        }
        Interrupt { armed: true }
    }

    /// A handle that never reports a signal (library use, tests).
    pub fn none() -> Interrupt {
        Interrupt { armed: false }
    }

    /// The signal received since [`Interrupt::install`], if any.
    pub fn received(&self) -> Option<i32> {
        if !self.armed {
            return None;
        }
        match RECEIVED.load(Ordering::SeqCst) {
            0 => None,
            s => Some(s),
        }
    }
}
