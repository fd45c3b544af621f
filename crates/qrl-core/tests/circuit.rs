//! The circuit against cirq (tests/data/pqc), against its own parameter-shift gradients, and
//! against hand-computed states.

use qrl_core::circuit::{Circuit, CircuitError, Workspace};
use qrl_core::diagram::{draw, to_qasm};
use qrl_core::rng::Rng;
use std::f64::consts::{FRAC_PI_2, PI};

include!("common/pqc_case.rs");

fn cirq_cases() -> Vec<Case> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/pqc/cases.json");
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    serde_json::from_str(&text).expect("cases.json parses")
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

fn max_abs_diff_rows(a: &[Vec<f64>], b: &[Vec<f64>]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| max_abs_diff(x, y)).fold(0.0, f64::max)
}

/// The cirq values are exact to double precision, and so is our simulator: it agrees to 1e-10.
const CIRQ_TOLERANCE: f64 = 1e-10;

#[test]
fn every_cirq_case_matches_by_adjoint_and_by_parameter_shift() {
    let cases = cirq_cases();
    assert!(!cases.is_empty(), "cases.json holds no case");
    for (k, case) in cases.iter().enumerate() {
        let circuit = Circuit::new(case.qubits, case.layers).unwrap();
        for (method, jac) in [
            ("adjoint", circuit.jacobians(&case.theta, &case.inputs).unwrap()),
            ("parameter shift", circuit.jacobians_parameter_shift(&case.theta, &case.inputs).unwrap()),
        ] {
            let e = max_abs_diff(&jac.expectations, &case.cirq.expectations);
            let t = max_abs_diff_rows(&jac.theta, &case.cirq.theta);
            let x = max_abs_diff_rows(&jac.inputs, &case.cirq.inputs);
            assert!(
                e < CIRQ_TOLERANCE && t < CIRQ_TOLERANCE && x < CIRQ_TOLERANCE,
                "case {k} ({}, {}) by {method}: expectations {e:e}, d/dtheta {t:e}, d/dx {x:e}",
                case.qubits,
                case.layers
            );
        }
    }
}

/// The data's README describes its case 0 in words and quotes its expectations to 11 digits: the
/// circuit built from those words gives those numbers.
#[test]
fn the_case_the_cirq_readme_describes_gives_the_values_it_quotes() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/pqc/README.md");
    let readme = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{path}: {e}"));
    assert!(readme.contains("0. n=4, L=4, theta_j = 0.01(j+1), x_k = 0.1(k+1) - 0.8"), "the README describes case 0 otherwise now");
    let quoted = readme.split("Case 0 gives [").nth(1).and_then(|rest| rest.split(']').next()).expect("the README quotes case 0");
    let quoted: Vec<f64> = quoted.split(',').map(|v| v.trim().parse().expect("a number")).collect();
    let circuit = Circuit::new(4, 4).unwrap();
    let theta: Vec<f64> = (0..circuit.num_theta()).map(|j| 0.01 * (j + 1) as f64).collect();
    let inputs: Vec<f64> = (0..circuit.num_inputs()).map(|k| 0.1 * (k + 1) as f64 - 0.8).collect();
    let expectations = circuit.jacobians(&theta, &inputs).unwrap().expectations;
    assert_eq!(quoted.len(), expectations.len());
    assert!(max_abs_diff(&expectations, &quoted) < 1e-10, "{expectations:?} against the README's {quoted:?}");
}

fn random_problem(rng: &mut Rng, circuit: &Circuit, batch: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let theta = (0..circuit.num_theta()).map(|_| rng.normal()).collect();
    let inputs = (0..batch * circuit.num_inputs()).map(|_| rng.range(-PI, PI)).collect();
    let grad_out = (0..batch * circuit.qubits()).map(|_| rng.normal()).collect();
    (theta, inputs, grad_out)
}

#[test]
fn batched_adjoint_equals_parameter_shift_on_random_circuits() {
    let mut rng = Rng::seed(11);
    let mut ws = Workspace::default();
    for (n, l, batch) in [(1, 1, 3), (1, 4, 2), (2, 2, 5), (3, 3, 4), (4, 4, 7), (5, 2, 2), (6, 6, 3), (8, 2, 2)] {
        let circuit = Circuit::new(n, l).unwrap();
        let (theta, inputs, grad_out) = random_problem(&mut rng, &circuit, batch);
        let (mut gt_adj, mut gx_adj) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        let (mut gt_ps, mut gx_ps) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        circuit.backward(&mut ws, &theta, &inputs, batch, &grad_out, &mut gt_adj, &mut gx_adj).unwrap();
        circuit.backward_parameter_shift(&mut ws, &theta, &inputs, batch, &grad_out, &mut gt_ps, &mut gx_ps).unwrap();
        let (t, x) = (max_abs_diff(&gt_adj, &gt_ps), max_abs_diff(&gx_adj, &gx_ps));
        assert!(t < 1e-10 && x < 1e-10, "(n, L, batch) = ({n}, {l}, {batch}): d/dtheta {t:e}, d/dx {x:e}");
        assert!(gt_adj.iter().any(|g| g.abs() > 1e-3), "a random circuit has gradients");
    }
}

