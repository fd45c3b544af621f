//! `train bench`: speed figures as JSON lines, each the median of many timed runs after a warm-up.

use anyhow::Result;
use clap::{Args, Subcommand};
use qrl_core::circuit::{Circuit, Workspace};
use qrl_core::dqn::{Batch, DqnConfig, Learner};
use qrl_core::model::ModelConfig;
use qrl_core::noise::{DensityMatrix, Measurement, Noise};
use qrl_core::observation::OBS_LEN;
use qrl_core::rng::Rng;
use qrl_core::{linalg, parallel};
use serde_json::json;
use std::time::{Duration, Instant};

/// The shots of the circuit rows measured as a training run under shots measures them
/// (Skolik et al.'s setting).
const TRAINING_SHOTS: usize = 1000;

#[derive(Args)]
pub struct BenchArgs {
    #[command(subcommand)]
    what: BenchWhat,
}

#[derive(Subcommand)]
enum BenchWhat {
    /// The processor's FP32 fused multiply-add peak in GFLOP/s, on one thread and on every thread
    /// at once (a few hundred milliseconds), and whether it has AMX-BF16
    Peak,
    /// Forward and forward+backward of the circuit for a batch of 64, at (n, L) = (4, 4) and (6, 6);
    /// at (4, 4) also on a density matrix, with and without noise: forward, forward+adjoint
    /// backward, and one sample's parameter-shift backward
    Circuit,
    /// One DQN update (target forward on s', online forward and backward on s, Adam) at batch 32
    /// and 64, and the action-selection forward pass at batch 1, for q-baseline, c-baseline and
    /// mnih; and Adam alone on mnih's weights when their moments have decayed to subnormals
    Model,
    /// GFLOP/s of each matrix product of the conv stack (forward, weight and input gradient, one
    /// piece as a thread gets it), through `linalg::gemm` and through matrixmultiply alone
    Gemm,
    /// Environment steps per second: the emulator with the paper's wrapper alone, and the whole
    /// training loop of q-baseline after its warm-up (learning every 4 steps, batch 64; a tenth of
    /// the paper's replay memory and target period)
    Env,
}

pub fn run(args: BenchArgs) -> Result<()> {
    match args.what {
        BenchWhat::Peak => bench_peak(),
        BenchWhat::Circuit => bench_circuit(),
        BenchWhat::Model => bench_model(),
        BenchWhat::Env => bench_env(),
        BenchWhat::Gemm => bench_gemm(),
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

/// The best GFLOP/s of the FMA probe on each of `threads` threads running at once for 150 ms,
/// added up; None without a vector kernel. The best, not the median: a busy host only ever lowers
/// a peak.
pub fn fma_peak(threads: usize) -> Option<f64> {
    const ROUNDS: usize = 20_000;
    linalg::fma_probe(1)?;
    let best = || {
        let (mut best, start) = (0f64, Instant::now());
        while start.elapsed() < Duration::from_millis(150) {
            let t = Instant::now();
            let (flops, sum) = linalg::fma_probe(ROUNDS).expect("checked above");
            std::hint::black_box(sum);
            best = best.max(flops as f64 / t.elapsed().as_secs_f64());
        }
        best
    };
    let rates: Vec<f64> = std::thread::scope(|s| {
        let handles: Vec<_> = (0..threads).map(|_| s.spawn(best)).collect();
        handles.into_iter().map(|h| h.join().expect("the probe does not panic")).collect()
    });
    Some(rates.iter().sum::<f64>() / 1e9)
}

/// Whether the processor has AMX-BF16, as Linux reports it.
fn has_amx_bf16() -> bool {
    std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|info| info.split_whitespace().any(|flag| flag == "amx_bf16"))
}

fn bench_peak() -> Result<()> {
    let unit = linalg::vector_unit();
    for threads in [1, parallel::threads()] {
        let gflops = fma_peak(threads).map(|g| (g * 10.0).round() / 10.0);
        println!("{}", json!({"name": "peak_fp32_fma", "unit": unit, "threads": threads, "gflops": gflops}));
    }
    let amx = if has_amx_bf16() {
        "the processor has AMX-BF16; the trainer has no AMX kernel to measure it with yet"
    } else {
        "the processor has no AMX-BF16 (no amx_bf16 in /proc/cpuinfo)"
    };
    println!("{}", json!({"name": "peak_amx_bf16", "gflops": null, "note": amx}));
    Ok(())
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
        if (qubits, layers) != (4, 4) {
            continue;
        }
        // The same circuit as a processor would run it: on a density matrix, noiseless and with
        // Skolik et al.'s hardware setting; its adjoint backward pass on the batch, and the
        // parameter-shift one (as shots need it) for one sample.
        let hardware = Noise { depolarizing: 1e-3, depolarizing_2q: 1e-2, amplitude_damping: 3e-4, readout: 1e-2 };
        for (setting, noise) in [("none", Noise::default()), ("hardware", hardware)] {
            let forward = median_ms(|| {
                DensityMatrix::run(&circuit, &theta, &inputs, batch, &noise).unwrap().expectations(noise.readout);
            });
            let exact = Measurement { noise, shots: None };
            let mut z = vec![0.0; batch * qubits];
            let forward_backward = median_ms(|| {
                exact.forward(&circuit, &theta, &inputs, batch, &mut rng, &mut z).unwrap();
                exact.backward(&circuit, &theta, &inputs, batch, &grad_out, &mut rng, &mut grad_theta, &mut grad_inputs).unwrap();
            });
            let one = &inputs[..circuit.num_inputs()];
            let shifted = median_ms(|| {
                let (mut t, mut x) = (vec![0.0; theta.len()], vec![0.0; one.len()]);
                exact.backward_parameter_shift(&circuit, &theta, one, 1, &grad_out[..qubits], &mut rng, &mut t, &mut x).unwrap();
            });
            // What a training run under shots does for each online pass: the batch's estimates
            // and their parameter-shift gradient, every shifted circuit measured too.
            let sampled = Measurement { noise, shots: Some(TRAINING_SHOTS) };
            let shots_forward_backward = median_ms(|| {
                sampled.forward(&circuit, &theta, &inputs, batch, &mut rng, &mut z).unwrap();
                sampled.backward(&circuit, &theta, &inputs, batch, &grad_out, &mut rng, &mut grad_theta, &mut grad_inputs).unwrap();
            });
            let rows = [
                ("density_matrix_forward", batch, None, forward),
                ("density_matrix_forward_backward", batch, None, forward_backward),
                ("density_matrix_parameter_shift", 1, None, shifted),
                ("density_matrix_shots_forward_backward", batch, sampled.shots, shots_forward_backward),
            ];
            for (name, rows, shots, ms) in rows {
                let row = json!({"name": name, "noise": setting, "shots": shots, "qubits": qubits, "layers": layers, "batch": rows, "ms": round_ms(ms)});
                println!("{row}");
            }
        }
    }
    Ok(())
}

