//! The circuit under noise against cirq's density-matrix simulator (tests/data/noise), against the
//! state vector without noise, and shots against the exact expectations they estimate.

use qrl_core::circuit::{Circuit, Workspace};
use qrl_core::noise::{self, DensityMatrix, Measurement, Noise, NoiseError};
use qrl_core::rng::Rng;
use serde::Deserialize;
use std::process::Command;

#[derive(Deserialize)]
struct NoisyCase {
    qubits: usize,
    layers: usize,
    theta: Vec<f64>,
    inputs: Vec<f64>,
    noise: Noise,
    expectations: Vec<f64>,
    noiseless_expectations: Vec<f64>,
}

fn cirq_cases() -> Vec<NoisyCase> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/noise/cases.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).expect("cases.json parses")
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn state_vector(circuit: &Circuit, theta: &[f64], inputs: &[f64], batch: usize) -> Vec<f64> {
    let mut out = vec![0.0; batch * circuit.qubits()];
    circuit.forward(&mut Workspace::default(), theta, inputs, batch, &mut out).unwrap();
    out
}

/// A circuit of `shape` with angles θ ~ N(0, 1) and `batch` rows of inputs uniform in [-3, 3), and
/// the generator that drew them, for what the test draws next.
fn random_case(shape: (usize, usize), batch: usize, seed: u64) -> (Circuit, Vec<f64>, Vec<f64>, Rng) {
    let circuit = Circuit::new(shape.0, shape.1).unwrap();
    let mut rng = Rng::seed(seed);
    let theta: Vec<f64> = (0..circuit.num_theta()).map(|_| rng.normal()).collect();
    let inputs: Vec<f64> = (0..batch * circuit.num_inputs()).map(|_| rng.range(-3.0, 3.0)).collect();
    (circuit, theta, inputs, rng)
}

#[test]
fn every_cirq_noise_case_matches_and_without_noise_equals_the_state_vector() {
    let cases = cirq_cases();
    assert!(cases.iter().any(|c| c.noise.depolarizing_2q > 0.0 && c.noise.amplitude_damping > 0.0 && c.noise.readout > 0.0));
    for (k, case) in cases.iter().enumerate() {
        let circuit = Circuit::new(case.qubits, case.layers).unwrap();
        let rho = DensityMatrix::run(&circuit, &case.theta, &case.inputs, 1, &case.noise).unwrap();
        let noisy = rho.expectations(case.noise.readout);
        // Both are exact simulations: they agree to rounding (2e-15), the noise moves ⟨Z⟩ by 0.03 to 0.4.
        assert!(max_abs_diff(&noisy, &case.expectations) < 1e-12, "case {k}: {noisy:?} vs cirq {:?}", case.expectations);
        assert!((rho.traces()[0] - 1.0).abs() < 1e-12, "case {k}: the channels keep the trace");
        let clean = DensityMatrix::run(&circuit, &case.theta, &case.inputs, 1, &Noise::default()).unwrap();
        let exact = state_vector(&circuit, &case.theta, &case.inputs, 1);
        assert!(max_abs_diff(&clean.expectations(0.0), &exact) < 1e-12, "case {k}: noiseless, the two simulators agree");
        assert!(max_abs_diff(&exact, &case.noiseless_expectations) < 1e-10, "case {k}: and equal cirq's");
    }
}

