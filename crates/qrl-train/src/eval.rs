//! `train eval`: play episodes with a checkpoint's model and report the returns.

use anyhow::{Context, Result};
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use qrl_atari::{AtariEnv, Game};
use qrl_core::checkpoint;
use qrl_core::model::{explore, greedy, QNetwork};
use qrl_core::noise::{Measurement, Noise};
use qrl_core::observation::FrameStack;
use qrl_core::observation::OBS_LEN;
use qrl_core::rng::Rng;
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

#[derive(Args)]
pub struct EvalArgs {
    /// Checkpoints: model.safetensors files, or checkpoint folders holding one (several, e.g.
    /// `runs/x/checkpoints/step-*`, are each evaluated on the same games, one line each)
    #[arg(long, required = true, num_args = 1..)]
    checkpoint: Vec<PathBuf>,
    /// Episodes to play with each checkpoint (the paper's figure averages the last 10)
    #[arg(long, default_value_t = 10)]
    episodes: usize,
    /// Probability of a random action. The default is the paper's final training policy, under
    /// which it reports its returns; with 0 every episode is the same game (the emulator has no
    /// randomness without sticky actions), and a greedy agent can rally until the cut
    #[arg(long, default_value_t = POLICY_EPSILON)]
    epsilon: f64,
    /// Seeds the emulator and the random actions
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// An episode longer than this many steps is cut (Gymnasium's 108,000 frames)
    #[arg(long, default_value_t = DEFAULT_MAX_STEPS)]
    max_steps: u64,
    /// Probability that the emulator repeats the previous action on a frame instead of the
    /// agent's (0, the default, as the paper trains; 0.25 is Machado et al.'s protocol, under
    /// which the games differ from one another, where at a small epsilon they are nearly one; the
    /// repeats come from --seed, so the same seed plays the same games)
    #[arg(long, default_value_t = 0.0)]
    sticky_actions: f32,
    #[command(flatten)]
    measurement: MeasurementArgs,
    /// Print one JSON object
    #[arg(long)]
    json: bool,
}

/// How a hybrid model's circuit is read: exactly (the default, the paper's), or as a quantum
/// processor would, under noise and from shots (docs/models.md).
#[derive(Args, Clone)]
pub struct MeasurementArgs {
    /// Estimate every <Z> from this many shots (drawn from --seed) instead of exactly
    #[arg(long, value_parser = parse_shots)]
    shots: Option<usize>,
    /// Run the circuit under noise, `p1,p2,gamma,r`: depolarising after every rotation, two-qubit
    /// depolarising after every CZ, amplitude damping after every gate, readout bit flip (Skolik
    /// et al.'s hardware: 0.001,0.01,0.0003,0.01)
    #[arg(long, value_parser = parse_noise)]
    noise: Option<Noise>,
}

/// `p1,p2,gamma,r`, as `--noise` takes it: four numbers, each a probability.
pub fn parse_noise(text: &str) -> Result<Noise, String> {
    let values: Vec<f64> = text.split(',').map(|v| v.trim().parse::<f64>()).collect::<Result<_, _>>().map_err(|e| format!("{e}"))?;
    let [depolarizing, depolarizing_2q, amplitude_damping, readout] = values[..] else {
        return Err(format!("expected four numbers p1,p2,gamma,r, got {}", values.len()));
    };
    let noise = Noise { depolarizing, depolarizing_2q, amplitude_damping, readout };
    noise.validate().map_err(|e| e.to_string())?;
    Ok(noise)
}

/// A count of shots, as `--shots` takes it: none would measure nothing, and exact ⟨Z⟩ are the
/// flag left out.
fn parse_shots(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("0 shots measure nothing: give at least 1, or leave --shots out for exact <Z>".into()),
        Ok(shots) => Ok(shots),
        Err(_) => Err(format!("expected a whole number of shots, at least 1, got {text:?}")),
    }
}

/// The flags that read the circuit as `measurement` does (`--noise p1,p2,gamma,r --shots N`,
/// each left out where exact), the inverse of [`MeasurementArgs`].
pub fn measurement_flags(measurement: &Measurement) -> String {
    let Noise { depolarizing, depolarizing_2q, amplitude_damping, readout } = measurement.noise;
    let mut flags = Vec::new();
    if !measurement.noise.is_noiseless() {
        flags.push(format!("--noise {depolarizing},{depolarizing_2q},{amplitude_damping},{readout}"));
    }
    if let Some(shots) = measurement.shots {
        flags.push(format!("--shots {shots}"));
    }
    flags.join(" ")
}

impl MeasurementArgs {
    pub fn measurement(&self) -> Measurement {
        Measurement { noise: self.noise.unwrap_or_default(), shots: self.shots }
    }
}

/// Gymnasium's cut of an episode, 108,000 frames, in agent steps.
const DEFAULT_MAX_STEPS: u64 = 27_000;

/// Epsilon of the paper's policy at the end of training (docs/paper.md, "Learning").
pub const POLICY_EPSILON: f64 = 0.01;

