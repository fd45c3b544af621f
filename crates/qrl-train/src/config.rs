//! Every hyperparameter of a training run with its default: the run's own keys here, the DQN's in
//! [`DqnConfig`] (qrl-core, which the page's fine-tuning shares). The flags of `train` are made
//! from these keys (`flags.rs`).
//!
//! A run's config is built in layers, each a set of keys overriding the one before:
//! the defaults below (docs/paper.md), then the preset (a row of the paper's table), then a TOML file
//! (`--config`), then command-line flags. Unknown keys and out-of-range values are errors.

use anyhow::{bail, Context, Result};
use documented::DocumentedFields;
use qrl_atari::Game;
use qrl_core::dqn::{DqnConfig, EpsilonSchedule, UpdateConfig};
use qrl_core::layers::CircuitGradient;
use qrl_core::model::{LatentActivation, ModelConfig, ModelKind};
use qrl_core::noise::{Measurement, Noise};
use qrl_core::observation::Preprocessing;
use qrl_core::optim::{AdamConfig, LearningRates};
use serde::{Deserialize, Serialize};
use std::path::Path;
use toml::{Table, Value};

/// A run's config: each field's doc is its help line in `train --help` (`flags.rs`), so it says
/// what the key means to a user.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, DocumentedFields)]
pub struct TrainConfig {
    /// pong or breakout
    pub game: Game,
    /// The row of the paper's table the run starts from
    pub preset: String,
    /// Seed of the network's initialisation, the exploration, the replay sampling and the
    /// emulator: the same seed and config give the same run, to the bit
    pub seed: u64,

    /// hybrid (conv stack, n*L latent features, the circuit, <Z> to Q-values), classical (the
    /// same n*L bottleneck, then a 512-unit ReLU layer in the circuit's place) or mnih (Mnih et
    /// al.'s DQN: the conv stack and a 512-unit ReLU layer)
    pub model: ModelKind,
    /// Qubits n of the circuit (with layers, the classical bottleneck's width n*L)
    pub qubits: usize,
    /// Layers L of the circuit; the circuit reads n*L latent features
    pub layers: usize,
    /// linear (the paper's) or tanh-pi (the latent features bounded to (-pi, pi), the paper's
    /// ablation): the circuit's encoding angles
    pub latent_activation: LatentActivation,
    /// adjoint (exact, one backward pass) or parameter-shift (exact, two circuits per angle)
    pub circuit_gradient: CircuitGradient,
    /// The circuit under simulated hardware noise (docs/models.md); all 0 is the paper's circuit
    #[serde(default)]
    pub noise: Noise,
    /// Estimate every <Z> from this many shots, gradients by parameter shift (0: exact, the paper's)
    #[serde(default)]
    pub shots: u64,

    /// Environment steps of the run; with --resume, trains an ended run on to this step
    pub total_steps: u64,
    /// The DQN's hyperparameters, whose keys sit at the top level of the config
    #[serde(flatten)]
    pub dqn: DqnConfig,

    /// Write a row of train.csv every this many environment steps
    pub log_every: u64,
    /// Write the latent features of the current observation to latent.csv every this many
    /// environment steps (the paper's appendix H samples them every 10,000)
    #[serde(default = "default_latent_every")]
    pub latent_every: u64,
    /// Write a checkpoint (and the state to resume from) every this many environment steps; also
    /// at the end and at Ctrl-C
    pub checkpoint_every: u64,
    /// Keep the replay memory with the newest checkpoint, so that a resumed run continues exactly
    pub save_replay: bool,
    /// End the run, with a checkpoint, once its conv stack has been dead this many environment
    /// steps: no minibatch in them had a conv feature above zero, so no gradient reached the conv
    /// layers and the Q-values did not depend on the screen (0: never, the paper's protocol); with
    /// --resume it may change
    #[serde(default)]
    pub stop_dead_after: u64,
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
            noise: Noise::default(),
            shots: 0,
            total_steps: match game {
                Game::Pong => 1_000_000,
                Game::Breakout => 2_500_000,
            },
            dqn: DqnConfig::default(),
            log_every: 1_000,
            latent_every: default_latent_every(),
            checkpoint_every: 50_000,
            save_replay: true,
            stop_dead_after: 0,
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

    /// How the circuit's <Z> are read in this run.
    pub fn measurement(&self) -> Measurement {
        Measurement { noise: self.noise, shots: (self.shots > 0).then_some(self.shots as usize) }
    }

