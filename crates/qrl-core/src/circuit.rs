//! The paper's parametrized quantum circuit (PQC), simulated exactly on a state vector.
//!
//! n qubits in a line start in |0…0>. Each of the L layers is a variational block (RX, RY, RZ on
//! every qubit, each with its own angle theta), a ring of CZ gates, and an encoding block (RX(x) on
//! every qubit, x being the latent features of the layer before). A last variational block follows,
//! and the outputs are the expectations <Z_i>. Rotations are R_P(a) = exp(-i a P / 2), as in cirq.
//!
//! [`Circuit::gates`] is the single description of the circuit: the simulator runs it, and
//! [`crate::diagram`] draws it as text, lays it out for the browser and prints it as QASM, so they
//! cannot disagree.
//!
//! Gradients are exact, by the adjoint method: after the forward pass, the state |psi> and
//! |lambda> = O|psi> (O = sum_i g_i Z_i for the upstream gradient g) are walked back through the
//! inverse gates, and each rotation's derivative is Im <lambda| P |psi>. Memory is two state vectors
//! per sample, time a small multiple of the forward pass. The parameter-shift rule, which is what
//! quantum hardware would need, is here too as an independent check and as an option.
//!
//! Amplitudes are f64 and stored batch-innermost (`re[amplitude * batch + sample]`), so that every
//! gate is a loop over samples the compiler vectorises. Qubit i is bit i of the basis-state index.

use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

/// Largest circuits offered: 12 qubits is a 4096-amplitude state per sample.
pub const MAX_QUBITS: usize = 12;
pub const MAX_LAYERS: usize = 16;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CircuitError {
    #[error("qubits must be between 1 and {MAX_QUBITS}, got {0}")]
    Qubits(usize),
    #[error("layers must be between 1 and {MAX_LAYERS}, got {0}")]
    Layers(usize),
    #[error("{what} has length {got}, expected {expected}")]
    Length { what: &'static str, expected: usize, got: usize },
    #[error("{what}[{index}] is {value}, not a finite number")]
    NotFinite { what: &'static str, index: usize, value: f64 },
}

/// The Pauli axis a rotation turns about.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Axis {
    X,
    Y,
    Z,
}

/// Where a rotation takes its angle from: a trainable parameter or an encoded input.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "source", content = "index", rename_all = "lowercase")]
pub enum Angle {
    Theta(usize),
    Input(usize),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(tag = "gate", rename_all = "lowercase")]
pub enum Gate {
    Rotation { axis: Axis, qubit: usize, angle: Angle },
    Cz { control: usize, target: usize },
}

impl Gate {
    /// The lowest and highest qubit the gate touches (a CZ is drawn across the qubits between).
    pub fn span(&self) -> (usize, usize) {
        match *self {
            Gate::Rotation { qubit, .. } => (qubit, qubit),
            Gate::Cz { control, target } => (control.min(target), control.max(target)),
        }
    }
}

/// Expectations and full Jacobians of one sample, with the index conventions of
/// `tests/data/pqc/README.md`: `theta[i][j] = d<Z_i>/d theta_j`, `inputs[i][k] = d<Z_i>/d x_k`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Jacobians {
    pub expectations: Vec<f64>,
    #[serde(rename = "jacobian_theta")]
    pub theta: Vec<Vec<f64>>,
    #[serde(rename = "jacobian_inputs")]
    pub inputs: Vec<Vec<f64>>,
}

/// The circuit of given size. Cheap to build; holds no state of a simulation.
#[derive(Debug, Clone, PartialEq)]
pub struct Circuit {
    qubits: usize,
    layers: usize,
    gates: Vec<Gate>,
}

/// Scratch memory of a simulation, kept between calls so the hot path does not allocate.
///
/// It also remembers the arguments of the last forward pass: a backward pass on the same
/// arguments (the usual order in a network) then starts from the stored final states instead of
/// running the circuit again.
#[derive(Debug, Default, Clone)]
pub struct Workspace {
    forward_of: Option<(Vec<f64>, Vec<f64>, usize)>,
    simulations: u64,
    psi_re: Vec<f64>,
    psi_im: Vec<f64>,
    lambda_re: Vec<f64>,
    lambda_im: Vec<f64>,
    cos: Vec<f64>,
    sin: Vec<f64>,
    grad: Vec<f64>,
}

