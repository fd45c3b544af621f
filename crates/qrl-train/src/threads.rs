//! `QRL_THREADS`, the one setting `train` reads from the environment: how many threads the model's
//! work runs on. Checked before anything runs, so that a value that is not a count is an error
//! naming it, not a silent fallback to every core.

use anyhow::{anyhow, Result};
use qrl_core::parallel::{requested_threads, THREADS_VARIABLE};

/// The thread count `QRL_THREADS` asks for, or None when it is not set.
pub fn requested() -> Result<Option<usize>> {
    requested_threads().map_err(|value| {
        anyhow!("{THREADS_VARIABLE}={value:?} is not a thread count: give a whole number of 1 or more, or unset it to use every core")
    })
}

/// "1 thread", "2 threads".
pub fn count(threads: usize) -> String {
    if threads == 1 {
        "1 thread".to_string()
    } else {
        format!("{threads} threads")
    }
}
