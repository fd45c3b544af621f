//! The layers of the Q-networks, each with its forward and backward pass side by side.
//!
//! Activations are row-major f32 batches: a conv layer's are `[batch, height, width, channels]`
//! (NHWC, the authors' TensorFlow layout, so that flattening gives their feature order), a dense
//! layer's `[batch, features]`. Kernels are stored as TensorFlow stores them: a conv kernel as
//! `[kh, kw, in, out]`, a dense kernel as `[in, out]`. Forward keeps what backward needs in buffers
//! that live as long as the layer, so a training step allocates nothing once warm.
//! Backward accumulates parameter gradients into `Param::grad` (zeroed by the caller per step).

use crate::circuit::{Circuit, Workspace};
use crate::linalg::{gemm, Operand};
use crate::rng::Rng;

/// A named trainable tensor with its gradient. The name's first part (`conv1` of `conv1.weight`)
/// is the learning-rate group.
#[derive(Debug, Clone, PartialEq)]
pub struct Param {
    pub name: String,
    pub shape: Vec<usize>,
    pub value: Vec<f32>,
    pub grad: Vec<f32>,
}

impl Param {
    fn new(name: String, shape: Vec<usize>, value: Vec<f32>) -> Self {
        debug_assert_eq!(shape.iter().product::<usize>(), value.len());
        let grad = vec![0.0; value.len()];
        Self { name, shape, value, grad }
    }
    pub fn zeros(name: String, shape: Vec<usize>) -> Self {
        let len = shape.iter().product();
        Self::new(name, shape, vec![0.0; len])
    }
    /// Glorot (Xavier) uniform, Keras' default kernel initialiser: U(-l, l), l = sqrt(6 / (fan_in + fan_out)).
    pub fn glorot_uniform(name: String, shape: Vec<usize>, fan_in: usize, fan_out: usize, rng: &mut Rng) -> Self {
        let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
        let len = shape.iter().product();
        Self::new(name, shape, (0..len).map(|_| rng.range(-limit, limit) as f32).collect())
    }
    /// The learning-rate group: the name up to its first dot.
    pub fn group(&self) -> &str {
        self.name.split('.').next().unwrap_or(&self.name)
    }
}

/// A valid-padding 2-D convolution with stride, as one matrix product per batch (im2col).
#[derive(Debug, Clone)]
pub struct Conv2d {
    pub weight: Param,
    pub bias: Param,
    pub in_h: usize,
    pub in_w: usize,
    pub in_c: usize,
    pub kernel: usize,
    pub stride: usize,
    pub out_h: usize,
    pub out_w: usize,
    pub out_c: usize,
    /// The im2col matrix of the last input: `[batch * out_h * out_w, kernel * kernel * in_c]`,
    /// each row the receptive field of one output position in (ky, kx, c) order.
    cols: Vec<f32>,
    grad_cols: Vec<f32>,
    batch: usize,
}

impl Conv2d {
    #[allow(clippy::too_many_arguments)]
    pub fn new(name: &str, (in_h, in_w, in_c): (usize, usize, usize), out_c: usize, kernel: usize, stride: usize, rng: &mut Rng) -> Self {
        let out_h = (in_h - kernel) / stride + 1;
        let out_w = (in_w - kernel) / stride + 1;
        let fan_in = kernel * kernel * in_c;
        let fan_out = kernel * kernel * out_c;
        Self {
            weight: Param::glorot_uniform(format!("{name}.weight"), vec![kernel, kernel, in_c, out_c], fan_in, fan_out, rng),
            bias: Param::zeros(format!("{name}.bias"), vec![out_c]),
            in_h,
            in_w,
            in_c,
            kernel,
            stride,
            out_h,
            out_w,
            out_c,
            cols: Vec::new(),
            grad_cols: Vec::new(),
            batch: 0,
        }
    }

    pub fn output_len(&self) -> usize {
        self.out_h * self.out_w * self.out_c
    }
    fn patch_len(&self) -> usize {
        self.kernel * self.kernel * self.in_c
    }

    /// Fills `cols` from an NHWC input given as `read(offset, destination)`, so that the first
    /// layer can read bytes and scale them on the fly while later layers copy floats.
    fn im2col(&mut self, batch: usize, mut read: impl FnMut(usize, &mut [f32])) {
        let (k, s, c) = (self.kernel, self.stride, self.in_c);
        let patch = self.patch_len();
        let run = k * c; // one kernel row: k neighbouring pixels, contiguous in NHWC
        self.cols.resize(batch * self.out_h * self.out_w * patch, 0.0);
        self.batch = batch;
        let image = self.in_h * self.in_w * c;
        let mut row = 0;
        for n in 0..batch {
            for oy in 0..self.out_h {
                for ox in 0..self.out_w {
                    let dst = &mut self.cols[row * patch..(row + 1) * patch];
                    for ky in 0..k {
                        let src = n * image + ((oy * s + ky) * self.in_w + ox * s) * c;
                        read(src, &mut dst[ky * run..(ky + 1) * run]);
                    }
                    row += 1;
                }
            }
        }
    }

