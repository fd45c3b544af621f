//! The environment against Gymnasium's AtariPreprocessing on ale-py (tests/data/pipeline):
//! the same actions give the same 301 observations and 300 rewards, bit for bit.

use qrl_atari::{AtariEnv, Game};
use qrl_core::npy::Array;

fn load(name: &str) -> Array {
    let path = format!("{}/../../tests/data/pipeline/{name}.npy", env!("CARGO_MANIFEST_DIR"));
    Array::parse(&std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))).unwrap()
}

#[test]
fn pong_matches_gymnasium_step_for_step() {
    let (actions, observations, rewards, terminated) =
        (load("pong_actions"), load("pong_obs"), load("pong_rewards").as_f32(), load("pong_terminated"));
    assert_eq!(observations.shape, [301, 84, 84]);
    let frame = |k: usize| &observations.data[k * 84 * 84..(k + 1) * 84 * 84];
    let mut env = AtariEnv::new(Game::Pong, 0).unwrap();
    assert_eq!(env.reset(), frame(0), "the reset observation");
    for (k, &gym_action) in actions.data.iter().enumerate() {
        // Gymnasium's indices into Pong's minimal set [NOOP, FIRE, RIGHT, LEFT, ...]: 0, 2, 3.
        let action = match gym_action {
            0 => 0,
            2 => 1,
            3 => 2,
            other => panic!("unexpected action {other}"),
        };
        let step = env.step(action).unwrap();
        assert_eq!(step.reward, rewards[k], "reward of step {k}");
        assert_eq!(step.done, terminated.data[k] != 0, "terminated at step {k}");
        let differing = env.frame().iter().zip(frame(k + 1)).filter(|(a, b)| a != b).count();
        assert_eq!(differing, 0, "observation after step {k}: {differing} pixels differ");
    }
}

#[test]
fn breakout_fires_by_itself_and_ends_at_game_over() {
    let mut env = AtariEnv::new(Game::Breakout, 1).unwrap();
    let first = env.reset().to_vec();
    let mut steps = 0;
    let mut score = 0.0;
    loop {
        let step = env.step(0).unwrap(); // never fires: the wrapper must
        score += step.reward;
        steps += 1;
        if step.done {
            break;
        }
        assert!(steps < 10_000, "an idle Breakout agent must lose its 5 lives");
    }
    assert!(steps > 50, "five balls take a while to drop: {steps} steps");
    assert!(score >= 0.0);
    env.reset();
    assert_eq!(env.frame(), &first[..], "a new episode starts from the same screen");
    assert!(env.step(3).is_err());
}

#[test]
fn breakout_serves_under_sticky_actions_too() {
    // Under sticky actions all four frames of the automatic FIRE can repeat the agent's last
    // action instead; the agent has no FIRE of its own, so unless the wrapper fires again the game
    // waits for a serve forever. With one FIRE step, seed 3 of this random play waited so.
    for seed in 0..=3u64 {
        let mut env = AtariEnv::with_sticky_actions(Game::Breakout, seed, 0.25).unwrap();
        env.reset();
        let mut state = seed * 7 + 1; // xorshift64: a fixed random policy
        let steps = (1..=5_000)
            .find(|_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                env.step((state % 3) as usize).unwrap().done
            })
            .unwrap_or_else(|| panic!("seed {seed}: a random agent's game did not end in 5,000 steps: no ball was served"));
        assert!(steps > 50, "seed {seed}: five balls take a while to drop: {steps} steps");
    }
}