impl Workspace {
    /// How many times the circuit has been run forward in this workspace.
    pub fn simulations(&self) -> u64 {
        self.simulations
    }
}

impl Circuit {
    pub fn new(qubits: usize, layers: usize) -> Result<Self, CircuitError> {
        if !(1..=MAX_QUBITS).contains(&qubits) {
            return Err(CircuitError::Qubits(qubits));
        }
        if !(1..=MAX_LAYERS).contains(&layers) {
            return Err(CircuitError::Layers(layers));
        }
        let n = qubits;
        let mut gates = Vec::new();
        let variational = |gates: &mut Vec<Gate>, block: usize| {
            for qubit in 0..n {
                for (g, axis) in [Axis::X, Axis::Y, Axis::Z].into_iter().enumerate() {
                    let angle = Angle::Theta(block * 3 * n + 3 * qubit + g);
                    gates.push(Gate::Rotation { axis, qubit, angle });
                }
            }
        };
        for layer in 0..layers {
            variational(&mut gates, layer);
            for q in 0..n.saturating_sub(1) {
                gates.push(Gate::Cz { control: q, target: q + 1 });
            }
            if n > 2 {
                gates.push(Gate::Cz { control: 0, target: n - 1 });
            }
            for qubit in 0..n {
                gates.push(Gate::Rotation { axis: Axis::X, qubit, angle: Angle::Input(layer * n + qubit) });
            }
        }
        variational(&mut gates, layers);
        Ok(Self { qubits, layers, gates })
    }

    pub fn qubits(&self) -> usize {
        self.qubits
    }
    pub fn layers(&self) -> usize {
        self.layers
    }
    /// The paper's initial angles: theta ~ N(0, (0.01 pi)^2).
    pub fn initial_theta(&self, rng: &mut crate::rng::Rng) -> Vec<f64> {
        let sigma = 0.01 * std::f64::consts::PI;
        (0..self.num_theta()).map(|_| sigma * rng.normal()).collect()
    }
    /// 3n(L+1) variational angles.
    pub fn num_theta(&self) -> usize {
        3 * self.qubits * (self.layers + 1)
    }
    /// nL encoded inputs per sample.
    pub fn num_inputs(&self) -> usize {
        self.qubits * self.layers
    }
    pub fn gates(&self) -> &[Gate] {
        &self.gates
    }
    pub(crate) fn dim(&self) -> usize {
        1 << self.qubits
    }

    /// Checks lengths and finiteness of one call's arguments, so that the simulation never
    /// indexes out of bounds and never silently spreads a NaN.
    pub(crate) fn check(&self, theta: &[f64], inputs: &[f64], batch: usize) -> Result<(), CircuitError> {
        check_values("theta", theta, self.num_theta())?;
        check_values("inputs", inputs, batch * self.num_inputs())
    }

    pub(crate) fn check_backward(
        &self,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        grad_out: &[f64],
        grad_theta: &[f64],
        grad_inputs: &[f64],
    ) -> Result<(), CircuitError> {
        self.check(theta, inputs, batch)?;
        check_values("grad_out", grad_out, batch * self.qubits)?;
        check_len("grad_theta", grad_theta.len(), self.num_theta())?;
        check_len("grad_inputs", grad_inputs.len(), batch * self.num_inputs())
    }

    /// <Z_i> for every sample: `inputs` is `batch` rows of nL angles, `out` gets `batch` rows of n.
    pub fn forward(&self, ws: &mut Workspace, theta: &[f64], inputs: &[f64], batch: usize, out: &mut [f64]) -> Result<(), CircuitError> {
        self.check(theta, inputs, batch)?;
        check_len("expectations", out.len(), batch * self.qubits)?;
        self.run_forward(ws, theta, inputs, batch);
        self.measure_z(ws, batch, out);
        Ok(())
    }

