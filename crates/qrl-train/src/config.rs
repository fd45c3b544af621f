//! Every hyperparameter of a training run, in one place, with its default.
//!
//! A run's config is built in layers, each a set of keys overriding the one before:
//! the defaults below (docs/paper.md), then the preset (a row of the paper's table), then a TOML file
//! (`--config`), then command-line flags. Unknown keys and out-of-range values are errors.

use anyhow::{bail, Context, Result};
use qrl_atari::Game;
use qrl_core::dqn::{EpsilonSchedule, UpdateConfig};
use qrl_core::layers::CircuitGradient;
use qrl_core::model::{LatentActivation, ModelConfig, ModelKind};
use qrl_core::observation::Preprocessing;
use qrl_core::optim::{AdamConfig, LearningRates};
use serde::{Deserialize, Serialize};
use std::path::Path;
use toml::{Table, Value};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// `pong` or `breakout`.
    pub game: Game,
    /// The row of the paper's table this run starts from (informational once resolved).
    pub preset: String,
    pub seed: u64,

    /// `hybrid`, `classical` (with the n*L bottleneck) or `mnih`.
    pub model: ModelKind,
    /// Qubits n of the circuit (with `layers`, the classical bottleneck's width n*L).
    pub qubits: usize,
    /// Layers L of the circuit.
    pub layers: usize,
    /// `linear` (the paper's default) or `tanh-pi` for the latent features.
    pub latent_activation: LatentActivation,
    /// `adjoint` or `parameter-shift`.
    pub circuit_gradient: CircuitGradient,

    /// Environment steps of the run: 1,000,000 for Pong, 2,500,000 for Breakout.
    pub total_steps: u64,
    /// Replay memory size in transitions.
    pub replay_capacity: usize,
    /// Steps of uniformly random play that fill the replay memory before learning.
    pub warmup_steps: u64,
    /// Learn every this many environment steps.
    pub train_every: u64,
    /// Copy the online network into the target network every this many environment steps.
    pub target_update: u64,
    /// Minibatch size (the authors' code: 64; Mnih et al.: 32).
    pub batch_size: usize,
    pub gamma: f64,
    /// Rewards are multiplied by this in the TD target (1, 10 or 100 in the paper).
    pub reward_scale: f64,
    pub epsilon_start: f64,
    pub epsilon_end: f64,
    /// Steps over which epsilon decays linearly after the warm-up.
    pub epsilon_decay: u64,
    /// Adam's learning rate for each group.
    pub lr: LearningRates,
    pub adam: AdamConfig,

    /// Write a row of train.csv every this many environment steps.
    pub log_every: u64,
    /// Write the latent features of the current observation to latent.csv every this many
    /// environment steps (the paper's appendix H samples them every 10,000). Runs begun before
    /// the key existed read the default.
    #[serde(default = "default_latent_every")]
    pub latent_every: u64,
    /// Write a checkpoint (and the state to resume from) every this many environment steps.
    pub checkpoint_every: u64,
    /// Keep the replay memory with each checkpoint, so that a resumed run continues exactly.
    pub save_replay: bool,
}

impl TrainConfig {
    /// The paper's defaults (docs/paper.md): the hybrid baseline on `game`.
    pub fn defaults(game: Game) -> Self {
        Self {
            game,
            preset: "q-baseline".into(),
            seed: 1,
            model: ModelKind::Hybrid,
            qubits: 4,
            layers: 4,
            latent_activation: LatentActivation::Linear,
            circuit_gradient: CircuitGradient::Adjoint,
            total_steps: match game {
                Game::Pong => 1_000_000,
                Game::Breakout => 2_500_000,
            },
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
            log_every: 1_000,
            latent_every: default_latent_every(),
            checkpoint_every: 50_000,
            save_replay: true,
        }
    }

    pub fn model_config(&self) -> ModelConfig {
        ModelConfig {
            kind: self.model,
            qubits: self.qubits,
            layers: self.layers,
            actions: qrl_atari::ACTIONS.len(),
            latent_activation: self.latent_activation,
            circuit_gradient: self.circuit_gradient,
        }
    }

    pub fn update_config(&self) -> UpdateConfig {
        UpdateConfig { gamma: self.gamma, reward_scale: self.reward_scale, learning_rates: self.lr.clone(), adam: self.adam.clone() }
    }

