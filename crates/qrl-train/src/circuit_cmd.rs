//! `train circuit`: the paper's PQC on its own, for checking it against other simulators.

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use qrl_core::circuit::Circuit;
use qrl_core::diagram::{draw, to_qasm};
use qrl_core::noise::{Measurement, Noise};
use qrl_core::rng::Rng;
use serde::Deserialize;
use std::io::Read;

#[derive(Args)]
pub struct CircuitArgs {
    #[command(subcommand)]
    command: CircuitCommand,
}

#[derive(Subcommand)]
enum CircuitCommand {
    /// Read {"qubits":n,"layers":L,"theta":[3n(L+1)],"inputs":[nL]} on stdin; print the
    /// expectations <Z_i> and both exact Jacobians as one JSON object
    ///
    /// Output: {"expectations":[n],"jacobian_theta":[n][3n(L+1)],"jacobian_inputs":[n][nL]},
    /// where jacobian_theta[i][j] = d<Z_i>/d theta_j. In layer l qubit i gets RX, RY, RZ of
    /// theta[l*3n+3i+0..3] and RX(inputs[l*n+i]); the final block uses theta[L*3n+3i+g].
    ///
    /// Optional fields: "noise": {"depolarizing":p1,"depolarizing_2q":p2,"amplitude_damping":gamma,
    /// "readout":r} simulates the circuit on a density matrix with those channels, and "shots":N
    /// (with "seed", default 0) estimates every value from N shots; both take the Jacobians by
    /// the parameter-shift rule, as hardware would.
    Eval {
        /// Compute the Jacobians by the parameter-shift rule instead of the adjoint method
        #[arg(long)]
        parameter_shift: bool,
    },
    /// Print a text diagram of the circuit, like the paper's figure
    Draw {
        /// Qubits n
        #[arg(long, default_value_t = 4)]
        qubits: usize,
        /// Layers L
        #[arg(long, default_value_t = 4)]
        layers: usize,
    },
    /// Read the same JSON as `eval` on stdin; print an OpenQASM 2.0 program with the angles bound
    Qasm,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct CircuitInput {
    qubits: usize,
    layers: usize,
    theta: Vec<f64>,
    inputs: Vec<f64>,
    #[serde(default)]
    noise: Noise,
    shots: Option<usize>,
    #[serde(default)]
    seed: u64,
}

fn read_input() -> Result<(Circuit, CircuitInput)> {
    let mut text = String::new();
    std::io::stdin().read_to_string(&mut text).context("reading stdin")?;
    let input: CircuitInput = serde_json::from_str(&text).context("invalid circuit JSON on stdin")?;
    let circuit = Circuit::new(input.qubits, input.layers)?;
    Measurement { noise: input.noise, shots: input.shots }.validate()?;
    Ok((circuit, input))
}

pub fn run(args: CircuitArgs) -> Result<()> {
    match args.command {
        CircuitCommand::Eval { parameter_shift } => {
            let (circuit, input) = read_input()?;
            let mut rng = Rng::stream(input.seed, "circuit shots");
            let measurement = Measurement { noise: input.noise, shots: input.shots };
            let jacobians = if !measurement.is_exact() {
                measurement.jacobians(&circuit, &input.theta, &input.inputs, &mut rng)?
            } else if parameter_shift {
                circuit.jacobians_parameter_shift(&input.theta, &input.inputs)?
            } else {
                circuit.jacobians(&input.theta, &input.inputs)?
            };
            println!("{}", serde_json::to_string(&jacobians)?);
        }
        CircuitCommand::Draw { qubits, layers } => print!("{}", draw(&Circuit::new(qubits, layers)?)),
        CircuitCommand::Qasm => {
            let (circuit, input) = read_input()?;
            if !input.noise.is_noiseless() || input.shots.is_some() {
                bail!("OpenQASM 2.0 describes the gates only: leave out \"noise\" and \"shots\"");
            }
            print!("{}", to_qasm(&circuit, &input.theta, &input.inputs)?);
        }
    }
    Ok(())
}
