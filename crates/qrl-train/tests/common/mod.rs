//! What the trainer's integration tests share: running `train`, and the settings of a run small
//! enough for a test.

use std::process::{Command, Output};

pub fn train(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_train")).args(args).output().expect("train runs")
}

/// Learning from step 300 on, in batches of 8 from a memory of 2,000; a row of train.csv every
/// 200 steps, of latent.csv every 250, a checkpoint every 600; the target network refreshed every
/// 400 steps and epsilon down to its end over 1,000. The test adds the game, steps and folder.
pub const SMALL_RUN: &[&str] = &[
    "--quiet",
    "--warmup-steps",
    "300",
    "--replay-capacity",
    "2000",
    "--batch-size",
    "8",
    "--log-every",
    "200",
    "--latent-every",
    "250",
    "--checkpoint-every",
    "600",
    "--target-update",
    "400",
    "--epsilon-decay",
    "1000",
];

/// Kills every conv3 feature in the run's latest checkpoint: its inputs are at most a few units,
/// so no batch lifts one above zero.
#[allow(dead_code)] // not every test crate kills a stack
pub fn kill_conv_stack(run: &std::path::Path) {
    let model_path = run.join("checkpoints/latest/model.safetensors");
    let (mut net, info) = qrl_core::checkpoint::load(&std::fs::read(&model_path).unwrap()).unwrap();
    let bias = net.params_mut().into_iter().find(|p| p.name == "conv3.bias").expect("the model has conv3.bias");
    bias.value.iter_mut().for_each(|b| *b = -1000.0);
    std::fs::write(&model_path, qrl_core::checkpoint::save(&net, &info)).unwrap();
}