    /// The vector-Jacobian product: given `grad_out` = dLoss/d<Z_i> (`batch` rows of n), writes
    /// dLoss/d theta (summed over the batch) into `grad_theta` and dLoss/d x into `grad_inputs`
    /// (`batch` rows of nL). Starts from the final states the workspace keeps when the last
    /// forward pass had these arguments, and simulates them again otherwise.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        ws: &mut Workspace,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        grad_out: &[f64],
        grad_theta: &mut [f64],
        grad_inputs: &mut [f64],
    ) -> Result<(), CircuitError> {
        self.check_backward(theta, inputs, batch, grad_out, grad_theta, grad_inputs)?;
        self.ensure_forward(ws, theta, inputs, batch);
        self.apply_observable(ws, batch, grad_out);
        grad_theta.fill(0.0);
        let nl = self.num_inputs();
        for gate in self.gates.iter().rev() {
            if let Gate::Rotation { axis, qubit, angle } = *gate {
                let grad = &mut ws.grad;
                grad.resize(batch, 0.0);
                pauli_overlap_im(axis, qubit, batch, &ws.psi_re, &ws.psi_im, &ws.lambda_re, &ws.lambda_im, grad);
                match angle {
                    Angle::Theta(j) => grad_theta[j] = grad.iter().sum(),
                    Angle::Input(k) => {
                        for (s, g) in grad.iter().enumerate() {
                            grad_inputs[s * nl + k] = *g;
                        }
                    }
                }
            }
            self.apply_gate(ws, gate, theta, inputs, batch, -1.0, true);
        }
        ws.forward_of = None; // psi has been walked back to |0...0>
        Ok(())
    }

    /// The same vector-Jacobian product by the two-term parameter-shift rule: every angle is
    /// shifted by +-pi/2 and the circuit run again. Independent of [`Circuit::backward`].
    #[allow(clippy::too_many_arguments)]
    pub fn backward_parameter_shift(
        &self,
        ws: &mut Workspace,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        grad_out: &[f64],
        grad_theta: &mut [f64],
        grad_inputs: &mut [f64],
    ) -> Result<(), CircuitError> {
        self.check_backward(theta, inputs, batch, grad_out, grad_theta, grad_inputs)?;
        // `ws` is the first thread's workspace; each other thread gets one of its own.
        let mut workspaces = vec![std::mem::take(ws)];
        let forward = |_, t: &[f64], x: &[f64], out: &mut [f64], ws: &mut Workspace| self.forward(ws, t, x, batch, out);
        let vjp = parameter_shift_vjp(
            self.qubits,
            self.num_inputs(),
            theta,
            inputs,
            batch,
            grad_out,
            grad_theta,
            grad_inputs,
            &mut workspaces,
            forward,
        );
        *ws = workspaces.swap_remove(0);
        vjp
    }

    /// Expectations and both full Jacobians of one sample, by the adjoint method.
    pub fn jacobians(&self, theta: &[f64], inputs: &[f64]) -> Result<Jacobians, CircuitError> {
        self.jacobians_with(theta, inputs, Self::backward)
    }

    /// Expectations and both full Jacobians of one sample, by parameter shift.
    pub fn jacobians_parameter_shift(&self, theta: &[f64], inputs: &[f64]) -> Result<Jacobians, CircuitError> {
        self.jacobians_with(theta, inputs, Self::backward_parameter_shift)
    }

    fn jacobians_with(
        &self,
        theta: &[f64],
        inputs: &[f64],
        vjp: impl Fn(&Self, &mut Workspace, &[f64], &[f64], usize, &[f64], &mut [f64], &mut [f64]) -> Result<(), CircuitError>,
    ) -> Result<Jacobians, CircuitError> {
        let n = self.qubits;
        let mut ws = Workspace::default();
        let mut expectations = vec![0.0; n];
        self.forward(&mut ws, theta, inputs, 1, &mut expectations)?;
        let mut jac = Jacobians { expectations, theta: Vec::with_capacity(n), inputs: Vec::with_capacity(n) };
        let mut unit = vec![0.0; n];
        for i in 0..n {
            unit.fill(0.0);
            unit[i] = 1.0;
            let mut row_theta = vec![0.0; self.num_theta()];
            let mut row_inputs = vec![0.0; self.num_inputs()];
            vjp(self, &mut ws, theta, inputs, 1, &unit, &mut row_theta, &mut row_inputs)?;
            jac.theta.push(row_theta);
            jac.inputs.push(row_inputs);
        }
        Ok(jac)
    }

    /// Each qubit's Bloch vector (<X_i>, <Y_i>, <Z_i>) after the circuit, for one sample.
    pub fn bloch_vectors(&self, theta: &[f64], inputs: &[f64]) -> Result<Vec<[f64; 3]>, CircuitError> {
        self.check(theta, inputs, 1)?;
        let mut ws = Workspace::default();
        self.run_forward(&mut ws, theta, inputs, 1);
        let (re, im) = (&ws.psi_re, &ws.psi_im);
        Ok((0..self.qubits)
            .map(|q| {
                let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
                for_each_pair(self.dim(), q, |a0, a1| {
                    // conj(psi0) psi1 = (r0 r1 + i0 i1) + i (r0 i1 - i0 r1)
                    x += 2.0 * (re[a0] * re[a1] + im[a0] * im[a1]);
                    y += 2.0 * (re[a0] * im[a1] - im[a0] * re[a1]);
                    z += re[a0] * re[a0] + im[a0] * im[a0] - re[a1] * re[a1] - im[a1] * im[a1];
                });
                [x, y, z]
            })
            .collect())
    }

    /// The norm of every sample's state after the circuit (1 up to rounding): a simulator check.
    pub fn state_norms(&self, theta: &[f64], inputs: &[f64], batch: usize) -> Result<Vec<f64>, CircuitError> {
        self.check(theta, inputs, batch)?;
        let mut ws = Workspace::default();
        self.run_forward(&mut ws, theta, inputs, batch);
        let mut norms = vec![0.0; batch];
        for (k, (r, i)) in ws.psi_re.iter().zip(&ws.psi_im).enumerate() {
            norms[k % batch] += r * r + i * i;
        }
        Ok(norms)
    }

    /// Leaves the final states of (theta, inputs) in the workspace, simulating only if needed.
    fn ensure_forward(&self, ws: &mut Workspace, theta: &[f64], inputs: &[f64], batch: usize) {
        let cached = ws.forward_of.as_ref().is_some_and(|(t, x, b)| *b == batch && t == theta && x == inputs);
        if !cached {
            self.run_forward(ws, theta, inputs, batch);
        }
    }

    fn run_forward(&self, ws: &mut Workspace, theta: &[f64], inputs: &[f64], batch: usize) {
        let (mut t, mut x) = ws.forward_of.take().map(|(t, x, _)| (t, x)).unwrap_or_default();
        t.clear();
        t.extend_from_slice(theta);
        x.clear();
        x.extend_from_slice(inputs);
        ws.forward_of = Some((t, x, batch));
        ws.simulations += 1;
        let size = self.dim() * batch;
        for v in [&mut ws.psi_re, &mut ws.psi_im] {
            v.clear();
            v.resize(size, 0.0);
        }
        ws.psi_re[..batch].fill(1.0);
        for gate in &self.gates {
            self.apply_gate(ws, gate, theta, inputs, batch, 1.0, false);
        }
    }

    /// Applies `gate` (direction +1) or its inverse (direction -1) to |psi>, and to |lambda> too
    /// when `with_lambda`.
    #[allow(clippy::too_many_arguments)]
    fn apply_gate(&self, ws: &mut Workspace, gate: &Gate, theta: &[f64], inputs: &[f64], batch: usize, direction: f64, with_lambda: bool) {
        let dim = self.dim();
        match *gate {
            Gate::Cz { control, target } => {
                let both = (1 << control) | (1 << target);
                negate_where(both, batch, &mut ws.psi_re, &mut ws.psi_im);
                if with_lambda {
                    negate_where(both, batch, &mut ws.lambda_re, &mut ws.lambda_im);
                }
            }
            Gate::Rotation { axis, qubit, angle } => {
                self.half_angles(angle, theta, inputs, batch, direction, &mut ws.cos, &mut ws.sin);
                rotate(axis, qubit, dim, batch, &ws.cos, &ws.sin, &mut ws.psi_re, &mut ws.psi_im);
                if with_lambda {
                    rotate(axis, qubit, dim, batch, &ws.cos, &ws.sin, &mut ws.lambda_re, &mut ws.lambda_im);
                }
            }
        }
    }

    /// cos(a/2) and sin(a/2) of `angle` for every sample (sin times `direction`, -1 for the inverse).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn half_angles(
        &self,
        angle: Angle,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        direction: f64,
        cos: &mut Vec<f64>,
        sin: &mut Vec<f64>,
    ) {
        cos.resize(batch, 0.0);
        sin.resize(batch, 0.0);
        match angle {
            // One angle for the whole batch: one sin_cos.
            Angle::Theta(j) => {
                let (s, c) = (0.5 * theta[j]).sin_cos();
                sin.fill(direction * s);
                cos.fill(c);
            }
            Angle::Input(k) => {
                let nl = self.num_inputs();
                for (sample, (sin, cos)) in sin.iter_mut().zip(cos.iter_mut()).enumerate() {
                    let (s, c) = (0.5 * inputs[sample * nl + k]).sin_cos();
                    *sin = direction * s;
                    *cos = c;
                }
            }
        }
    }

    fn measure_z(&self, ws: &Workspace, batch: usize, out: &mut [f64]) {
        let n = self.qubits;
        out.fill(0.0);
        for a in 0..self.dim() {
            let (re, im) = (&ws.psi_re[a * batch..(a + 1) * batch], &ws.psi_im[a * batch..(a + 1) * batch]);
            for s in 0..batch {
                let p = re[s] * re[s] + im[s] * im[s];
                for i in 0..n {
                    out[s * n + i] += if a >> i & 1 == 0 { p } else { -p };
                }
            }
        }
    }

    /// |lambda> = (sum_i g_i Z_i) |psi>, per sample.
    fn apply_observable(&self, ws: &mut Workspace, batch: usize, grad_out: &[f64]) {
        let n = self.qubits;
        ws.lambda_re.clear();
        ws.lambda_im.clear();
        for a in 0..self.dim() {
            for s in 0..batch {
                let weight = z_weight(a, &grad_out[s * n..(s + 1) * n]);
                ws.lambda_re.push(weight * ws.psi_re[a * batch + s]);
                ws.lambda_im.push(weight * ws.psi_im[a * batch + s]);
            }
        }
    }
}

