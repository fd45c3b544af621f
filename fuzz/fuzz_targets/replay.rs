//! Any bytes as a saved replay memory: an error or a memory that samples, never a panic.
#![no_main]
libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    if let Ok(memory) = qrl_core::dqn::ReplayMemory::read_from(&mut &data[..]) {
        let mut batch = qrl_core::dqn::Batch::default();
        let _ = memory.sample(&mut qrl_core::rng::Rng::seed(0), 4, &mut batch);
    }
});