/// Microsecond resolution is all a median of wall times can honestly claim.
pub fn round_ms(ms: f64) -> f64 {
    (ms * 1e3).round() / 1e3
}

fn random_batch(rng: &mut Rng, size: usize) -> Batch {
    let mut bytes = |n: usize| (0..n).map(|_| rng.below(256) as u8).collect::<Vec<u8>>();
    let (observations, next_observations) = (bytes(size * OBS_LEN), bytes(size * OBS_LEN));
    Batch {
        observations,
        next_observations,
        actions: (0..size).map(|b| b % 3).collect(),
        rewards: (0..size).map(|b| (b % 3) as f32 - 1.0).collect(),
        dones: (0..size).map(|b| b % 10 == 0).collect(),
    }
}

fn bench_model() -> Result<()> {
    let mut rng = Rng::seed(0);
    let dqn = DqnConfig::default();
    let update = dqn.update_config();
    let models =
        [("q-baseline", ModelConfig::hybrid(4, 4, 3)), ("c-baseline", ModelConfig::classical(4, 4, 3)), ("mnih", ModelConfig::mnih(3))];
    // Measured here, beside the updates, so that each row's share means something on a machine
    // whose speed changes by the minute.
    let threads = parallel::threads();
    let peak = fma_peak(threads);
    println!(
        "{}",
        json!({"name": "peak_fp32_fma", "unit": linalg::vector_unit(), "threads": threads, "gflops": peak.map(|g| (g * 10.0).round() / 10.0)})
    );
    for (name, model) in models {
        let mut learner = Learner::from_config(model, 0, update.clone())?;
        // Mnih et al.'s batch and the paper's.
        for size in [32, dqn.batch_size] {
            let batch = random_batch(&mut rng, size);
            // Each update as the first of a target period, its next observations all new to the
            // target: the whole of `update_flops`.
            let ms = median_ms(|| {
                learner.target_mut();
                learner.update(&batch).unwrap();
            });
            let gflop = learner.update_flops(size) as f64 / 1e9;
            let gflops = gflop / (ms / 1e3);
            println!(
                "{}",
                json!({
                    "name": "train_step", "model": name, "batch": size, "precision": "f32", "ms": round_ms(ms),
                    "gflop": (gflop * 1e3).round() / 1e3, "gflops": gflops.round(),
                    "share_of_peak": peak.map(|p| (gflops / p * 1e3).round() / 1e3),
                })
            );
        }
        let one = random_batch(&mut rng, 1);
        let ms = median_ms(|| {
            learner.online.forward(&one.observations, 1).unwrap();
        });
        println!("{}", json!({"name": "forward", "model": name, "batch": 1, "ms": round_ms(ms)}));
    }

    // Weights whose gradient stays 0 (behind a ReLU that is off) decay their moments towards
    // subnormals, which cost ~60x an ordinary step unless Adam flushes them: here every weight
    // has had a gradient once and none for 1,000 steps since.
    let mut learner = Learner::from_config(ModelConfig::mnih(3), 0, update)?;
    learner.online.params_mut().into_iter().for_each(|p| p.grad.fill(1e-3));
    learner.adam.update(learner.online.params_mut());
    learner.online.params_mut().into_iter().for_each(|p| p.grad.fill(0.0));
    for _ in 0..1000 {
        learner.adam.update(learner.online.params_mut());
    }
    let ms = median_ms(|| learner.adam.update(learner.online.params_mut()));
    let weights: usize = learner.online.params().iter().map(|p| p.value.len()).sum();
    println!("{}", json!({"name": "adam_subnormal_moments", "model": "mnih", "weights": weights, "ms": round_ms(ms)}));
    Ok(())
}