    pub fn epsilon(&self) -> EpsilonSchedule {
        EpsilonSchedule { start: self.epsilon_start, end: self.epsilon_end, warmup: self.warmup_steps, decay: self.epsilon_decay }
    }

    pub fn preprocessing(&self) -> Preprocessing {
        Preprocessing::default()
    }

    /// Range checks, each naming the key.
    pub fn validate(&self) -> Result<()> {
        self.model_config().validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        let positive = [
            ("total_steps", self.total_steps),
            ("train_every", self.train_every),
            ("target_update", self.target_update),
            ("epsilon_decay", self.epsilon_decay),
            ("log_every", self.log_every),
            ("latent_every", self.latent_every),
            ("checkpoint_every", self.checkpoint_every),
            ("batch_size", self.batch_size as u64),
            ("replay_capacity", self.replay_capacity as u64),
        ];
        for (key, value) in positive {
            if value == 0 {
                bail!("{key} must be positive, got 0");
            }
        }
        if self.replay_capacity < 2 * self.batch_size {
            bail!("replay_capacity ({}) must hold at least two batches ({})", self.replay_capacity, self.batch_size);
        }
        for group in qrl_core::optim::GROUPS {
            let rate = self.lr.get(group).unwrap_or_default();
            if !(rate > 0.0 && rate.is_finite()) {
                bail!("lr.{group} must be a positive number, got {rate}");
            }
        }
        let unit = [("gamma", self.gamma), ("epsilon_start", self.epsilon_start), ("epsilon_end", self.epsilon_end)];
        for (key, value) in unit {
            if !(0.0..=1.0).contains(&value) {
                bail!("{key} must be between 0 and 1, got {value}");
            }
        }
        if !(self.reward_scale > 0.0 && self.reward_scale.is_finite()) {
            bail!("reward_scale must be a positive number, got {}", self.reward_scale);
        }
        Ok(())
    }

    /// The resolved config as TOML, as the run folder keeps it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the config serialises")
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        let config: Self = toml::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// The config of the run in `dir`, which a folder without one is told it is not.
    pub fn read_run(dir: &Path) -> Result<Self> {
        let path = dir.join(RUN_CONFIG_FILE);
        if !path.exists() {
            bail!("{} is not a run folder: it has no {RUN_CONFIG_FILE}", dir.display());
        }
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
        Self::from_toml(&text).with_context(|| format!("{} is not a valid run config", path.display()))
    }
}

fn default_latent_every() -> u64 {
    10_000
}

/// The resolved config a run folder keeps.
pub const RUN_CONFIG_FILE: &str = "config.toml";

/// The rows of the paper's table (appendix F), plus `mnih`: (name, overrides).
pub const PRESETS: &[(&str, &str)] = &[
    ("q-baseline", ""),
    ("q-1a", "lr.post = 2.5e-3"),
    ("q-1b", "lr.post = 2.5e-3\nreward_scale = 10.0"),
    ("q-1c", "lr.post = 2.5e-2\nreward_scale = 10.0"),
    ("q-1d", "lr.post = 2.5e-2\nreward_scale = 100.0"),
    ("q-1e", "lr.post = 2.5e-1\nreward_scale = 10.0"),
    ("q-1f", "lr.post = 2.5e-1\nreward_scale = 100.0"),
    ("q-2a", "qubits = 6\nlayers = 6"),
    ("q-2b", "qubits = 6\nlayers = 6\nlr.post = 2.5e-2\nreward_scale = 10.0"),
    ("q-2c", "qubits = 6\nlayers = 6\nlr.post = 2.5e-1\nreward_scale = 100.0"),
    ("c-baseline", "model = \"classical\""),
    ("c-1a", "model = \"classical\"\nlr.post = 2.5e-2\nreward_scale = 10.0"),
    ("c-1b", "model = \"classical\"\nlr.post = 2.5e-1\nreward_scale = 100.0"),
    ("c-2", "model = \"classical\"\nqubits = 6\nlayers = 6"),
    ("mnih", "model = \"mnih\""),
];

/// Parses `a.b = 1` lines into a nested table.
fn layer_from_toml(text: &str, what: &str) -> Result<Table> {
    text.parse::<Table>().with_context(|| format!("{what} is not valid TOML"))
}