fn check_len(what: &'static str, got: usize, expected: usize) -> Result<(), CircuitError> {
    if got == expected {
        Ok(())
    } else {
        Err(CircuitError::Length { what, expected, got })
    }
}

fn check_values(what: &'static str, values: &[f64], expected: usize) -> Result<(), CircuitError> {
    check_len(what, values.len(), expected)?;
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(CircuitError::NotFinite { what, index, value: values[index] }),
        None => Ok(()),
    }
}

/// The vector-Jacobian product by the two-term parameter-shift rule, the circuit read by
/// `forward(shift, theta, inputs, out, scratch)` (exactly, under noise or from shots): every angle is
/// shifted by +-pi/2 and the batch run again. Each input drives one gate of its own sample only, so
/// input k of every sample is shifted at once, two batched runs for all samples' derivatives for k.
/// The shifted runs are independent, so they are spread over the cores ([`crate::parallel`]), each
/// with a `scratch` of its thread's; `shift` numbers them (+ then - for each angle, theta first), so
/// that a run can take what is its own (its shots' seed) whichever thread runs it.
/// The caller has checked the lengths.
#[allow(clippy::too_many_arguments)]
pub(crate) fn parameter_shift_vjp<E: Send, S: Default + Send>(
    qubits: usize,
    num_inputs: usize,
    theta: &[f64],
    inputs: &[f64],
    batch: usize,
    grad_out: &[f64],
    grad_theta: &mut [f64],
    grad_inputs: &mut [f64],
    scratch: &mut Vec<S>,
    forward: impl Fn(usize, &[f64], &[f64], &mut [f64], &mut S) -> Result<(), E> + Sync,
) -> Result<(), E> {
    let (n, nl, angles) = (qubits, num_inputs, theta.len() + num_inputs);
    if batch == 0 {
        grad_theta.fill(0.0); // a sum over no samples
        return Ok(());
    }
    let mut outputs = vec![0.0; 2 * angles * batch * n];
    let mut results: Vec<Result<(), E>> = (0..2 * angles).map(|_| Ok(())).collect();
    let runs = outputs.chunks_mut(batch * n).zip(results.iter_mut()).enumerate();
    crate::parallel::for_each(runs, scratch, |(shift, (out, result)), scratch| {
        let (theta, inputs) = shifted_angles(theta, inputs, nl, shift);
        *result = forward(shift, &theta, &inputs, out, scratch);
    });
    results.into_iter().collect::<Result<(), E>>()?;
    shift_rule_vjp(n, nl, batch, grad_out, &outputs, grad_theta, grad_inputs);
    Ok(())
}

