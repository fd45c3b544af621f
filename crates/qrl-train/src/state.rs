//! `state.safetensors`: all that a resumed run needs besides the weights and the replay memory,
//! as one type, [`RunState`], with symmetric [`RunState::encode`] and [`RunState::decode`].
//!
//! The file is safetensors: Adam's moments (`adam.m.NAME`, `adam.v.NAME`) and the target network
//! (`target.NAME`) as f32 tensors of each parameter's shape; the environment (`env.emulator`,
//! `env.previous_screen`, `env.screen`, `env.frame`) and the frame stack (`stack`) as u8 vectors;
//! and one metadata key, `qrl.trainer`, whose JSON holds the counters, the random generators,
//! Adam's step, the environment's lives, a CRC32 of the emulator bytes, the part of the next
//! `train.csv` row gathered so far and, under shots, the generators each network draws them from.
//!
//! Decoding checks every tensor's dtype, shape and values and every metadata field against the
//! run it is to continue, and the environment through [`EnvState::new`], before anything reaches
//! the emulator or the model: a damaged state is a [`StateError`] that names the tensor or field
//! and what was expected, never a panic and never a run that goes on from wrong numbers.

use qrl_atari::{EnvParts, EnvState, EnvStateError, Game};
use qrl_core::observation::{FrameStack, FRAME_LEN, STACK};
use qrl_core::rng::Rng;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, VecDeque};
use std::time::Instant;

/// The one metadata key of a state file.
const METADATA_KEY: &str = "qrl.trainer";
/// Episode returns kept for the running means.
pub const RECENT_RETURNS: usize = 100;

/// The counters of a run.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    pub step: u64,
    pub updates: u64,
    pub episodes: u64,
    pub episode_return: f64,
    pub episode_length: u64,
    /// The last 100 episode returns, newest last.
    pub recent_returns: VecDeque<f64>,
    /// Seconds spent in earlier sessions of this run.
    pub elapsed: f64,
    /// The env step of the first of the updates, up to the last one, whose minibatches had not
    /// one conv feature above zero; None when the last update saw one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub dead_since: Option<u64>,
}

impl Counters {
    pub fn mean_return(&self, last: usize) -> f64 {
        let n = self.recent_returns.len().min(last);
        if n == 0 {
            return f64::NAN;
        }
        self.recent_returns.iter().rev().take(n).sum::<f64>() / n as f64
    }

    /// The env step since which the conv stack has been dead, once that has lasted at least
    /// `steps` environment steps (never when `steps` is 0): what ends a run with `stop_dead_after`.
    pub fn dead_since_for(&self, steps: u64) -> Option<u64> {
        self.dead_since.filter(|&since| steps > 0 && self.step - since >= steps)
    }
}

/// Statistics of the updates since the last row of train.csv.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Interval {
    pub updates: u64,
    pub loss: f64,
    pub max_q: f64,
    pub latent_sum: f64,
    pub latent_count: usize,
    pub latent_min: f32,
    pub latent_max: f32,
    pub active_features: f64,
    /// Updates whose batch had not one conv feature above zero.
    pub dead_updates: u64,
    /// When this session began timing the interval, and at which step: for steps_per_s.
    #[serde(skip)]
    pub started: Option<Instant>,
    #[serde(skip)]
    pub start_step: u64,
}

/// What the metadata of a state file holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct StateMeta {
    counters: Counters,
    explore: Rng,
    sample: Rng,
    adam_step: u64,
    env_lives: i32,
    env_fresh: bool,
    emulator_crc32: u32,
    replay_saved: bool,
    /// Absent from checkpoints written before a run could stop between rows.
    #[serde(default)]
    interval: Interval,
    /// Only for a run under shots (absent from checkpoints written before they were kept).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    shots: Option<ShotsRngs>,
}

/// The generators the online and the target network draw their shots from, for a hybrid model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShotsRngs {
    pub online: Rng,
    pub target: Rng,
}