#[test]
fn a_batch_gives_each_sample_what_it_gives_alone() {
    let mut rng = Rng::seed(5);
    let circuit = Circuit::new(4, 4).unwrap();
    let batch = 9;
    let (theta, inputs, _) = random_problem(&mut rng, &circuit, batch);
    let mut ws = Workspace::default();
    let mut together = vec![0.0; batch * 4];
    circuit.forward(&mut ws, &theta, &inputs, batch, &mut together).unwrap();
    for s in 0..batch {
        let alone = circuit.jacobians(&theta, &inputs[s * 16..(s + 1) * 16]).unwrap().expectations;
        assert!(max_abs_diff(&alone, &together[s * 4..(s + 1) * 4]) < 1e-14);
    }
}

#[test]
fn gradients_agree_with_central_finite_differences() {
    let mut rng = Rng::seed(3);
    let circuit = Circuit::new(3, 2).unwrap();
    let (theta, inputs, _) = random_problem(&mut rng, &circuit, 1);
    let jac = circuit.jacobians(&theta, &inputs).unwrap();
    let h = 1e-6;
    let z = |t: &[f64], x: &[f64]| circuit.jacobians(t, x).unwrap().expectations;
    for j in 0..theta.len() {
        let (mut tp, mut tm) = (theta.clone(), theta.clone());
        tp[j] += h;
        tm[j] -= h;
        let (p, m) = (z(&tp, &inputs), z(&tm, &inputs));
        for i in 0..3 {
            assert!(((p[i] - m[i]) / (2.0 * h) - jac.theta[i][j]).abs() < 1e-7, "theta {j}, qubit {i}");
        }
    }
}

#[test]
fn norm_is_preserved_and_expectations_stay_in_range() {
    let mut rng = Rng::seed(8);
    for (n, l) in [(1, 1), (2, 3), (4, 4), (7, 3), (12, 1)] {
        let circuit = Circuit::new(n, l).unwrap();
        let (theta, inputs, _) = random_problem(&mut rng, &circuit, 2);
        for norm in circuit.state_norms(&theta, &inputs, 2).unwrap() {
            assert!((norm - 1.0).abs() < 1e-12, "({n}, {l}): norm {norm}");
        }
        let bloch = circuit.bloch_vectors(&theta, &inputs[..n * l]).unwrap();
        let z = circuit.jacobians(&theta, &inputs[..n * l]).unwrap().expectations;
        for (b, z) in bloch.iter().zip(&z) {
            assert!((b[2] - z).abs() < 1e-12);
            assert!(b.iter().map(|v| v * v).sum::<f64>() <= 1.0 + 1e-12);
        }
    }
}

#[test]
fn one_qubit_by_hand() {
    // RY(a) turns |0> to the Bloch vector (sin a, 0, cos a); RX(b) then turns z to cos(a) cos(b).
    let circuit = Circuit::new(1, 1).unwrap();
    assert_eq!(circuit.num_theta(), 6);
    let (a, b) = (0.7, -1.9);
    let theta = [0.0, a, 0.0, 0.0, 0.0, 0.0];
    let jac = circuit.jacobians(&theta, &[b]).unwrap();
    assert!((jac.expectations[0] - a.cos() * b.cos()).abs() < 1e-14);
    assert!((jac.theta[0][1] + a.sin() * b.cos()).abs() < 1e-14);
    assert!((jac.inputs[0][0] + a.cos() * b.sin()).abs() < 1e-14);
    let bloch = circuit.bloch_vectors(&[0.0, FRAC_PI_2, 0.0, 0.0, 0.0, 0.0], &[0.0]).unwrap();
    assert!(max_abs_diff(&bloch[0], &[1.0, 0.0, 0.0]) < 1e-14, "{bloch:?}");
}

#[test]
fn two_qubits_by_hand_cz_entangles_plus_states() {
    // RY(pi/2) on both qubits makes |+>|+>; CZ entangles them maximally, so each qubit alone is
    // fully mixed: its Bloch vector vanishes. Without the CZ it would point along +X.
    let circuit = Circuit::new(2, 1).unwrap();
    let mut theta = vec![0.0; circuit.num_theta()];
    theta[1] = FRAC_PI_2;
    theta[4] = FRAC_PI_2;
    for b in circuit.bloch_vectors(&theta, &[0.0, 0.0]).unwrap() {
        assert!(b.iter().all(|v| v.abs() < 1e-14), "{b:?}");
    }
}

