//! Any text as a run's config.toml: an error or a valid config, never a panic.
#![no_main]
#![forbid(unsafe_code)]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        if let Ok(config) = qrl_train::config::TrainConfig::from_toml(text) {
            config.validate().expect("from_toml returns only valid configs");
        }
    }
});