    /// out = conv(input) + bias, for `input` of floats.
    pub fn forward(&mut self, input: &[f32], batch: usize, out: &mut Vec<f32>) {
        debug_assert_eq!(input.len(), batch * self.in_h * self.in_w * self.in_c);
        self.im2col(batch, |src, dst| dst.copy_from_slice(&input[src..src + dst.len()]));
        self.product(out);
    }

    /// out = conv(input * scale) + bias, for `input` of bytes (the observation).
    pub fn forward_bytes(&mut self, input: &[u8], scale: f32, batch: usize, out: &mut Vec<f32>) {
        debug_assert_eq!(input.len(), batch * self.in_h * self.in_w * self.in_c);
        self.im2col(batch, |src, dst| {
            let len = dst.len();
            for (d, &x) in dst.iter_mut().zip(&input[src..src + len]) {
                *d = x as f32 * scale;
            }
        });
        self.product(out);
    }

    fn product(&self, out: &mut Vec<f32>) {
        let rows = self.batch * self.out_h * self.out_w;
        out.resize(rows * self.out_c, 0.0);
        for row in out.chunks_exact_mut(self.out_c) {
            row.copy_from_slice(&self.bias.value);
        }
        let cols = Operand::new(&self.cols, rows, self.patch_len());
        gemm(1.0, cols, Operand::new(&self.weight.value, self.patch_len(), self.out_c), 1.0, out);
    }

    /// Accumulates dW and db from `grad_out` (`[batch, out_h, out_w, out_c]`) and, when asked,
    /// writes dLoss/d input into `grad_input`.
    pub fn backward(&mut self, grad_out: &[f32], grad_input: Option<&mut Vec<f32>>) {
        let rows = self.batch * self.out_h * self.out_w;
        let patch = self.patch_len();
        let g = Operand::new(grad_out, rows, self.out_c);
        gemm(1.0, Operand::new(&self.cols, rows, patch).t(), g, 1.0, &mut self.weight.grad);
        for row in grad_out.chunks_exact(self.out_c) {
            for (b, x) in self.bias.grad.iter_mut().zip(row) {
                *b += x;
            }
        }
        let Some(grad_input) = grad_input else { return };
        self.grad_cols.resize(rows * patch, 0.0);
        gemm(1.0, g, Operand::new(&self.weight.value, patch, self.out_c).t(), 0.0, &mut self.grad_cols);
        // col2im: every patch entry adds back into the input pixel it was copied from.
        grad_input.clear();
        grad_input.resize(self.batch * self.in_h * self.in_w * self.in_c, 0.0);
        let (k, s, c) = (self.kernel, self.stride, self.in_c);
        let run = k * c;
        let image = self.in_h * self.in_w * c;
        let mut row = 0;
        for n in 0..self.batch {
            for oy in 0..self.out_h {
                for ox in 0..self.out_w {
                    let src = &self.grad_cols[row * patch..(row + 1) * patch];
                    for ky in 0..k {
                        let dst = n * image + ((oy * s + ky) * self.in_w + ox * s) * c;
                        for (d, x) in grad_input[dst..dst + run].iter_mut().zip(&src[ky * run..(ky + 1) * run]) {
                            *d += x;
                        }
                    }
                    row += 1;
                }
            }
        }
    }
}

/// y = x W + b.
#[derive(Debug, Clone)]
pub struct Linear {
    pub weight: Param,
    pub bias: Param,
    pub inputs: usize,
    pub outputs: usize,
    input: Vec<f32>,
    batch: usize,
}

impl Linear {
    pub fn new(name: &str, inputs: usize, outputs: usize, rng: &mut Rng) -> Self {
        Self {
            weight: Param::glorot_uniform(format!("{name}.weight"), vec![inputs, outputs], inputs, outputs, rng),
            bias: Param::zeros(format!("{name}.bias"), vec![outputs]),
            inputs,
            outputs,
            input: Vec::new(),
            batch: 0,
        }
    }

    pub fn forward(&mut self, input: &[f32], batch: usize, out: &mut Vec<f32>) {
        self.input.clear();
        self.input.extend_from_slice(input);
        self.batch = batch;
        out.resize(batch * self.outputs, 0.0);
        for row in out.chunks_exact_mut(self.outputs) {
            row.copy_from_slice(&self.bias.value);
        }
        let x = Operand::new(input, batch, self.inputs);
        gemm(1.0, x, Operand::new(&self.weight.value, self.inputs, self.outputs), 1.0, out);
    }

    pub fn backward(&mut self, grad_out: &[f32], grad_input: Option<&mut Vec<f32>>) {
        let g = Operand::new(grad_out, self.batch, self.outputs);
        gemm(1.0, Operand::new(&self.input, self.batch, self.inputs).t(), g, 1.0, &mut self.weight.grad);
        for row in grad_out.chunks_exact(self.outputs) {
            for (b, x) in self.bias.grad.iter_mut().zip(row) {
                *b += x;
            }
        }
        if let Some(grad_input) = grad_input {
            grad_input.resize(self.batch * self.inputs, 0.0);
            gemm(1.0, g, Operand::new(&self.weight.value, self.inputs, self.outputs).t(), 0.0, grad_input);
        }
    }
}