/// Overrides `base` with every key of `layer`, descending into tables.
fn merge(base: &mut Table, layer: Table) {
    for (key, value) in layer {
        match (base.get_mut(&key), value) {
            (Some(Value::Table(inner)), Value::Table(over)) => merge(inner, over),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// Builds a run's config: defaults, preset, optional TOML file, flag overrides (as TOML lines).
pub fn resolve(game: Game, preset: &str, file: Option<&str>, flags: &Table) -> Result<TrainConfig> {
    let Some((_, overrides)) = PRESETS.iter().find(|(name, _)| *name == preset) else {
        let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
        bail!("unknown preset {preset:?}; the presets are {}", names.join(", "));
    };
    let mut table = Table::try_from(TrainConfig::defaults(game)).expect("defaults serialise");
    table.insert("preset".into(), Value::String(preset.into()));
    merge(&mut table, layer_from_toml(overrides, "the preset")?);
    if let Some(text) = file {
        let layer = layer_from_toml(text, "the config file")?;
        if let Some(Value::String(g)) = layer.get("game") {
            if g != game.name() {
                bail!("the config file says game = {g:?} but the run is for {game}");
            }
        }
        merge(&mut table, layer);
    }
    merge(&mut table, flags.clone());
    let text = toml::to_string(&table).expect("a table serialises");
    let config: TrainConfig = toml::from_str(&text).map_err(|e| {
        // Name the offending key: quote the line of the merged config the error points into.
        let line = e.span().and_then(|span| {
            let start = text[..span.start].rfind('\n').map_or(0, |i| i + 1);
            text[start..].lines().next().map(str::trim)
        });
        match line {
            Some(line) if !line.is_empty() => anyhow::anyhow!("{line}: {}", e.message().trim()),
            _ => anyhow::anyhow!("{}", e.message().trim()),
        }
    })?;
    config.validate()?;
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(text: &str) -> Table {
        text.parse().unwrap()
    }

    #[test]
    fn presets_are_the_papers_table() {
        let q1f = resolve(Game::Pong, "q-1f", None, &Table::new()).unwrap();
        assert_eq!((q1f.lr.post, q1f.lr.conv1, q1f.reward_scale, q1f.qubits), (0.25, 2.5e-4, 100.0, 4));
        let c2 = resolve(Game::Breakout, "c-2", None, &Table::new()).unwrap();
        assert_eq!((c2.model, c2.qubits, c2.layers, c2.total_steps), (ModelKind::Classical, 6, 6, 2_500_000));
        assert_eq!(resolve(Game::Pong, "mnih", None, &Table::new()).unwrap().model, ModelKind::Mnih);
        for (name, _) in PRESETS {
            resolve(Game::Pong, name, None, &Table::new()).unwrap();
        }
    }

    #[test]
    fn layers_override_in_order_file_then_flags() {
        let file = "batch_size = 32\nlr.post = 0.01\n[adam]\nepsilon = 1e-8\n";
        let config = resolve(Game::Pong, "q-1a", Some(file), &flags("batch_size = 16")).unwrap();
        assert_eq!((config.batch_size, config.lr.post, config.adam.epsilon, config.adam.beta1), (16, 0.01, 1e-8, 0.9));
    }

    #[test]
    fn bad_keys_and_values_are_named() {
        let err = |file: &str| resolve(Game::Pong, "q-baseline", Some(file), &Table::new()).unwrap_err().to_string();
        assert!(err("batch_sise = 3").contains("unknown field `batch_sise`"), "{}", err("batch_sise = 3"));
        assert!(err("total_steps = -5").contains("total_steps"), "{}", err("total_steps = -5"));
        assert_eq!(err("lr.pqc = 0.0"), "lr.pqc must be a positive number, got 0");
        assert_eq!(err("qubits = 0"), "circuit: qubits must be between 1 and 12, got 0");
        assert!(err("gamma = 1.5").contains("gamma must be between 0 and 1"));
        assert!(err("game = \"breakout\"").contains("the run is for pong"));
        let unknown = resolve(Game::Pong, "q-9", None, &Table::new()).unwrap_err().to_string();
        assert!(unknown.contains("unknown preset \"q-9\""));
    }

    #[test]
    fn the_resolved_config_round_trips_through_toml() {
        let config = resolve(Game::Breakout, "q-2c", None, &Table::new()).unwrap();
        assert_eq!(TrainConfig::from_toml(&config.to_toml()).unwrap(), config);
    }
}
