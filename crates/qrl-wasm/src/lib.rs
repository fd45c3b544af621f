//! `qrl-wasm`: the WebAssembly face of `qrl-core` for the playground page (`web/`).
//!
//! Nothing here computes: every function hands its arguments to the very code the native trainer
//! runs and returns the result in a shape JavaScript can draw. Every failure reaches JavaScript
//! as an exception whose message names the problem; nothing panics.

use qrl_core::model::{QNetwork, OBS_LEN};
use qrl_core::{checkpoint, circuit};
use wasm_bindgen::prelude::*;

fn to_js<T: serde::Serialize>(value: &T) -> Result<JsValue, JsError> {
    value.serialize(&serde_wasm_bindgen::Serializer::json_compatible()).map_err(|e| JsError::new(&e.to_string()))
}

/// The paper's parametrized quantum circuit of `qubits` qubits and `layers` layers.
#[wasm_bindgen]
pub struct Circuit {
    inner: circuit::Circuit,
}

#[wasm_bindgen]
impl Circuit {
    #[wasm_bindgen(constructor)]
    pub fn new(qubits: usize, layers: usize) -> Result<Circuit, JsError> {
        Ok(Circuit { inner: circuit::Circuit::new(qubits, layers)? })
    }

    #[wasm_bindgen(getter)]
    pub fn qubits(&self) -> usize {
        self.inner.qubits()
    }

    #[wasm_bindgen(getter)]
    pub fn layers(&self) -> usize {
        self.inner.layers()
    }

    /// 3n(L+1): the number of variational angles theta.
    #[wasm_bindgen(getter, js_name = numTheta)]
    pub fn num_theta(&self) -> usize {
        self.inner.num_theta()
    }

    /// nL: the number of encoded inputs.
    #[wasm_bindgen(getter, js_name = numInputs)]
    pub fn num_inputs(&self) -> usize {
        self.inner.num_inputs()
    }

    /// `{expectations, jacobian_theta, jacobian_inputs}` of one sample, as `train circuit eval` prints it.
    pub fn evaluate(&self, theta: &[f64], inputs: &[f64]) -> Result<JsValue, JsError> {
        to_js(&self.inner.jacobians(theta, inputs)?)
    }

    /// Each qubit's Bloch vector, flat: `[x0, y0, z0, x1, y1, z1, ...]`.
    pub fn bloch(&self, theta: &[f64], inputs: &[f64]) -> Result<Vec<f64>, JsError> {
        Ok(self.inner.bloch_vectors(theta, inputs)?.concat())
    }

    /// Every gate in the order the simulation applies it, with the diagram column to draw it in:
    /// `{column, gate: "rotation", axis, qubit, angle: {source, index}}` or `{column, gate: "cz", control, target}`.
    pub fn layout(&self) -> Result<JsValue, JsError> {
        to_js(&circuit::layout(&self.inner))
    }

    /// The text diagram `train circuit draw` prints.
    pub fn diagram(&self) -> String {
        circuit::draw(&self.inner)
    }
}

/// A Q-network loaded from checkpoint bytes, as the trainer wrote them.
#[wasm_bindgen]
pub struct Model {
    net: QNetwork,
    info: checkpoint::CheckpointInfo,
}

#[wasm_bindgen]
impl Model {
    /// Loads a checkpoint; a damaged or foreign file throws an Error that says what is wrong.
    #[wasm_bindgen(js_name = fromCheckpoint)]
    pub fn from_checkpoint(bytes: &[u8]) -> Result<Model, JsError> {
        let (net, info) = checkpoint::load(bytes)?;
        Ok(Model { net, info })
    }

    /// `{model: {kind, qubits, layers, actions, ...}, game, preprocessing, step, seed}`.
    #[wasm_bindgen(getter)]
    pub fn info(&self) -> Result<JsValue, JsError> {
        to_js(&self.info)
    }

    #[wasm_bindgen(getter, js_name = parameterCount)]
    pub fn parameter_count(&self) -> usize {
        self.net.parameter_count()
    }

    /// Q-values of one observation (`84 * 84 * 4` bytes, frames on the last axis, newest last).
    pub fn forward(&mut self, observation: &[u8]) -> Result<Vec<f32>, JsError> {
        if observation.len() != OBS_LEN {
            return Err(JsError::new(&format!("an observation has {OBS_LEN} bytes, got {}", observation.len())));
        }
        Ok(self.net.forward(observation, 1)?.to_vec())
    }

    /// The last forward pass's latent features (the circuit's encoding angles for a hybrid model).
    pub fn latent(&self) -> Vec<f32> {
        self.net.latent().to_vec()
    }

    /// The last forward pass's <Z_i> of every qubit (empty for a classical model).
    pub fn expectations(&self) -> Vec<f64> {
        self.net.expectations().map(<[f64]>::to_vec).unwrap_or_default()
    }

    /// The model as checkpoint bytes, loadable by `train eval` and by this page.
    pub fn checkpoint(&self) -> Vec<u8> {
        checkpoint::save(&self.net, &self.info)
    }
}
