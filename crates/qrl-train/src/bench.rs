//! `train bench`: speed figures as JSON lines, each the median of many timed runs after a warm-up.

use anyhow::Result;
use clap::{Args, Subcommand};
use qrl_core::circuit::{Circuit, Workspace};
use qrl_core::rng::Rng;
use serde_json::json;
use std::time::{Duration, Instant};

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// Forward and forward+backward of the circuit for a batch of 64, at (n, L) = (4, 4) and (6, 6)
    Circuit,
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.what {
        BenchWhat::Circuit => bench_circuit(),
    }
}

/// Median wall time of `f` in milliseconds: warms up, then runs for about a second.
pub fn median_ms(mut f: impl FnMut()) -> f64 {
    let warm_up = Instant::now();
    while warm_up.elapsed() < Duration::from_millis(200) {
        f();
    }
    let mut times = Vec::new();
    let start = Instant::now();
    while times.len() < 20 || (start.elapsed() < Duration::from_secs(1) && times.len() < 100_000) {
        let t = Instant::now();
        f();
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    times[times.len() / 2]
}

fn bench_circuit() -> Result<()> {
    let batch = 64;
    let mut rng = Rng::seed(0);
    for (qubits, layers) in [(4, 4), (6, 6)] {
        let circuit = Circuit::new(qubits, layers)?;
        let theta: Vec<f64> = (0..circuit.num_theta()).map(|_| rng.normal()).collect();
        let inputs: Vec<f64> = (0..batch * circuit.num_inputs()).map(|_| rng.range(-3.0, 3.0)).collect();
        let grad_out: Vec<f64> = (0..batch * qubits).map(|_| rng.normal()).collect();
        let mut ws = Workspace::default();
        let mut out = vec![0.0; batch * qubits];
        let mut grad_theta = vec![0.0; theta.len()];
        let mut grad_inputs = vec![0.0; inputs.len()];
        let forward = median_ms(|| circuit.forward(&mut ws, &theta, &inputs, batch, &mut out).unwrap());
        let forward_backward = median_ms(|| {
            circuit.forward(&mut ws, &theta, &inputs, batch, &mut out).unwrap();
            circuit.backward(&mut ws, &theta, &inputs, batch, &grad_out, &mut grad_theta, &mut grad_inputs).unwrap();
        });
        for (name, ms) in [("circuit_forward", forward), ("circuit_forward_backward", forward_backward)] {
            println!("{}", json!({"name": name, "qubits": qubits, "layers": layers, "batch": batch, "ms": round_ms(ms)}));
        }
    }
    Ok(())
}

/// Microsecond resolution is all a median of wall times can honestly claim.
pub fn round_ms(ms: f64) -> f64 {
    (ms * 1e3).round() / 1e3
}
