//! Vanilla DQN as the authors ran it (TF-Agents' DqnAgent with a squared loss), with no emulator
//! in sight: the exploration schedule, the minibatch, the TD target and loss, and the learner that
//! owns the online and target networks (the replay memory the minibatches come from is
//! [`crate::replay`]).
//!
//! One update on a minibatch of (s, a, r, s', done):
//!   y = reward_scale * r + gamma * (1 - done) * max_a' Q_target(s', a')
//!   loss = mean_b (Q_online(s, a) - y)^2
//! then Adam on the online network. The target network is a copy refreshed every
//! `target_update` environment steps by the caller. No double DQN, no gradient clipping.

use crate::model::{check_observations, ModelConfig, ModelError, QNetwork};
use crate::observation::OBS_LEN;
use crate::optim::{Adam, AdamConfig, LearningRates, GROUPS};
use documented::DocumentedFields;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use xxhash_rust::xxh3::xxh3_128;

/// The DQN's hyperparameters with the paper's defaults (docs/paper.md). This is the one place
/// they are written: the trainer's config keys, flags and help come from these fields and their
/// docs, and the page's fine-tuning starts from the same values and is checked by the same
/// [`DqnConfig::validate`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, DocumentedFields)]
pub struct DqnConfig {
    /// Replay memory size in transitions
    pub replay_capacity: usize,
    /// Steps of uniformly random play that fill the replay memory before learning starts
    pub warmup_steps: u64,
    /// Learn from one minibatch every this many environment steps
    pub train_every: u64,
    /// Copy the online network into the target network every this many environment steps
    pub target_update: u64,
    /// Minibatch size (the authors' code; Mnih et al. use 32)
    pub batch_size: usize,
    /// Discount factor
    pub gamma: f64,
    /// Rewards are multiplied by this in the TD target (the paper tries 1, 10 and 100)
    pub reward_scale: f64,
    /// Exploration epsilon at the end of the warm-up
    pub epsilon_start: f64,
    /// Exploration epsilon after the decay
    pub epsilon_end: f64,
    /// Environment steps over which epsilon falls linearly after the warm-up
    pub epsilon_decay: u64,
    /// Adam's learning rate of each parameter group
    pub lr: LearningRates,
    /// Adam's constants
    pub adam: AdamConfig,
}

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            replay_capacity: 100_000,
            warmup_steps: 20_000,
            train_every: 4,
            target_update: 8_000,
            batch_size: 64,
            gamma: 0.99,
            reward_scale: 1.0,
            epsilon_start: 1.0,
            epsilon_end: 0.01,
            epsilon_decay: 250_000,
            lr: LearningRates::uniform(2.5e-4),
            adam: AdamConfig::default(),
        }
    }
}

/// A hyperparameter out of its range, named by its config key.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{key} must be {requirement}, got {value}")]
pub struct ConfigError {
    pub key: String,
    pub requirement: String,
    pub value: String,
}

impl ConfigError {
    pub fn new(key: impl Into<String>, requirement: impl Into<String>, value: impl std::fmt::Display) -> Self {
        Self { key: key.into(), requirement: requirement.into(), value: value.to_string() }
    }
}

impl DqnConfig {
    pub fn update_config(&self) -> UpdateConfig {
        UpdateConfig { gamma: self.gamma, reward_scale: self.reward_scale, learning_rates: self.lr.clone(), adam: self.adam.clone() }
    }

    pub fn epsilon(&self) -> EpsilonSchedule {
        EpsilonSchedule { start: self.epsilon_start, end: self.epsilon_end, warmup: self.warmup_steps, decay: self.epsilon_decay }
    }

    /// Updates between refreshes of the target network: the schedule `target_update` sets in
    /// environment steps, counted in updates (one every `train_every` steps).
    pub fn target_update_every(&self) -> u64 {
        (self.target_update / self.train_every.max(1)).max(1)
    }

