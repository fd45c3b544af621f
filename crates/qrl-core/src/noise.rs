//! The circuit as a quantum processor would run it: noisy gates, simulated exactly on a density
//! matrix, and ⟨Z⟩ estimated from a finite number of shots.
//!
//! The density-matrix simulation walks the same gate list as the state vector
//! ([`Circuit::gates`]), with the noise model of Skolik et al. ("Robustness of quantum
//! reinforcement learning under hardware errors", EPJ Quantum Technology 10:8, 2023), each
//! channel absent at strength 0:
//! - after every rotation on qubit q: depolarising on q,
//!   rho -> (1-p1) rho + p1/3 (X rho X + Y rho Y + Z rho Z), then amplitude damping on q with
//!   Kraus operators [[1,0],[0,sqrt(1-gamma)]] and [[0,sqrt(gamma)],[0,0]];
//! - after every CZ(a, b): two-qubit depolarising on (a, b),
//!   rho -> (1-p2) rho + p2/15 sum of the 15 non-identity (P⊗Q) rho (P⊗Q), then amplitude damping
//!   on a and on b;
//! - at measurement, each qubit's bit flips with probability r: ⟨Z_i⟩ -> (1-2r) ⟨Z_i⟩.
//!
//! rho (2^n x 2^n, complex) is stored as the state vector of 2n qubits it is when flattened,
//! `rho[row * 2^n + col]`, batch-innermost like the state vector: row qubit q is bit q + n, column
//! qubit q is bit q. So U rho U† is U on bit q + n and conj(U) on bit q, by the state vector's own
//! rotation, and each channel is a linear map on the 2x2 (or 4x4) blocks of the qubits it acts on.
//!
//! Shots are joint: each shot measures every qubit at once, an outcome drawn from the diagonal of
//! rho, its bits flipped by readout error one by one; ⟨Z_i⟩ is the mean of (-1)^bit_i over the
//! shots. That is what hardware returns, and it keeps the correlations between the qubits'
//! estimates that sampling each qubit's marginal alone would lose. As ⟨Z_i⟩ needs only how many
//! of qubit i's bits read 1, the flips are drawn as counts, by geometric gaps between them.

use crate::circuit::{
    for_each_pair, rotate, shift_rule_vjp, shifted_angles, z_weight, Angle, Axis, Circuit, CircuitError, Gate, Jacobians,
};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_4;

/// Largest circuit the density matrix simulates: 10 qubits is a 2^20-entry matrix per sample.
pub const MAX_NOISY_QUBITS: usize = 10;

