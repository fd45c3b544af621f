//! The three Q-networks of the paper, built from a [`ModelConfig`].
//!
//! Every model starts with the same convolutional stack (Mnih et al. 2015) on an 84x84x4 byte
//! observation scaled by 1/255: 32 filters 8x8 stride 4, 64 filters 4x4 stride 2, 64 filters 3x3
//! stride 1, each with ReLU, flattened in NHWC order to 3136 features. Then:
//!
//! - `hybrid`: `pre` Linear(3136 -> nL) -> PQC(n qubits, L layers) -> `post` Linear(n -> actions);
//! - `classical` (the paper's reference): `pre` Linear(3136 -> nL) -> `hidden` Linear(nL -> 512),
//!   ReLU -> `post` Linear(512 -> actions);
//! - `mnih` (no bottleneck): `hidden` Linear(3136 -> 512), ReLU -> `post` Linear(512 -> actions).
//!
//! The `pre` layer's outputs, the latent features, are linear by default; `tanh-pi` bounds them
//! to (-pi, pi) as the paper's ablation does.

use crate::circuit::{Circuit, CircuitError};
use crate::layers::{
    relu_backward, relu_forward, tanh_pi_backward, tanh_pi_forward, CircuitGradient, Conv2d, ConvInput, Linear, Param, PqcLayer,
};
use crate::noise::{Measurement, NoiseError};
use crate::observation::{FRAME_SIDE, OBS_LEN, STACK};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

/// Width of the classical models' hidden layer.
pub const HIDDEN: usize = 512;

/// The greedy action of one row of Q-values, ties to the lowest index.
pub fn greedy(q: &[f32]) -> usize {
    q.iter().enumerate().fold(0, |best, (a, &v)| if v > q[best] { a } else { best })
}

