//! The environment against Gymnasium's AtariPreprocessing on ale-py (shared/testdata/pipeline):
//! the same actions give the same 301 observations and 300 rewards, bit for bit.

use qrl_atari::{AtariEnv, Game};
use qrl_core::npy::Array;

fn load(name: &str) -> Array {
    let path = format!("{}/../../../shared/testdata/pipeline/{name}.npy", env!("CARGO_MANIFEST_DIR"));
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