    /// What the run's figures are grouped by besides its game: the preset, and the noise and
    /// shots its circuit was read with where not exact (`q-baseline --noise 0.001,0.01,0.0003,0.01
    /// --shots 1000`), as such a run is not one more seed of the exact preset.
    pub fn setting(&self) -> String {
        let measurement = self.measurement();
        match measurement.is_exact() {
            true => self.preset.clone(),
            false => format!("{} {}", self.preset, crate::eval::measurement_flags(&measurement)),
        }
    }

    pub fn update_config(&self) -> UpdateConfig {
        self.dqn.update_config()
    }

    pub fn epsilon(&self) -> EpsilonSchedule {
        self.dqn.epsilon()
    }

    pub fn preprocessing(&self) -> Preprocessing {
        Preprocessing::default()
    }

    /// Range checks, each naming the key.
    pub fn validate(&self) -> Result<()> {
        self.model_config().validate().map_err(|e| anyhow::anyhow!("{e}"))?;
        self.dqn.validate()?;
        self.noise.validate()?;
        if !self.measurement().is_exact() && self.model != ModelKind::Hybrid {
            bail!("noise and shots act on the circuit: a {} model has none", self.model.name());
        }
        let positive = [
            ("total_steps", self.total_steps),
            ("log_every", self.log_every),
            ("latent_every", self.latent_every),
            ("checkpoint_every", self.checkpoint_every),
        ];
        for (key, value) in positive {
            if value == 0 {
                bail!("{key} must be positive, got 0");
            }
        }
        Ok(())
    }

    /// The resolved config as TOML, as the run folder keeps it.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("the config serialises")
    }

    pub fn from_toml(text: &str) -> Result<Self> {
        let table = layer_from_toml(text, "the config")?;
        from_table(&table)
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

/// What a config key means, from the doc of its field: `batch_size`, `lr.post`, `adam.beta1`.
pub fn key_doc(key: &str) -> Option<&'static str> {
    match key.split_once('.') {
        Some(("lr", group)) => LearningRates::get_field_docs(group).ok(),
        Some(("adam", name)) => AdamConfig::get_field_docs(name).ok(),
        Some(("noise", name)) => Noise::get_field_docs(name).ok(),
        Some(_) => None,
        None => TrainConfig::get_field_docs(key).or_else(|_| DqnConfig::get_field_docs(key)).ok(),
    }
}

/// Every key of the config with its value in `config`, dotted (`lr.post`), in the file's order.
pub fn keys(config: &TrainConfig) -> Vec<(String, Value)> {
    fn walk(table: &Table, prefix: &str, out: &mut Vec<(String, Value)>) {
        for (key, value) in table {
            match value {
                Value::Table(inner) => walk(inner, &format!("{prefix}{key}."), out),
                value => out.push((format!("{prefix}{key}"), value.clone())),
            }
        }
    }
    let mut out = Vec::new();
    walk(&Table::try_from(config).expect("a config serialises"), "", &mut out);
    out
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
    text.parse::<Table>().map_err(|e| toml_error(text, &e)).with_context(|| format!("{what} is not valid TOML"))
}

/// A TOML parse error as one line that names the line of `text` it points into.
pub fn toml_error(text: &str, error: &toml::de::Error) -> anyhow::Error {
    match error.span() {
        Some(span) => anyhow::anyhow!("line {}: {}", text[..span.start].matches('\n').count() + 1, error.message().trim()),
        None => anyhow::anyhow!("{}", error.message().trim()),
    }
}

/// Overrides `base` with every key of `layer`, descending into tables.
pub fn merge(base: &mut Table, layer: Table) {
    for (key, value) in layer {
        match (base.get_mut(&key), value) {
            (Some(Value::Table(inner)), Value::Table(over)) => merge(inner, over),
            (_, value) => {
                base.insert(key, value);
            }
        }
    }
}

/// The preset a run takes when neither `--preset` nor its config file names one.
pub const DEFAULT_PRESET: &str = "q-baseline";

/// Shorter names a flag also answers to, as (alias, key): `--steps` is `--total-steps`.
pub const KEY_ALIASES: &[(&str, &str)] = &[("steps", "total_steps")];