    /// Range checks, each naming the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = [
            ("replay_capacity", self.replay_capacity as u64),
            ("train_every", self.train_every),
            ("target_update", self.target_update),
            ("batch_size", self.batch_size as u64),
            ("epsilon_decay", self.epsilon_decay),
        ];
        for (key, value) in positive {
            if value == 0 {
                return Err(ConfigError::new(key, "positive", value));
            }
        }
        if self.replay_capacity < 2 * self.batch_size {
            let requirement = format!("at least two batches (2 x batch_size = {})", 2 * self.batch_size);
            return Err(ConfigError::new("replay_capacity", requirement, self.replay_capacity));
        }
        let unit = [("gamma", self.gamma), ("epsilon_start", self.epsilon_start), ("epsilon_end", self.epsilon_end)];
        for (key, value) in unit {
            if !(0.0..=1.0).contains(&value) {
                return Err(ConfigError::new(key, "between 0 and 1", value));
            }
        }
        if !(self.reward_scale > 0.0 && self.reward_scale.is_finite()) {
            return Err(ConfigError::new("reward_scale", "a positive number", self.reward_scale));
        }
        for group in GROUPS {
            let rate = self.lr.get(group).unwrap_or_default();
            if !(rate >= 0.0 && rate.is_finite()) {
                return Err(ConfigError::new(format!("lr.{group}"), "a number >= 0 (0 freezes the group)", rate));
            }
        }
        for (key, value) in [("adam.beta1", self.adam.beta1), ("adam.beta2", self.adam.beta2)] {
            if !(0.0..1.0).contains(&value) {
                return Err(ConfigError::new(key, "at least 0 and below 1", value));
            }
        }
        if !(self.adam.epsilon > 0.0 && self.adam.epsilon.is_finite()) {
            return Err(ConfigError::new("adam.epsilon", "a positive number", self.adam.epsilon));
        }
        Ok(())
    }
}

/// Epsilon-greedy exploration: 1 during the random warm-up, then linear decay to `end`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpsilonSchedule {
    pub start: f64,
    pub end: f64,
    /// Steps of uniformly random play before learning starts.
    pub warmup: u64,
    /// Steps over which epsilon falls from `start` to `end` after the warm-up.
    pub decay: u64,
}

impl EpsilonSchedule {
    pub fn at(&self, step: u64) -> f64 {
        if step < self.warmup {
            return 1.0;
        }
        let progress = ((step - self.warmup) as f64 / self.decay.max(1) as f64).min(1.0);
        self.start + (self.end - self.start) * progress
    }
}

/// One minibatch: observations `[batch, 84, 84, 4]` before and after each action.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Batch {
    pub observations: Vec<u8>,
    pub next_observations: Vec<u8>,
    pub actions: Vec<usize>,
    pub rewards: Vec<f32>,
    pub dones: Vec<bool>,
}

impl Batch {
    pub fn len(&self) -> usize {
        self.actions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }
}

/// max_a of one row of Q-values.
pub fn max_q(row: &[f32]) -> f32 {
    row.iter().copied().fold(f32::NEG_INFINITY, f32::max)
}

/// TD targets y_b = reward_scale * r_b + gamma * (1 - done_b) * best_next_b, where best_next_b is
/// max_a Q_target(s'_b, a).
pub fn td_targets(best_next: &[f32], rewards: &[f32], dones: &[bool], gamma: f32, reward_scale: f32) -> Vec<f32> {
    best_next.iter().zip(rewards).zip(dones).map(|((&best, &r), &done)| reward_scale * r + if done { 0.0 } else { gamma * best }).collect()
}

/// Mean squared TD error over the batch, and its gradient with respect to every Q-value
/// (non-zero only at the action taken).
pub fn td_loss(q: &[f32], actions: usize, taken: &[usize], targets: &[f32]) -> (f64, Vec<f32>) {
    let batch = taken.len();
    let mut grad = vec![0.0; q.len()];
    let mut loss = 0.0f64;
    for (b, (&a, &y)) in taken.iter().zip(targets).enumerate() {
        // Another action would read the next sample's Q-values: the replay memory is checked for
        // this when it is loaded, so this never fires on a memory the program built or read.
        assert!(a < actions, "action {a} of sample {b} is not one of the {actions} Q-values");
        let error = q[b * actions + a] - y;
        loss += (error as f64).powi(2);
        grad[b * actions + a] = 2.0 * error / batch as f32;
    }
    (loss / batch as f64, grad)
}

/// The hyperparameters of one update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct UpdateConfig {
    pub gamma: f64,
    pub reward_scale: f64,
    pub learning_rates: LearningRates,
    pub adam: AdamConfig,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrainError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error("the loss became {loss} at update {update}: training diverged")]
    NonFiniteLoss { update: u64, loss: f64 },
    #[error("weight {name}[{index}] became {value} at update {update}: training diverged")]
    NonFiniteWeight { update: u64, name: String, index: usize, value: f32 },
}

