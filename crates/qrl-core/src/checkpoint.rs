//! Checkpoints: one safetensors file of named f32 tensors (`conv1.weight` `[8, 8, 4, 32]`, ...,
//! in the layouts of `layers`) whose header metadata carries what the weights mean: the model
//! config, game, preprocessing, training step and seed, as JSON.
//!
//! Bytes in, bytes out: the trainer writes them to disk, the page gets them from a file picker.
//! Loading checks everything and says what is wrong; it never panics on any input.

use crate::model::{ModelConfig, QNetwork};
use crate::noise::Measurement;
use crate::observation::Preprocessing;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// The one metadata key of our checkpoints (one key, so that the header's bytes do not depend on
/// a hash map's order and the same weights always give the same file). Its value is JSON:
/// `{"format": "qrl-checkpoint", "version": 1, "info": {...}}`.
const METADATA_KEY: &str = "qrl.checkpoint";
const FORMAT_NAME: &str = "qrl-checkpoint";
pub const CHECKPOINT_VERSION: u32 = 1;

/// What a checkpoint says about its weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointInfo {
    pub model: ModelConfig,
    /// `pong` or `breakout`.
    pub game: String,
    pub preprocessing: Preprocessing,
    /// Environment steps trained.
    pub step: u64,
    pub seed: u64,
    /// How the circuit was read in training; absent for the paper's exact circuit.
    #[serde(default, skip_serializing_if = "Measurement::is_exact")]
    pub measurement: Measurement,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CheckpointError {
    #[error("not a readable checkpoint (truncated or corrupt safetensors): {0}")]
    Unreadable(String),
    #[error("a safetensors file, but not a checkpoint of this project (no \"{METADATA_KEY}\" metadata)")]
    NotOurs,
    #[error("checkpoint format version {found} is newer than this build reads (up to {CHECKPOINT_VERSION}); update the program")]
    FutureVersion { found: String },
    #[error("checkpoint metadata is invalid: {0}")]
    Info(String),
    #[error("tensor {0} is missing from the checkpoint")]
    MissingTensor(String),
    #[error("tensor {0} does not belong to this model (a checkpoint of another architecture?)")]
    UnexpectedTensor(String),
    #[error("tensor {name} has shape {found:?}, the model needs {expected:?}")]
    Shape { name: String, found: Vec<usize>, expected: Vec<usize> },
    #[error("tensor {name} is {found}, expected F32")]
    Dtype { name: String, found: String },
    #[error("tensor {name}[{index}] is {value}, not a finite number")]
    NonFinite { name: String, index: usize, value: f32 },
    #[error("checkpoint holds a {found} model, expected {expected}")]
    Architecture { found: String, expected: String },
    #[error("checkpoint is for {found}, expected {expected}")]
    Game { found: String, expected: String },
}

/// Serialises the network's weights and `info` (whose `model` must be the network's config).
pub fn save(net: &QNetwork, info: &CheckpointInfo) -> Vec<u8> {
    assert_eq!(&info.model, net.config(), "checkpoint info describes another model");
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> =
        net.params().iter().map(|p| (p.name.clone(), p.shape.clone(), p.value.iter().flat_map(|v| v.to_le_bytes()).collect())).collect();
    let views = bytes
        .iter()
        .map(|(name, shape, data)| (name.as_str(), TensorView::new(Dtype::F32, shape.clone(), data).expect("shape matches data")));
    let header = serde_json::json!({"format": FORMAT_NAME, "version": CHECKPOINT_VERSION, "info": info});
    let metadata = HashMap::from([(METADATA_KEY.to_string(), header.to_string())]);
    safetensors::serialize(views, Some(metadata)).expect("serialising tensors in memory cannot fail")
}

/// Reads the metadata alone (cheap: the header).
pub fn read_info(bytes: &[u8]) -> Result<CheckpointInfo, CheckpointError> {
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Unreadable(e.to_string()))?;
    let json = metadata.metadata().as_ref().and_then(|m| m.get(METADATA_KEY)).ok_or(CheckpointError::NotOurs)?;
    let header: serde_json::Value = serde_json::from_str(json).map_err(|e| CheckpointError::Info(e.to_string()))?;
    if header["format"] != FORMAT_NAME {
        return Err(CheckpointError::NotOurs);
    }
    match header["version"].as_u64() {
        Some(v) if v <= CHECKPOINT_VERSION as u64 => {}
        _ => return Err(CheckpointError::FutureVersion { found: header["version"].to_string() }),
    }
    let info: CheckpointInfo = serde_json::from_value(header["info"].clone()).map_err(|e| CheckpointError::Info(e.to_string()))?;
    info.model.validate().map_err(|e| CheckpointError::Info(e.to_string()))?;
    Ok(info)
}

/// Loads a checkpoint into a new network.
pub fn load(bytes: &[u8]) -> Result<(QNetwork, CheckpointInfo), CheckpointError> {
    let info = read_info(bytes)?;
    let tensors = SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Unreadable(e.to_string()))?;
    let mut net = QNetwork::new(info.model.clone(), 0).map_err(|e| CheckpointError::Info(e.to_string()))?;
    let mut names: Vec<&str> = tensors.names();
    for p in net.params_mut() {
        let view = tensors.tensor(&p.name).map_err(|_| CheckpointError::MissingTensor(p.name.clone()))?;
        if view.dtype() != Dtype::F32 {
            return Err(CheckpointError::Dtype { name: p.name.clone(), found: format!("{:?}", view.dtype()) });
        }
        if view.shape() != p.shape.as_slice() {
            return Err(CheckpointError::Shape { name: p.name.clone(), found: view.shape().to_vec(), expected: p.shape.clone() });
        }
        for (index, (v, chunk)) in p.value.iter_mut().zip(view.data().chunks_exact(4)).enumerate() {
            *v = f32::from_le_bytes([chunk[0], chunk[1], chunk[2], chunk[3]]);
            if !v.is_finite() {
                return Err(CheckpointError::NonFinite { name: p.name.clone(), index, value: *v });
            }
        }
        names.retain(|n| *n != p.name);
    }
    if let Some(extra) = names.first() {
        return Err(CheckpointError::UnexpectedTensor(extra.to_string()));
    }
    Ok((net, info))
}

/// Loads a checkpoint that must hold the given architecture and game (resuming, evaluating).
pub fn load_expecting(bytes: &[u8], model: &ModelConfig, game: &str) -> Result<(QNetwork, CheckpointInfo), CheckpointError> {
    let info = read_info(bytes)?;
    if &info.model != model {
        return Err(CheckpointError::Architecture { found: info.model.describe(), expected: model.describe() });
    }
    if info.game != game {
        return Err(CheckpointError::Game { found: info.game, expected: game.to_string() });
    }
    load(bytes)
}
