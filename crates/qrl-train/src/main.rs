//! `train`: the native command line of the project. It trains the paper's models on the Arcade
//! Learning Environment and evaluates, records, plots and benchmarks them; `train circuit` works
//! with the quantum circuit alone.
//!
//! Every failure ends with one line on stderr that names the problem, and exit code 2.

use qrl_train::{bench, circuit_cmd, config, eval, interrupt, persist, plot, record, run};

use anyhow::{bail, Context, Result};
use clap::{Args, Parser, Subcommand};
use qrl_atari::Game;
use std::path::PathBuf;
use std::process::ExitCode;
use toml::{Table, Value};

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
}

/// Training a run. Precedence: the preset's values, then --config, then these flags.
#[derive(Args)]
struct TrainArgs {
    /// Game: pong or breakout
    #[arg(long, value_parser = parse_game)]
    game: Option<Game>,
    /// A row of the paper's table: q-baseline, q-1a..q-1f, q-2a..q-2c, c-baseline, c-1a, c-1b, c-2, or mnih
    #[arg(long, default_value = "q-baseline")]
    preset: String,
    /// Seed of the network's initialisation, the exploration, the replay sampling and the
    /// emulator (default 1): the same seed and config give the same run, to the bit
    #[arg(long)]
    seed: Option<u64>,
    /// The run folder (config, CSV logs, TensorBoard events, checkpoints)
    #[arg(long)]
    out: Option<PathBuf>,
    /// A TOML file of hyperparameters (the keys of a run's config.toml)
    #[arg(long)]
    config: Option<PathBuf>,
    /// Continue the run in this folder from its latest checkpoint
    #[arg(long, conflicts_with_all = ["game", "out", "config", "seed"])]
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
    /// Total environment steps of the run (default 1,000,000 for Pong, 2,500,000 for Breakout);
    /// with --resume, trains an ended run on to this step
    #[arg(long)]
    steps: Option<u64>,
    /// Hide the progress bar
    #[arg(long)]
    quiet: bool,
    #[command(flatten)]
    overrides: Overrides,
}

/// Every hyperparameter, as a flag (`config.rs` has them all in one place). The defaults named
/// are the paper's (docs/paper.md), the `q-baseline` preset's; another preset changes some of them, and
/// `--dry-run` prints what a run gets.
#[derive(Args)]
struct Overrides {
    /// hybrid (default: conv stack, n*L latent features, the circuit, <Z> to Q-values), classical
    /// (the same n*L bottleneck, then a 512-unit ReLU layer in the circuit's place) or mnih
    /// (Mnih et al.'s DQN: the conv stack and a 512-unit ReLU layer)
    #[arg(long)]
    model: Option<String>,
    /// Qubits n of the circuit (default 4)
    #[arg(long)]
    qubits: Option<usize>,
    /// Layers L of the circuit (default 4); the circuit reads n*L latent features
    #[arg(long)]
    layers: Option<usize>,
    /// linear (default, the paper's) or tanh-pi (the latent features bounded to (-pi, pi), the
    /// paper's ablation): the circuit's encoding angles
    #[arg(long)]
    latent_activation: Option<String>,
    /// adjoint (default: exact, one backward pass) or parameter-shift (exact, two circuits per angle)
    #[arg(long)]
    circuit_gradient: Option<String>,
    /// Minibatch size (default 64, the authors' code)
    #[arg(long)]
    batch_size: Option<usize>,
    /// Discount factor (default 0.99)
    #[arg(long)]
    gamma: Option<f64>,
    /// Rewards are multiplied by this in the TD target (default 1; the paper also tries 10 and 100)
    #[arg(long)]
    reward_scale: Option<f64>,
    /// Replay memory size in transitions (default 100,000)
    #[arg(long)]
    replay_capacity: Option<usize>,
    /// Steps of random play that fill the replay memory before learning starts (default 20,000)
    #[arg(long)]
    warmup_steps: Option<u64>,
    /// Learn from one minibatch every this many environment steps (default 4)
    #[arg(long)]
    train_every: Option<u64>,
    /// Copy the online network into the target network every this many environment steps (default 8,000)
    #[arg(long)]
    target_update: Option<u64>,
    /// Exploration epsilon at the end of the warm-up (default 1)
    #[arg(long)]
    epsilon_start: Option<f64>,
    /// Exploration epsilon after the decay (default 0.01)
    #[arg(long)]
    epsilon_end: Option<f64>,
    /// Environment steps over which epsilon falls linearly after the warm-up (default 250,000)
    #[arg(long)]
    epsilon_decay: Option<u64>,
    /// Adam's learning rate of every group (default 0.00025; the per-group flags override it)
    #[arg(long)]
    lr: Option<f64>,
    /// Learning rate of the first conv layer
    #[arg(long)]
    lr_conv1: Option<f64>,
    /// Learning rate of the second conv layer
    #[arg(long)]
    lr_conv2: Option<f64>,
    /// Learning rate of the third conv layer
    #[arg(long)]
    lr_conv3: Option<f64>,
    /// Learning rate of the linear pre-processing layer (conv features to the n*L latent features)
    #[arg(long)]
    lr_pre: Option<f64>,
    /// Learning rate of the circuit's angles theta
    #[arg(long)]
    lr_pqc: Option<f64>,
    /// Learning rate of the 512-unit hidden layer (classical, mnih)
    #[arg(long)]
    lr_hidden: Option<f64>,
    /// Learning rate of the final layer, to the Q-values: the one the paper varies
    #[arg(long)]
    lr_post: Option<f64>,
    /// Adam's beta1 (default 0.9)
    #[arg(long)]
    adam_beta1: Option<f64>,
    /// Adam's beta2 (default 0.999)
    #[arg(long)]
    adam_beta2: Option<f64>,
    /// Adam's epsilon (default 1e-7, TensorFlow's)
    #[arg(long)]
    adam_epsilon: Option<f64>,
    /// Write a row of train.csv every this many environment steps (default 1,000)
    #[arg(long)]
    log_every: Option<u64>,
    /// Write the latent features of the current observation to latent.csv every this many
    /// environment steps (default 10,000, as the paper's appendix H samples them)
    #[arg(long)]
    latent_every: Option<u64>,
    /// Write a checkpoint every this many environment steps (default 50,000; also at the end and
    /// at Ctrl-C)
    #[arg(long)]
    checkpoint_every: Option<u64>,
    /// Keep the replay memory with the newest checkpoint, so that a resumed run continues exactly
    /// (true or false; default true)
    #[arg(long)]
    save_replay: Option<bool>,
}