/// The run a state must belong to: its game, its model's parameters (names and shapes, in the
/// order of `QNetwork::params`) and the step of the checkpoint's weights.
#[derive(Debug, Clone, PartialEq)]
pub struct StateLayout {
    pub game: Game,
    pub params: Vec<(String, Vec<usize>)>,
    pub step: u64,
}

/// A run's state besides its weights and replay memory. The f32 vectors follow the order of
/// [`StateLayout::params`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunState {
    pub counters: Counters,
    pub interval: Interval,
    pub explore: Rng,
    pub sample: Rng,
    pub adam_step: u64,
    pub adam_m: Vec<Vec<f32>>,
    pub adam_v: Vec<Vec<f32>>,
    pub target: Vec<Vec<f32>>,
    pub env: EnvState,
    pub stack: FrameStack,
    /// Whether the run keeps its replay memory with its newest checkpoint.
    pub replay_saved: bool,
    /// None in a state written before they were kept: the resumed run then draws its shots afresh.
    pub shots: Option<ShotsRngs>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum StateError {
    #[error("not a readable state file (truncated or corrupt safetensors): {0}")]
    Unreadable(String),
    #[error("a safetensors file, but not a run's state (no \"{METADATA_KEY}\" metadata)")]
    NotOurs,
    #[error("its metadata is invalid: {0}")]
    Metadata(String),
    #[error("tensor {name} {problem}")]
    Tensor { name: String, problem: String },
    #[error("{name} {problem}")]
    Field { name: String, problem: String },
    #[error("tensor env.{0}")]
    Env(EnvStateError),
}

fn tensor_error(name: &str, problem: impl Into<String>) -> StateError {
    StateError::Tensor { name: name.to_string(), problem: problem.into() }
}

fn field_error(name: &str, problem: impl Into<String>) -> StateError {
    StateError::Field { name: name.to_string(), problem: problem.into() }
}

fn f32_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// The u8 tensors, each a vector.
const ENV_TENSORS: [&str; 4] = ["env.emulator", "env.previous_screen", "env.screen", "env.frame"];
const STACK_TENSOR: &str = "stack";

impl RunState {
    /// The state as the bytes of `state.safetensors`.
    pub fn encode(&self, layout: &StateLayout) -> Vec<u8> {
        assert_eq!(layout.params.len(), self.target.len(), "the layout describes another model");
        let env = self.env.parts();
        let meta = StateMeta {
            counters: self.counters.clone(),
            explore: self.explore.clone(),
            sample: self.sample.clone(),
            adam_step: self.adam_step,
            env_lives: env.lives,
            env_fresh: env.fresh,
            emulator_crc32: crc32fast::hash(&env.emulator),
            replay_saved: self.replay_saved,
            interval: self.interval.clone(),
            shots: self.shots.clone(),
        };
        let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
        for (i, (name, shape)) in layout.params.iter().enumerate() {
            tensors.push((format!("adam.m.{name}"), Dtype::F32, shape.clone(), f32_bytes(&self.adam_m[i])));
            tensors.push((format!("adam.v.{name}"), Dtype::F32, shape.clone(), f32_bytes(&self.adam_v[i])));
        }
        for ((name, shape), values) in layout.params.iter().zip(&self.target) {
            tensors.push((format!("target.{name}"), Dtype::F32, shape.clone(), f32_bytes(values)));
        }
        let u8s = [&env.emulator, &env.previous_screen, &env.screen, &env.frame];
        for (name, bytes) in ENV_TENSORS.into_iter().zip(u8s) {
            tensors.push((name.into(), Dtype::U8, vec![bytes.len()], bytes.to_vec()));
        }
        let stack = self.stack.frames().concat();
        tensors.push((STACK_TENSOR.into(), Dtype::U8, vec![stack.len()], stack));
        let views = tensors.iter().map(|(n, d, s, b)| (n.as_str(), TensorView::new(*d, s.clone(), b).expect("sizes match")));
        let metadata = HashMap::from([(METADATA_KEY.to_string(), serde_json::to_string(&meta).expect("serialises"))]);
        safetensors::serialize(views, Some(metadata)).expect("in-memory serialisation")
    }