/// Builds a run's config: defaults, preset, optional TOML file, flag overrides (as TOML lines).
/// The game and the preset come from their flags or else from the file (a run's own config.toml
/// names both); where both name one they must agree.
pub fn resolve(game: Option<Game>, preset: Option<&str>, file: Option<&str>, flags: &Table) -> Result<TrainConfig> {
    let file = file.map(|text| layer_from_toml(text, "the config file")).transpose()?.unwrap_or_default();
    let game = chosen("game", game, &file, str::parse)?
        .context("--game is required (pong or breakout), or a config file that names it, or --resume a run")?;
    let preset = chosen("preset", preset.map(String::from), &file, |name| preset_overrides(name).map(|_| name.to_owned()))?
        .unwrap_or_else(|| DEFAULT_PRESET.into());
    let mut table = Table::try_from(TrainConfig::defaults(game)).expect("defaults serialise");
    table.insert("preset".into(), Value::String(preset.clone()));
    merge(&mut table, layer_from_toml(preset_overrides(&preset).map_err(anyhow::Error::msg)?, "the preset")?);
    merge(&mut table, file);
    merge(&mut table, flags.clone());
    from_table(&table)
}

/// The keys a preset sets, as TOML lines.
fn preset_overrides(name: &str) -> Result<&'static str, String> {
    PRESETS.iter().find(|(preset, _)| *preset == name).map(|(_, overrides)| *overrides).ok_or_else(|| {
        let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
        format!("unknown preset {name:?}; the presets are {}", names.join(", "))
    })
}

/// A choice that a flag and the config file may both make, and must then make alike.
fn chosen<T: PartialEq + std::fmt::Display>(
    key: &str,
    flag: Option<T>,
    file: &Table,
    parse: impl Fn(&str) -> Result<T, String>,
) -> Result<Option<T>> {
    let named = match file.get(key) {
        None => None,
        Some(Value::String(text)) => Some(parse(text).map_err(|e| anyhow::anyhow!("the config file's {key}: {e}"))?),
        Some(other) => bail!("the config file's {key} must be a string, got {other}"),
    };
    match (flag, named) {
        (Some(flag), Some(named)) if flag != named => bail!("the config file says {key} = \"{named}\" but --{key} is {flag}"),
        (flag, named) => Ok(flag.or(named)),
    }
}