/// The strengths of the four channels; all 0 is the noiseless circuit.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize, documented::DocumentedFields)]
#[serde(deny_unknown_fields, default)]
pub struct Noise {
    /// p1 of the depolarising channel after every rotation (0: none)
    pub depolarizing: f64,
    /// p2 of the two-qubit depolarising channel after every CZ (0: none)
    pub depolarizing_2q: f64,
    /// gamma of the amplitude damping after every gate, on each qubit it acts on (0: none)
    pub amplitude_damping: f64,
    /// r, the probability that a measured bit reads flipped (0: none)
    pub readout: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum NoiseError {
    #[error("noise.{channel} must be a probability between 0 and 1, got {value}")]
    Strength { channel: &'static str, value: f64 },
    #[error("the density matrix simulates up to {MAX_NOISY_QUBITS} qubits, the circuit has {0}")]
    Qubits(usize),
    #[error("shots must be at least 1")]
    Shots,
    #[error(transparent)]
    Circuit(#[from] CircuitError),
}

impl Noise {
    pub fn is_noiseless(&self) -> bool {
        *self == Self::default()
    }

    pub fn validate(&self) -> Result<(), NoiseError> {
        let channels = [
            ("depolarizing", self.depolarizing),
            ("depolarizing_2q", self.depolarizing_2q),
            ("amplitude_damping", self.amplitude_damping),
            ("readout", self.readout),
        ];
        for (channel, value) in channels {
            if !(0.0..=1.0).contains(&value) {
                return Err(NoiseError::Strength { channel, value });
            }
        }
        Ok(())
    }
}

/// The density matrices of a batch of samples.
#[derive(Debug, Clone, PartialEq)]
pub struct DensityMatrix {
    qubits: usize,
    batch: usize,
    re: Vec<f64>,
    im: Vec<f64>,
}

impl DensityMatrix {
    /// The state after `circuit` under `noise` (readout error is not part of the state), for
    /// `batch` rows of inputs.
    pub fn run(circuit: &Circuit, theta: &[f64], inputs: &[f64], batch: usize, noise: &Noise) -> Result<Self, NoiseError> {
        Self::run_keeping(circuit, theta, inputs, batch, noise, |_| {})
    }

    /// [`DensityMatrix::run`], handing `keep` the state right after each rotation's unitary, before
    /// the noise that follows it: what the adjoint gradient needs.
    fn run_keeping(
        circuit: &Circuit,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        noise: &Noise,
        mut keep: impl FnMut(&Self),
    ) -> Result<Self, NoiseError> {
        noise.validate()?;
        circuit.check(theta, inputs, batch)?;
        let n = circuit.qubits();
        if n > MAX_NOISY_QUBITS {
            return Err(NoiseError::Qubits(n));
        }
        let entries = circuit.dim() * circuit.dim();
        let mut rho = Self { qubits: n, batch, re: vec![0.0; entries * batch], im: vec![0.0; entries * batch] };
        rho.re[..batch].fill(1.0); // |0…0><0…0|
        let (mut cos, mut sin, mut scratch) = (Vec::new(), Vec::new(), Vec::new());
        for gate in circuit.gates() {
            match *gate {
                Gate::Rotation { axis, qubit, angle } => {
                    circuit.half_angles(angle, theta, inputs, batch, 1.0, &mut cos, &mut sin);
                    rho.conjugate_by_rotation(axis, qubit, &cos, &sin, &mut scratch);
                    keep(&rho);
                    rho.depolarize_and_damp(qubit, noise.depolarizing, noise.amplitude_damping);
                }
                Gate::Cz { control, target } => rho.cz_and_channels(control, target, noise, &mut scratch),
            }
        }
        Ok(rho)
    }

    /// rho -> U rho U† for U = R_axis on `qubit` (per-sample half angles `cos`, `sin`): U on the
    /// row bit and conj(U) on the column bit. `scratch` is room for the batch.
    fn conjugate_by_rotation(&mut self, axis: Axis, qubit: usize, cos: &[f64], sin: &[f64], scratch: &mut Vec<f64>) {
        let (n, entries, batch) = (self.qubits, self.dim() * self.dim(), self.batch);
        // conj(R_P(a)) is R_P(-a) for the real X and Z; R_Y(a), a real matrix, is its own.
        let sign = if axis == Axis::Y { 1.0 } else { -1.0 };
        scratch.clear();
        scratch.extend(sin.iter().map(|s| sign * s));
        rotate(axis, qubit + n, entries, batch, cos, sin, &mut self.re, &mut self.im);
        rotate(axis, qubit, entries, batch, cos, scratch, &mut self.re, &mut self.im);
    }

    /// CZ(control, target), then the two-qubit depolarising and each qubit's damping after it.
    /// They act on the same 4x4 blocks: one pass over them does each one's operations, entry by
    /// entry, in that order. `trace` is room for the batch.
    fn cz_and_channels(&mut self, control: usize, target: usize, noise: &Noise, trace: &mut Vec<f64>) {
        trace.resize(self.batch, 0.0);
        let (gamma, damp) = (noise.amplitude_damping, depolarize_and_damp_block(0.0, noise.amplitude_damping));
        self.map_pair_blocks(control, target, |x| {
            cz_block(x);
            depolarize_pair_block(x, noise.depolarizing_2q, trace);
            if gamma != 0.0 {
                map_pair_qubit(x, 0, &damp);
                map_pair_qubit(x, 1, &damp);
            }
        })
    }

    /// The adjoint of [`DensityMatrix::cz_and_channels`], for an observable: each map's adjoint,
    /// in the reverse order.
    fn cz_and_channels_adjoint(&mut self, control: usize, target: usize, noise: &Noise, trace: &mut Vec<f64>) {
        trace.resize(self.batch, 0.0);
        let (gamma, damp) = (noise.amplitude_damping, depolarize_and_damp_adjoint_block(0.0, noise.amplitude_damping));
        self.map_pair_blocks(control, target, |x| {
            if gamma != 0.0 {
                map_pair_qubit(x, 1, &damp);
                map_pair_qubit(x, 0, &damp);
            }
            depolarize_pair_block(x, noise.depolarizing_2q, trace);
            cz_block(x);
        })
    }

    fn dim(&self) -> usize {
        1 << self.qubits
    }

    /// The flat indices whose row and column bits of `mask` are all 0: the corners of the blocks
    /// a channel on those qubits maps.
    fn corners(&self, mask: usize) -> impl Iterator<Item = usize> {
        let both = mask | (mask << self.qubits);
        (0..self.dim() * self.dim()).filter(move |v| v & both == 0)
    }

    /// Applies the linear map `f` to every 2x2 block of qubit q ([[a, b], [c, d]]: row and column
    /// bit q of the entries), sample by sample, to the real and the imaginary parts alike (every
    /// channel here has real coefficients).
    fn map_blocks(&mut self, q: usize, f: impl Fn([f64; 4]) -> [f64; 4]) {
        let (batch, row, col) = (self.batch, 1 << (q + self.qubits), 1 << q);
        let corners: Vec<usize> = self.corners(1 << q).collect();
        for part in [&mut self.re, &mut self.im] {
            for &v in &corners {
                let at = [v, v | col, v | row, v | row | col].map(|i| i * batch..(i + 1) * batch);
                // Four slices of the batch, which the compiler runs as vectors.
                let [a, b, c, d] = part.get_disjoint_mut(at).expect("a block's four entries are distinct");
                for (((a, b), c), d) in a.iter_mut().zip(b.iter_mut()).zip(c.iter_mut()).zip(d.iter_mut()) {
                    [*a, *b, *c, *d] = f([*a, *b, *c, *d]);
                }
            }
        }
    }

    /// Depolarising with p, then amplitude damping with gamma, on qubit q, in one pass over its
    /// blocks ([`depolarize_and_damp_block`]).
    fn depolarize_and_damp(&mut self, q: usize, p: f64, gamma: f64) {
        if p == 0.0 && gamma == 0.0 {
            return;
        }
        self.map_blocks(q, depolarize_and_damp_block(p, gamma));
    }

    /// The adjoint (Heisenberg picture) of [`DensityMatrix::depolarize_and_damp`], for an
    /// observable ([`depolarize_and_damp_adjoint_block`]).
    fn depolarize_and_damp_adjoint(&mut self, q: usize, p: f64, gamma: f64) {
        if p == 0.0 && gamma == 0.0 {
            return;
        }
        self.map_blocks(q, depolarize_and_damp_adjoint_block(p, gamma));
    }

    /// Applies `f` to every 4x4 block of qubits (qa, qb), to the real and the imaginary parts
    /// alike: `f` gets the block's 16 entries, each a slice of the batch (entry (r, c) is `x[4 r + c]`,
    /// bit 0 of r and c qa's, bit 1 qb's), which stay in the cache while it runs.
    fn map_pair_blocks(&mut self, qa: usize, qb: usize, mut f: impl FnMut(&mut [&mut [f64]; 16])) {
        let (n, batch) = (self.qubits, self.batch);
        let bits = [0, 1 << qa, 1 << qb, (1 << qa) | (1 << qb)];
        let corners: Vec<usize> = self.corners(bits[3]).collect();
        for part in [&mut self.re, &mut self.im] {
            for &v in &corners {
                let at: [std::ops::Range<usize>; 16] = std::array::from_fn(|k| {
                    let i = v | bits[k / 4] << n | bits[k % 4];
                    i * batch..(i + 1) * batch
                });
                f(&mut part.get_disjoint_mut(at).expect("a block's sixteen entries are distinct"));
            }
        }
    }

    /// The probability of every measurement outcome (basis state) of sample `s`: rho's diagonal.
    pub fn probabilities(&self, s: usize) -> Vec<f64> {
        let dim = self.dim();
        (0..dim).map(|a| self.re[(a * dim + a) * self.batch + s].max(0.0)).collect()
    }

    /// Tr rho of every sample (1 up to rounding: every channel preserves it).
    pub fn traces(&self) -> Vec<f64> {
        (0..self.batch).map(|s| self.probabilities(s).iter().sum()).collect()
    }

    /// The exact ⟨Z_i⟩ of every sample, `batch` rows of n, with readout error `readout`.
    pub fn expectations(&self, readout: f64) -> Vec<f64> {
        let n = self.qubits;
        let mut out = vec![0.0; self.batch * n];
        for (s, out) in out.chunks_mut(n).enumerate() {
            exact_z(&self.probabilities(s), readout, out);
        }
        out
    }

    /// Each qubit's Bloch vector of sample `s` (inside the sphere for a mixed state):
    /// x = 2 Re rho01, y = -2 Im rho01, z = rho00 - rho11 of the qubit's reduced matrix.
    pub fn bloch_vectors(&self, s: usize) -> Vec<[f64; 3]> {
        let (dim, batch) = (self.dim(), self.batch);
        (0..self.qubits)
            .map(|q| {
                let (mut x, mut y, mut z) = (0.0, 0.0, 0.0);
                for_each_pair(dim, q, |a0, a1| {
                    let (d0, d1, off) = ((a0 * dim + a0) * batch + s, (a1 * dim + a1) * batch + s, (a0 * dim + a1) * batch + s);
                    x += 2.0 * self.re[off];
                    y -= 2.0 * self.im[off];
                    z += self.re[d0] - self.re[d1];
                });
                [x, y, z]
            })
            .collect()
    }

    /// ⟨Z_i⟩ of every sample estimated from `shots` joint measurements, readout errors drawn per
    /// bit, all from `rng`: the same generator state gives the same estimates.
    pub fn sample_expectations(&self, shots: usize, readout: f64, rng: &mut Rng) -> Result<Vec<f64>, NoiseError> {
        if shots == 0 {
            return Err(NoiseError::Shots);
        }
        let n = self.qubits;
        let mut out = vec![0.0; self.batch * n];
        for (s, out) in out.chunks_mut(n).enumerate() {
            sampled_z(&self.probabilities(s), shots, readout, rng, out);
        }
        Ok(out)
    }
}

/// The exact ⟨Z_i⟩ of one sample (`out`, n of them) from its outcome probabilities, under
/// readout error r: each is (1 - 2r) times its value without.
fn exact_z(probabilities: &[f64], readout: f64, out: &mut [f64]) {
    out.fill(0.0);
    for (a, &p) in probabilities.iter().enumerate() {
        for (i, z) in out.iter_mut().enumerate() {
            *z += if a >> i & 1 == 0 { p } else { -p };
        }
    }
    out.iter_mut().for_each(|z| *z *= 1.0 - 2.0 * readout);
}

/// ⟨Z_i⟩ of one sample (`out`, n of them) estimated from `shots` joint measurements of its outcome
/// probabilities, readout errors drawn per bit, all from `rng`.
fn sampled_z(probabilities: &[f64], shots: usize, readout: f64, rng: &mut Rng, out: &mut [f64]) {
    // Consecutive shots count into different lanes: a run of one outcome then does not wait on
    // its own last increment.
    const LANES: usize = 4;
    let outcomes = OutcomeSampler::new(probabilities, shots);
    let mut lanes = vec![[0usize; LANES]; probabilities.len()];
    for shot in 0..shots {
        lanes[outcomes.draw(rng)][shot % LANES] += 1;
    }
    let counts: Vec<usize> = lanes.iter().map(|lane| lane.iter().sum()).collect();
    for (i, z) in out.iter_mut().enumerate() {
        let ones: usize = counts.iter().enumerate().filter(|(outcome, _)| outcome >> i & 1 == 1).map(|(_, &c)| c).sum();
        let read_ones = read_ones(ones, shots, readout, rng);
        *z = (shots as f64 - 2.0 * read_ones as f64) / shots as f64;
    }
}

/// Draws outcomes from their probabilities by inverting the cumulative distribution: one
/// uniform `u` (scaled by the total) gives the outcome whose index is the count of cumulative
/// probabilities at or below `u` (the last where rounding puts `u` at the total). Most draws are
/// decided by their top random bits alone: `u` grows with the bits, so the count at any draw of
/// a bucket of them lies between the counts at its first draw and at the next bucket's, and where
/// those agree it is theirs; only a bucket that a cumulative probability cuts is searched, within
/// the probabilities between. Each draw is the one the count itself gives. The table has as many
/// buckets as fit the shots it serves (up to 2^8), so that making it never costs more than them.
struct OutcomeSampler {
    /// The cumulative probabilities, sorted (rounding can make a sum fall by a hair), NaN left
    /// out: the count of those at or below `u` is their partition point.
    thresholds: Vec<f64>,
    total: f64,
    /// The last outcome's index.
    last: usize,
    /// A bucket is the draws of one value of their top random bits: the bits below them.
    shift: u32,
    /// The count at each bucket's first draw, and at the end of the last bucket.
    counts_at_buckets: Vec<u16>,
}

impl OutcomeSampler {
    const MAX_BUCKET_BITS: u32 = 8;

    /// The sampler of `probabilities` for `shots` draws.
    fn new(probabilities: &[f64], shots: usize) -> Self {
        assert!((1..=usize::from(u16::MAX)).contains(&probabilities.len()), "outcomes must fit a table entry");
        let mut total = 0.0;
        let mut thresholds: Vec<f64> = probabilities
            .iter()
            .map(|p| {
                total += p;
                total
            })
            .filter(|c| !c.is_nan())
            .collect();
        thresholds.sort_by(f64::total_cmp);
        let bucket_bits = shots.max(1).ilog2().min(Self::MAX_BUCKET_BITS);
        let (shift, mut count) = (crate::rng::UNIFORM_BITS - bucket_bits, 0);
        let counts_at_buckets = (0..=1u64 << bucket_bits)
            .map(|bucket| {
                // The last bucket ends with the largest draw; the others where the next begins.
                let draw = (bucket << shift).min((1 << crate::rng::UNIFORM_BITS) - 1);
                let u = Rng::unit(draw) * total;
                while thresholds.get(count).is_some_and(|&c| c <= u) {
                    count += 1;
                }
                count as u16
            })
            .collect();
        Self { thresholds, total, last: probabilities.len() - 1, shift, counts_at_buckets }
    }

    fn draw(&self, rng: &mut Rng) -> usize {
        self.outcome(rng.uniform_bits())
    }

    /// The outcome drawn by the uniform of `bits` (as [`Rng::uniform_bits`] gives them).
    fn outcome(&self, bits: u64) -> usize {
        let bucket = (bits >> self.shift) as usize;
        let (first, next) = (usize::from(self.counts_at_buckets[bucket]), usize::from(self.counts_at_buckets[bucket + 1]));
        if first.min(self.last) == next.min(self.last) {
            return first.min(self.last);
        }
        let u = Rng::unit(bits) * self.total;
        (first + self.thresholds[first..next].partition_point(|&c| c <= u)).min(self.last)
    }
}

/// How many ones a qubit reads over `shots` bits, the first `ones` of them measured as ones, when
/// each bit flips with probability `readout` on its own. Only the count matters to ⟨Z⟩, so
/// rather than a draw for every bit this skips from one flip to the next by geometric gaps (a bit
/// flips after `k` that do not with probability (1 - r)^k r): as many draws as flips, plus one.
fn read_ones(ones: usize, shots: usize, readout: f64, rng: &mut Rng) -> usize {
    if readout <= 0.0 {
        return ones;
    }
    let log_stay = (1.0 - readout).ln();
    let (mut read, mut at) = (ones, 0usize);
    loop {
        // 1 - uniform lies in (0, 1]; readout 1 gives ln(1 - r) = -inf and gaps of 0: every bit flips.
        let gap = ((1.0 - rng.uniform()).ln() / log_stay).floor();
        if gap >= (shots - at) as f64 {
            return read;
        }
        at += gap as usize;
        if at < ones {
            read -= 1;
        } else {
            read += 1;
        }
        at += 1;
    }
}

/// How the circuit's ⟨Z⟩ is read: the noise it runs under and the shots per estimate (none:
/// exact). The default is the paper's exact, noiseless circuit.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Measurement {
    pub noise: Noise,
    pub shots: Option<usize>,
}

impl Measurement {
    pub fn is_exact(&self) -> bool {
        self.noise.is_noiseless() && self.shots.is_none()
    }

    pub fn validate(&self) -> Result<(), NoiseError> {
        self.noise.validate()?;
        if self.shots == Some(0) {
            return Err(NoiseError::Shots);
        }
        Ok(())
    }

    /// Expectations and both Jacobians of one sample, row i of both by the vector-Jacobian
    /// product with dLoss/d⟨Z⟩ = e_i ([`Measurement::backward`]); with shots, every value is an
    /// estimate from that many shots, as a quantum processor would give it.
    pub fn jacobians(&self, circuit: &Circuit, theta: &[f64], inputs: &[f64], rng: &mut Rng) -> Result<Jacobians, NoiseError> {
        let n = circuit.qubits();
        let mut expectations = vec![0.0; n];
        self.forward(circuit, theta, inputs, 1, rng, &mut expectations)?;
        let (mut jacobian_theta, mut jacobian_inputs) = (Vec::with_capacity(n), Vec::with_capacity(n));
        for i in 0..n {
            let unit: Vec<f64> = (0..n).map(|k| if k == i { 1.0 } else { 0.0 }).collect();
            let (mut row_theta, mut row_inputs) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
            self.backward(circuit, theta, inputs, 1, &unit, rng, &mut row_theta, &mut row_inputs)?;
            jacobian_theta.push(row_theta);
            jacobian_inputs.push(row_inputs);
        }
        Ok(Jacobians { expectations, theta: jacobian_theta, inputs: jacobian_inputs })
    }

    /// ⟨Z⟩ of a batch (`out`: `batch` rows of n), shots drawn from `rng`.
    pub fn forward(
        &self,
        circuit: &Circuit,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        rng: &mut Rng,
        out: &mut [f64],
    ) -> Result<(), NoiseError> {
        let rho = DensityMatrix::run(circuit, theta, inputs, batch, &self.noise)?;
        let z = match self.shots {
            None => rho.expectations(self.noise.readout),
            Some(shots) => rho.sample_expectations(shots, self.noise.readout, rng)?,
        };
        if out.len() != z.len() {
            return Err(CircuitError::Length { what: "expectations", expected: z.len(), got: out.len() }.into());
        }
        out.copy_from_slice(&z);
        Ok(())
    }

    /// The vector-Jacobian product of a batch: dLoss/d theta (summed over the batch) into
    /// `grad_theta`, dLoss/d x into `grad_inputs`, given `grad_out` = dLoss/d⟨Z⟩. Exact ⟨Z⟩ take
    /// the adjoint method ([`adjoint_backward`]); with shots, every shifted circuit of the
    /// parameter-shift rule is measured with them, as hardware would give the gradient.
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        circuit: &Circuit,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        grad_out: &[f64],
        rng: &mut Rng,
        grad_theta: &mut [f64],
        grad_inputs: &mut [f64],
    ) -> Result<(), NoiseError> {
        match self.shots {
            None => adjoint_backward(circuit, theta, inputs, batch, &self.noise, grad_out, grad_theta, grad_inputs),
            Some(_) => self.backward_parameter_shift(circuit, theta, inputs, batch, grad_out, rng, grad_theta, grad_inputs),
        }
    }

    /// The vector-Jacobian product by the parameter-shift rule, each shifted circuit read as
    /// [`Measurement::forward`] reads it. The rule stays exact with channels between the gates:
    /// ⟨Z⟩ is still a sinusoid of each rotation's angle, of frequency 1/2, whatever linear maps
    /// come before and after it.
    #[allow(clippy::too_many_arguments)]
    pub fn backward_parameter_shift(
        &self,
        circuit: &Circuit,
        theta: &[f64],
        inputs: &[f64],
        batch: usize,
        grad_out: &[f64],
        rng: &mut Rng,
        grad_theta: &mut [f64],
        grad_inputs: &mut [f64],
    ) -> Result<(), NoiseError> {
        circuit.check_backward(theta, inputs, batch, grad_out, grad_theta, grad_inputs)?;
        self.validate()?;
        let (n, nl, dim) = (circuit.qubits(), circuit.num_inputs(), circuit.dim());
        if batch == 0 {
            grad_theta.fill(0.0); // a sum over no samples
            return Ok(());
        }
        let probabilities = shifted_probabilities(circuit, theta, inputs, batch, &self.noise)?;
        // Each shifted circuit draws its shots from a generator of its own, seeded from `rng` in the
        // circuits' order, so the estimates do not depend on which thread reads which circuit.
        let seeds: Vec<u64> = (0..2 * (theta.len() + nl)).map(|_| rng.next_u64()).collect();
        let mut outputs = vec![0.0; seeds.len() * batch * n];
        let circuits = outputs.chunks_mut(batch * n).zip(probabilities.chunks(batch * dim)).zip(&seeds);
        crate::parallel::for_each(circuits, &mut Vec::<()>::new(), |((out, probabilities), &seed), _| {
            let (samples, mut rng) = (out.chunks_mut(n).zip(probabilities.chunks(dim)), Rng::seed(seed));
            for (out, probabilities) in samples {
                match self.shots {
                    None => exact_z(probabilities, self.noise.readout, out),
                    Some(shots) => sampled_z(probabilities, shots, self.noise.readout, &mut rng, out),
                }
            }
        });
        shift_rule_vjp(n, nl, batch, grad_out, &outputs, grad_theta, grad_inputs);
        Ok(())
    }
}

/// The outcome probabilities of every circuit of the parameter-shift rule under `noise`, in the
/// order of [`shifted_angles`], each `batch` rows of 2^n (`batch` at least 1). Up to
/// [`MAX_HEISENBERG_QUBITS`] they come from the Heisenberg picture
/// ([`shifted_probabilities_heisenberg`]), about 2^n + 1 passes, fewer than the 14n or more
/// shifted circuits (n qubits, a layer at least); beyond, its 2^n observables outgrow memory and
/// each circuit is run.
fn shifted_probabilities(circuit: &Circuit, theta: &[f64], inputs: &[f64], batch: usize, noise: &Noise) -> Result<Vec<f64>, NoiseError> {
    if circuit.qubits() <= MAX_HEISENBERG_QUBITS {
        shifted_probabilities_heisenberg(circuit, theta, inputs, batch, noise)
    } else {
        shifted_probabilities_by_runs(circuit, theta, inputs, batch, noise)
    }
}

/// Samples per piece of the density matrix's gradients, which the cores share: a piece's kept
/// states (and the Heisenberg picture's 2^n observables of it) then stay within a core's cache
/// at 4 qubits, and its memory is reused from one piece to the next rather than mapped afresh.
const PIECE: usize = 8;

/// Largest circuit whose shifted circuits' probabilities come from the Heisenberg picture: its
/// 2^n observables of a piece of samples are 8^n x PIECE complex entries (32 MiB at 6 qubits).
const MAX_HEISENBERG_QUBITS: usize = 6;

/// [`shifted_probabilities`] by running each shifted circuit on the density matrix.
fn shifted_probabilities_by_runs(
    circuit: &Circuit,
    theta: &[f64],
    inputs: &[f64],
    batch: usize,
    noise: &Noise,
) -> Result<Vec<f64>, NoiseError> {
    let (nl, dim) = (circuit.num_inputs(), circuit.dim());
    let circuits = 2 * (theta.len() + nl);
    let (mut out, mut results) = (vec![0.0; circuits * batch * dim], vec![Ok(()); circuits]);
    let circuits = out.chunks_mut(batch * dim).zip(results.iter_mut()).enumerate();
    crate::parallel::for_each(circuits, &mut Vec::<()>::new(), |(shift, (rows, result)), _| {
        let (theta, inputs) = shifted_angles(theta, inputs, nl, shift);
        *result = DensityMatrix::run(circuit, &theta, &inputs, batch, noise).map(|rho| {
            rows.chunks_mut(dim).enumerate().for_each(|(s, row)| row.copy_from_slice(&rho.probabilities(s)));
        });
    });
    results.into_iter().collect::<Result<(), NoiseError>>()?;
    Ok(out)
}

/// [`shifted_probabilities`] in the Heisenberg picture: outcome a's projector is walked back
/// through the circuit, all 2^n of them at once, by the adjoint of every channel and gate, as
/// [`adjoint_backward`] walks back its observable; at a rotation R(t) whose unitary left the
/// state sigma, the circuit with t shifted by s leaves R(s) sigma R(s)† there (rotations about one
/// axis compose), and outcome a's probability in it is Tr(Lambda_a R(s) sigma R(s)†), Lambda_a the
/// projector walked back to just after the rotation. So a forward and 2^n backward passes give
/// every shifted circuit's probabilities, not a pass each.
fn shifted_probabilities_heisenberg(
    circuit: &Circuit,
    theta: &[f64],
    inputs: &[f64],
    batch: usize,
    noise: &Noise,
) -> Result<Vec<f64>, NoiseError> {
    let (nl, dim) = (circuit.num_inputs(), circuit.dim());
    let circuits = 2 * (theta.len() + nl);
    // Each piece of samples on its own, every circuit's rows for its samples; then put together.
    let pieces =
        by_pieces(batch, &|first, size| shifted_probabilities_of(circuit, theta, &inputs[first * nl..(first + size) * nl], size, noise))?;
    let mut out = vec![0.0; circuits * batch * dim];
    for (first, size, piece) in pieces {
        for (circuit_rows, piece_rows) in out.chunks_mut(batch * dim).zip(piece.chunks(size * dim)) {
            circuit_rows[first * dim..(first + size) * dim].copy_from_slice(piece_rows);
        }
    }
    Ok(out)
}

/// What [`by_pieces`] runs for a piece: `work(first sample, size)`. One type for every caller, so
/// the work is shared out by one compiled function.
type PieceWork<'a> = dyn Fn(usize, usize) -> Result<Vec<f64>, NoiseError> + Sync + 'a;

/// The batch in pieces of [`PIECE`] samples, each piece's work run on the cores that are free:
/// each piece's result, in the pieces' order, with where it begins and its size.
fn by_pieces(batch: usize, work: &PieceWork) -> Result<Vec<(usize, usize, Vec<f64>)>, NoiseError> {
    let pieces: Vec<(usize, usize)> = (0..batch).step_by(PIECE).map(|first| (first, PIECE.min(batch - first))).collect();
    let mut results: Vec<Result<Vec<f64>, NoiseError>> = pieces.iter().map(|_| Ok(Vec::new())).collect();
    crate::parallel::for_each(pieces.iter().zip(results.iter_mut()), &mut Vec::<()>::new(), |(&(first, size), result), _| {
        *result = work(first, size);
    });
    pieces.into_iter().zip(results).map(|((first, size), result)| result.map(|piece| (first, size, piece))).collect()
}

/// [`shifted_probabilities_heisenberg`] of one piece of `batch` samples.
fn shifted_probabilities_of(circuit: &Circuit, theta: &[f64], inputs: &[f64], batch: usize, noise: &Noise) -> Result<Vec<f64>, NoiseError> {
    let (n, dim) = (circuit.qubits(), circuit.dim());
    let mut kept = Vec::new();
    let rho = DensityMatrix::run_keeping(circuit, theta, inputs, batch, noise, |sigma| kept.push(sigma.clone()))?;
    // The projectors, sample-innermost: observable a of sample s is "sample" a * batch + s.
    let observables = dim * batch;
    let mut lambda = DensityMatrix { qubits: n, batch: observables, re: vec![0.0; rho.re.len() * dim], im: vec![0.0; rho.im.len() * dim] };
    for a in 0..dim {
        let at = (a * dim + a) * observables + a * batch;
        lambda.re[at..at + batch].fill(1.0);
    }
    let mut out = vec![0.0; 2 * (theta.len() + circuit.num_inputs()) * batch * dim];
    let (mut cos, mut sin, mut tiled_cos, mut tiled_sin, mut scratch) = (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (quarter_cos, quarter_sin) = (vec![FRAC_PI_4.cos(); batch], vec![FRAC_PI_4.sin(); batch]);
    let (minus_quarter_sin, mut products) = (vec![-FRAC_PI_4.sin(); batch], [Vec::new(), Vec::new()]);
    for gate in circuit.gates().iter().rev() {
        match *gate {
            Gate::Rotation { axis, qubit, angle } => {
                lambda.depolarize_and_damp_adjoint(qubit, noise.depolarizing, noise.amplitude_damping);
                let sigma = kept.pop().expect("a state kept for every rotation");
                let index = match angle {
                    Angle::Theta(j) => j,
                    Angle::Input(k) => theta.len() + k,
                };
                // R(pi/2) sigma R(pi/2)† and R(-pi/2) sigma R(-pi/2)†: half angles of +-pi/4.
                let shifted = [&quarter_sin, &minus_quarter_sin].map(|sin| {
                    let mut shifted = sigma.clone();
                    shifted.conjugate_by_rotation(axis, qubit, &quarter_cos, sin, &mut scratch);
                    shifted
                });
                trace_products(&lambda, &shifted, &mut products);
                for (shift, products) in products.iter().enumerate() {
                    let rows = &mut out[(2 * index + shift) * batch * dim..][..batch * dim];
                    for (a, products) in products.chunks(batch).enumerate() {
                        products.iter().enumerate().for_each(|(s, &p)| rows[s * dim + a] = p.max(0.0));
                    }
                }
                // Lambda <- U† Lambda U, each sample's half angles for each of its observables.
                circuit.half_angles(angle, theta, inputs, batch, -1.0, &mut cos, &mut sin);
                tiled_cos.clear();
                tiled_sin.clear();
                for _ in 0..dim {
                    tiled_cos.extend_from_slice(&cos);
                    tiled_sin.extend_from_slice(&sin);
                }
                lambda.conjugate_by_rotation(axis, qubit, &tiled_cos, &tiled_sin, &mut scratch);
            }
            Gate::Cz { control, target } => lambda.cz_and_channels_adjoint(control, target, noise, &mut scratch),
        }
    }
    Ok(out)
}

/// products[k][a * batch + s] = Tr(Lambda_a rhos[k]_s), `lambda` holding the observables of the
/// states' samples sample-innermost: both shifted states of a rotation in one pass over the
/// observables, which outweigh them. Both are Hermitian, so the trace is real, and entry (c, r)'s
/// share is the conjugate of (r, c)'s: the diagonal and twice the upper triangle's real parts.
fn trace_products(lambda: &DensityMatrix, rhos: &[DensityMatrix; 2], products: &mut [Vec<f64>; 2]) {
    let (dim, batch, observables) = (lambda.dim(), rhos[0].batch, lambda.batch);
    for products in products.iter_mut() {
        products.clear();
        products.resize(observables, 0.0);
    }
    let [first, second] = products;
    for r in 0..dim {
        for c in r..dim {
            let weight = if r == c { 1.0 } else { 2.0 };
            // Re(Lambda[r][c] rho[c][r]) = Re(Lambda[r][c] conj(rho[r][c])).
            let (l, x) = ((r * dim + c) * observables, (r * dim + c) * batch);
            let (lambda_re, lambda_im) = (&lambda.re[l..l + observables], &lambda.im[l..l + observables]);
            let [(re_0, im_0), (re_1, im_1)] = rhos.each_ref().map(|rho| (&rho.re[x..x + batch], &rho.im[x..x + batch]));
            let entries = first.chunks_mut(batch).zip(second.chunks_mut(batch)).zip(lambda_re.chunks(batch).zip(lambda_im.chunks(batch)));
            for ((first, second), (lambda_re, lambda_im)) in entries {
                for s in 0..batch {
                    first[s] += weight * (lambda_re[s] * re_0[s] + lambda_im[s] * im_0[s]);
                    second[s] += weight * (lambda_re[s] * re_1[s] + lambda_im[s] * im_1[s]);
                }
            }
        }
    }
}

/// The exact vector-Jacobian product of a batch under `noise` (no shots) by the adjoint method on
/// the density matrix: the observable O = (1-2r) sum_i g_i Z_i is walked back through the adjoint
/// of every channel and gate (the Heisenberg picture), and a rotation about P whose unitary left
/// the state sigma has derivative Im Tr(Lambda P sigma), Lambda the observable walked back to just
/// after it: the density-matrix form of the state vector's Im <lambda|P|psi>. The states sigma are
/// kept from the forward pass (one per rotation), piece by piece of samples ([`PIECE`]).
#[allow(clippy::too_many_arguments)]
pub fn adjoint_backward(
    circuit: &Circuit,
    theta: &[f64],
    inputs: &[f64],
    batch: usize,
    noise: &Noise,
    grad_out: &[f64],
    grad_theta: &mut [f64],
    grad_inputs: &mut [f64],
) -> Result<(), NoiseError> {
    circuit.check_backward(theta, inputs, batch, grad_out, grad_theta, grad_inputs)?;
    let (n, nl) = (circuit.qubits(), circuit.num_inputs());
    // Piece by piece of samples, spread over the cores; theta's gradient summed in their order.
    let pieces = by_pieces(batch, &|first, size| {
        let (inputs, grad_out) = (&inputs[first * nl..(first + size) * nl], &grad_out[first * n..(first + size) * n]);
        adjoint_backward_piece(circuit, theta, inputs, size, noise, grad_out)
    })?;
    grad_theta.fill(0.0);
    for (first, size, piece) in pieces {
        let (piece_theta, piece_inputs) = piece.split_at(theta.len());
        grad_theta.iter_mut().zip(piece_theta).for_each(|(g, p)| *g += p);
        grad_inputs[first * nl..(first + size) * nl].copy_from_slice(piece_inputs);
    }
    Ok(())
}

/// [`adjoint_backward`] of one piece of `batch` samples: its share of theta's gradient, then its
/// inputs' gradients.
fn adjoint_backward_piece(
    circuit: &Circuit,
    theta: &[f64],
    inputs: &[f64],
    batch: usize,
    noise: &Noise,
    grad_out: &[f64],
) -> Result<Vec<f64>, NoiseError> {
    let (n, nl, dim) = (circuit.qubits(), circuit.num_inputs(), circuit.dim());
    let mut kept = Vec::new();
    let mut observable = DensityMatrix::run_keeping(circuit, theta, inputs, batch, noise, |sigma| kept.push(sigma.clone()))?;
    // Lambda = O, diagonal.
    observable.re.fill(0.0);
    observable.im.fill(0.0);
    for a in 0..dim {
        for s in 0..batch {
            observable.re[(a * dim + a) * batch + s] = (1.0 - 2.0 * noise.readout) * z_weight(a, &grad_out[s * n..(s + 1) * n]);
        }
    }
    let mut gradients = vec![0.0; theta.len() + batch * nl];
    let (grad_theta, grad_inputs) = gradients.split_at_mut(theta.len());
    let (mut cos, mut sin, mut grad, mut scratch) = (Vec::new(), Vec::new(), vec![0.0; batch], Vec::new());
    let lambda = &mut observable;
    for gate in circuit.gates().iter().rev() {
        match *gate {
            Gate::Rotation { axis, qubit, angle } => {
                lambda.depolarize_and_damp_adjoint(qubit, noise.depolarizing, noise.amplitude_damping);
                let sigma = kept.pop().expect("a state kept for every rotation");
                trace_lambda_p_sigma_im(lambda, axis, qubit, &sigma, &mut grad);
                match angle {
                    Angle::Theta(j) => grad_theta[j] = grad.iter().sum(),
                    Angle::Input(k) => (0..batch).for_each(|s| grad_inputs[s * nl + k] = grad[s]),
                }
                // Lambda <- U† Lambda U: the inverse rotation.
                circuit.half_angles(angle, theta, inputs, batch, -1.0, &mut cos, &mut sin);
                lambda.conjugate_by_rotation(axis, qubit, &cos, &sin, &mut scratch);
            }
            Gate::Cz { control, target } => lambda.cz_and_channels_adjoint(control, target, noise, &mut scratch),
        }
    }
    Ok(gradients)
}

/// CZ on a 4x4 block of its two qubits (see [`DensityMatrix::map_pair_blocks`]): the entries
/// whose row or column, not both, is |11> change sign.
fn cz_block(x: &mut [&mut [f64]; 16]) {
    for (k, entry) in x.iter_mut().enumerate() {
        if (k / 4 == 3) != (k % 4 == 3) {
            entry.iter_mut().for_each(|v| *v = -*v);
        }
    }
}

/// The two-qubit depolarising channel with p on a 4x4 block of its qubits, `trace` the room for
/// the block's trace, sample by sample. The 15 non-identity Pauli pairs and the identity together
/// twirl the block to its trace times I/4, so the channel is (1 - 16p/15) rho + (16p/15) (I/4 ⊗ Tr_ab rho).
fn depolarize_pair_block(x: &mut [&mut [f64]; 16], p: f64, trace: &mut [f64]) {
    if p == 0.0 {
        return;
    }
    let (scale, spread) = (1.0 - 16.0 * p / 15.0, 4.0 * p / 15.0);
    trace.copy_from_slice(x[0]);
    for k in [5, 10, 15] {
        trace.iter_mut().zip(x[k].iter()).for_each(|(t, &v)| *t += v);
    }
    x.iter_mut().for_each(|entry| entry.iter_mut().for_each(|v| *v *= scale));
    for k in [0, 5, 10, 15] {
        x[k].iter_mut().zip(trace.iter()).for_each(|(v, &t)| *v += spread * t);
    }
}

/// Depolarising with p, then amplitude damping with gamma, on one 2x2 block [[a, b], [c, d]] of
/// a qubit's row and column bits. (1-p) rho + p/3 (X rho X + Y rho Y + Z rho Z) mixes the diagonal
/// by 2p/3 and shrinks the off-diagonal by 1 - 4p/3; damping gives
/// [[a + gamma d, k b], [k c, (1-gamma) d]], k = sqrt(1 - gamma).
fn depolarize_and_damp_block(p: f64, gamma: f64) -> impl Fn([f64; 4]) -> [f64; 4] {
    let (keep, mix, shrink) = (1.0 - 2.0 * p / 3.0, 2.0 * p / 3.0, 1.0 - 4.0 * p / 3.0);
    let k = (1.0 - gamma).sqrt();
    move |[a, b, c, d]| {
        let (a, d) = (keep * a + mix * d, keep * d + mix * a);
        [a + gamma * d, k * shrink * b, k * shrink * c, (1.0 - gamma) * d]
    }
}

/// The adjoint of [`depolarize_and_damp_block`], for an observable: damping's adjoint
/// [[a, k b], [k c, (1-gamma) d + gamma a]], then depolarising, which is its own.
fn depolarize_and_damp_adjoint_block(p: f64, gamma: f64) -> impl Fn([f64; 4]) -> [f64; 4] {
    let (keep, mix, shrink) = (1.0 - 2.0 * p / 3.0, 2.0 * p / 3.0, 1.0 - 4.0 * p / 3.0);
    let k = (1.0 - gamma).sqrt();
    move |[a, b, c, d]| {
        let d = (1.0 - gamma) * d + gamma * a;
        [keep * a + mix * d, shrink * k * b, shrink * k * c, keep * d + mix * a]
    }
}

/// Applies `f`, a map of one qubit's 2x2 blocks, to that qubit of a 4x4 block (`bit` 0: the
/// block's first qubit, 1: its second).
fn map_pair_qubit(x: &mut [&mut [f64]; 16], bit: usize, f: &impl Fn([f64; 4]) -> [f64; 4]) {
    let m = 1 << bit;
    for r in (0..4).filter(|r| r & m == 0) {
        for c in (0..4).filter(|c| c & m == 0) {
            let at = [4 * r + c, 4 * r + (c | m), 4 * (r | m) + c, 4 * (r | m) + (c | m)];
            let [a, b, c, d] = x.get_disjoint_mut(at).expect("a block's four entries are distinct");
            for (((a, b), c), d) in a.iter_mut().zip(b.iter_mut()).zip(c.iter_mut()).zip(d.iter_mut()) {
                [*a, *b, *c, *d] = f([*a, *b, *c, *d]);
            }
        }
    }
}

/// grad[s] = Im Tr(Lambda P_q sigma) = Im sum_{r,c} Lambda[r][c] (P_q sigma)[c][r], per sample.
fn trace_lambda_p_sigma_im(lambda: &DensityMatrix, axis: Axis, q: usize, sigma: &DensityMatrix, grad: &mut [f64]) {
    let (dim, batch, m) = (lambda.dim(), lambda.batch, 1 << q);
    grad.fill(0.0);
    for r in 0..dim {
        for c in 0..dim {
            // (P sigma)[c][r] = coefficient * sigma[source][r].
            let bit = c & m != 0;
            let (source, coef_re, coef_im) = match axis {
                Axis::X => (c ^ m, 1.0, 0.0),
                Axis::Y => (c ^ m, 0.0, if bit { 1.0 } else { -1.0 }),
                Axis::Z => (c, if bit { -1.0 } else { 1.0 }, 0.0),
            };
            let (l, x) = ((r * dim + c) * batch, (source * dim + r) * batch);
            let (lambda_re, lambda_im) = (&lambda.re[l..l + batch], &lambda.im[l..l + batch]);
            let (sigma_re, sigma_im) = (&sigma.re[x..x + batch], &sigma.im[x..x + batch]);
            let terms = grad.iter_mut().zip(lambda_re.iter().zip(lambda_im)).zip(sigma_re.iter().zip(sigma_im));
            for ((g, (lr, li)), (sr, si)) in terms {
                // (coef * sigma) = (cr sr - ci si) + i (cr si + ci sr); Im(Lambda * that).
                let (pr, pi) = (coef_re * sr - coef_im * si, coef_re * si + coef_im * sr);
                *g += lr * pi + li * pr;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The outcome the inverse cumulative distribution gives `bits`, by its definition: the count
    /// of cumulative probabilities at or below the uniform, the last outcome at most.
    fn outcome_by_count(probabilities: &[f64], bits: u64) -> usize {
        let total: f64 = probabilities.iter().sum();
        let u = Rng::unit(bits) * total;
        let mut cumulative = 0.0;
        let below = probabilities.iter().filter(|&&p| {
            cumulative += p;
            cumulative <= u
        });
        below.count().min(probabilities.len() - 1)
    }

    /// The table and its searches draw what the count does, at every bucket's edges and between,
    /// with 2^8, 2^3 and one bucket (the tables of 1000, 10 and 1 shots): for peaked and flat
    /// distributions, zeros, a sum that falls by a hair, one outcome, 2^10 outcomes (more than
    /// buckets), and cumulative sums that draws equal, on a bucket's edge and inside one.
    #[test]
    fn outcomes_drawn_by_the_table_are_those_of_the_count() {
        let mut rng = Rng::seed(21);
        let peaked = |n: usize, rng: &mut Rng| (0..n).map(|_| rng.uniform().powi(8)).collect::<Vec<f64>>();
        let top_bits = |bits: u32, value: u64| value << (crate::rng::UNIFORM_BITS - bits);
        let (edge, inside) = (Rng::unit(top_bits(8, 3)), Rng::unit(top_bits(8, 5) + 12345));
        let cases = [
            peaked(16, &mut rng),
            vec![1.0 / 16.0; 16],
            vec![0.0, 0.5, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0],
            vec![0.25, 0.25, -1e-17, 0.5],
            vec![1.0],
            peaked(1024, &mut rng),
            vec![edge, 0.5 - edge, 0.25, 0.25],
            vec![inside, 0.5 - inside, 0.5],
            vec![0.3, 0.3, 0.3],
        ];
        for (bucket_bits, shots) in [(8, 1000), (3, 10), (0, 1)] {
            for probabilities in &cases {
                let sampler = OutcomeSampler::new(probabilities, shots);
                assert_eq!(sampler.counts_at_buckets.len(), (1 << bucket_bits) + 1, "{shots} shots");
                let edges = (0..=1 << bucket_bits)
                    .flat_map(|b| [top_bits(bucket_bits, b).wrapping_sub(1), top_bits(bucket_bits, b), top_bits(bucket_bits, b) + 1]);
                let (total, draws): (f64, f64) = (probabilities.iter().sum(), (1u64 << crate::rng::UNIFORM_BITS) as f64);
                let sums = probabilities.iter().scan(0.0, |sum, p| {
                    *sum += p;
                    Some(*sum)
                });
                let on_sums: Vec<u64> =
                    sums.flat_map(|c| [-1, 0, 1].map(|d| ((c / total * draws) as u64).wrapping_add_signed(d))).collect();
                let random: Vec<u64> = (0..20_000).map(|_| rng.uniform_bits()).collect();
                for bits in edges.chain(on_sums).filter(|&bits| bits < 1 << crate::rng::UNIFORM_BITS).chain(random) {
                    assert_eq!(sampler.outcome(bits), outcome_by_count(probabilities, bits), "bits {bits:#x} of {probabilities:?}");
                }
            }
        }
    }

    /// The Heisenberg picture's probabilities are those of each shifted circuit run on its own,
    /// for a batch whose last piece is not a whole one.
    #[test]
    fn shifted_probabilities_are_those_of_each_shifted_circuit() {
        let (circuit, batch) = (Circuit::new(3, 2).unwrap(), PIECE + 3);
        let mut rng = Rng::seed(12);
        let theta: Vec<f64> = (0..circuit.num_theta()).map(|_| rng.range(-3.0, 3.0)).collect();
        let inputs: Vec<f64> = (0..batch * circuit.num_inputs()).map(|_| rng.range(-3.0, 3.0)).collect();
        let noise = Noise { depolarizing: 0.02, depolarizing_2q: 0.05, amplitude_damping: 0.03, readout: 0.1 };
        let heisenberg = shifted_probabilities_heisenberg(&circuit, &theta, &inputs, batch, &noise).unwrap();
        let runs = shifted_probabilities_by_runs(&circuit, &theta, &inputs, batch, &noise).unwrap();
        assert_eq!(heisenberg.len(), runs.len());
        let worst = heisenberg.iter().zip(&runs).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-13, "largest difference {worst:e}");
        // and they are probabilities, of circuits that differ.
        assert!(runs.chunks(circuit.dim()).all(|p| (p.iter().sum::<f64>() - 1.0).abs() < 1e-12));
        assert!(runs[..circuit.dim()] != runs[batch * circuit.dim()..][..circuit.dim()]);
    }
}