/// Reads a model file, or the model file of a checkpoint folder.
pub fn read_checkpoint(path: &Path) -> Result<(QNetwork, checkpoint::CheckpointInfo)> {
    if path.join(crate::config::RUN_CONFIG_FILE).is_file() {
        let latest = crate::persist::checkpoints_dir(path).join(crate::persist::LATEST_LINK);
        anyhow::bail!("{} is a run folder: give one of its checkpoints, such as {}", path.display(), latest.display());
    }
    let file = if path.is_dir() { path.join(crate::persist::MODEL_FILE) } else { path.to_path_buf() };
    let bytes = std::fs::read(&file).with_context(|| format!("reading {}", file.display()))?;
    checkpoint::load(&bytes).with_context(|| format!("{}", file.display()))
}

/// The ε-greedy action of `net` on the stacked frames: [`explore`]'s random action, or else the
/// greedy one, for which alone the network runs (`observation` is its scratch space). Training
/// and evaluation act through it.
pub fn act(net: &mut QNetwork, stack: &FrameStack, rng: &mut Rng, epsilon: f64, observation: &mut [u8]) -> Result<usize> {
    if let Some(random) = explore(rng, epsilon) {
        return Ok(random);
    }
    stack.observation(observation);
    Ok(greedy(net.forward(observation, 1)?))
}

/// Refuses a count of 0, which would leave nothing to report or to replay.
pub fn at_least_one(flag: &str, value: u64) -> Result<()> {
    if value == 0 {
        anyhow::bail!("{flag} must be at least 1");
    }
    Ok(())
}

/// A checkpoint's model and game, for playing with `epsilon`-greedy actions, its circuit read as
/// `measurement` says (shots drawn from `seed`).
pub fn open_player(
    checkpoint: &Path,
    epsilon: f64,
    measurement: &Measurement,
    seed: u64,
) -> Result<(QNetwork, checkpoint::CheckpointInfo, Game)> {
    if !(0.0..=1.0).contains(&epsilon) {
        anyhow::bail!("--epsilon must be between 0 and 1, got {epsilon}");
    }
    let (mut net, info) = read_checkpoint(checkpoint)?;
    net.set_measurement(*measurement, seed).with_context(|| format!("{}", checkpoint.display()))?;
    let game: Game = info.game.parse().map_err(anyhow::Error::msg)?;
    Ok((net, info, game))
}

pub fn run(args: EvalArgs) -> Result<()> {
    at_least_one("--episodes", args.episodes as u64)?;
    at_least_one("--max-steps", args.max_steps)?;
    // Every checkpoint is read first, so that a bad one is named before any is played.
    let mut players = Vec::new();
    for path in &args.checkpoint {
        let player = open_player(path, args.epsilon, &args.measurement.measurement(), args.seed)?;
        let trained = player.1.measurement;
        if !trained.is_exact() && args.measurement.measurement().is_exact() {
            eprintln!(
                "note: {} was trained on a noisy circuit and is played on the exact one; to play it as it was trained, add {}",
                path.display(),
                measurement_flags(&trained)
            );
        }
        players.push((path, player));
    }
    let bar = ProgressBar::new((args.episodes * players.len()) as u64);
    bar.set_style(ProgressStyle::with_template("episode {pos}/{len}  {msg}").expect("a valid template"));
    for (path, (mut net, info, game)) in players {
        let episodes = play(&mut net, game, &args, &bar, &path.display().to_string())?;
        let line = summary(&args, path, &info, game, &episodes);
        bar.suspend(|| report(&args, &line));
    }
    bar.finish_and_clear();
    Ok(())
}

impl EvalArgs {
    /// `train eval`'s defaults for `episodes` episodes of one checkpoint, its circuit read as
    /// `measurement` reads it.
    pub fn protocol(checkpoint: &Path, episodes: usize, measurement: &Measurement) -> EvalArgs {
        EvalArgs {
            checkpoint: vec![checkpoint.to_path_buf()],
            episodes,
            epsilon: POLICY_EPSILON,
            seed: 0,
            max_steps: DEFAULT_MAX_STEPS,
            sticky_actions: 0.0,
            measurement: MeasurementArgs {
                shots: measurement.shots,
                noise: (!measurement.noise.is_noiseless()).then_some(measurement.noise),
            },
            json: true,
        }
    }
}

/// `train eval --json`'s line for `args`'s one checkpoint, its episodes counted on `bar`.
pub fn evaluate(args: &EvalArgs, bar: &ProgressBar) -> Result<Value> {
    let path = &args.checkpoint[0];
    let (mut net, info, game) = open_player(path, args.epsilon, &args.measurement.measurement(), args.seed)?;
    let episodes = play(&mut net, game, args, bar, &path.display().to_string())?;
    Ok(summary(args, path, &info, game, &episodes))
}

/// The episodes of one evaluation: (return, steps, cut) each.
type Episodes = Vec<(f64, u64, bool)>;

