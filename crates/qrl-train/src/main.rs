//! `train`: the native command line of the project. It trains the paper's models on the Arcade
//! Learning Environment and evaluates, records, plots and benchmarks them; `train circuit` works
//! with the quantum circuit alone.
//!
//! Every failure ends with one line on stderr that names the problem, and exit code 2.

mod bench;
mod circuit_cmd;

use clap::{Parser, Subcommand};
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "train",
    version,
    about = "Train, evaluate and inspect the hybrid quantum-classical DQN of \"A quantum-classical \
             reinforcement learning model to play Atari games\"",
    propagate_version = true
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Evaluate, draw or export the parametrized quantum circuit on its own
    Circuit(circuit_cmd::CircuitArgs),
    /// Measure speed and print the figures as JSON lines
    Bench(bench::BenchArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Circuit(args) => circuit_cmd::run(args),
        Command::Bench(args) => bench::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}
