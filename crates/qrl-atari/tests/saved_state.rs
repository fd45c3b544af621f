//! A saved environment is checked before the emulator sees it: its parts' sizes, the emulator
//! bytes' layout field by field (ALE would abort or write past its RAM on a bad one), its game,
//! and its lives. Every damaged state is an error naming the problem, never a panic.

use qrl_atari::{AtariEnv, EnvError, EnvParts, EnvState, EnvStateError, Game};

/// A state some way into an episode of `game`.
fn played(game: Game, steps: usize) -> (AtariEnv, EnvState) {
    let mut env = AtariEnv::new(game, 5).unwrap();
    env.reset();
    for k in 0..steps {
        if env.step((k * 7 + k / 5) % 3).unwrap().done {
            env.reset();
        }
    }
    let state = env.save_state();
    (env, state)
}

/// `state` rebuilt through `EnvState::new` from its parts, changed by `edit`.
fn rebuilt(state: &EnvState, edit: impl FnOnce(&mut EnvParts)) -> Result<EnvState, EnvStateError> {
    let mut parts = state.parts().clone();
    edit(&mut parts);
    EnvState::new(parts)
}

fn emulator_problem(result: Result<EnvState, EnvStateError>) -> String {
    match result {
        Err(EnvStateError::Emulator { problem, .. }) => problem,
        other => panic!("expected an emulator error, got {other:?}"),
    }
}

/// Where `needle` begins in `bytes`.
fn find(bytes: &[u8], needle: &[u8]) -> usize {
    bytes.windows(needle.len()).position(|w| w == needle).expect("the field is in the state")
}

#[test]
fn saved_states_of_both_games_pass_and_continue_exactly_once_rebuilt() {
    for (game, steps) in [(Game::Pong, 0), (Game::Pong, 700), (Game::Breakout, 0), (Game::Breakout, 300)] {
        let (mut env, state) = played(game, steps);
        let checked = rebuilt(&state, |_| {}).unwrap_or_else(|e| panic!("{game} after {steps} steps: {e}"));
        assert_eq!(checked, state);
        let mut other = AtariEnv::new(game, 77).unwrap();
        other.restore_state(&checked).unwrap();
        for k in 0..50 {
            assert_eq!(env.step(k % 3).unwrap(), other.step(k % 3).unwrap(), "{game}, step {k} after the restore");
            assert_eq!(env.frame(), other.frame());
        }
    }
}

#[test]
fn emulator_bytes_cut_at_every_byte_or_lengthened_are_refused() {
    let (_, state) = played(Game::Breakout, 100);
    let full = state.parts().emulator.len();
    for cut in 0..full {
        let problem = emulator_problem(rebuilt(&state, |p| p.emulator.truncate(cut)));
        assert!(problem.contains("cut short") || problem.contains("length") || problem.contains("follow"), "cut at {cut}: {problem}");
    }
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator.push(0)));
    assert_eq!(problem, "1 bytes follow the end of the ALEState");
}

#[test]
fn a_state_of_the_other_game_is_named() {
    let (_, pong) = played(Game::Pong, 10);
    let (_, breakout) = played(Game::Breakout, 10);
    let as_pong = EnvState::new(EnvParts { game: Game::Pong, lives: 0, ..breakout.parts().clone() });
    assert_eq!(emulator_problem(as_pong), "it is a state of breakout, not of pong");
    let mut breakout_env = AtariEnv::new(Game::Breakout, 1).unwrap();
    let err = breakout_env.restore_state(&pong).unwrap_err();
    assert!(matches!(err, EnvError::OtherGame { found: Game::Pong, expected: Game::Breakout }), "{err}");
}

#[test]
fn damaged_fields_are_named() {
    let (_, state) = played(Game::Breakout, 100);
    // The system string begins after six ints and its own length: first its flag, then the md5.
    let flag = 6 * 4 + 4;
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[flag..flag + 4].copy_from_slice(&[0; 4])));
    assert_eq!(problem, "the system-state flag at byte 0 is 0x0, not one of ALE's two bool patterns");
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[flag..flag + 4].copy_from_slice(&0xbad1_bad2u32.to_le_bytes())));
    assert!(problem.contains("no system state"), "{problem}");
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[flag + 8] ^= 1));
    assert!(problem.contains("another ROM (md5"), "{problem}");

    // A RAM size ALE would read past the RIOT's 128 bytes with.
    let ram = find(&state.parts().emulator, b"M6532") + 5;
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[ram..ram + 4].copy_from_slice(&129i32.to_le_bytes())));
    assert!(problem.starts_with("M6532's RAM size at byte") && problem.ends_with("is 129, the Atari 2600 has 128 bytes"), "{problem}");

    // A device name, a string length running past the end, and the random generator's text.
    let tia = find(&state.parts().emulator, b"TIASound");
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[tia] = b'X'));
    assert!(problem.contains("expected the TIASound device") && problem.contains("XIASound"), "{problem}");
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[tia - 4..tia].copy_from_slice(&(-1i32).to_le_bytes())));
    assert!(problem.contains("has length -1"), "{problem}");
    let random = find(&state.parts().emulator, b"Cartridge2K") + 11 + 4;
    let problem = emulator_problem(rebuilt(&state, |p| p.emulator[random] = b'x'));
    assert!(problem.starts_with("the emulator's random generator's number 0 is"), "{problem}");
}

#[test]
fn screens_frames_and_lives_that_do_not_fit_are_named() {
    let (_, state) = played(Game::Breakout, 100);
    let err = rebuilt(&state, |p| p.screen.truncate(10)).unwrap_err();
    assert_eq!(err.to_string(), "screen has 10 bytes, expected 33600 (a 210x160 screen of palette indices)");
    let err = rebuilt(&state, |p| p.frame.push(0)).unwrap_err();
    assert_eq!(err.to_string(), "frame has 7057 bytes, expected 7056 (an 84x84 observation frame)");
    let err = rebuilt(&state, |p| p.lives += 1).unwrap_err();
    assert_eq!(err, EnvStateError::Lives { found: state.parts().lives + 1, expected: state.parts().lives });
}