#[test]
fn entangling_ring_has_the_paper_shape() {
    let count_cz = |n| {
        let c = Circuit::new(n, 1).unwrap();
        c.gates().iter().filter(|g| matches!(g, qrl_core::circuit::Gate::Cz { .. })).count()
    };
    assert_eq!([count_cz(1), count_cz(2), count_cz(3), count_cz(4), count_cz(6)], [0, 1, 3, 4, 6]);
    let c = Circuit::new(4, 4).unwrap();
    assert_eq!((c.num_theta(), c.num_inputs()), (60, 16));
}

#[test]
fn diagram_of_three_qubits_one_layer_is_the_papers_figure() {
    let expected = "\
q0 |0>─Rx(θ0)─Ry(θ1)─Rz(θ2)─●───●─Rx(x0)─Rx(θ9)──Ry(θ10)─Rz(θ11)── ⟨Z⟩
                            │   │
q1 |0>─Rx(θ3)─Ry(θ4)─Rz(θ5)─●─●─┼─Rx(x1)─Rx(θ12)─Ry(θ13)─Rz(θ14)── ⟨Z⟩
                              │ │
q2 |0>─Rx(θ6)─Ry(θ7)─Rz(θ8)───●─●─Rx(x2)─Rx(θ15)─Ry(θ16)─Rz(θ17)── ⟨Z⟩
";
    assert_eq!(draw(&Circuit::new(3, 1).unwrap()), expected);
}

#[test]
fn qasm_lists_every_gate_with_its_bound_angle() {
    let circuit = Circuit::new(2, 1).unwrap();
    let theta: Vec<f64> = (0..12).map(|j| j as f64 * 1e-5).collect();
    let qasm = to_qasm(&circuit, &theta, &[0.25, -3.0]).unwrap();
    let lines: Vec<&str> = qasm.lines().collect();
    assert_eq!(&lines[..2], ["OPENQASM 2.0;", "include \"qelib1.inc\";"]);
    assert!(lines.contains(&"ry(1.0e-5) q[0];"), "a QASM real always has a point");
    assert!(lines.contains(&"cz q[0],q[1];"));
    assert!(lines.contains(&"rx(-3.0) q[1];"));
    assert_eq!(lines.iter().filter(|l| l.starts_with('r')).count(), 12 + 2);
    assert_eq!(lines.iter().filter(|l| l.starts_with("measure")).count(), 2);
}

#[test]
fn bad_arguments_are_errors_that_name_them() {
    assert_eq!(Circuit::new(0, 1), Err(CircuitError::Qubits(0)));
    assert_eq!(Circuit::new(13, 1), Err(CircuitError::Qubits(13)));
    assert_eq!(Circuit::new(2, 17), Err(CircuitError::Layers(17)));
    let c = Circuit::new(2, 2).unwrap();
    let err = c.jacobians(&[0.0; 17], &[0.0; 4]).unwrap_err();
    assert_eq!(err.to_string(), "theta has length 17, expected 18");
    let err = c.jacobians(&[0.0; 18], &[0.0, f64::NAN, 0.0, 0.0]).unwrap_err();
    assert_eq!(err.to_string(), "inputs[1] is NaN, not a finite number");
}

#[test]
fn backward_after_forward_reuses_its_states_only_when_the_arguments_match() {
    let mut rng = Rng::seed(21);
    let circuit = Circuit::new(4, 2).unwrap();
    let batch = 3;
    let (theta, inputs, grad_out) = random_problem(&mut rng, &circuit, batch);
    let (_, other_inputs, _) = random_problem(&mut rng, &circuit, batch);
    let vjp = |ws: &mut Workspace| {
        let (mut gt, mut gx) = (vec![0.0; theta.len()], vec![0.0; inputs.len()]);
        circuit.backward(ws, &theta, &inputs, batch, &grad_out, &mut gt, &mut gx).unwrap();
        (gt, gx)
    };
    let fresh = vjp(&mut Workspace::default());
    let mut out = vec![0.0; batch * 4];
    let mut ws = Workspace::default();
    circuit.forward(&mut ws, &theta, &inputs, batch, &mut out).unwrap();
    assert_eq!(ws.simulations(), 1);
    assert_eq!(vjp(&mut ws), fresh, "after a forward on the same arguments");
    assert_eq!(ws.simulations(), 1, "the backward pass reuses the forward pass's states");
    circuit.forward(&mut ws, &theta, &other_inputs, batch, &mut out).unwrap();
    assert_eq!(vjp(&mut ws), fresh, "after a forward on other inputs");
    assert_eq!(ws.simulations(), 3, "other inputs: the backward pass simulates its own");
    assert_eq!(vjp(&mut ws), fresh, "after a backward");
    assert_eq!(ws.simulations(), 4, "a backward pass walks the states back, so the next one simulates again");
}