#[test]
fn a_batch_is_each_sample_alone_and_noise_shrinks_the_bloch_vectors() {
    let (circuit, theta, inputs, _) = random_case((4, 2), 3, 3);
    let noise = Noise { depolarizing: 0.01, depolarizing_2q: 0.02, amplitude_damping: 0.005, readout: 0.0 };
    let batch = DensityMatrix::run(&circuit, &theta, &inputs, 3, &noise).unwrap();
    let nl = circuit.num_inputs();
    for s in 0..3 {
        let alone = DensityMatrix::run(&circuit, &theta, &inputs[s * nl..(s + 1) * nl], 1, &noise).unwrap();
        assert_eq!(&batch.expectations(0.0)[s * 4..(s + 1) * 4], &alone.expectations(0.0)[..]);
        assert_eq!(batch.bloch_vectors(s), alone.bloch_vectors(0));
        // Noiseless, a qubit's Bloch vector is the state vector's; with noise it is shorter.
        let pure = DensityMatrix::run(&circuit, &theta, &inputs[s * nl..(s + 1) * nl], 1, &Noise::default()).unwrap();
        let expected = circuit.bloch_vectors(&theta, &inputs[s * nl..(s + 1) * nl]).unwrap();
        for (q, (got, want)) in pure.bloch_vectors(0).iter().zip(&expected).enumerate() {
            assert!(max_abs_diff(got, want) < 1e-12, "qubit {q}: {got:?} vs the state vector's {want:?}");
        }
        let length = |v: &[f64; 3]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
        for (noisy, clean) in alone.bloch_vectors(0).iter().zip(pure.bloch_vectors(0)) {
            assert!(length(noisy) < length(&clean), "a noisy qubit is more mixed: {noisy:?} vs {clean:?}");
        }
    }
}

#[test]
fn full_depolarising_and_full_damping_reach_their_fixed_points() {
    let circuit = Circuit::new(2, 1).unwrap();
    let theta = vec![0.3; circuit.num_theta()];
    let inputs = vec![0.7; circuit.num_inputs()];
    // p1 = 3/4 turns every qubit after every rotation into I/2: nothing is left to measure.
    let mixed = DensityMatrix::run(&circuit, &theta, &inputs, 1, &Noise { depolarizing: 0.75, ..Noise::default() }).unwrap();
    assert!(mixed.expectations(0.0).iter().all(|z| z.abs() < 1e-12), "{:?}", mixed.expectations(0.0));
    // gamma = 1 after the last gates leaves |0…0>.
    let ground = DensityMatrix::run(&circuit, &theta, &inputs, 1, &Noise { amplitude_damping: 1.0, ..Noise::default() }).unwrap();
    assert!(ground.expectations(0.0).iter().all(|z| (z - 1.0).abs() < 1e-12));
    assert!(ground.expectations(0.25).iter().all(|z| (z - 0.5).abs() < 1e-12), "readout 1/4: 1 - 2r");
}