/// A config from a table of keys: every key known, every value of the key's type and range.
fn from_table(table: &Table) -> Result<TrainConfig> {
    let known = Table::try_from(TrainConfig::defaults(Game::Pong)).expect("defaults serialise");
    check_keys(table, &known, "")?;
    let text = toml::to_string(table).expect("a table serialises");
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

/// Refuses a key the config does not have, suggesting the nearest one it does, and a value not of
/// its key's kind (the type check after this could not name a key of [`DqnConfig`]).
fn check_keys(table: &Table, known: &Table, prefix: &str) -> Result<()> {
    for (key, value) in table {
        let Some(expected) = known.get(key) else {
            let alias = KEY_ALIASES.iter().find(|(alias, _)| prefix.is_empty() && alias == key).map(|(_, key)| *key);
            let nearest =
                known.keys().map(String::as_str).min_by_key(|k| strsim::levenshtein(k, key)).filter(|k| strsim::levenshtein(k, key) <= 2);
            let hint = alias.or(nearest).map(|k| format!("; did you mean `{prefix}{k}`?")).unwrap_or_default();
            bail!("unknown key `{prefix}{key}`{hint} (`train --help` lists them all)");
        };
        let kind = match (expected, value) {
            (Value::Table(expected), Value::Table(inner)) => {
                check_keys(inner, expected, &format!("{prefix}{key}."))?;
                continue;
            }
            (Value::Integer(_), Value::Integer(v)) if *v >= 0 => continue,
            (Value::Float(_), Value::Float(_) | Value::Integer(_)) => continue,
            (Value::Boolean(_), Value::Boolean(_)) | (Value::String(_), Value::String(_)) => continue,
            (Value::Integer(_), _) => "a whole number >= 0",
            (Value::Float(_), _) => "a number",
            (Value::Boolean(_), _) => "true or false",
            (Value::String(_), _) => "a name in quotes",
            (Value::Table(_), _) => "a table of keys",
            (Value::Array(_) | Value::Datetime(_), _) => unreachable!("the config has no arrays or dates"),
        };
        bail!("{prefix}{key} must be {kind}, got {value}");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn flags(text: &str) -> Table {
        text.parse().unwrap()
    }

    #[test]
    fn presets_are_the_papers_table() {
        let q1f = resolve(Some(Game::Pong), Some("q-1f"), None, &Table::new()).unwrap();
        assert_eq!((q1f.dqn.lr.post, q1f.dqn.lr.conv1, q1f.dqn.reward_scale, q1f.qubits), (0.25, 2.5e-4, 100.0, 4));
        let c2 = resolve(Some(Game::Breakout), Some("c-2"), None, &Table::new()).unwrap();
        assert_eq!((c2.model, c2.qubits, c2.layers, c2.total_steps), (ModelKind::Classical, 6, 6, 2_500_000));
        assert_eq!(resolve(Some(Game::Pong), Some("mnih"), None, &Table::new()).unwrap().model, ModelKind::Mnih);
        for (name, _) in PRESETS {
            resolve(Some(Game::Pong), Some(name), None, &Table::new()).unwrap();
        }
    }

    #[test]
    fn layers_override_in_order_file_then_flags() {
        let file = "batch_size = 32\nlr.post = 0.01\n[adam]\nepsilon = 1e-8\n";
        let config = resolve(Some(Game::Pong), Some("q-1a"), Some(file), &flags("batch_size = 16")).unwrap();
        assert_eq!((config.dqn.batch_size, config.dqn.lr.post, config.dqn.adam.epsilon, config.dqn.adam.beta1), (16, 0.01, 1e-8, 0.9));
    }

    #[test]
    fn bad_keys_and_values_are_named() {
        let err = |file: &str| resolve(Some(Game::Pong), Some("q-baseline"), Some(file), &Table::new()).unwrap_err().to_string();
        assert_eq!(err("batch_sise = 3"), "unknown key `batch_sise`; did you mean `batch_size`? (`train --help` lists them all)");
        assert!(err("[adam]\nbeta3 = 0.5").starts_with("unknown key `adam.beta3`; did you mean `adam.beta1`?"));
        assert_eq!(err("total_steps = -5"), "total_steps must be a whole number >= 0, got -5");
        assert_eq!(err("lr.pqc = -1.0"), "lr.pqc must be a number >= 0 (0 freezes the group), got -1");
        assert_eq!(err("batch_size = -5"), "batch_size must be a whole number >= 0, got -5");
        assert_eq!(err("gamma = \"high\""), "gamma must be a number, got \"high\"");
        assert_eq!(err("qubits = 0"), "circuit: qubits must be between 1 and 12, got 0");
        assert!(err("gamma = 1.5").contains("gamma must be between 0 and 1"));
        assert_eq!(err("game = \"breakout\""), "the config file says game = \"breakout\" but --game is pong");
        assert_eq!(err("game = \"tennis\""), "the config file's game: unknown game \"tennis\": use pong or breakout");
        assert_eq!(err("preset = \"c-baseline\""), "the config file says preset = \"c-baseline\" but --preset is q-baseline");
        let unknown = resolve(Some(Game::Pong), Some("q-9"), None, &Table::new()).unwrap_err().to_string();
        assert!(unknown.contains("unknown preset \"q-9\""));
    }

    #[test]
    fn a_config_file_may_name_the_game_and_the_preset() {
        let named = resolve(None, None, Some("game = \"breakout\"\npreset = \"c-baseline\""), &Table::new()).unwrap();
        assert_eq!((named.game, named.preset.as_str(), named.model), (Game::Breakout, "c-baseline", ModelKind::Classical));
        let run = resolve(Some(Game::Pong), Some("q-1f"), None, &flags("seed = 7")).unwrap();
        assert_eq!(resolve(None, None, Some(&run.to_toml()), &Table::new()).unwrap(), run, "a run's own config.toml is the run");
        let unnamed = resolve(None, None, Some("seed = 2"), &Table::new()).unwrap_err().to_string();
        assert!(unnamed.starts_with("--game is required"), "{unnamed}");
        assert_eq!(resolve(Some(Game::Pong), None, None, &Table::new()).unwrap().preset, DEFAULT_PRESET);
        // In any case, as --game takes it.
        assert_eq!(resolve(None, None, Some("game = \"Breakout\""), &Table::new()).unwrap().game, Game::Breakout);
        let unknown = resolve(None, None, Some("game = \"tetris\""), &Table::new()).unwrap_err();
        assert!(format!("{unknown:#}").contains("unknown game \"tetris\": use pong or breakout"), "{unknown:#}");
    }

    #[test]
    fn the_resolved_config_round_trips_through_toml() {
        let config = resolve(Some(Game::Breakout), Some("q-2c"), None, &Table::new()).unwrap();
        assert_eq!(TrainConfig::from_toml(&config.to_toml()).unwrap(), config);
    }
}
