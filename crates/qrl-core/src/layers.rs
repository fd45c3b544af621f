//! The layers of the Q-networks, each with its forward and backward pass side by side.
//!
//! Activations are row-major f32 batches: a conv layer's are `[batch, height, width, channels]`
//! (NHWC, the authors' TensorFlow layout, so that flattening gives their feature order), a dense
//! layer's `[batch, features]`. Kernels are stored as TensorFlow stores them: a conv kernel as
//! `[kh, kw, in, out]`, a dense kernel as `[in, out]`. Forward keeps what backward needs in buffers
//! that live as long as the layer, so a training step allocates nothing once warm.
//! Backward accumulates parameter gradients into `Param::grad` (zeroed by the caller per step).

use crate::circuit::{Circuit, Workspace};
use crate::linalg::{gemm, transpose, Operand};
use crate::noise::{DensityMatrix, Measurement, NoiseError};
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

/// A conv layer's input: the observation's bytes, scaled as they are read, or floats.
#[derive(Debug, Clone, Copy)]
pub enum ConvInput<'a> {
    Bytes(&'a [u8], f32),
    Floats(&'a [f32]),
}

impl ConvInput<'_> {
    fn len(&self) -> usize {
        match self {
            ConvInput::Bytes(x, _) => x.len(),
            ConvInput::Floats(x) => x.len(),
        }
    }
    /// Copies `dst.len()` values from `offset` into `dst`.
    fn read(&self, offset: usize, dst: &mut [f32]) {
        match *self {
            ConvInput::Bytes(x, scale) => {
                let len = dst.len();
                for (d, &v) in dst.iter_mut().zip(&x[offset..offset + len]) {
                    *d = v as f32 * scale;
                }
            }
            ConvInput::Floats(x) => dst.copy_from_slice(&x[offset..offset + dst.len()]),
        }
    }
}

/// A valid-padding 2-D convolution with stride, as matrix products (im2col) over a few samples at
/// a time: each piece's im2col rows stay in the cache from being written to being multiplied,
/// the pieces run on all cores ([`crate::parallel`]), and backward rebuilds the rows from the
/// input instead of keeping them (for conv1 at batch 64 they would be 26 MB, written and read
/// twice from memory per network and update).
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
    batch: usize,
    /// Backward's weight gradient of each piece, summed in piece order afterwards so that the sum
    /// does not depend on which thread took which piece.
    partial_grads: Vec<f32>,
    scratch: Vec<ConvScratch>,
}

/// One thread's buffers: a piece's im2col rows (each the receptive field of one output position
/// in (ky, kx, c) order) and their gradient.
#[derive(Debug, Clone, Default)]
struct ConvScratch {
    cols: Vec<f32>,
    grad_cols: Vec<f32>,
}