/// The angles of the parameter-shift rule's `shift`th circuit: angle a (the theta's, then the
/// inputs', each input of every sample at once) shifted by +pi/2 in the (2a)th, by -pi/2 in the
/// (2a+1)th.
pub(crate) fn shifted_angles(theta: &[f64], inputs: &[f64], num_inputs: usize, shift: usize) -> (Vec<f64>, Vec<f64>) {
    let (angle, by) = (shift / 2, if shift.is_multiple_of(2) { FRAC_PI_2 } else { -FRAC_PI_2 });
    let (mut theta, mut inputs) = (theta.to_vec(), inputs.to_vec());
    match angle.checked_sub(theta.len()) {
        None => theta[angle] += by,
        Some(k) => inputs.iter_mut().skip(k).step_by(num_inputs).for_each(|x| *x += by),
    }
    (theta, inputs)
}

/// The parameter-shift rule's vector-Jacobian product from the ⟨Z⟩ of its shifted circuits:
/// `outputs` holds `batch` rows of n for each, in the order of [`shifted_angles`].
pub(crate) fn shift_rule_vjp(
    n: usize,
    nl: usize,
    batch: usize,
    grad_out: &[f64],
    outputs: &[f64],
    grad_theta: &mut [f64],
    grad_inputs: &mut [f64],
) {
    // Sample s's share of angle a's product: sum_i g_si (plus_si - minus_si) / 2.
    let weighted = |angle: usize, s: usize| -> f64 {
        let (plus, minus) = outputs[2 * angle * batch * n..].split_at(batch * n);
        (0..n).map(|i| grad_out[s * n + i] * (plus[s * n + i] - minus[s * n + i]) / 2.0).sum()
    };
    for (j, g) in grad_theta.iter_mut().enumerate() {
        *g = (0..batch).map(|s| weighted(j, s)).sum();
    }
    for k in 0..nl {
        for s in 0..batch {
            grad_inputs[s * nl + k] = weighted(grad_theta.len() + k, s);
        }
    }
}