/// With probability `epsilon` a uniformly random action, otherwise None (act greedily): one
/// mechanism for training, evaluation, recording and the page's live play, drawing the same
/// numbers in the same order.
pub fn explore(rng: &mut Rng, epsilon: f64) -> Option<usize> {
    (rng.uniform() < epsilon).then(|| rng.below(crate::atari::ACTIONS.len()))
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ModelKind {
    Hybrid,
    Classical,
    Mnih,
}

impl ModelKind {
    pub fn name(self) -> &'static str {
        match self {
            ModelKind::Hybrid => "hybrid",
            ModelKind::Classical => "classical",
            ModelKind::Mnih => "mnih",
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum LatentActivation {
    #[default]
    Linear,
    TanhPi,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    pub kind: ModelKind,
    /// n: qubits of the circuit (hybrid), or with `layers` the bottleneck width nL (classical).
    pub qubits: usize,
    /// L: layers of the circuit.
    pub layers: usize,
    pub actions: usize,
    #[serde(default)]
    pub latent_activation: LatentActivation,
    #[serde(default)]
    pub circuit_gradient: CircuitGradient,
}

impl ModelConfig {
    pub fn hybrid(qubits: usize, layers: usize, actions: usize) -> Self {
        Self::of(ModelKind::Hybrid, qubits, layers, actions)
    }
    pub fn classical(qubits: usize, layers: usize, actions: usize) -> Self {
        Self::of(ModelKind::Classical, qubits, layers, actions)
    }
    pub fn mnih(actions: usize) -> Self {
        Self::of(ModelKind::Mnih, 4, 4, actions)
    }
    fn of(kind: ModelKind, qubits: usize, layers: usize, actions: usize) -> Self {
        Self { kind, qubits, layers, actions, latent_activation: LatentActivation::Linear, circuit_gradient: CircuitGradient::Adjoint }
    }
    /// One line naming the architecture, e.g. `hybrid n=4 L=4 actions=3`.
    pub fn describe(&self) -> String {
        format!("{} n={} L={} actions={}", self.kind.name(), self.qubits, self.layers, self.actions)
    }
    pub fn latent_features(&self) -> usize {
        self.qubits * self.layers
    }
    pub fn validate(&self) -> Result<(), ModelError> {
        if self.actions == 0 || self.actions > 18 {
            return Err(ModelError::Config(format!("actions must be between 1 and 18, got {}", self.actions)));
        }
        Circuit::new(self.qubits, self.layers)?; // the same ranges bound the bottleneck
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ModelError {
    #[error("invalid model config: {0}")]
    Config(String),
    #[error("circuit: {0}")]
    Circuit(#[from] CircuitError),
    #[error("{0}")]
    Noise(NoiseError),
    #[error("observation batch has {got} bytes, expected {expected} ({batch} x 84 x 84 x 4)")]
    Observation { expected: usize, got: usize, batch: usize },
}

impl From<NoiseError> for ModelError {
    /// A circuit error stays one, whichever simulator met it.
    fn from(e: NoiseError) -> Self {
        match e {
            NoiseError::Circuit(e) => ModelError::Circuit(e),
            e => ModelError::Noise(e),
        }
    }
}

// A model holds one head, so the variants' sizes cost nothing worth a Box.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone)]
enum Head {
    Hybrid { pre: Linear, pqc: PqcLayer, post: Linear },
    Classical { pre: Linear, hidden: Linear, post: Linear },
    Mnih { hidden: Linear, post: Linear },
}

impl Head {
    /// The head on conv features `[batch, 3136]`: its latent features (none for `mnih`), the
    /// layer between (⟨Z⟩ or the hidden ReLUs) and the Q-values, into the given buffers.
    fn forward(
        &mut self,
        features: &[f32],
        batch: usize,
        tanh: bool,
        latent: &mut Vec<f32>,
        middle: &mut Vec<f32>,
        q: &mut Vec<f32>,
    ) -> Result<(), ModelError> {
        match self {
            Head::Hybrid { pre, pqc, post } => {
                pre.forward(features, batch, latent);
                if tanh {
                    tanh_pi_forward(latent);
                }
                pqc.forward(latent, batch, middle)?;
                post.forward(middle, batch, q);
            }
            Head::Classical { pre, hidden, post } => {
                pre.forward(features, batch, latent);
                if tanh {
                    tanh_pi_forward(latent);
                }
                hidden.forward(latent, batch, middle);
                relu_forward(middle);
                post.forward(middle, batch, q);
            }
            Head::Mnih { hidden, post } => {
                latent.clear();
                hidden.forward(features, batch, middle);
                relu_forward(middle);
                post.forward(middle, batch, q);
            }
        }
        Ok(())
    }
}

pub(crate) fn check_observations(observations: &[u8], batch: usize) -> Result<(), ModelError> {
    if observations.len() == batch * OBS_LEN {
        Ok(())
    } else {
        Err(ModelError::Observation { expected: batch * OBS_LEN, got: observations.len(), batch })
    }
}

/// One conv layer's output: `values` is `[batch, height, width, channels]` (NHWC, as the layers compute it).
#[derive(Debug, Clone, Copy)]
pub struct ConvActivations<'a> {
    pub name: &'static str,
    pub height: usize,
    pub width: usize,
    pub channels: usize,
    pub values: &'a [f32],
}

impl ConvActivations<'_> {
    /// Values per sample.
    pub fn len(&self) -> usize {
        self.height * self.width * self.channels
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `b`'s values.
    pub fn sample(&self, b: usize) -> &[f32] {
        &self.values[b * self.len()..(b + 1) * self.len()]
    }
}

/// A Q-network with its activations of the last forward pass (what backward and the playground read).
#[derive(Debug, Clone)]
pub struct QNetwork {
    config: ModelConfig,
    conv1: Conv2d,
    conv2: Conv2d,
    conv3: Conv2d,
    head: Head,
    batch: usize,
    a1: Vec<f32>,
    a2: Vec<f32>,
    a3: Vec<f32>,
    latent: Vec<f32>,
    /// <Z_i> (hybrid) or the ReLU hidden layer (classical, mnih).
    middle: Vec<f32>,
    q: Vec<f32>,
    g1: Vec<f32>,
    g2: Vec<f32>,
    g3: Vec<f32>,
    g_latent: Vec<f32>,
    g_middle: Vec<f32>,
}

impl QNetwork {
    /// A freshly initialised network: Glorot-uniform kernels, zero biases, theta ~ N(0, (0.01 pi)^2),
    /// all drawn from `seed`.
    pub fn new(config: ModelConfig, seed: u64) -> Result<Self, ModelError> {
        config.validate()?;
        let rng = &mut Rng::stream(seed, "weights");
        let conv1 = Conv2d::new("conv1", (FRAME_SIDE, FRAME_SIDE, STACK), 32, 8, 4, rng);
        let conv2 = Conv2d::new("conv2", (conv1.out_h, conv1.out_w, 32), 64, 4, 2, rng);
        let conv3 = Conv2d::new("conv3", (conv2.out_h, conv2.out_w, 64), 64, 3, 1, rng);
        let flat = conv3.output_len();
        let (nl, actions) = (config.latent_features(), config.actions);
        let head = match config.kind {
            ModelKind::Hybrid => {
                let pre = Linear::new("pre", flat, nl, rng);
                let pqc = PqcLayer::new("pqc", Circuit::new(config.qubits, config.layers)?, config.circuit_gradient, rng);
                Head::Hybrid { pre, pqc, post: Linear::new("post", config.qubits, actions, rng) }
            }
            ModelKind::Classical => {
                let pre = Linear::new("pre", flat, nl, rng);
                let hidden = Linear::new("hidden", nl, HIDDEN, rng);
                Head::Classical { pre, hidden, post: Linear::new("post", HIDDEN, actions, rng) }
            }
            ModelKind::Mnih => {
                let hidden = Linear::new("hidden", flat, HIDDEN, rng);
                Head::Mnih { hidden, post: Linear::new("post", HIDDEN, actions, rng) }
            }
        };
        Ok(Self {
            config,
            conv1,
            conv2,
            conv3,
            head,
            batch: 0,
            a1: Vec::new(),
            a2: Vec::new(),
            a3: Vec::new(),
            latent: Vec::new(),
            middle: Vec::new(),
            q: Vec::new(),
            g1: Vec::new(),
            g2: Vec::new(),
            g3: Vec::new(),
            g_latent: Vec::new(),
            g_middle: Vec::new(),
        })
    }

    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Q-values `[batch, actions]` of a batch of observations `[batch, 84, 84, 4]`.
    pub fn forward(&mut self, observations: &[u8], batch: usize) -> Result<&[f32], ModelError> {
        check_observations(observations, batch)?;
        self.batch = batch;
        self.conv1.forward(ConvInput::Bytes(observations, 1.0 / 255.0), batch, &mut self.a1);
        relu_forward(&mut self.a1);
        self.conv2.forward(ConvInput::Floats(&self.a1), batch, &mut self.a2);
        relu_forward(&mut self.a2);
        self.conv3.forward(ConvInput::Floats(&self.a2), batch, &mut self.a3);
        relu_forward(&mut self.a3);
        let tanh = self.config.latent_activation == LatentActivation::TanhPi;
        self.head.forward(&self.a3, batch, tanh, &mut self.latent, &mut self.middle, &mut self.q)?;
        Ok(&self.q)
    }

    /// Q-values from given conv-stack features `[batch, 3136]` (what `pre` or `hidden` reads),
    /// for looking at the head alone, as the paper's Q-value surfaces do. It overwrites the
    /// head's activations: run `forward` again before a `backward`.
    pub fn forward_head(&mut self, features: &[f32], batch: usize) -> Result<Vec<f32>, ModelError> {
        let flat = self.conv3.output_len();
        if features.len() != batch * flat {
            return Err(ModelError::Config(format!("features batch has {} values, expected {batch} x {flat}", features.len())));
        }
        let tanh = self.config.latent_activation == LatentActivation::TanhPi;
        let (mut latent, mut middle, mut q) = (Vec::new(), Vec::new(), Vec::new());
        self.head.forward(features, batch, tanh, &mut latent, &mut middle, &mut q)?;
        Ok(q)
    }

    /// Each qubit's Bloch vector (`<X>`, `<Y>`, `<Z>`) for sample `b` of the last forward pass
    /// (hybrid only).
    pub fn bloch_vectors(&self, b: usize) -> Option<Vec<[f64; 3]>> {
        let Head::Hybrid { pqc, .. } = &self.head else { return None };
        let nl = self.config.latent_features();
        let angles: Vec<f64> = self.latent.get(b * nl..(b + 1) * nl)?.iter().map(|&x| x as f64).collect();
        pqc.bloch_vectors(&angles).ok()
    }

    /// Runs the circuit as `measurement` says (hybrid only: other models have no circuit),
    /// shots drawn from a generator seeded by `seed`.
    pub fn set_measurement(&mut self, measurement: Measurement, seed: u64) -> Result<(), ModelError> {
        match &mut self.head {
            Head::Hybrid { pqc, .. } => pqc.set_measurement(measurement, seed).map_err(ModelError::from),
            _ if measurement.is_exact() => Ok(()),
            _ => Err(ModelError::Config(format!("a {} model has no circuit to run under noise or shots", self.config.kind.name()))),
        }
    }

    /// Accumulates dLoss/d parameter into every `Param::grad`, given dLoss/dQ (`[batch, actions]`)
    /// for the batch of the last forward pass and its `observations` again (conv1's weight
    /// gradient reads them; the caller has them, so the network keeps no copy).
    pub fn backward(&mut self, observations: &[u8], grad_q: &[f32]) -> Result<(), ModelError> {
        check_observations(observations, self.batch)?;
        let tanh = self.config.latent_activation == LatentActivation::TanhPi;
        match &mut self.head {
            Head::Hybrid { pre, pqc, post } => {
                post.backward(grad_q, Some(&mut self.g_middle));
                pqc.backward(&self.g_middle, &mut self.g_latent)?;
                if tanh {
                    tanh_pi_backward(&self.latent, &mut self.g_latent);
                }
                pre.backward(&self.g_latent, Some(&mut self.g3));
            }
            Head::Classical { pre, hidden, post } => {
                post.backward(grad_q, Some(&mut self.g_middle));
                relu_backward(&self.middle, &mut self.g_middle);
                hidden.backward(&self.g_middle, Some(&mut self.g_latent));
                if tanh {
                    tanh_pi_backward(&self.latent, &mut self.g_latent);
                }
                pre.backward(&self.g_latent, Some(&mut self.g3));
            }
            Head::Mnih { hidden, post } => {
                post.backward(grad_q, Some(&mut self.g_middle));
                relu_backward(&self.middle, &mut self.g_middle);
                hidden.backward(&self.g_middle, Some(&mut self.g3));
            }
        }
        relu_backward(&self.a3, &mut self.g3);
        self.conv3.backward(ConvInput::Floats(&self.a2), &self.g3, Some(&mut self.g2));
        relu_backward(&self.a2, &mut self.g2);
        self.conv2.backward(ConvInput::Floats(&self.a1), &self.g2, Some(&mut self.g1));
        relu_backward(&self.a1, &mut self.g1);
        self.conv1.backward(ConvInput::Bytes(observations, 1.0 / 255.0), &self.g1, None);
        Ok(())
    }

    /// The last forward pass's latent features `[batch, nL]`: the circuit's encoding angles
    /// (hybrid) or the bottleneck (classical); empty for `mnih`.
    pub fn latent(&self) -> &[f32] {
        &self.latent
    }

    /// The last forward pass's qubit expectations <Z_i> `[batch, n]` (hybrid only).
    pub fn expectations(&self) -> Option<&[f64]> {
        match &self.head {
            Head::Hybrid { pqc, .. } => Some(pqc.last_output()),
            _ => None,
        }
    }

    /// The last forward pass's Q-values `[batch, actions]`.
    pub fn q_values(&self) -> &[f32] {
        &self.q
    }

    /// The last forward pass's conv stack output `[batch, 3136]` (what `pre` reads).
    pub fn features(&self) -> &[f32] {
        &self.a3
    }

    /// The last forward pass's output of each conv layer after its ReLU, for looking inside the stack.
    pub fn conv_activations(&self) -> [ConvActivations<'_>; 3] {
        let layer =
            |name, conv: &Conv2d, values| ConvActivations { name, height: conv.out_h, width: conv.out_w, channels: conv.out_c, values };
        [layer("conv1", &self.conv1, &self.a1[..]), layer("conv2", &self.conv2, &self.a2[..]), layer("conv3", &self.conv3, &self.a3[..])]
    }

    /// The conv stack's layers, by name.
    pub fn conv_layers(&self) -> [(&'static str, &Conv2d); 3] {
        [("conv1", &self.conv1), ("conv2", &self.conv2), ("conv3", &self.conv3)]
    }

    /// Floating-point operations of one sample's matrix products in a forward pass (2 per
    /// multiply-add; the circuit, which is no product, aside), and of those the first conv
    /// layer's, which alone passes no gradient on to an input.
    pub fn forward_product_flops(&self) -> (u64, u64) {
        let convs = self.conv_layers();
        let flops = |p: &Param| {
            let positions = convs.iter().find(|(name, _)| p.name == format!("{name}.weight")).map_or(1, |(_, c)| c.out_h * c.out_w);
            2 * (positions * p.value.len()) as u64
        };
        let all = self.params().into_iter().filter(|p| p.name.ends_with(".weight")).map(flops).sum();
        (all, flops(&self.conv1.weight))
    }

    pub fn batch(&self) -> usize {
        self.batch
    }

    /// The generator a hybrid model's shots are drawn from (see [`QNetwork::set_measurement`]).
    pub fn shots_rng(&self) -> Option<&Rng> {
        match &self.head {
            Head::Hybrid { pqc, .. } => Some(pqc.shots_rng()),
            _ => None,
        }
    }

    /// Whether a forward pass draws shots, so that one observation can give other Q-values each time.
    pub fn draws_shots(&self) -> bool {
        matches!(&self.head, Head::Hybrid { pqc, .. } if pqc.measurement().shots.is_some())
    }

    /// Draws a hybrid model's shots from `rng` on (nothing to do for a model without a circuit).
    pub fn set_shots_rng(&mut self, rng: Rng) {
        if let Head::Hybrid { pqc, .. } = &mut self.head {
            pqc.set_shots_rng(rng);
        }
    }

    /// The circuit of a hybrid model.
    pub fn circuit(&self) -> Option<&Circuit> {
        match &self.head {
            Head::Hybrid { pqc, .. } => Some(&pqc.circuit),
            _ => None,
        }
    }

    /// The circuit's variational angles θ of a hybrid model (in the circuit's order).
    pub fn circuit_theta(&self) -> Option<&[f32]> {
        match &self.head {
            Head::Hybrid { pqc, .. } => Some(&pqc.theta.value),
            _ => None,
        }
    }

    /// Every trainable tensor, in a fixed order: conv1, conv2, conv3, then the head's.
    pub fn params(&self) -> Vec<&Param> {
        let mut p = vec![&self.conv1.weight, &self.conv1.bias, &self.conv2.weight, &self.conv2.bias, &self.conv3.weight, &self.conv3.bias];
        match &self.head {
            Head::Hybrid { pre, pqc, post } => p.extend([&pre.weight, &pre.bias, &pqc.theta, &post.weight, &post.bias]),
            Head::Classical { pre, hidden, post } => {
                p.extend([&pre.weight, &pre.bias, &hidden.weight, &hidden.bias, &post.weight, &post.bias])
            }
            Head::Mnih { hidden, post } => p.extend([&hidden.weight, &hidden.bias, &post.weight, &post.bias]),
        }
        p
    }

    pub fn params_mut(&mut self) -> Vec<&mut Param> {
        let mut p = vec![
            &mut self.conv1.weight,
            &mut self.conv1.bias,
            &mut self.conv2.weight,
            &mut self.conv2.bias,
            &mut self.conv3.weight,
            &mut self.conv3.bias,
        ];
        match &mut self.head {
            Head::Hybrid { pre, pqc, post } => p.extend([&mut pre.weight, &mut pre.bias, &mut pqc.theta, &mut post.weight, &mut post.bias]),
            Head::Classical { pre, hidden, post } => {
                p.extend([&mut pre.weight, &mut pre.bias, &mut hidden.weight, &mut hidden.bias, &mut post.weight, &mut post.bias])
            }
            Head::Mnih { hidden, post } => p.extend([&mut hidden.weight, &mut hidden.bias, &mut post.weight, &mut post.bias]),
        }
        p
    }

    pub fn parameter_count(&self) -> usize {
        self.params().iter().map(|p| p.value.len()).sum()
    }

    pub fn zero_grad(&mut self) {
        self.params_mut().into_iter().for_each(|p| p.grad.fill(0.0));
    }

    /// Copies every weight of `other` (same architecture) into this network: the target-network sync.
    pub fn copy_weights_from(&mut self, other: &QNetwork) {
        assert_eq!(self.config, other.config, "copy_weights_from: architectures differ");
        for (dst, src) in self.params_mut().into_iter().zip(other.params()) {
            dst.value.copy_from_slice(&src.value);
        }
    }
}