fn bench_gemm() -> Result<()> {
    use qrl_core::linalg::{gemm, gemm_matrixmultiply, kernel_for, Operand};
    use qrl_core::model::QNetwork;
    let network = QNetwork::new(ModelConfig::hybrid(4, 4, 3), 0)?;
    let mut rng = Rng::seed(0);
    for (layer, conv) in network.conv_layers() {
        for (product, m, k, n) in conv.products() {
            let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
            let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
            let mut c = vec![0.0; m * n];
            let gflop = 2.0 * (m * k * n) as f64 / 1e9;
            let (a, b) = (Operand::new(&a, m, k), Operand::new(&b, k, n));
            type Product = fn(f32, Operand, Operand, f32, &mut [f32]);
            let routes: [(&str, &str, Product); 2] =
                [("gemm", kernel_for(m, k, n, false), gemm), ("matrixmultiply", "matrixmultiply", gemm_matrixmultiply)];
            for (route, kernel, product_fn) in routes {
                let ms = median_ms(|| product_fn(1.0, a, b, 0.0, &mut c));
                let gflops = (gflop / (ms / 1e3) * 10.0).round() / 10.0;
                let shape = json!({"m": m, "k": k, "n": n});
                println!(
                    "{}",
                    json!({"name": "gemm", "layer": layer, "product": product, "shape": shape, "route": route, "kernel": kernel, "ms": round_ms(ms), "gflop_per_s": gflops})
                );
            }
        }
    }
    Ok(())
}

fn bench_env() -> Result<()> {
    use qrl_atari::{AtariEnv, Game};
    for game in Game::ALL {
        let mut env = AtariEnv::new(game, 0)?;
        let mut rng = Rng::seed(1);
        env.reset();
        let steps = 5_000;
        let start = Instant::now();
        for _ in 0..steps {
            if env.step(rng.below(3))?.done {
                env.reset();
            }
        }
        let rate = steps as f64 / start.elapsed().as_secs_f64();
        println!("{}", json!({"name": "env_step", "game": game.name(), "steps_per_s": rate.round()}));
    }
    // The real loop, timed after a warm-up that fills a tenth of the paper's replay memory, its
    // target refreshed as often per stored transition as the paper's (8,000 steps: 128,000 draws
    // from 100,000 transitions), so that as many draws find their next observation's value known.
    let dir = tempfile::tempdir()?;
    let mut config = crate::config::resolve(Some(Game::Pong), Some("q-baseline"), None, &toml::Table::new())?;
    let paper = config.dqn.clone();
    let capacity = paper.replay_capacity / 10;
    let target_update = paper.target_update * capacity as u64 / paper.replay_capacity as u64;
    (config.dqn.warmup_steps, config.dqn.replay_capacity, config.dqn.target_update) = (capacity as u64, capacity, target_update);
    (config.checkpoint_every, config.total_steps) = (1_000_000, capacity as u64);
    let (batch, train_every) = (config.dqn.batch_size, config.dqn.train_every);
    let mut run = crate::run::Run::open(config, dir.path(), crate::run::Start::New)?;
    run.train(false)?;
    let steps = 1_200;
    run.extend_to(capacity as u64 + steps);
    let start = Instant::now();
    run.train(false)?;
    let rate = steps as f64 / start.elapsed().as_secs_f64();
    println!(
        "{}",
        json!({
            "name": "train_loop", "model": "q-baseline", "batch": batch, "train_every": train_every, "replay_capacity": capacity,
            "target_update": target_update, "steps_per_s": (rate * 10.0).round() / 10.0,
        })
    );
    Ok(())
}
