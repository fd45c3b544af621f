//! Any bytes as a checkpoint: an error or a model, never a panic.
#![no_main]
#![forbid(unsafe_code)]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok((mut net, _)) = qrl_core::checkpoint::load(data) {
        // A loaded model must also run.
        let _ = net.forward(&vec![0u8; qrl_core::observation::OBS_LEN], 1);
    }
});
