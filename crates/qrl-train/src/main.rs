//! `train`: the native command line of the project. It trains the paper's models on the Arcade
//! Learning Environment and evaluates, records, plots and benchmarks them; `train circuit` works
//! with the quantum circuit alone.
//!
//! Every failure ends with one line on stderr that names the problem, and exit code 2.

use qrl_train::{bench, circuit_cmd, config, eval, flags, interrupt, persist, plot, record, run, sweep, table, threads};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use qrl_atari::Game;
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "train",
    version,
    about = "Train, evaluate and inspect the hybrid quantum-classical DQN of \"A quantum-classical \
             reinforcement learning model to play Atari games\"",
    long_about = "Train, evaluate and inspect the hybrid quantum-classical DQN of \"A quantum-classical \
                  reinforcement learning model to play Atari games\".\n\n\
                  Without a subcommand, trains one run:\n  \
                  train --game pong --preset q-baseline --seed 1 --out runs/pong-q1\n  \
                  train --resume runs/pong-q1",
    propagate_version = true,
    args_conflicts_with_subcommands = true
)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
}

#[derive(Subcommand)]
enum Command {
    /// Play episodes with a checkpoint and report their returns
    Eval(eval::EvalArgs),
    /// Play episodes with a checkpoint and write a recording for the playground
    Record(record::RecordArgs),
    /// Draw the paper's figure (return against environment steps) of one or more runs as PNG
    Plot(plot::PlotArgs),
    /// Evaluate, draw or export the parametrized quantum circuit on its own
    Circuit(circuit_cmd::CircuitArgs),
    /// Measure speed and print the figures as JSON lines
    Bench(bench::BenchArgs),
    /// Many runs from one file (games x presets x seeds x config lists), run here N at a time
    Sweep(sweep::SweepArgs),
    /// The paper's table from a sweep's runs: per game and preset, the final and best 10-episode means over seeds
    Table(table::TableArgs),
}

/// Training a run. Precedence: the preset's values, then --config, then these flags.
#[derive(Args)]
struct TrainArgs {
    /// Game: pong or breakout [default: the config file's]
    #[arg(long, value_parser = parse_game)]
    game: Option<Game>,
    /// A row of the paper's table: q-baseline, q-1a..q-1f, q-2a..q-2c, c-baseline, c-1a, c-1b, c-2, or mnih
    /// [default: the config file's, or q-baseline]
    #[arg(long)]
    preset: Option<String>,
    /// The run folder (config, CSV logs, TensorBoard events, checkpoints) [default:
    /// runs/GAME-PRESET-seedSEED]
    #[arg(long)]
    out: Option<PathBuf>,
    /// A TOML file of hyperparameters (the keys of a run's config.toml)
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint
    #[arg(long, conflicts_with_all = ["game", "preset", "out", "config"])]
    resume: Option<PathBuf>,
    /// With --resume: continue from this checkpoint of the run (a folder name in its
    /// checkpoints/, such as step-00050000) instead of the latest; the logs are cut back to it
    #[arg(long, requires = "resume")]
    checkpoint: Option<String>,
    /// Print the resolved config and the model's parameter count, and stop
    #[arg(long)]
    dry_run: bool,
    /// With --dry-run: print one JSON object
    #[arg(long)]
    json: bool,
    /// Hide the progress bar
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    overrides: flags::Overrides,
}

fn parse_game(s: &str) -> Result<Game, String> {
    s.parse()
}