/// ReLU in place; its backward needs only the output (positive where the input was).
/// A comparison, not `f32::max`: it lets a NaN through for the training guards to see, and
/// compiles to a select in wasm instead of a call to `fmaxf`.
pub fn relu_forward(x: &mut [f32]) {
    x.iter_mut().for_each(|v| {
        if *v < 0.0 {
            *v = 0.0;
        }
    });
}

pub fn relu_backward(output: &[f32], grad: &mut [f32]) {
    for (g, &y) in grad.iter_mut().zip(output) {
        if y <= 0.0 {
            *g = 0.0;
        }
    }
}

/// pi * tanh(x) in place, the paper's bounded alternative for the latent features.
pub fn tanh_pi_forward(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = std::f32::consts::PI * v.tanh());
}

/// d/dx pi tanh(x) = pi (1 - tanh^2) = pi - y^2 / pi, from the output y.
pub fn tanh_pi_backward(output: &[f32], grad: &mut [f32]) {
    let pi = std::f32::consts::PI;
    for (g, &y) in grad.iter_mut().zip(output) {
        *g *= pi - y * y / pi;
    }
}

/// How the circuit layer computes its gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CircuitGradient {
    /// Exact, by the adjoint method (simulation only).
    #[default]
    Adjoint,
    /// Exact, by the parameter-shift rule (what hardware would need; slower).
    ParameterShift,
}

/// The PQC as a layer: inputs `[batch, n*L]` are the encoding angles, outputs `[batch, n]` the <Z_i>.
/// The simulation runs in f64; the layer converts at its edges.
#[derive(Debug, Clone)]
pub struct PqcLayer {
    pub theta: Param,
    pub circuit: Circuit,
    pub gradient: CircuitGradient,
    workspace: Workspace,
    input: Vec<f64>,
    output: Vec<f64>,
    grad_out: Vec<f64>,
    grad_theta: Vec<f64>,
    grad_input: Vec<f64>,
    batch: usize,
}

impl PqcLayer {
    /// theta ~ N(0, (0.01 pi)^2), as the paper initialises it.
    pub fn new(name: &str, circuit: Circuit, gradient: CircuitGradient, rng: &mut Rng) -> Self {
        let sigma = 0.01 * std::f64::consts::PI;
        let theta = (0..circuit.num_theta()).map(|_| (sigma * rng.normal()) as f32).collect();
        Self {
            theta: Param::new(format!("{name}.theta"), vec![circuit.num_theta()], theta),
            circuit,
            gradient,
            workspace: Workspace::default(),
            input: Vec::new(),
            output: Vec::new(),
            grad_out: Vec::new(),
            grad_theta: Vec::new(),
            grad_input: Vec::new(),
            batch: 0,
        }
    }

    fn theta_f64(&self) -> Vec<f64> {
        self.theta.value.iter().map(|&t| t as f64).collect()
    }

    /// Fails only on a non-finite input angle (a diverged network upstream).
    pub fn forward(&mut self, input: &[f32], batch: usize, out: &mut Vec<f32>) -> Result<(), crate::circuit::CircuitError> {
        self.batch = batch;
        self.input.clear();
        self.input.extend(input.iter().map(|&x| x as f64));
        self.output.resize(batch * self.circuit.qubits(), 0.0);
        let theta = self.theta_f64();
        self.circuit.forward(&mut self.workspace, &theta, &self.input, batch, &mut self.output)?;
        out.clear();
        out.extend(self.output.iter().map(|&z| z as f32));
        Ok(())
    }

    pub fn backward(&mut self, grad_out: &[f32], grad_input: &mut Vec<f32>) -> Result<(), crate::circuit::CircuitError> {
        self.grad_out.clear();
        self.grad_out.extend(grad_out.iter().map(|&g| g as f64));
        self.grad_theta.resize(self.circuit.num_theta(), 0.0);
        self.grad_input.resize(self.input.len(), 0.0);
        let theta = self.theta_f64();
        let backward = match self.gradient {
            CircuitGradient::Adjoint => Circuit::backward,
            CircuitGradient::ParameterShift => Circuit::backward_parameter_shift,
        };
        backward(
            &self.circuit,
            &mut self.workspace,
            &theta,
            &self.input,
            self.batch,
            &self.grad_out,
            &mut self.grad_theta,
            &mut self.grad_input,
        )?;
        for (g, &d) in self.theta.grad.iter_mut().zip(&self.grad_theta) {
            *g += d as f32;
        }
        grad_input.clear();
        grad_input.extend(self.grad_input.iter().map(|&g| g as f32));
        Ok(())
    }

    /// The last forward pass's expectations <Z_i>, `[batch, n]`, in f64 as simulated.
    pub fn last_output(&self) -> &[f64] {
        &self.output
    }
}