/// What one update reports.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct UpdateStats {
    pub loss: f64,
    /// Mean over the batch of max_a Q_online(s, a).
    pub mean_max_q: f64,
    /// The fraction of the batch's conv features (the ReLU outputs `pre` reads) above zero. At 0
    /// the Q-values no longer depend on the screen and no gradient reaches the conv layers or
    /// `pre`'s weights: the dead-ReLU state in which our `c-baseline` runs stayed at -21.
    pub active_features: f64,
    /// The next observations the target network evaluated; the others' values were known from
    /// earlier minibatches of this target period.
    pub target_rows: usize,
}

/// The most next observations a [`Learner`] keeps the target's value of. At the paper's settings a
/// target period evaluates some 100,000 x (1 - e^-1.28) = 72,000 distinct ones; a much longer
/// period starts over at this size.
const BOOTSTRAP_CACHE_LIMIT: usize = 1 << 18;

/// The online network, its target copy and the optimiser.
#[derive(Debug, Clone)]
pub struct Learner {
    pub online: QNetwork,
    target: QNetwork,
    pub adam: Adam,
    pub config: UpdateConfig,
    /// max_a Q_target(s', a) of every next observation the target network has evaluated since it
    /// last changed, by the XXH3-128 hash of the observation's bytes. Uniform replay draws a
    /// transition more than once per target period (at the paper's settings 128,000 draws from
    /// 100,000 transitions, 1.28 each: 1 - (1 - e^-1.28) / 1.28, about 44%, are repeats), and a
    /// row's Q-values do not depend on the rest of its batch (tests/learning.rs), so each is
    /// computed once a period, to the same bits. Empty while the target draws shots, as its values
    /// then differ from draw to draw.
    bootstrap_cache: HashMap<u128, f32>,
    /// This minibatch's max_a Q_target(s', a), sample by sample.
    best_next: Vec<f32>,
    /// The samples whose next observation the cache lacks (their place and hash), and those
    /// observations side by side, for one forward pass of the target network.
    misses: Vec<(usize, u128)>,
    miss_observations: Vec<u8>,
}

impl Learner {
    pub fn new(online: QNetwork, config: UpdateConfig) -> Self {
        let adam = Adam::new(&online.params(), config.learning_rates.clone(), config.adam.clone());
        let target = online.clone();
        Self {
            online,
            target,
            adam,
            config,
            bootstrap_cache: HashMap::new(),
            best_next: Vec::new(),
            misses: Vec::new(),
            miss_observations: Vec::new(),
        }
    }

    pub fn from_config(model: ModelConfig, seed: u64, config: UpdateConfig) -> Result<Self, ModelError> {
        Ok(Self::new(QNetwork::new(model, seed)?, config))
    }

    /// Hard copy of the online weights into the target network.
    pub fn sync_target(&mut self) {
        self.bootstrap_cache.clear();
        self.target.copy_weights_from(&self.online);
    }

    pub fn target(&self) -> &QNetwork {
        &self.target
    }

    /// The target network, to change: the values known of it are forgotten.
    pub fn target_mut(&mut self) -> &mut QNetwork {
        self.bootstrap_cache.clear();
        &mut self.target
    }

    /// Writes max_a Q_target(s'_b, a) of every sample into `best_next`, from the cache where it
    /// has the next observation and from one forward pass of the target network over the rest;
    /// the number of rows that pass evaluated.
    fn evaluate_next(&mut self, batch: &Batch) -> Result<usize, ModelError> {
        let size = batch.len();
        check_observations(&batch.next_observations, size)?;
        let remember = !self.target.draws_shots();
        if self.bootstrap_cache.len() > BOOTSTRAP_CACHE_LIMIT {
            self.bootstrap_cache.clear();
        }
        self.best_next.clear();
        self.misses.clear();
        self.miss_observations.clear();
        for (b, observation) in batch.next_observations.chunks_exact(OBS_LEN).enumerate() {
            let key = xxh3_128(observation);
            match self.bootstrap_cache.get(&key) {
                Some(&best) => self.best_next.push(best),
                None => {
                    self.best_next.push(f32::NAN);
                    self.misses.push((b, key));
                    self.miss_observations.extend_from_slice(observation);
                }
            }
        }
        if self.misses.is_empty() {
            return Ok(0);
        }
        let actions = self.target.config().actions;
        let q = self.target.forward(&self.miss_observations, self.misses.len())?;
        for (&(b, key), row) in self.misses.iter().zip(q.chunks_exact(actions)) {
            self.best_next[b] = max_q(row);
            if remember {
                self.bootstrap_cache.insert(key, self.best_next[b]);
            }
        }
        Ok(self.misses.len())
    }