/// <a| sum_i g_i Z_i |a> for basis state `a`: the observable whose expectation the upstream
/// gradient `g` weighs.
pub(crate) fn z_weight(a: usize, g: &[f64]) -> f64 {
    g.iter().enumerate().map(|(i, g)| if a >> i & 1 == 0 { *g } else { -*g }).sum()
}

/// Calls `f(a0, a1)` for every pair of basis states that differ only in bit `qubit` (a0 has it 0).
pub(crate) fn for_each_pair(dim: usize, qubit: usize, mut f: impl FnMut(usize, usize)) {
    let m = 1 << qubit;
    for high in (0..dim).step_by(2 * m) {
        for a0 in high..high + m {
            f(a0, a0 + m);
        }
    }
}

/// CZ: flips the sign of every amplitude whose basis state has all bits of `mask` set.
pub(crate) fn negate_where(mask: usize, batch: usize, re: &mut [f64], im: &mut [f64]) {
    let dim = re.len() / batch;
    for a in (0..dim).filter(|a| a & mask == mask) {
        for v in [&mut re[a * batch..(a + 1) * batch], &mut im[a * batch..(a + 1) * batch]] {
            v.iter_mut().for_each(|x| *x = -*x);
        }
    }
}

/// Splits the batch rows of amplitudes `a0` and `a1 > a0` of one state vector part.
fn rows(v: &mut [f64], a0: usize, a1: usize, batch: usize) -> (&mut [f64], &mut [f64]) {
    let (low, high) = v.split_at_mut(a1 * batch);
    (&mut low[a0 * batch..(a0 + 1) * batch], &mut high[..batch])
}

