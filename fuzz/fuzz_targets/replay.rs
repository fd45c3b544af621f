//! Any bytes as a saved replay memory of a 3-action game: an error, or a memory whose every
//! minibatch goes through the TD loss with actions in range and finite numbers, never a panic.
#![no_main]
#![forbid(unsafe_code)]

use qrl_core::dqn::{max_q, td_loss, td_targets, Batch};
use qrl_core::replay::ReplayMemory;

const ACTIONS: usize = 3;

libfuzzer_sys::fuzz_target!(|data: &[u8]| {
    let Ok(memory) = ReplayMemory::read_from(&mut &data[..], ACTIONS) else { return };
    let mut batch = Batch::default();
    if memory.sample(&mut qrl_core::rng::Rng::seed(0), 4, &mut batch).is_err() {
        return;
    }
    // Q-values made from the observations, so that each sample's row is its own.
    let q_of = |observations: &[u8]| -> Vec<f32> {
        observations.chunks(observations.len() / batch.len()).flat_map(|obs| (0..ACTIONS).map(move |a| obs[a % obs.len()] as f32 - a as f32)).collect()
    };
    let (q, q_next) = (q_of(&batch.observations), q_of(&batch.next_observations));
    let best_next: Vec<f32> = q_next.chunks_exact(ACTIONS).map(max_q).collect();
    let targets = td_targets(&best_next, &batch.rewards, &batch.dones, 0.99, 1.0);
    let (loss, grad) = td_loss(&q, ACTIONS, &batch.actions, &targets);
    assert!(loss.is_finite(), "a loss of {loss} from a memory that passed its checks");
    for (b, row) in grad.chunks(ACTIONS).enumerate() {
        assert!(row.iter().enumerate().all(|(a, &g)| a == batch.actions[b] || g == 0.0), "sample {b}'s gradient reaches an action not taken");
    }
});