    /// Floating-point operations of the matrix products of one update on `batch` samples: the
    /// target's and the online network's forward passes, the weight gradients (each the size of
    /// its forward product) and the input gradients of every layer but the first.
    pub fn update_flops(&self, batch: usize) -> u64 {
        let (forward, first) = self.online.forward_product_flops();
        batch as u64 * (4 * forward - first)
    }

    /// One DQN update on `batch`. A non-finite loss or weight is an error and leaves the caller
    /// to keep its last good checkpoint.
    pub fn update(&mut self, batch: &Batch) -> Result<UpdateStats, TrainError> {
        let size = batch.len();
        let actions = self.online.config().actions;
        let target_rows = self.evaluate_next(batch)?;
        let targets = td_targets(&self.best_next, &batch.rewards, &batch.dones, self.config.gamma as f32, self.config.reward_scale as f32);
        self.online.zero_grad();
        let q = self.online.forward(&batch.observations, size)?;
        let mean_max_q = q.chunks_exact(actions).map(|row| max_q(row) as f64).sum::<f64>() / size as f64;
        let (loss, grad) = td_loss(q, actions, &batch.actions, &targets);
        let features = self.online.features();
        let active_features = features.iter().filter(|&&v| v > 0.0).count() as f64 / features.len() as f64;
        let update = self.adam.step + 1;
        if !loss.is_finite() {
            return Err(TrainError::NonFiniteLoss { update, loss });
        }
        self.online.backward(&batch.observations, &grad)?;
        self.adam.update(self.online.params_mut());
        for p in self.online.params() {
            if let Some(index) = p.value.iter().position(|v| !v.is_finite()) {
                return Err(TrainError::NonFiniteWeight { update, name: p.name.clone(), index, value: p.value[index] });
            }
        }
        Ok(UpdateStats { loss, mean_max_q, active_features, target_rows })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn epsilon_is_one_in_warm_up_then_falls_linearly_and_stays() {
        let schedule = EpsilonSchedule { start: 1.0, end: 0.01, warmup: 20_000, decay: 250_000 };
        assert_eq!(schedule.at(0), 1.0);
        assert_eq!(schedule.at(19_999), 1.0);
        assert_eq!(schedule.at(20_000), 1.0);
        assert!((schedule.at(20_000 + 125_000) - 0.505).abs() < 1e-12);
        assert!((schedule.at(270_000) - 0.01).abs() < 1e-12);
        assert!((schedule.at(1_000_000) - 0.01).abs() < 1e-12);
    }

    #[test]
    fn an_update_of_the_hybrid_baseline_at_batch_64_is_3_57_gflop_of_products() {
        let learner = Learner::from_config(
            ModelConfig::hybrid(4, 4, 3),
            0,
            UpdateConfig { gamma: 0.99, reward_scale: 1.0, learning_rates: LearningRates::uniform(2.5e-4), adam: AdamConfig::default() },
        )
        .unwrap();
        // Per sample, output positions x weights: conv1 20x20 x 8x8x4x32, conv2 9x9 x 4x4x32x64,
        // conv3 7x7 x 3x3x64x64, pre 3136x16, post 4x3; two operations each.
        let conv1 = 400 * 8 * 8 * 4 * 32;
        let forward = 2 * (conv1 + 81 * 4 * 4 * 32 * 64 + 49 * 3 * 3 * 64 * 64 + 3136 * 16 + 4 * 3);
        assert_eq!(learner.online.forward_product_flops(), (forward, 2 * conv1));
        assert_eq!(learner.update_flops(64), 64 * (4 * forward - 2 * conv1));
        assert_eq!((learner.update_flops(64) as f64 / 1e7).round(), 357.0, "3.57 GFLOP");
    }

    #[test]
    fn td_targets_and_loss_by_hand() {
        // y = 10 r + 0.5 max Q', and no bootstrap after the terminal step.
        let q_next = [1.0, 3.0, 2.0, 4.0, 6.0, 5.0];
        let best_next: Vec<f32> = q_next.chunks_exact(3).map(max_q).collect();
        assert_eq!(best_next, [3.0, 6.0]);
        let targets = td_targets(&best_next, &[1.0, -1.0], &[false, true], 0.5, 10.0);
        assert_eq!(targets, [11.5, -10.0]);
        // errors: Q(s0, 2) - 11.5 = -9.5, Q(s1, 0) + 10 = 13; loss (90.25 + 169) / 2.
        let q = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0];
        let (loss, grad) = td_loss(&q, 3, &[2, 0], &targets);
        assert_eq!(loss, 129.625);
        assert_eq!(grad, [0.0, 0.0, -9.5, 13.0, 0.0, 0.0]);
    }
}