#[test]
fn a_saved_state_continues_the_episode_exactly() {
    let mut env = AtariEnv::new(Game::Breakout, 3).unwrap();
    env.reset();
    let action = |k: usize| (k * 7 + k / 5) % 3;
    for k in 0..60 {
        assert!(!env.step(action(k)).unwrap().done);
    }
    let state = env.save_state();
    // (reward, done, a checksum of the frame) for the rest of the episode.
    let play = |env: &mut AtariEnv| {
        let mut trace = Vec::new();
        for k in 60..2_000 {
            let step = env.step(action(k)).unwrap();
            trace.push((step.reward, step.done, env.frame().iter().map(|&b| b as u64).sum::<u64>()));
            if step.done {
                break;
            }
        }
        trace
    };
    let original = play(&mut env);
    let mut other = AtariEnv::new(Game::Breakout, 99).unwrap();
    other.restore_state(&state).unwrap();
    let resumed = play(&mut other);
    assert!(original.len() > 20 && original.last().unwrap().1, "the episode should end");
    let first_difference = original.iter().zip(&resumed).position(|(a, b)| a != b);
    assert_eq!((first_difference, resumed.len()), (None, original.len()), "the resumed episode diverges");
}

#[test]
fn a_saved_state_carries_over_into_the_next_episode() {
    let action = |k: usize| (k * 7 + k / 5) % 3;
    let play_on = |env: &mut AtariEnv| {
        let mut trace = Vec::new();
        for episode in 0..2 {
            for k in 0..3000 {
                let step = env.step(action(k)).unwrap();
                trace.push((episode, step.reward, env.frame().iter().map(|&b| b as u64).sum::<u64>()));
                if step.done {
                    break;
                }
            }
            env.reset();
        }
        trace
    };
    let mut env = AtariEnv::new(Game::Breakout, 3).unwrap();
    env.reset();
    for k in 0..3000 {
        if env.step(action(k)).unwrap().done {
            break;
        }
    }
    env.reset();
    for k in 0..40 {
        env.step(action(k)).unwrap();
    }
    let state = env.save_state();
    let original = play_on(&mut env);
    let mut other = AtariEnv::new(Game::Breakout, 3).unwrap();
    other.restore_state(&state).unwrap();
    let resumed = play_on(&mut other);
    let first_difference = original.iter().zip(&resumed).position(|(a, b)| a != b);
    assert_eq!(first_difference.map(|i| original[i].0), None, "diverges in episode (0: the saved one, 1: the next)");
}

#[test]
fn a_seed_or_action_the_emulator_cannot_take_is_an_error_naming_it() {
    let largest = qrl_atari::MAX_SEED;
    let message = AtariEnv::new(Game::Pong, largest + 1).err().expect("a seed above MAX_SEED is refused").to_string();
    assert!(message.contains("seed 2147483647") && message.contains("0 to 2147483646"), "{message}");
    let mut env = AtariEnv::new(Game::Pong, largest).unwrap();
    env.reset();
    assert_eq!(env.step(3).unwrap_err().to_string(), "action 3 is not one of the agent's 3 actions");
}

#[test]
fn sticky_actions_change_the_game_and_are_refused_out_of_range() {
    // One fixed sequence of actions; the frames it leads to, summed per step.
    let play = |sticky: f32, seed: u64| {
        let mut env = AtariEnv::with_sticky_actions(Game::Pong, seed, sticky).unwrap();
        env.reset();
        (0..300)
            .map(|k| {
                env.step((k / 7) % 3).unwrap();
                env.frame().iter().map(|&b| b as u64).sum::<u64>()
            })
            .collect::<Vec<_>>()
    };
    // Without sticky actions the seed does not matter: the console is deterministic. With them the
    // game is another, and the seed says which.
    assert_eq!(play(0.0, 1), play(0.0, 2));
    assert_ne!(play(0.25, 1), play(0.0, 1), "the repeated actions move the paddle otherwise");
    assert_ne!(play(0.25, 1), play(0.25, 2), "another seed repeats other actions");
    // ALE seeds its generator from the clock when random_seed is 0, i.e. anew every second: seed 0
    // must not reach it as 0.
    let first = play(0.25, 0);
    std::thread::sleep(std::time::Duration::from_millis(1100));
    assert_eq!(play(0.25, 0), first, "the same seed plays the same sticky game, a second later too");
    for bad in [1.0, -0.1, f32::NAN] {
        let message = AtariEnv::with_sticky_actions(Game::Pong, 1, bad).err().expect("refused").to_string();
        assert!(message.contains("sticky actions must be a probability"), "{message}");
    }
}