/// R_axis(a) on `qubit`, with per-sample cos(a/2) and sin(a/2) (sin negated for the inverse).
#[allow(clippy::too_many_arguments)]
pub(crate) fn rotate(axis: Axis, qubit: usize, dim: usize, batch: usize, cos: &[f64], sin: &[f64], re: &mut [f64], im: &mut [f64]) {
    for_each_pair(dim, qubit, |a0, a1| {
        let (r0, r1) = rows(re, a0, a1, batch);
        let (i0, i1) = rows(im, a0, a1, batch);
        let lanes = r0.iter_mut().zip(r1.iter_mut()).zip(i0.iter_mut().zip(i1.iter_mut())).zip(cos.iter().zip(sin));
        match axis {
            // [[c, -is], [-is, c]]
            Axis::X => lanes.for_each(|(((r0, r1), (i0, i1)), (&c, &s))| {
                let (x0, x1, y0, y1) = (*r0, *r1, *i0, *i1);
                *r0 = c * x0 + s * y1;
                *i0 = c * y0 - s * x1;
                *r1 = c * x1 + s * y0;
                *i1 = c * y1 - s * x0;
            }),
            // [[c, -s], [s, c]]
            Axis::Y => lanes.for_each(|(((r0, r1), (i0, i1)), (&c, &s))| {
                let (x0, x1, y0, y1) = (*r0, *r1, *i0, *i1);
                *r0 = c * x0 - s * x1;
                *i0 = c * y0 - s * y1;
                *r1 = s * x0 + c * x1;
                *i1 = s * y0 + c * y1;
            }),
            // diag(c - is, c + is)
            Axis::Z => lanes.for_each(|(((r0, r1), (i0, i1)), (&c, &s))| {
                let (x0, x1, y0, y1) = (*r0, *r1, *i0, *i1);
                *r0 = c * x0 + s * y0;
                *i0 = c * y0 - s * x0;
                *r1 = c * x1 - s * y1;
                *i1 = c * y1 + s * x1;
            }),
        }
    });
}

/// grad[s] = Im <lambda_s| P_qubit |psi_s>, the derivative of a rotation about P whose output is psi.
#[allow(clippy::too_many_arguments)]
fn pauli_overlap_im(
    axis: Axis,
    qubit: usize,
    batch: usize,
    psi_re: &[f64],
    psi_im: &[f64],
    lambda_re: &[f64],
    lambda_im: &[f64],
    grad: &mut [f64],
) {
    grad.fill(0.0);
    let dim = psi_re.len() / batch;
    fn row(v: &[f64], a: usize, batch: usize) -> &[f64] {
        &v[a * batch..(a + 1) * batch]
    }
    let grad = &mut grad[..batch];
    for_each_pair(dim, qubit, |a0, a1| {
        let (pr0, pr1, pi0, pi1) = (row(psi_re, a0, batch), row(psi_re, a1, batch), row(psi_im, a0, batch), row(psi_im, a1, batch));
        let (lr0, lr1, li0, li1) =
            (row(lambda_re, a0, batch), row(lambda_re, a1, batch), row(lambda_im, a0, batch), row(lambda_im, a1, batch));
        match axis {
            // Im(conj(l0) p1 + conj(l1) p0)
            Axis::X => (0..batch).for_each(|s| grad[s] += lr0[s] * pi1[s] - li0[s] * pr1[s] + lr1[s] * pi0[s] - li1[s] * pr0[s]),
            // Y|0> = i|1>, Y|1> = -i|0>:  Re(conj(l1) p0) - Re(conj(l0) p1)
            Axis::Y => (0..batch).for_each(|s| grad[s] += lr1[s] * pr0[s] + li1[s] * pi0[s] - lr0[s] * pr1[s] - li0[s] * pi1[s]),
            // Im(conj(l0) p0) - Im(conj(l1) p1)
            Axis::Z => (0..batch).for_each(|s| grad[s] += lr0[s] * pi0[s] - li0[s] * pr0[s] - lr1[s] * pi1[s] + li1[s] * pr1[s]),
        }
    });
}