fn parse_game(s: &str) -> Result<Game, String> {
    s.parse()
}

impl Overrides {
    /// The flags that were given, as a TOML layer.
    fn layer(&self, steps: Option<u64>, seed: Option<u64>) -> Table {
        let mut t = Table::new();
        let mut int = |k: &str, v: Option<u64>| {
            if let Some(v) = v {
                t.insert(k.into(), Value::Integer(v as i64));
            }
        };
        int("total_steps", steps);
        int("seed", seed);
        int("qubits", self.qubits.map(|v| v as u64));
        int("layers", self.layers.map(|v| v as u64));
        int("batch_size", self.batch_size.map(|v| v as u64));
        int("replay_capacity", self.replay_capacity.map(|v| v as u64));
        int("warmup_steps", self.warmup_steps);
        int("train_every", self.train_every);
        int("target_update", self.target_update);
        int("epsilon_decay", self.epsilon_decay);
        int("log_every", self.log_every);
        int("latent_every", self.latent_every);
        int("checkpoint_every", self.checkpoint_every);
        for (k, v) in [("model", &self.model), ("latent_activation", &self.latent_activation), ("circuit_gradient", &self.circuit_gradient)]
        {
            if let Some(v) = v {
                t.insert(k.into(), Value::String(v.clone()));
            }
        }
        for (k, v) in [
            ("gamma", self.gamma),
            ("reward_scale", self.reward_scale),
            ("epsilon_start", self.epsilon_start),
            ("epsilon_end", self.epsilon_end),
        ] {
            if let Some(v) = v {
                t.insert(k.into(), Value::Float(v));
            }
        }
        if let Some(v) = self.save_replay {
            t.insert("save_replay".into(), Value::Boolean(v));
        }
        let mut lr = Table::new();
        let groups = [
            ("conv1", self.lr_conv1),
            ("conv2", self.lr_conv2),
            ("conv3", self.lr_conv3),
            ("pre", self.lr_pre),
            ("pqc", self.lr_pqc),
            ("hidden", self.lr_hidden),
            ("post", self.lr_post),
        ];
        for (group, rate) in groups {
            if let Some(rate) = rate.or(self.lr) {
                lr.insert(group.into(), Value::Float(rate));
            }
        }
        if !lr.is_empty() {
            t.insert("lr".into(), Value::Table(lr));
        }
        let mut adam = Table::new();
        for (k, v) in [("beta1", self.adam_beta1), ("beta2", self.adam_beta2), ("epsilon", self.adam_epsilon)] {
            if let Some(v) = v {
                adam.insert(k.into(), Value::Float(v));
            }
        }
        if !adam.is_empty() {
            t.insert("adam".into(), Value::Table(adam));
        }
        t
    }
}

/// Trains one run; a run stopped by a signal (after its checkpoint) exits as the shell expects of
/// a program that signal ended.
fn train(args: TrainArgs) -> Result<ExitCode> {
    let flags = args.overrides.layer(args.steps, args.seed);
    let (config, dir, start) = if let Some(dir) = &args.resume {
        let mut config = config::TrainConfig::read_run(dir)?;
        if !flags.is_empty() {
            let only_steps = flags.keys().all(|k| k == "total_steps");
            if !only_steps {
                bail!("a resumed run keeps its config; only --steps may change it");
            }
            config.total_steps = args.steps.unwrap_or(config.total_steps);
            config.validate()?;
        }
        (config, dir.clone(), run::Start::Resume { checkpoint: args.checkpoint.clone() })
    } else {
        let game = args.game.context("--game is required (pong or breakout), or --resume a run")?;
        let file = match &args.config {
            Some(path) => Some(std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?),
            None => None,
        };
        let config = config::resolve(game, &args.preset, file.as_deref(), &flags)?;
        let dir = args.out.clone().unwrap_or_else(|| PathBuf::from(format!("runs/{}-{}-seed{}", game, config.preset, config.seed)));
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
    if start > 0 {
        eprintln!("resuming {} at step {start} of {}", dir.display(), config.total_steps);
    } else {
        eprintln!("training {} {} (seed {}) into {}", config.game, config.preset, config.seed, dir.display());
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
            Ok(ExitCode::from(128 + signal as u8))
        }
    }
}

fn run_command(command: Command) -> Result<()> {
    match command {
        Command::Eval(args) => eval::run(args),
        Command::Record(args) => record::run(args),
        Command::Plot(args) => plot::run(args),
        Command::Circuit(args) => circuit_cmd::run(args),
        Command::Bench(args) => bench::run(args),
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
    let result = match cli.command {
        Some(command) => run_command(command).map(|()| ExitCode::SUCCESS),
        None => train(cli.train),
    };
    match result {
        Ok(code) => code,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::from(2)
        }
    }
}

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