    /// Reads a state written by [`RunState::encode`] for the run `layout` describes, checking
    /// everything.
    pub fn decode(bytes: &[u8], layout: &StateLayout) -> Result<Self, StateError> {
        let tensors = SafeTensors::deserialize(bytes).map_err(|e| StateError::Unreadable(e.to_string()))?;
        let meta = read_meta(bytes)?;
        check_counters(&meta, layout.step)?;

        let mut unread: Vec<&str> = tensors.names();
        let mut view = |name: &str, dtype: Dtype| -> Result<TensorView<'_>, StateError> {
            let view = tensors.tensor(name).map_err(|_| tensor_error(name, "is missing"))?;
            if view.dtype() != dtype {
                return Err(tensor_error(name, format!("is {:?}, expected {dtype:?}", view.dtype())));
            }
            unread.retain(|n| *n != name);
            Ok(view)
        };
        let mut floats = |name: String, shape: &[usize], non_negative: bool| -> Result<Vec<f32>, StateError> {
            let view = view(&name, Dtype::F32)?;
            if view.shape() != shape {
                return Err(tensor_error(&name, format!("has shape {:?}, the model's parameter has {shape:?}", view.shape())));
            }
            let values: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
            if let Some(index) = values.iter().position(|v| !v.is_finite() || (non_negative && *v < 0.0)) {
                let expected = if non_negative { "a finite number of at least 0" } else { "a finite number" };
                return Err(tensor_error(&format!("{name}[{index}]"), format!("is {}, not {expected}", values[index])));
            }
            Ok(values)
        };
        let (mut adam_m, mut adam_v, mut target) = (Vec::new(), Vec::new(), Vec::new());
        for (name, shape) in &layout.params {
            adam_m.push(floats(format!("adam.m.{name}"), shape, false)?);
            // Adam's second moment is a running mean of squares.
            adam_v.push(floats(format!("adam.v.{name}"), shape, true)?);
            target.push(floats(format!("target.{name}"), shape, false)?);
        }
        let mut bytes_of = |name: &str| -> Result<Vec<u8>, StateError> {
            let view = view(name, Dtype::U8)?;
            if view.shape().len() != 1 {
                return Err(tensor_error(name, format!("has shape {:?}, expected a vector", view.shape())));
            }
            Ok(view.data().to_vec())
        };
        let [emulator, previous_screen, screen, frame] = ENV_TENSORS.map(&mut bytes_of);
        let stack = bytes_of(STACK_TENSOR)?;
        let emulator = emulator?;
        if crc32fast::hash(&emulator) != meta.emulator_crc32 {
            return Err(tensor_error("env.emulator", "is damaged: its CRC32 is not the one saved with it"));
        }
        if meta.env_fresh {
            return Err(field_error("env_fresh", "is true, but a run resets its game before its first step"));
        }
        let parts = EnvParts {
            game: layout.game,
            emulator,
            previous_screen: previous_screen?,
            screen: screen?,
            frame: frame?,
            lives: meta.env_lives,
            fresh: meta.env_fresh,
        };
        let env = EnvState::new(parts).map_err(|e| match e {
            EnvStateError::Lives { found, expected } => {
                field_error("env_lives", format!("is {found}, but the saved emulator has {expected}"))
            }
            e => StateError::Env(e),
        })?;
        if stack.len() != STACK * FRAME_LEN {
            return Err(tensor_error(
                STACK_TENSOR,
                format!("has {} bytes, expected {} ({STACK} frames of 84x84)", stack.len(), STACK * FRAME_LEN),
            ));
        }
        let stack = FrameStack::from_frames(stack.chunks(FRAME_LEN).map(<[u8]>::to_vec).collect()).expect("four frames of one size");
        // Every step pushes the environment's frame onto the stack, and every reset fills it with it.
        if stack.newest() != env.parts().frame {
            return Err(tensor_error(STACK_TENSOR, "does not end with env.frame: they come from different steps"));
        }
        if let Some(extra) = unread.first() {
            return Err(tensor_error(extra, "does not belong to a run of this model (a state of another architecture?)"));
        }
        Ok(Self {
            counters: meta.counters,
            interval: meta.interval,
            explore: meta.explore,
            sample: meta.sample,
            adam_step: meta.adam_step,
            adam_m,
            adam_v,
            target,
            env,
            stack,
            replay_saved: meta.replay_saved,
            shots: meta.shots,
        })
    }
}

