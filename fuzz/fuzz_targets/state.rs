//! Any bytes as a run's `state.safetensors` (of a small stand-in model and Pong): an error, or a
//! state that encodes back to itself and that the emulator restores and plays on from, never a
//! panic.
#![no_main]
#![forbid(unsafe_code)]

use qrl_atari::{AtariEnv, Game};
use qrl_train::state::RunState;

thread_local! {
    static ENV: std::cell::RefCell<AtariEnv> = std::cell::RefCell::new(AtariEnv::new(Game::Pong, 0).expect("an emulator"));
}

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let layout = qrl_train::state::fuzz_layout();
    let Ok(state) = RunState::decode(data, &layout) else { return };
    let again = RunState::decode(&state.encode(&layout), &layout).expect("an encoded state decodes");
    assert_eq!(again, state, "decode(encode(state)) is another state");
    ENV.with_borrow_mut(|env| {
        env.restore_state(&state.env).expect("a decoded state is of the layout's game");
        for action in [0, 1, 2, 1] {
            env.step(action).expect("a legal action");
        }
    });
});
