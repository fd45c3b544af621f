//! The DQN update end to end on hand-made transitions whose right answer is known.

use qrl_core::dqn::{Batch, Learner, TrainError, UpdateConfig};
use qrl_core::model::{ModelConfig, QNetwork};
use qrl_core::noise::{Measurement, Noise};
use qrl_core::observation::OBS_LEN;
use qrl_core::optim::{AdamConfig, LearningRates};
use qrl_core::rng::Rng;

fn config(rate: f64, reward_scale: f64) -> UpdateConfig {
    UpdateConfig { gamma: 0.99, reward_scale, learning_rates: LearningRates::uniform(rate), adam: AdamConfig::default() }
}

fn terminal_batch(rewards: &[f32]) -> Batch {
    let mut rng = Rng::seed(4);
    let n = rewards.len();
    let random = |rng: &mut Rng| (0..n * OBS_LEN).map(|_| rng.below(256) as u8).collect::<Vec<u8>>();
    Batch {
        observations: random(&mut rng),
        next_observations: random(&mut rng),
        actions: (0..n).map(|b| b % 3).collect(),
        rewards: rewards.to_vec(),
        dones: vec![true; n],
    }
}

#[test]
fn q_values_of_terminal_transitions_converge_to_the_scaled_reward() {
    for model in [ModelConfig::hybrid(4, 4, 3), ModelConfig::classical(4, 4, 3)] {
        // After a terminal step the target is just reward_scale * r: here 10 r.
        let batch = terminal_batch(&[0.1, -0.1, 0.05, 0.0]);
        let mut learner = Learner::from_config(model.clone(), 1, config(1e-3, 10.0)).unwrap();
        let first = learner.update(&batch).unwrap().loss;
        let mut last = first;
        for _ in 0..300 {
            last = learner.update(&batch).unwrap().loss;
        }
        assert!(last < first * 0.01 && last < 1e-2, "{:?}: loss {first} -> {last}", model.kind);
        let q = learner.online.forward(&batch.observations, 4).unwrap().to_vec();
        for (b, r) in batch.rewards.iter().enumerate() {
            let got = q[b * 3 + batch.actions[b]];
            assert!((got - 10.0 * r).abs() < 0.15, "{:?}: Q(s{b}) = {got}, expected {}", model.kind, 10.0 * r);
        }
    }
}

#[test]
fn the_target_network_moves_only_when_synced() {
    let mut batch = terminal_batch(&[1.0, 0.0]);
    batch.dones = vec![false, false];
    let mut learner = Learner::from_config(ModelConfig::hybrid(4, 4, 3), 2, config(1e-3, 1.0)).unwrap();
    let before: Vec<f32> = learner.target_mut().forward(&batch.next_observations, 2).unwrap().to_vec();
    for _ in 0..5 {
        learner.update(&batch).unwrap();
    }
    assert_eq!(learner.target_mut().forward(&batch.next_observations, 2).unwrap(), &before[..]);
    let online: Vec<f32> = learner.online.forward(&batch.next_observations, 2).unwrap().to_vec();
    assert_ne!(online, before);
    learner.sync_target();
    assert_eq!(learner.target_mut().forward(&batch.next_observations, 2).unwrap(), &online[..]);
}

#[test]
fn a_non_finite_loss_stops_the_update_before_it_touches_the_weights() {
    let batch = terminal_batch(&[f32::NAN, 0.0]);
    let mut learner = Learner::from_config(ModelConfig::hybrid(4, 4, 3), 3, config(1e-3, 1.0)).unwrap();
    let weights: Vec<f32> = learner.online.params()[0].value.clone();
    let err = learner.update(&batch).unwrap_err();
    assert!(matches!(err, TrainError::NonFiniteLoss { update: 1, .. }), "{err}");
    assert!(err.to_string().contains("at update 1"));
    assert_eq!(learner.online.params()[0].value, weights);
}

#[test]
fn an_update_reports_the_share_of_live_conv_features_and_a_dead_stack_learns_nothing_below_pre() {
    let batch = terminal_batch(&[1.0, -1.0, 0.5]);
    let mut learner = Learner::from_config(ModelConfig::classical(4, 4, 3), 5, config(1e-3, 1.0)).unwrap();
    let mut fresh = learner.online.clone();
    fresh.forward(&batch.observations, 3).unwrap();
    let live = fresh.features().iter().filter(|&&v| v > 0.0).count() as f64 / fresh.features().len() as f64;
    assert!(live > 0.05 && live < 0.95, "a fresh network's ReLUs are partly open: {live}");
    assert_eq!(learner.update(&batch).unwrap().active_features, live);

    // Every conv3 unit shut: the Q-values are one constant function of the screen, as in the
    // classical runs that stayed at -21. (The latent features are then `pre.bias`, made nonzero
    // here so that the hidden layer above stays open.)
    let mut dead = Learner::from_config(ModelConfig::classical(4, 4, 3), 5, config(1e-3, 1.0)).unwrap();
    for p in dead.online.params_mut() {
        match p.name.as_str() {
            "conv3.bias" => p.value.iter_mut().for_each(|v| *v = -100.0),
            "pre.bias" => p.value.iter_mut().enumerate().for_each(|(i, v)| *v = if i % 2 == 0 { 1.0 } else { -1.0 }),
            _ => {}
        }
    }
    let before: Vec<(String, Vec<f32>)> = dead.online.params().iter().map(|p| (p.name.clone(), p.value.clone())).collect();
    for _ in 0..3 {
        assert_eq!(dead.update(&batch).unwrap().active_features, 0.0);
    }
    for (p, (name, value)) in dead.online.params().iter().zip(&before) {
        let frozen = name.starts_with("conv") || name == "pre.weight";
        assert_eq!(p.value == *value, frozen, "{name} should {}", if frozen { "get no gradient" } else { "still learn" });
    }
}