/// About this many bytes of im2col rows per piece: a piece's rows fit in a core's L2 cache.
const PIECE_BYTES: usize = 512 * 1024;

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
            batch: 0,
            partial_grads: Vec::new(),
            scratch: Vec::new(),
        }
    }

    pub fn output_len(&self) -> usize {
        self.out_h * self.out_w * self.out_c
    }
    fn input_len(&self) -> usize {
        self.in_h * self.in_w * self.in_c
    }
    fn patch_len(&self) -> usize {
        self.kernel * self.kernel * self.in_c
    }
    fn positions(&self) -> usize {
        self.out_h * self.out_w
    }
    /// Samples per piece.
    fn piece(&self) -> usize {
        (PIECE_BYTES / (self.positions() * self.patch_len() * 4)).max(1)
    }

    /// The matrix products (m, k, n) of one piece: the forward product, the weight gradient and
    /// the input gradient, as `linalg::gemm` gets them (`train bench gemm` times them).
    pub fn products(&self) -> [(&'static str, usize, usize, usize); 3] {
        let (rows, patch) = (self.piece() * self.positions(), self.patch_len());
        [("forward", rows, patch, self.out_c), ("weight_grad", patch, rows, self.out_c), ("input_grad", rows, self.out_c, patch)]
    }

    /// Fills `cols` with the im2col rows of samples `first..first + count` of `input`.
    fn im2col(&self, input: ConvInput, first: usize, count: usize, cols: &mut Vec<f32>) {
        let (k, s, c) = (self.kernel, self.stride, self.in_c);
        let patch = self.patch_len();
        let run = k * c; // one kernel row: k neighbouring pixels, contiguous in NHWC
        cols.resize(count * self.positions() * patch, 0.0);
        let mut rows = cols.chunks_exact_mut(patch);
        for n in first..first + count {
            for oy in 0..self.out_h {
                for ox in 0..self.out_w {
                    let dst = rows.next().expect("sized above");
                    for ky in 0..k {
                        let src = n * self.input_len() + ((oy * s + ky) * self.in_w + ox * s) * c;
                        input.read(src, &mut dst[ky * run..(ky + 1) * run]);
                    }
                }
            }
        }
    }

    /// col2im: adds every entry of `grad_cols` (rows of one piece) into the input position it
    /// was copied from; `grad_input` holds the piece's samples.
    fn col2im(&self, grad_cols: &[f32], grad_input: &mut [f32]) {
        let (k, s, c) = (self.kernel, self.stride, self.in_c);
        let run = k * c;
        let mut rows = grad_cols.chunks_exact(self.patch_len());
        for n in 0..grad_input.len() / self.input_len() {
            for oy in 0..self.out_h {
                for ox in 0..self.out_w {
                    let src = rows.next().expect("one row per output position");
                    for ky in 0..k {
                        let dst = n * self.input_len() + ((oy * s + ky) * self.in_w + ox * s) * c;
                        for (d, x) in grad_input[dst..dst + run].iter_mut().zip(&src[ky * run..(ky + 1) * run]) {
                            *d += x;
                        }
                    }
                }
            }
        }
    }

    /// out = conv(input) + bias, `[batch, out_h, out_w, out_c]`.
    pub fn forward(&mut self, input: ConvInput, batch: usize, out: &mut Vec<f32>) {
        assert_eq!(input.len(), batch * self.input_len(), "conv input has the wrong size");
        self.batch = batch;
        let (piece, per_sample, patch) = (self.piece(), self.output_len(), self.patch_len());
        out.resize(batch * per_sample, 0.0);
        let mut scratch = std::mem::take(&mut self.scratch);
        let this = &*self;
        crate::parallel::for_each(out.chunks_mut(piece * per_sample).enumerate(), &mut scratch, |(i, out), scratch| {
            let count = out.len() / per_sample;
            this.im2col(input, i * piece, count, &mut scratch.cols);
            for row in out.chunks_exact_mut(this.out_c) {
                row.copy_from_slice(&this.bias.value);
            }
            let cols = Operand::new(&scratch.cols, count * this.positions(), patch);
            gemm(1.0, cols, Operand::new(&this.weight.value, patch, this.out_c), 1.0, out);
        });
        self.scratch = scratch;
    }

    /// Accumulates dW and db from `grad_out` (`[batch, out_h, out_w, out_c]`) for the `input` of
    /// the last forward pass and, when asked, writes dLoss/d input into `grad_input`.
    pub fn backward(&mut self, input: ConvInput, grad_out: &[f32], grad_input: Option<&mut Vec<f32>>) {
        let (batch, piece, per_sample, patch) = (self.batch, self.piece(), self.output_len(), self.patch_len());
        assert_eq!(input.len(), batch * self.input_len(), "conv input has the wrong size");
        assert_eq!(grad_out.len(), batch * per_sample, "conv output gradient has the wrong size");
        let pieces = batch.div_ceil(piece);
        // Each piece's dW then db, summed in piece order afterwards.
        let partial_len = self.weight.value.len() + self.out_c;
        let mut partial_grads = std::mem::take(&mut self.partial_grads);
        partial_grads.resize(pieces * partial_len, 0.0);
        let grad_input_pieces: Vec<Option<&mut [f32]>> = match grad_input {
            Some(g) => {
                // Not zeroed here: each piece zeroes its own part, on its own thread.
                g.resize(batch * self.input_len(), 0.0);
                g.chunks_mut(piece * self.input_len()).map(Some).collect()
            }
            None => (0..pieces).map(|_| None).collect(),
        };
        // The input gradient multiplies by W^T: transposed once here rather than in every piece.
        let weight_t = transpose(&self.weight.value, patch, self.out_c);
        let items = partial_grads.chunks_mut(partial_len).zip(grad_out.chunks(piece * per_sample)).zip(grad_input_pieces).enumerate();
        let mut scratch = std::mem::take(&mut self.scratch);
        let this = &*self;
        crate::parallel::for_each(items, &mut scratch, |(i, ((partial, g), grad_input)), scratch| {
            let rows = g.len() / this.out_c;
            this.im2col(input, i * piece, rows / this.positions(), &mut scratch.cols);
            let (grad_weight, grad_bias) = partial.split_at_mut(this.weight.value.len());
            grad_bias.fill(0.0);
            for row in g.chunks_exact(this.out_c) {
                for (b, x) in grad_bias.iter_mut().zip(row) {
                    *b += x;
                }
            }
            let g = Operand::new(g, rows, this.out_c);
            gemm(1.0, Operand::new(&scratch.cols, rows, patch).t(), g, 0.0, grad_weight);
            if let Some(grad_input) = grad_input {
                scratch.grad_cols.resize(rows * patch, 0.0);
                gemm(1.0, g, Operand::new(&weight_t, this.out_c, patch), 0.0, &mut scratch.grad_cols);
                grad_input.fill(0.0);
                this.col2im(&scratch.grad_cols, grad_input);
            }
        });
        self.scratch = scratch;
        for partial in partial_grads.chunks_exact(partial_len) {
            let grads = self.weight.grad.iter_mut().chain(self.bias.grad.iter_mut());
            for (w, p) in grads.zip(partial) {
                *w += p;
            }
        }
        self.partial_grads = partial_grads;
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
    /// How ⟨Z⟩ is read: exact (the default), or under noise and from shots, then with gradients by
    /// parameter shift on the density matrix whatever `gradient` says.
    measurement: Measurement,
    /// Draws the shots: seeded, so a run under shots repeats.
    shots_rng: Rng,
    workspace: Workspace,
    input: Vec<f64>,
    output: Vec<f64>,
    grad_out: Vec<f64>,
    grad_theta: Vec<f64>,
    grad_input: Vec<f64>,
    batch: usize,
}

impl PqcLayer {
    /// theta as the paper initialises it ([`Circuit::initial_theta`]).
    pub fn new(name: &str, circuit: Circuit, gradient: CircuitGradient, rng: &mut Rng) -> Self {
        let theta = circuit.initial_theta(rng).into_iter().map(|t| t as f32).collect();
        Self {
            theta: Param::new(format!("{name}.theta"), vec![circuit.num_theta()], theta),
            circuit,
            gradient,
            measurement: Measurement::default(),
            shots_rng: Rng::seed(0),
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

    /// Reads ⟨Z⟩ as `measurement` says from now on, shots drawn from a generator seeded by `seed`.
    pub fn set_measurement(&mut self, measurement: Measurement, seed: u64) -> Result<(), NoiseError> {
        measurement.validate()?;
        self.measurement = measurement;
        self.shots_rng = Rng::stream(seed, "shots");
        Ok(())
    }

    /// The generator the shots are drawn from, as it stands: a resumed run goes on from it.
    pub fn shots_rng(&self) -> &Rng {
        &self.shots_rng
    }

    pub fn set_shots_rng(&mut self, rng: Rng) {
        self.shots_rng = rng;
    }

    pub fn measurement(&self) -> &Measurement {
        &self.measurement
    }

    /// Each qubit's Bloch vector for the given input angles (inside the sphere under noise).
    pub fn bloch_vectors(&self, inputs: &[f64]) -> Result<Vec<[f64; 3]>, NoiseError> {
        let theta = self.theta_f64();
        if self.measurement.noise.is_noiseless() {
            return Ok(self.circuit.bloch_vectors(&theta, inputs)?);
        }
        Ok(DensityMatrix::run(&self.circuit, &theta, inputs, 1, &self.measurement.noise)?.bloch_vectors(0))
    }

    /// Fails only on a non-finite input angle (a diverged network upstream).
    pub fn forward(&mut self, input: &[f32], batch: usize, out: &mut Vec<f32>) -> Result<(), NoiseError> {
        self.batch = batch;
        self.input.clear();
        self.input.extend(input.iter().map(|&x| x as f64));
        self.output.resize(batch * self.circuit.qubits(), 0.0);
        let theta = self.theta_f64();
        if self.measurement.is_exact() {
            self.circuit.forward(&mut self.workspace, &theta, &self.input, batch, &mut self.output)?;
        } else {
            self.measurement.forward(&self.circuit, &theta, &self.input, batch, &mut self.shots_rng, &mut self.output)?;
        }
        out.clear();
        out.extend(self.output.iter().map(|&z| z as f32));
        Ok(())
    }

    pub fn backward(&mut self, grad_out: &[f32], grad_input: &mut Vec<f32>) -> Result<(), NoiseError> {
        self.grad_out.clear();
        self.grad_out.extend(grad_out.iter().map(|&g| g as f64));
        self.grad_theta.resize(self.circuit.num_theta(), 0.0);
        self.grad_input.resize(self.input.len(), 0.0);
        let theta = self.theta_f64();
        if !self.measurement.is_exact() {
            let (circuit, m) = (&self.circuit, self.measurement);
            m.backward(
                circuit,
                &theta,
                &self.input,
                self.batch,
                &self.grad_out,
                &mut self.shots_rng,
                &mut self.grad_theta,
                &mut self.grad_input,
            )?;
            self.accumulate(grad_input);
            return Ok(());
        }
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
        self.accumulate(grad_input);
        Ok(())
    }

    /// Adds the circuit's gradients into theta's and hands the inputs' on.
    fn accumulate(&mut self, grad_input: &mut Vec<f32>) {
        for (g, &d) in self.theta.grad.iter_mut().zip(&self.grad_theta) {
            *g += d as f32;
        }
        grad_input.clear();
        grad_input.extend(self.grad_input.iter().map(|&g| g as f32));
    }

    /// The last forward pass's expectations <Z_i>, `[batch, n]`, in f64 as simulated.
    pub fn last_output(&self) -> &[f64] {
        &self.output
    }
}
