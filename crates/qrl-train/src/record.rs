//! `train record`: play episodes with a checkpoint and write a recording for the playground.

use crate::eval::{at_least_one, open_player, MeasurementArgs};
use anyhow::Result;
use clap::Args;
use indicatif::{ProgressBar, ProgressStyle};
use qrl_atari::{AtariEnv, ACTION_NAMES};
use qrl_core::model::{explore, greedy};
use qrl_core::observation::FrameStack;
use qrl_core::observation::OBS_LEN;
use qrl_core::recording::{EpisodeSummary, Recording};
use qrl_core::rng::Rng;
use std::io::Write;
use std::path::PathBuf;

#[derive(Args)]
pub struct RecordArgs {
    /// A checkpoint: a model.safetensors file, or a checkpoint folder holding one
    #[arg(long)]
    checkpoint: PathBuf,
    /// Episodes to record, one after another in one file
    #[arg(long, default_value_t = 1)]
    episodes: usize,
    /// The recording file to write (gzip-compressed, see qrl-core's recording module)
    #[arg(long)]
    out: PathBuf,
    /// Probability of a random action (the default: the paper's final training policy; 0: greedy)
    #[arg(long, default_value_t = crate::eval::POLICY_EPSILON)]
    epsilon: f64,
    /// Seeds the emulator and the random actions
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Stop after this many agent steps in all (keeps a recording small)
    #[arg(long, default_value_t = 27_000)]
    max_steps: usize,
    #[command(flatten)]
    measurement: MeasurementArgs,
    /// Hide the progress bar
    #[arg(long)]
    quiet: bool,
}

pub fn run(args: RecordArgs) -> Result<()> {
    at_least_one("--episodes", args.episodes as u64)?;
    at_least_one("--max-steps", args.max_steps as u64)?;
    crate::persist::check_writable(&args.out)?;
    let measurement = args.measurement.measurement();
    let (mut net, info, game) = open_player(&args.checkpoint, args.epsilon, &measurement, args.seed)?;
    let mut env = AtariEnv::new(game, args.seed)?;
    env.start_recording();
    let mut rng = Rng::stream(args.seed, "record");
    let mut recording = Recording::new(game.name(), info.model.clone(), info.step, args.epsilon, args.seed, &ACTION_NAMES);
    recording.info.measurement = measurement;
    let mut observation = vec![0u8; OBS_LEN];
    let bar = if args.quiet { ProgressBar::hidden() } else { ProgressBar::new(args.max_steps as u64) };
    bar.set_style(ProgressStyle::with_template("recording {human_pos} steps  {per_sec}  {msg}").expect("a valid template"));
    'episodes: for episode in 0..args.episodes {
        let mut stack = FrameStack::new(env.reset());
        let (first_step, mut total) = (recording.steps(), 0.0);
        loop {
            let start = recording.steps() == first_step;
            recording.obs_frame.push(env.agent_screen() as u32);
            recording.pooled.push(!start);
            recording.episode_start.push(start);
            stack.observation(&mut observation);
            let q = net.forward(&observation, 1)?.to_vec();
            recording.q.extend_from_slice(&q);
            recording.latent.extend_from_slice(net.latent());
            if let Some(z) = net.expectations() {
                recording.expectations.extend(z.iter().map(|&v| v as f32));
            }
            let action = explore(&mut rng, args.epsilon).unwrap_or_else(|| greedy(&q));
            let step = env.step(action)?;
            stack.push(env.frame());
            recording.action.push(action as u8);
            recording.reward.push(step.reward);
            recording.done.push(step.done);
            total += step.reward as f64;
            bar.inc(1);
            let full = recording.steps() >= args.max_steps;
            if step.done || full {
                recording.info.episodes.push(EpisodeSummary { first_step, steps: recording.steps() - first_step, total });
                bar.set_message(format!("episode {} return {total}", episode + 1));
                if full {
                    break 'episodes;
                }
                break;
            }
        }
    }
    bar.finish_and_clear();
    recording.screens = env.take_recorded_screens();
    let payload = recording.to_bytes();
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::best());
    gz.write_all(&payload)?;
    let bytes = gz.finish()?;
    crate::persist::write_atomic(&args.out, &bytes)?;
    let returns: Vec<String> = recording.info.episodes.iter().map(|e| e.total.to_string()).collect();
    println!(
        "wrote {}: {} steps, {} frames, {} episodes (returns {}), {:.1} kB",
        args.out.display(),
        recording.steps(),
        recording.frame_count(),
        recording.info.episodes.len(),
        returns.join(", "),
        bytes.len() as f64 / 1e3
    );
    Ok(())
}