/// Under readout error r each bit read is the measured one flipped with probability r: ⟨Z_i⟩ reads
/// (1 - 2r)⟨Z_i⟩, and two qubits' estimates from the same shots keep their outcome's correlation,
/// scaled by (1 - 2r)^2: cov = (1 - 2r)^2 (⟨Z_i Z_j⟩ - ⟨Z_i⟩⟨Z_j⟩) / N, by hand from rho's diagonal.
#[test]
fn shots_under_readout_error_keep_the_qubits_correlation() {
    let (circuit, theta, inputs, _) = random_case((4, 4), 1, 3);
    let rho = DensityMatrix::run(&circuit, &theta, &inputs, 1, &Noise::default()).unwrap();
    let p = rho.probabilities(0);
    let z = |outcome: usize, i: usize| if outcome >> i & 1 == 1 { -1.0 } else { 1.0 };
    let mean_z = |i: usize| p.iter().enumerate().map(|(o, &p)| p * z(o, i)).sum::<f64>();
    let mean_zz = |i: usize, j: usize| p.iter().enumerate().map(|(o, &p)| p * z(o, i) * z(o, j)).sum::<f64>();
    let pairs = (0..4).flat_map(|i| (i + 1..4).map(move |j| (i, j)));
    let covariance = |(i, j): (usize, usize)| mean_zz(i, j) - mean_z(i) * mean_z(j);
    let (i, j) = pairs.max_by(|&a, &b| covariance(a).abs().total_cmp(&covariance(b).abs())).unwrap();
    assert!(covariance((i, j)).abs() > 0.2, "the circuit entangles a pair: {}", covariance((i, j)));

    let (readout, shots, draws) = (0.1, 40, 10_000);
    let scale = 1.0 - 2.0 * readout;
    let mut sampler = Rng::stream(8, "readout");
    let estimates: Vec<Vec<f64>> = (0..draws).map(|_| rho.sample_expectations(shots, readout, &mut sampler).unwrap()).collect();
    let mean = |q: usize| estimates.iter().map(|e| e[q]).sum::<f64>() / draws as f64;
    let (mi, mj) = (mean(i), mean(j));
    let sample_cov = estimates.iter().map(|e| (e[i] - mi) * (e[j] - mj)).sum::<f64>() / (draws - 1) as f64;
    let expected_cov = scale * scale * covariance((i, j)) / shots as f64;
    let var = |q: usize| (1.0 - (scale * mean_z(q)).powi(2)) / shots as f64;
    // Means within 4 standard errors; the covariance within 5 (its error about sqrt(var_i var_j / draws)).
    for (q, m) in [(i, mi), (j, mj)] {
        assert!((m - scale * mean_z(q)).abs() < 4.0 * (var(q) / draws as f64).sqrt(), "qubit {q}: {m} vs {}", scale * mean_z(q));
    }
    let error = (var(i) * var(j) / draws as f64).sqrt();
    assert!((sample_cov - expected_cov).abs() < 5.0 * error, "cov {sample_cov} vs {expected_cov} (error {error})");
    // Readout 1 flips every bit: the same outcomes (drawn first, from the same generator state) read negated.
    let measured = rho.sample_expectations(shots, 0.0, &mut Rng::seed(4)).unwrap();
    let flipped = rho.sample_expectations(shots, 1.0, &mut Rng::seed(4)).unwrap();
    assert_eq!(flipped, measured.iter().map(|z| -z).collect::<Vec<_>>());
}

#[test]
fn shots_estimate_the_exact_expectations_with_the_binomial_spread() {
    let (circuit, theta, inputs, _) = random_case((4, 4), 1, 11);
    let noise = Noise { depolarizing: 1e-3, depolarizing_2q: 1e-2, amplitude_damping: 3e-4, readout: 1e-2 };
    let rho = DensityMatrix::run(&circuit, &theta, &inputs, 1, &noise).unwrap();
    let exact = rho.expectations(noise.readout);
    let (shots, draws) = (100, 400);
    let mut sampler = Rng::stream(5, "shots");
    let estimates: Vec<Vec<f64>> = (0..draws).map(|_| rho.sample_expectations(shots, noise.readout, &mut sampler).unwrap()).collect();
    for i in 0..4 {
        let values: Vec<f64> = estimates.iter().map(|e| e[i]).collect();
        let mean = values.iter().sum::<f64>() / draws as f64;
        let variance = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (draws - 1) as f64;
        let binomial = (1.0 - exact[i] * exact[i]) / shots as f64;
        // The mean of 400 draws lies within 4 standard errors; the variance within 25% of (1 - z^2)/N.
        assert!((mean - exact[i]).abs() < 4.0 * (binomial / draws as f64).sqrt(), "qubit {i}: mean {mean}, exact {}", exact[i]);
        assert!((variance / binomial - 1.0).abs() < 0.25, "qubit {i}: variance {variance}, binomial {binomial}");
        assert!(values.iter().all(|v| (v * shots as f64).fract().abs() < 1e-9), "a count of ±1s over {shots}");
    }
    let again = rho.sample_expectations(shots, noise.readout, &mut Rng::stream(5, "shots")).unwrap();
    assert_eq!(again, estimates[0], "the same seed, the same shots");
    let one = rho.sample_expectations(1, 0.0, &mut sampler).unwrap();
    assert!(one.iter().all(|z| z.abs() == 1.0), "one shot reads ±1: {one:?}");
    assert_eq!(rho.sample_expectations(0, 0.0, &mut sampler), Err(NoiseError::Shots));
}

