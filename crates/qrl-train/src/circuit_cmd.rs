//! `train circuit`: the paper's PQC on its own, for checking it against other simulators.

use anyhow::{Context, Result};
use clap::{Args, Subcommand};
use qrl_core::circuit::Circuit;
use qrl_core::diagram::{draw, to_qasm};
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
}

fn read_input() -> Result<(Circuit, CircuitInput)> {
    let mut text = String::new();
    std::io::stdin().read_to_string(&mut text).context("reading stdin")?;
    let input: CircuitInput = serde_json::from_str(&text).context("invalid circuit JSON on stdin")?;
    let circuit = Circuit::new(input.qubits, input.layers)?;
    Ok((circuit, input))
}

pub fn run(args: CircuitArgs) -> Result<()> {
    match args.command {
        CircuitCommand::Eval { parameter_shift } => {
            let (circuit, input) = read_input()?;
            let jacobians = if parameter_shift {
                circuit.jacobians_parameter_shift(&input.theta, &input.inputs)?
            } else {
                circuit.jacobians(&input.theta, &input.inputs)?
            };
            println!("{}", serde_json::to_string(&jacobians)?);
        }
        CircuitCommand::Draw { qubits, layers } => print!("{}", draw(&Circuit::new(qubits, layers)?)),
        CircuitCommand::Qasm => {
            let (circuit, input) = read_input()?;
            print!("{}", to_qasm(&circuit, &input.theta, &input.inputs)?);
        }
    }
    Ok(())
}