/// Plays `args.episodes` episodes of `game` with `net`, on the emulator and the random actions of `args.seed`.
fn play(net: &mut QNetwork, game: Game, args: &EvalArgs, bar: &ProgressBar, name: &str) -> Result<Episodes> {
    let mut env = AtariEnv::with_sticky_actions(game, args.seed, args.sticky_actions)?;
    let mut rng = Rng::stream(args.seed, "eval");
    let mut observation = vec![0u8; OBS_LEN];
    let mut episodes = Vec::new();
    for episode in 1..=args.episodes {
        let mut stack = FrameStack::new(env.reset());
        let (mut total, mut steps) = (0.0f64, 0u64);
        // An episode is cut when it reaches the step limit without ending.
        let cut = loop {
            let action = act(net, &stack, &mut rng, args.epsilon, &mut observation)?;
            let step = env.step(action)?;
            stack.push(env.frame());
            total += step.reward as f64;
            steps += 1;
            if steps % 256 == 0 {
                bar.set_message(format!("{name}: {steps} steps, return {total}"));
            }
            if step.done || steps >= args.max_steps {
                break !step.done;
            }
        };
        bar.inc(1);
        if !args.json {
            bar.println(format!("episode {episode}: return {total} ({steps} steps{})", if cut { ", cut" } else { "" }));
        }
        episodes.push((total, steps, cut));
    }
    Ok(episodes)
}

/// Whether a `train eval --json` line was played as `args` would play it (episodes, epsilon, seed,
/// step limit, sticky actions, noise and shots). A line without the last three keys was played
/// without them: `train eval` wrote none then.
pub fn played_as(line: &Value, args: &EvalArgs) -> bool {
    let played = json!({
        "episodes": line["returns"].as_array().map(Vec::len),
        "epsilon": line["epsilon"], "seed": line["seed"], "max_steps": line["max_steps"],
        "sticky_actions": line.get("sticky_actions").cloned().unwrap_or(json!(0.0)),
        "noise": line.get("noise").cloned().unwrap_or_else(|| json!(Noise::default())),
        "shots": line.get("shots").cloned().unwrap_or(Value::Null),
    });
    let asked = json!({
        "episodes": args.episodes, "epsilon": args.epsilon, "seed": args.seed, "max_steps": args.max_steps,
        "sticky_actions": args.sticky_actions, "noise": args.measurement.noise.unwrap_or_default(), "shots": args.measurement.shots,
    });
    played == asked
}

/// The mean and the population standard deviation of `values`, as every summary of returns here
/// gives them (`train eval`, `train table`, the bands of `train plot`).
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    (mean, (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt())
}

/// The evaluation as `train eval --json` prints it.
fn summary(args: &EvalArgs, path: &Path, info: &checkpoint::CheckpointInfo, game: Game, episodes: &Episodes) -> Value {
    let returns: Vec<f64> = episodes.iter().map(|e| e.0).collect();
    let lengths: Vec<u64> = episodes.iter().map(|e| e.1).collect();
    let cuts = episodes.iter().filter(|e| e.2).count();
    let (mean, std) = mean_std(&returns);
    let min = returns.iter().copied().fold(f64::INFINITY, f64::min);
    let max = returns.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    json!({
        "checkpoint": path.display().to_string(), "game": game.name(), "checkpoint_step": info.step,
        "epsilon": args.epsilon, "seed": args.seed, "sticky_actions": args.sticky_actions, "returns": returns, "lengths": lengths,
        "mean": mean, "std": std, "min": min, "max": max, "cut": cuts, "max_steps": args.max_steps,
        "noise": args.measurement.noise.unwrap_or_default(), "shots": args.measurement.shots,
    })
}

/// One line: the JSON object with `--json`, else a sentence.
fn report(args: &EvalArgs, line: &Value) {
    if args.json {
        println!("{line}");
        return;
    }
    let number = |key: &str| line[key].as_f64().unwrap_or(f64::NAN);
    let cuts = line["cut"].as_u64().unwrap_or(0);
    let cut = if cuts > 0 { format!(" ({cuts} cut at {} steps)", args.max_steps) } else { String::new() };
    let sticky = if args.sticky_actions > 0.0 { format!(", sticky actions {}", args.sticky_actions) } else { String::new() };
    println!(
        "{} episodes of {} (checkpoint at step {}, epsilon {}{sticky}): mean {:.2}, std {:.2}, min {}, max {}{cut}",
        args.episodes,
        line["game"].as_str().unwrap_or("?"),
        line["checkpoint_step"],
        args.epsilon,
        number("mean"),
        number("std"),
        number("min"),
        number("max"),
    );
}

#[cfg(test)]
mod tests {
    #[test]
    fn mean_std_is_the_mean_and_population_standard_deviation() {
        // By hand: the mean of 1, 2, 3, 4 is 2.5; the squared deviations 2.25, 0.25, 0.25, 2.25 average 1.25.
        let (mean, sd) = super::mean_std(&[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(mean, 2.5);
        assert!((sd - 1.25f64.sqrt()).abs() < 1e-15, "{sd}");
        assert_eq!(super::mean_std(&[-21.0]), (-21.0, 0.0));
    }
}