/// The metadata of a state file.
fn read_meta(bytes: &[u8]) -> Result<StateMeta, StateError> {
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| StateError::Unreadable(e.to_string()))?;
    let json = header.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)).ok_or(StateError::NotOurs)?;
    serde_json::from_str(json).map_err(|e| StateError::Metadata(e.to_string()))
}

/// The counters of a state file alone, from its metadata, for what the sweep says of a run.
pub fn read_counters(bytes: &[u8]) -> Result<Counters, StateError> {
    Ok(read_meta(bytes)?.counters)
}

/// The counters against each other and the step of the weights: a step makes at most one update
/// and ends at most one episode.
fn check_counters(meta: &StateMeta, step: u64) -> Result<(), StateError> {
    let c = &meta.counters;
    let at_most = |name: &str, value: u64, limit: u64, what: &str| {
        if value <= limit {
            Ok(())
        } else {
            Err(field_error(name, format!("is {value}, more than {what} ({limit})")))
        }
    };
    let finite = |name: &str, value: f64| {
        if value.is_finite() {
            Ok(())
        } else {
            Err(field_error(name, format!("is {value}, not a finite number")))
        }
    };
    if c.step != step {
        return Err(field_error("counters.step", format!("is {}, but the checkpoint's weights are at step {step}", c.step)));
    }
    at_most("counters.updates", c.updates, c.step, "the steps taken")?;
    at_most("counters.episodes", c.episodes, c.step, "the steps taken")?;
    at_most("counters.episode_length", c.episode_length, c.step, "the steps taken")?;
    if let Some(since) = c.dead_since {
        at_most("counters.dead_since", since, c.step, "the steps taken")?;
    }
    let kept = c.recent_returns.len() as u64;
    at_most("counters.recent_returns' length", kept, c.episodes.min(RECENT_RETURNS as u64), "the episodes it can hold")?;
    finite("counters.episode_return", c.episode_return)?;
    if let Some(index) = c.recent_returns.iter().position(|r| !r.is_finite()) {
        finite(&format!("counters.recent_returns[{index}]"), c.recent_returns[index])?;
    }
    finite("counters.elapsed", c.elapsed)?;
    if c.elapsed < 0.0 {
        return Err(field_error("counters.elapsed", format!("is {}, a negative time", c.elapsed)));
    }
    at_most("adam_step", meta.adam_step, c.updates, "the run's updates")?;
    let i = &meta.interval;
    at_most("interval.updates", i.updates, c.updates, "the run's updates")?;
    at_most("interval.dead_updates", i.dead_updates, i.updates, "the interval's updates")?;
    for (name, value) in [("interval.loss", i.loss), ("interval.max_q", i.max_q), ("interval.latent_sum", i.latent_sum)] {
        finite(name, value)?;
    }
    if !(0.0..=i.updates as f64).contains(&i.active_features) {
        return Err(field_error("interval.active_features", format!("is {}, not a sum of {} shares", i.active_features, i.updates)));
    }
    if i.latent_count > 0 && !(i.latent_min.is_finite() && i.latent_max.is_finite() && i.latent_min <= i.latent_max) {
        return Err(field_error("interval.latent_min", format!("and latent_max are {} and {}, not a range", i.latent_min, i.latent_max)));
    }
    Ok(())
}

/// The layout of a two-tensor stand-in model of Pong at step 10: the `state` fuzz target's, so
/// that its inputs are small; a test keeps its seed in `fuzz/corpus/state` a state it accepts.
pub fn fuzz_layout() -> StateLayout {
    StateLayout { game: Game::Pong, params: vec![("w".into(), vec![2, 3]), ("b".into(), vec![3])], step: 10 }
}