/// Trains one run; a run stopped by a signal (after its checkpoint) exits as the shell expects of
/// a program that signal ended.
fn train(args: TrainArgs) -> Result<ExitCode> {
    let flags = &args.overrides.0;
    let (config, dir, start) = if let Some(dir) = &args.resume {
        let mut config = config::TrainConfig::read_run(dir)?;
        // What decides when a run ends may change; how it trains may not.
        for (key, value) in flags {
            let (target, flag) = match key.as_str() {
                "total_steps" => (&mut config.total_steps, "--steps"),
                "stop_dead_after" => (&mut config.stop_dead_after, "--stop-dead-after"),
                _ => bail!("a resumed run keeps its config; only --steps and --stop-dead-after may change it"),
            };
            *target = value
                .as_integer()
                .and_then(|v| u64::try_from(v).ok())
                .ok_or_else(|| anyhow::anyhow!("{flag} must be a whole number of steps, got {value}"))?;
        }
        config.validate()?;
        (config, dir.clone(), run::Start::Resume { checkpoint: args.checkpoint.clone() })
    } else {
        let file = match &args.config {
            Some(path) => Some(std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?),
            None => None,
        };
        let config = config::resolve(args.game, args.preset.as_deref(), file.as_deref(), flags)?;
        let dir = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}-seed{}", config.game, config.preset, config.seed)));
        (config, dir, run::Start::New)
    };
    if args.dry_run {
        let parameters = qrl_core::model::QNetwork::new(config.model_config(), config.seed)?.parameter_count();
        if args.json {
            let mut value = serde_json::to_value(&config)?;
            value["parameters"] = parameters.into();
            value["out"] = dir.display().to_string().into();
            println!("{value}");
        } else {
            print!("{}", config.to_toml());
            println!("# run folder: {}\n# parameters: {parameters}", dir.display());
        }
        return Ok(ExitCode::SUCCESS);
    }
    let mut run = run::Run::open(config.clone(), &dir, start)?;
    let start = run.step();
    let on = threads::count(qrl_core::parallel::threads());
    if start > 0 {
        eprintln!("resuming {} at step {start} of {}, on {on}", dir.display(), config.total_steps);
    } else {
        eprintln!("training {} {} (seed {}) into {}, on {on}", config.game, config.preset, config.seed, dir.display());
    }
    interrupt::install();
    match run.train(!args.quiet)? {
        run::Ending::Finished => {
            eprintln!("done: {} steps; checkpoints in {}", run.step(), persist::checkpoints_dir(&dir).display());
            Ok(ExitCode::SUCCESS)
        }
        run::Ending::Interrupted { signal } => {
            eprintln!(
                "interrupted at step {} of {}: checkpoint written; continue with: train --resume {}",
                run.step(),
                config.total_steps,
                dir.display()
            );
            Ok(ExitCode::from(interrupt::exit_code(signal)))
        }
        run::Ending::StackDied { since } => {
            eprintln!(
                "stopped at step {} of {}: not one conv feature was above zero in any minibatch since env step {since} \
                 (stop_dead_after = {}), so no gradient reached the conv layers and the run would not learn; checkpoint \
                 written; train --resume {} --stop-dead-after 0 trains it on regardless",
                run.step(),
                config.total_steps,
                config.stop_dead_after,
                dir.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn run_command(command: Command) -> Result<ExitCode> {
    let done = |()| ExitCode::SUCCESS;
    match command {
        Command::Eval(args) => eval::run(args).map(done),
        Command::Record(args) => record::run(args).map(done),
        Command::Plot(args) => plot::run(args).map(done),
        Command::Circuit(args) => circuit_cmd::run(args).map(done),
        Command::Bench(args) => bench::run(args).map(done),
        Command::Sweep(args) => sweep::run(args),
        Command::Table(args) => table::run(args).map(done),
    }
}

fn main() -> ExitCode {
    // Output piped into `head` and the like ends the program quietly, as for other Unix tools,
    // instead of panicking on the next print.
    #[cfg(unix)]
    // SAFETY: restoring a signal's default action at startup, before any thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
    let cli = Cli::parse();
    let result = threads::requested().and_then(|_| match cli.command {
        Some(command) => run_command(command),
        None => train(cli.train),
    });
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

#[cfg(test)]
mod docs_tests;

#[cfg(test)]
mod tests {
    use super::Cli;
    use clap::CommandFactory;

    /// `--help` is where a user meets the hyperparameters: every flag of every command says what
    /// it is.
    #[test]
    fn every_option_of_every_command_has_a_help_line() {
        fn undocumented(command: &clap::Command, path: String, missing: &mut Vec<String>) {
            for arg in command.get_arguments() {
                let builtin = matches!(arg.get_id().as_str(), "help" | "version");
                if !builtin && arg.get_help().is_none_or(|help| help.to_string().trim().is_empty()) {
                    missing.push(format!("{path} --{}", arg.get_long().unwrap_or(arg.get_id().as_str())));
                }
            }
            for sub in command.get_subcommands().filter(|sub| sub.get_name() != "help") {
                undocumented(sub, format!("{path} {}", sub.get_name()), missing);
            }
        }
        let mut missing = Vec::new();
        undocumented(&Cli::command(), "train".into(), &mut missing);
        assert!(missing.is_empty(), "options without help: {missing:?}");
    }
}