#[test]
fn bad_noise_is_named() {
    let circuit = Circuit::new(2, 1).unwrap();
    let (theta, inputs) = (vec![0.0; circuit.num_theta()], vec![0.0; circuit.num_inputs()]);
    let run = |noise: Noise| DensityMatrix::run(&circuit, &theta, &inputs, 1, &noise).unwrap_err().to_string();
    assert_eq!(run(Noise { readout: 1.5, ..Noise::default() }), "noise.readout must be a probability between 0 and 1, got 1.5");
    assert_eq!(
        run(Noise { depolarizing: f64::NAN, ..Noise::default() }),
        "noise.depolarizing must be a probability between 0 and 1, got NaN"
    );
    let big = Circuit::new(11, 1).unwrap();
    let err = DensityMatrix::run(&big, &vec![0.0; big.num_theta()], &vec![0.0; big.num_inputs()], 1, &Noise::default()).unwrap_err();
    assert_eq!(err, NoiseError::Qubits(11));
    let err = serde_json::from_str::<Noise>(r#"{"depolarising": 0.1}"#).unwrap_err().to_string();
    assert!(err.contains("unknown field `depolarising`"), "{err}");
}

#[test]
fn parameter_shift_under_noise_is_the_derivative_of_the_density_matrix() {
    let (circuit, theta, inputs, _) = random_case((3, 2), 1, 8);
    let noise = Noise { depolarizing: 0.02, depolarizing_2q: 0.05, amplitude_damping: 0.01, readout: 0.03 };
    let exact = Measurement { noise, shots: None };
    let jac = exact.jacobians(&circuit, &theta, &inputs, &mut Rng::seed(0)).unwrap();
    let z = |t: &[f64], x: &[f64]| DensityMatrix::run(&circuit, t, x, 1, &noise).unwrap().expectations(noise.readout);
    let h = 1e-5;
    let central = |plus: Vec<f64>, minus: Vec<f64>| -> Vec<f64> { plus.iter().zip(&minus).map(|(p, m)| (p - m) / (2.0 * h)).collect() };
    for j in 0..theta.len() {
        let (mut up, mut down) = (theta.clone(), theta.clone());
        (up[j], down[j]) = (theta[j] + h, theta[j] - h);
        let fd = central(z(&up, &inputs), z(&down, &inputs));
        for (i, fd) in fd.iter().enumerate() {
            assert!((jac.theta[i][j] - fd).abs() < 1e-8, "d<Z{i}>/d theta{j}: shift {} vs differences {fd}", jac.theta[i][j]);
        }
    }
    for k in 0..inputs.len() {
        let (mut up, mut down) = (inputs.clone(), inputs.clone());
        (up[k], down[k]) = (inputs[k] + h, inputs[k] - h);
        let fd = central(z(&theta, &up), z(&theta, &down));
        for (i, fd) in fd.iter().enumerate() {
            assert!((jac.inputs[i][k] - fd).abs() < 1e-8, "d<Z{i}>/d x{k}");
        }
    }
    // Noiseless, it is the state vector's exact Jacobian.
    let clean = Measurement::default().jacobians(&circuit, &theta, &inputs, &mut Rng::seed(0)).unwrap();
    let adjoint = circuit.jacobians(&theta, &inputs).unwrap();
    for (a, b) in clean.theta.iter().chain(&clean.inputs).zip(adjoint.theta.iter().chain(&adjoint.inputs)) {
        assert!(max_abs_diff(a, b) < 1e-12);
    }
    // With shots, an estimate of it.
    let shot = Measurement { noise, shots: Some(20_000) }.jacobians(&circuit, &theta, &inputs, &mut Rng::seed(1)).unwrap();
    assert!(max_abs_diff(&shot.theta[0], &jac.theta[0]) < 0.05, "{:?} vs {:?}", shot.theta[0], jac.theta[0]);
}

#[test]
fn a_pqc_layer_under_noise_backpropagates_its_density_matrix_and_shots_repeat_by_seed() {
    use qrl_core::layers::{CircuitGradient, PqcLayer};
    let mut rng = Rng::seed(2);
    let mut layer = PqcLayer::new("pqc", Circuit::new(3, 2).unwrap(), CircuitGradient::Adjoint, &mut rng);
    let noise = Noise { depolarizing: 0.02, depolarizing_2q: 0.05, amplitude_damping: 0.01, readout: 0.03 };
    layer.set_measurement(Measurement { noise, shots: None }, 0).unwrap();
    let batch = 2;
    let x: Vec<f32> = (0..batch * 6).map(|_| rng.range(-2.0, 2.0) as f32).collect();
    let w: Vec<f32> = (0..batch * 3).map(|_| rng.normal() as f32).collect();
    // loss = sum w * <Z>, in f64 from the layer's own f64 output.
    let loss = |layer: &mut PqcLayer, x: &[f32]| -> f64 {
        let mut out = Vec::new();
        layer.forward(x, batch, &mut out).unwrap();
        layer.last_output().iter().zip(&w).map(|(z, &w)| z * w as f64).sum()
    };
    loss(&mut layer, &x);
    let mut grad_x = Vec::new();
    layer.theta.grad.fill(0.0);
    layer.backward(&w, &mut grad_x).unwrap();
    let h = 1e-2_f32; // the layer takes f32 angles: a step f32 resolves, second-order error ~h^2
    for k in 0..x.len() {
        let (mut up, mut down) = (x.clone(), x.clone());
        (up[k], down[k]) = (x[k] + h, x[k] - h);
        let fd = (loss(&mut layer, &up) - loss(&mut layer, &down)) / (2.0 * h as f64);
        assert!((grad_x[k] as f64 - fd).abs() < 1e-3, "dL/dx{k}: {} vs {fd}", grad_x[k]);
    }
    let theta = layer.theta.value.clone();
    for j in [0, 7, theta.len() - 1] {
        layer.theta.value[j] = theta[j] + h;
        let up = loss(&mut layer, &x);
        layer.theta.value[j] = theta[j] - h;
        let down = loss(&mut layer, &x);
        layer.theta.value[j] = theta[j];
        let fd = (up - down) / (2.0 * h as f64);
        assert!((layer.theta.grad[j] as f64 - fd).abs() < 1e-3, "dL/dtheta{j}: {} vs {fd}", layer.theta.grad[j]);
    }
    // Shots: the same seed draws the same estimates; and a bad setting is refused by name.
    let shots = |layer: &mut PqcLayer, seed| {
        layer.set_measurement(Measurement { noise, shots: Some(50) }, seed).unwrap();
        let mut out = Vec::new();
        layer.forward(&x, batch, &mut out).unwrap();
        out
    };
    assert_eq!(shots(&mut layer, 9), shots(&mut layer, 9));
    assert_ne!(shots(&mut layer, 9), shots(&mut layer, 10));
    let err = layer.set_measurement(Measurement { noise, shots: Some(0) }, 0).unwrap_err();
    assert_eq!(err, NoiseError::Shots);
}

#[test]
fn the_density_matrix_adjoint_equals_parameter_shift_with_every_channel() {
    let batch = 11; // more than one piece of samples for each method
    let (circuit, theta, inputs, mut rng) = random_case((4, 3), batch, 21);
    let grad_out: Vec<f64> = (0..batch * 4).map(|_| rng.normal()).collect();
    let settings = [
        Noise::default(),
        Noise { depolarizing: 0.03, ..Noise::default() },
        Noise { depolarizing_2q: 0.05, ..Noise::default() },
        Noise { amplitude_damping: 0.02, ..Noise::default() },
        Noise { depolarizing: 0.01, depolarizing_2q: 0.04, amplitude_damping: 0.01, readout: 0.05 },
    ];
    for noise in settings {
        let (mut gt_adj, mut gx_adj) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        noise::adjoint_backward(&circuit, &theta, &inputs, batch, &noise, &grad_out, &mut gt_adj, &mut gx_adj).unwrap();
        let (mut gt_ps, mut gx_ps) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        let exact = Measurement { noise, shots: None };
        exact.backward_parameter_shift(&circuit, &theta, &inputs, batch, &grad_out, &mut Rng::seed(0), &mut gt_ps, &mut gx_ps).unwrap();
        assert!(max_abs_diff(&gt_adj, &gt_ps) < 1e-12, "{noise:?}: d/d theta {:e}", max_abs_diff(&gt_adj, &gt_ps));
        assert!(max_abs_diff(&gx_adj, &gx_ps) < 1e-12, "{noise:?}: d/d x {:e}", max_abs_diff(&gx_adj, &gx_ps));
        assert!(gt_adj.iter().any(|g| g.abs() > 1e-3), "a real gradient");
    }
}

const THREADS_CHILD: &str = "QRL_SHOT_GRADIENT_CHILD";

/// The parameter-shift gradient under shots spreads its shifted circuits over the cores; each
/// draws its shots from a seed of its own, so the gradient is the same on one thread and on two.
/// The thread count is read once per process (`QRL_THREADS`), so each count runs in a child.
#[test]
fn the_gradient_under_shots_is_the_same_on_one_thread_and_on_two() {
    if std::env::var_os(THREADS_CHILD).is_some() {
        // A batch large enough that both threads take shifted circuits.
        let (circuit, batch) = (Circuit::new(4, 2).unwrap(), 64);
        let mut rng = Rng::seed(4);
        let theta: Vec<f64> = (0..circuit.num_theta()).map(|_| rng.range(-3.0, 3.0)).collect();
        let inputs: Vec<f64> = (0..batch * circuit.num_inputs()).map(|_| rng.range(-3.0, 3.0)).collect();
        let grad_out: Vec<f64> = (0..batch * circuit.qubits()).map(|_| rng.normal()).collect();
        let noise = Noise { depolarizing: 0.01, readout: 0.02, ..Noise::default() };
        let (mut gt, mut gx) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        let shots = Measurement { noise, shots: Some(100) };
        shots.backward(&circuit, &theta, &inputs, batch, &grad_out, &mut Rng::seed(7), &mut gt, &mut gx).unwrap();
        let bits: Vec<String> = gt.iter().chain(&gx).map(|g| format!("{:016x}", g.to_bits())).collect();
        println!("gradient {}", bits.join(" "));
        return;
    }
    let exe = std::env::current_exe().unwrap();
    let name = "the_gradient_under_shots_is_the_same_on_one_thread_and_on_two";
    let gradient_on = |threads: &str| {
        let out = Command::new(&exe)
            .args(["--exact", name, "--nocapture", "--test-threads", "1"])
            .env(THREADS_CHILD, "1")
            .env("QRL_THREADS", threads)
            .output()
            .unwrap();
        assert!(out.status.success(), "the child on {threads} thread(s) failed: {}", String::from_utf8_lossy(&out.stderr));
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        // libtest prints the test's name on the same line, before what the test prints.
        let line = stdout.lines().find_map(|l| l.split_once("gradient ")).map(|(_, bits)| bits.to_owned());
        line.unwrap_or_else(|| panic!("no gradient printed: {stdout}"))
    };
    let one = gradient_on("1");
    assert!(one.split(' ').any(|bits| u64::from_str_radix(bits, 16).unwrap() != 0), "a real gradient");
    assert_eq!(one, gradient_on("2"));
}