/// `count` random observations side by side.
fn observations(seed: u64, count: usize) -> Vec<u8> {
    let mut rng = Rng::seed(seed);
    (0..count * OBS_LEN).map(|_| rng.below(256) as u8).collect()
}

/// What the learner's cache of target values rests on: a row's Q-values are the same bits whatever
/// else its batch holds, at any batch size and offset (the products' tails included).
#[test]
fn a_rows_q_values_do_not_depend_on_the_rest_of_its_batch() {
    let noisy =
        Measurement { noise: Noise { depolarizing: 0.01, depolarizing_2q: 0.02, amplitude_damping: 0.003, readout: 0.01 }, shots: None };
    let exact = Measurement::default();
    for (model, measurement) in [
        (ModelConfig::hybrid(4, 4, 6), exact),
        (ModelConfig::hybrid(4, 4, 6), noisy),
        (ModelConfig::classical(4, 4, 6), exact),
        (ModelConfig::mnih(6), exact),
    ] {
        let mut network = QNetwork::new(model.clone(), 3).unwrap();
        network.set_measurement(measurement, 0).unwrap();
        let batch = 64;
        let all = observations(9, batch);
        let whole = network.forward(&all, batch).unwrap().to_vec();
        for (start, len) in [(0, 1), (63, 1), (3, 37), (5, 59), (10, 17), (0, 63)] {
            let part = network.forward(&all[start * OBS_LEN..(start + len) * OBS_LEN], len).unwrap();
            assert!(part == &whole[start * 6..(start + len) * 6], "{:?}: rows {start}..{}", model.kind, start + len);
        }
    }
}

/// A minibatch of `picks` from a pool of next observations, none of them terminal.
fn batch_from(pool: &[u8], picks: &[usize]) -> Batch {
    Batch {
        observations: observations(picks.iter().sum::<usize>() as u64, picks.len()),
        next_observations: picks.iter().flat_map(|&i| pool[i * OBS_LEN..(i + 1) * OBS_LEN].iter().copied()).collect(),
        actions: picks.iter().map(|&i| i % 3).collect(),
        rewards: picks.iter().map(|&i| i as f32 * 0.1 - 0.2).collect(),
        dones: vec![false; picks.len()],
    }
}

#[test]
fn the_target_evaluates_a_next_observation_once_per_target_period_and_learns_the_same_bits() {
    let pool = observations(11, 6);
    // (next observations drawn, whether the target is synced before the update, rows to evaluate)
    let updates: [(&[usize], bool, usize); 6] = [
        (&[0, 1, 2, 0], false, 4), // a repeat within one minibatch is evaluated with it
        (&[1, 3, 2, 4], false, 2),
        (&[4, 0, 1, 3], false, 0),
        (&[0, 1, 5, 2], true, 4), // a new target: every value anew
        (&[5, 2, 1, 0], false, 0),
        (&[3, 3, 4, 1], false, 3),
    ];
    let mut cached = Learner::from_config(ModelConfig::hybrid(4, 4, 3), 6, config(1e-2, 1.0)).unwrap();
    let mut uncached = cached.clone();
    for (i, &(picks, sync, rows)) in updates.iter().enumerate() {
        let batch = batch_from(&pool, picks);
        if sync {
            cached.sync_target();
            uncached.sync_target();
        }
        uncached.target_mut(); // forgets every value it knew
        let (with, without) = (cached.update(&batch).unwrap(), uncached.update(&batch).unwrap());
        assert_eq!((with.target_rows, without.target_rows), (rows, 4), "update {i}");
        assert_eq!(with.loss, without.loss, "update {i}");
    }
    for (a, b) in cached.online.params().iter().zip(uncached.online.params()) {
        assert!(a.value == b.value, "{} differs", a.name);
    }
}

#[test]
fn a_target_that_draws_shots_evaluates_every_next_observation_every_time() {
    let pool = observations(12, 2);
    let mut learner = Learner::from_config(ModelConfig::hybrid(4, 4, 3), 7, config(1e-3, 1.0)).unwrap();
    learner.target_mut().set_measurement(Measurement { noise: Noise::default(), shots: Some(100) }, 1).unwrap();
    for _ in 0..3 {
        assert_eq!(learner.update(&batch_from(&pool, &[0, 1, 0])).unwrap().target_rows, 3);
    }
}
