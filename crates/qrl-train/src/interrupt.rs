//! Ctrl-C (SIGINT) and SIGTERM during training: the first asks the run to stop after the step it
//! is in and to write a checkpoint at that step, so that `train --resume` continues exactly and
//! nothing since the last periodic checkpoint is lost; a second one ends the program at once, as
//! if no handler were there (checkpoints are written atomically, so that loses no more).

use std::sync::atomic::{AtomicI32, Ordering};

/// The signal that asked the run to stop, 0 while none has.
static REQUESTED: AtomicI32 = AtomicI32::new(0);

#[cfg(unix)]
const SIGNALS: [libc::c_int; 2] = [libc::SIGINT, libc::SIGTERM];

#[cfg(unix)]
extern "C" fn on_signal(signal: libc::c_int) {
    REQUESTED.store(signal, Ordering::SeqCst);
    // The next of either signal takes its default action.
    for each in SIGNALS {
        // SAFETY: signal() is async-signal-safe.
        unsafe {
            libc::signal(each, libc::SIG_DFL);
        }
    }
}

/// Routes SIGINT and SIGTERM to [`requested`] from now on.
pub fn install() {
    #[cfg(unix)]
    for signal in SIGNALS {
        // SAFETY: the handler only stores into an atomic and calls signal(), both async-signal-safe.
        unsafe {
            libc::signal(signal, on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t);
        }
    }
}

/// The signal that asked the run to stop, if one has.
pub fn requested() -> Option<i32> {
    match REQUESTED.load(Ordering::SeqCst) {
        0 => None,
        signal => Some(signal),
    }
}
