//! `QRL_THREADS`, the one setting `train` reads from the environment: how many threads the model's
//! work runs on. Checked before anything runs, so that a value that is not a count is an error
//! naming it, not a silent fallback to every core.

use anyhow::{bail, Result};

/// The variable's name.
pub const VARIABLE: &str = "QRL_THREADS";

/// The thread count `QRL_THREADS` asks for, or None when it is not set.
pub fn requested() -> Result<Option<usize>> {
    let Some(value) = std::env::var_os(VARIABLE) else { return Ok(None) };
    match value.to_str().and_then(|v| v.parse::<usize>().ok()) {
        Some(threads) if threads >= 1 => Ok(Some(threads)),
        _ => bail!("{VARIABLE}={value:?} is not a thread count: give a whole number of 1 or more, or unset it to use every core"),
    }
}

/// "1 thread", "2 threads".
pub fn count(threads: usize) -> String {
    if threads == 1 {
        "1 thread".to_string()
    } else {
        format!("{threads} threads")
    }
}
