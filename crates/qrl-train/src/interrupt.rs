//! Ctrl-C (SIGINT) and SIGTERM during training: the first asks the run to stop after the step it
//! is in and to write a checkpoint at that step, so that `train --resume` continues exactly and
//! nothing since the last periodic checkpoint is lost; a second one ends the program at once, as
//! if no handler were there (checkpoints are written atomically, so that loses no more). A local
//! sweep takes the first one too and passes it on to each of its runs.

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

/// The exit code of a program stopped by `signal`, as a shell reports it: 128 + the signal.
pub fn exit_code(signal: i32) -> u8 {
    128 + signal as u8
}

/// The signal a trainer was stopped by (it wrote its checkpoint), read from its exit code.
pub fn stopped_by(code: i32) -> Option<i32> {
    #[cfg(unix)]
    return SIGNALS.into_iter().find(|&signal| code == i32::from(exit_code(signal)));
    #[cfg(not(unix))]
    {
        let _ = code;
        None
    }
}

/// Passes `signal` on to a child process, a trainer, which stops with a checkpoint as at Ctrl-C.
pub fn pass_on(child: &std::process::Child, signal: i32) {
    #[cfg(unix)]
    // SAFETY: kill() on the pid of a child not yet waited for, which is still that child's.
    unsafe {
        libc::kill(child.id() as libc::pid_t, signal);
    }
    #[cfg(not(unix))]
    let _ = (child, signal);
}
