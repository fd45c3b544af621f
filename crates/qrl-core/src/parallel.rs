//! Work spread over the cores, for the layers whose work splits into independent pieces (a conv
//! layer's samples). One mechanism for every product: the pieces are handed out one at a time
//! from a shared queue, so a core that is busy with something else simply takes fewer of them,
//! and each piece is computed the same way whichever thread takes it, so results never depend on
//! the number of threads. In the browser (no threads) the pieces run one after another.

use std::sync::Mutex;

/// The environment variable that sets how many threads work.
pub const THREADS_VARIABLE: &str = "QRL_THREADS";

/// The thread count [`THREADS_VARIABLE`] asks for: None when it is not set, its value when that is
/// not a whole number of 1 or more (a command line refuses it; [`threads`] uses every core instead).
pub fn requested_threads() -> Result<Option<usize>, std::ffi::OsString> {
    let Some(value) = std::env::var_os(THREADS_VARIABLE) else { return Ok(None) };
    match value.to_str().and_then(|v| v.parse::<usize>().ok()) {
        Some(threads) if threads >= 1 => Ok(Some(threads)),
        _ => Err(value),
    }
}

/// How many threads work: as [`THREADS_VARIABLE`] asks, or one per core.
pub fn threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| {
        requested_threads().ok().flatten().or_else(|| std::thread::available_parallelism().ok().map(|n| n.get())).unwrap_or(1)
    })
}

/// Runs `work(item, scratch)` for every item, on up to `scratch.len()` threads, each with its own
/// scratch space; `scratch` grows to [`threads`] entries on first use.
pub fn for_each<I, S>(items: I, scratch: &mut Vec<S>, work: impl Fn(I::Item, &mut S) + Sync)
where
    I: ExactSizeIterator + Send,
    I::Item: Send,
    S: Default + Send,
{
    let threads = threads().min(items.len()).max(1);
    if scratch.len() < threads {
        scratch.resize_with(threads, S::default);
    }
    // WebAssembly here has no threads: its build leaves the threaded path out altogether.
    if threads == 1 || cfg!(target_arch = "wasm32") {
        let scratch = &mut scratch[0];
        items.for_each(|item| work(item, scratch));
        return;
    }
    let queue = Mutex::new(items);
    let run = |scratch: &mut S| loop {
        let next = queue.lock().unwrap_or_else(|poisoned| poisoned.into_inner()).next();
        match next {
            Some(item) => work(item, scratch),
            None => break,
        }
    };
    let run = &run;
    std::thread::scope(|s| {
        let (mine, others) = scratch[..threads].split_first_mut().expect("at least one thread");
        for scratch in others {
            s.spawn(move || run(scratch));
        }
        run(mine);
    });
}
