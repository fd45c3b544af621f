// The shape of a case of tests/data/pqc/cases.json in Rust, `include!`d by the native and the browser tests.

/// A circuit, its angles, and what cirq computed of them.
#[derive(serde::Deserialize)]
struct Case {
    qubits: usize,
    layers: usize,
    theta: Vec<f64>,
    inputs: Vec<f64>,
    #[serde(flatten)]
    cirq: qrl_core::circuit::Jacobians,
}
