//! Any bytes as a recording: an error or a recording whose every step replays, never a panic.
#![no_main]
#![forbid(unsafe_code)]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(recording) = qrl_core::recording::Recording::parse(data) {
        let mut cache = qrl_core::recording::FrameCache::default();
        let mut observation = vec![0u8; qrl_core::observation::OBS_LEN];
        for t in 0..recording.steps() {
            recording.observation(t, &mut cache, &mut observation);
        }
    }
});
