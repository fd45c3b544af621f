//! The wasm build in a real browser (`wasm-pack test --headless --chrome`): the same cirq cases
//! that the native tests check, through the bindings JavaScript calls.
#![cfg(target_arch = "wasm32")]

use qrl_core::circuit::Jacobians;
use qrl_wasm::{dqn_defaults, Circuit, FeatureMean, FineTuner, Model, Replay};
use serde::Deserialize;
use wasm_bindgen_test::*;

wasm_bindgen_test_configure!(run_in_browser);

const CASES: &str = include_str!("../../../tests/data/pqc/cases.json");

include!("../../qrl-core/tests/common/pqc_case.rs");

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

const NOISE_CASES: &str = include_str!("../../../tests/data/noise/cases.json");

#[wasm_bindgen_test]
fn cirq_noise_cases_match_in_the_browser() {
    let cases: Vec<serde_json::Value> = serde_json::from_str(NOISE_CASES).unwrap();
    let js = |v: &serde_json::Value| serde::Serialize::serialize(v, &serde_wasm_bindgen::Serializer::json_compatible()).unwrap();
    let numbers = |v: &serde_json::Value| -> Vec<f64> { v.as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect() };
    for case in &cases {
        let circuit = Circuit::new(case["qubits"].as_u64().unwrap() as usize, case["layers"].as_u64().unwrap() as usize).unwrap();
        let got = circuit.evaluate_noisy(&numbers(&case["theta"]), &numbers(&case["inputs"]), js(&case["noise"])).unwrap();
        let got: serde_json::Value = serde_wasm_bindgen::from_value(got).unwrap();
        assert!(max_abs_diff(&numbers(&got["expectations"]), &numbers(&case["expectations"])) < 1e-12);
    }
}

#[wasm_bindgen_test]
fn cirq_cases_hold_in_the_browser() {
    let cases: Vec<Case> = serde_json::from_str(CASES).unwrap();
    assert!(!cases.is_empty(), "cases.json holds no case");
    for case in &cases {
        let circuit = Circuit::new(case.qubits, case.layers).unwrap();
        let got: Jacobians = serde_wasm_bindgen::from_value(circuit.evaluate(&case.theta, &case.inputs).unwrap()).unwrap();
        assert!(max_abs_diff(&got.expectations, &case.cirq.expectations) < 1e-10);
        for (g, c) in got.theta.iter().zip(&case.cirq.theta) {
            assert!(max_abs_diff(g, c) < 1e-10);
        }
        for (g, c) in got.inputs.iter().zip(&case.cirq.inputs) {
            assert!(max_abs_diff(g, c) < 1e-10);
        }
        let bloch = circuit.bloch(&case.theta, &case.inputs).unwrap();
        let z: Vec<f64> = bloch.chunks(3).map(|b| b[2]).collect();
        assert!(max_abs_diff(&z, &case.cirq.expectations) < 1e-10);
    }
}

#[wasm_bindgen_test]
fn layout_lists_every_gate_of_the_circuit() {
    let circuit = Circuit::new(4, 4).unwrap();
    let layout: Vec<serde_json::Value> = serde_wasm_bindgen::from_value(circuit.layout().unwrap()).unwrap();
    let count = |kind: &str| layout.iter().filter(|g| g["gate"] == kind).count();
    assert_eq!((count("rotation"), count("cz")), (60 + 16, 16));
    assert_eq!(layout[0]["angle"]["source"], "theta");
    assert!(circuit.diagram().starts_with("q0 |0>─Rx(θ0)"));
}

#[wasm_bindgen_test]
fn bad_arguments_are_exceptions_not_panics() {
    assert!(Circuit::new(0, 1).is_err());
    let circuit = Circuit::new(2, 1).unwrap();
    assert!(circuit.evaluate(&[0.0; 3], &[0.0; 2]).is_err());
    assert!(circuit.evaluate(&[0.0; 12], &[f64::NAN, 0.0]).is_err());
}

const PARITY_CHECKPOINT: &[u8] = include_bytes!("../../../tests/fixtures/parity-hybrid.safetensors");
const PARITY_VALUES: &str = include_str!("../../../tests/fixtures/parity-hybrid.json");

#[derive(Deserialize)]
struct Parity {
    q_values: Vec<f64>,
    latent: Vec<f64>,
    expectations: Vec<f64>,
    conv_maps: Vec<ConvSummary>,
}

#[derive(Deserialize)]
struct ConvSummary {
    name: String,
    max: f64,
    active: f64,
    sum: f64,
}

#[wasm_bindgen_test]
fn a_checkpoint_gives_the_native_q_values_in_the_browser() {
    let parity: Parity = serde_json::from_str(PARITY_VALUES).unwrap();
    let mut model = Model::from_checkpoint(PARITY_CHECKPOINT).unwrap();
    assert_eq!(model.parameter_count(), 128_251);
    assert_eq!(model.groups(), ["conv1", "conv2", "conv3", "pre", "pqc", "post"]);
    assert!(model.conv_maps().is_err(), "no conv maps before a forward pass");
    let observation: Vec<u8> = (0..84 * 84 * 4).map(|i| (i * 31 % 251) as u8).collect();
    let q: Vec<f64> = model.forward(&observation).unwrap().into_iter().map(f64::from).collect();
    let latent: Vec<f64> = model.latent().into_iter().map(f64::from).collect();
    assert!(max_abs_diff(&q, &parity.q_values) <= 1e-5, "{q:?} vs native {:?}", parity.q_values);
    assert!(max_abs_diff(&latent, &parity.latent) <= 1e-5);
    assert!(max_abs_diff(&model.expectations(), &parity.expectations) <= 1e-5);
    // The circuit alone, given the angles the page's diagram shows (the model's θ and this
    // observation's latent features), computes the model's <Z>.
    let theta = model.theta();
    assert_eq!(theta.len(), 60);
    let bloch = Circuit::new(4, 4).unwrap().bloch(&theta, &latent).unwrap();
    let z: Vec<f64> = bloch.chunks(3).map(|b| b[2]).collect();
    assert!(max_abs_diff(&z, &model.expectations()) <= 1e-12, "{z:?} vs {:?}", model.expectations());
    let maps = model.conv_maps().unwrap();
    assert_eq!(maps.length(), 3);
    for (map, native) in maps.iter().zip(&parity.conv_maps) {
        let get = |key: &str| js_sys::Reflect::get(&map, &key.into()).unwrap();
        let values: Vec<f32> = js_sys::Float32Array::from(get("values")).to_vec();
        let shape = [get("height"), get("width"), get("channels")].map(|v| v.as_f64().unwrap() as usize);
        assert_eq!(values.len(), shape.iter().product::<usize>(), "{}", native.name);
        assert_eq!(get("name").as_string().unwrap(), native.name);
        let channel_max: Vec<f32> = js_sys::Float32Array::from(get("channel_max")).to_vec();
        assert_eq!(channel_max.len(), shape[2]);
        for (c, &m) in channel_max.iter().enumerate() {
            let by_hand = values.iter().skip(c).step_by(shape[2]).fold(0.0f32, |a, &v| a.max(v));
            assert_eq!(m, by_hand, "{} map {c}", native.name);
        }
        let sum: f64 = values.iter().map(|&v| v as f64).sum();
        assert!((sum - native.sum).abs() <= 1e-5 * native.sum, "{}: sum {sum} vs native {}", native.name, native.sum);
        assert!((get("max").as_f64().unwrap() - native.max).abs() <= 1e-6, "{}", native.name);
        assert!((get("active").as_f64().unwrap() - native.active).abs() <= 1e-3, "{}", native.name);
    }
    // What the page would download loads again to the same model.
    let mut again = Model::from_checkpoint(&model.checkpoint()).unwrap();
    assert_eq!(again.forward(&observation).unwrap(), model.forward(&observation).unwrap());
}

#[wasm_bindgen_test]
fn damaged_checkpoints_are_exceptions_not_panics() {
    assert!(Model::from_checkpoint(&PARITY_CHECKPOINT[..1000]).is_err());
    assert!(Model::from_checkpoint(b"not a checkpoint").is_err());
    let mut model = Model::from_checkpoint(PARITY_CHECKPOINT).unwrap();
    assert!(model.forward(&[0u8; 10]).is_err());
}

const BREAKOUT_CHECKPOINT: &[u8] = include_bytes!("../../../web/assets/breakout.safetensors");
const BREAKOUT_RECORDING: &[u8] = include_bytes!("../../../web/assets/breakout.qrlrec");

fn breakout() -> (Model, Replay) {
    use std::io::Read;
    let mut payload = Vec::new();
    flate2::read::GzDecoder::new(BREAKOUT_RECORDING).read_to_end(&mut payload).unwrap();
    (Model::from_checkpoint(BREAKOUT_CHECKPOINT).unwrap(), Replay::from_bytes(&payload).unwrap())
}

#[derive(Deserialize)]
struct Analysis {
    q: Vec<f64>,
    greedy: usize,
    latent: Vec<f64>,
    expectations: Vec<f64>,
    bloch: Vec<[f64; 3]>,
}

#[derive(Deserialize)]
struct Recorded {
    q: Vec<f64>,
    latent: Vec<f64>,
    action: usize,
    screen: usize,
}

#[derive(Deserialize)]
struct LatentBox {
    q1: f64,
    median: f64,
    q3: f64,
    whisker_low: f64,
    whisker_high: f64,
}

/// Frames made ahead (while the page waits) are the frames an observation would make: a recording
/// prepared in pieces, in any order, gives every step's observation of one never prepared.
#[wasm_bindgen_test]
fn frames_made_ahead_give_the_same_observations() {
    let (_, mut plain) = breakout();
    let (_, mut ahead) = breakout();
    let steps = ahead.steps();
    assert_eq!(ahead.prepare(steps / 2, 10), steps / 2 + 10, "ten frames made from the middle");
    assert_eq!(ahead.prepare(steps / 2, 10), steps / 2 + 20, "the next ten: the first ten are made");
    let mut step = 0;
    while step < steps {
        step = ahead.prepare(step, 7);
    }
    assert_eq!(step, steps);
    assert_eq!(ahead.prepare(0, 1), steps, "nothing left to make");
    for t in (0..steps).rev() {
        assert_eq!(ahead.observation(t).unwrap(), plain.observation(t).unwrap(), "step {t}");
    }
}

/// What the page shows of a step is the same whether the model analysed it ahead (while the page
/// waited) or now, and the same as its observation gives: playing on, scrubbing back, after a
/// step of another copy of the recording, across a change of measurement and after the head ran
/// again for the shots' spread.
#[wasm_bindgen_test]
fn steps_analysed_ahead_show_what_their_observations_give() {
    let (mut model, mut replay) = breakout();
    let (mut plain, mut copy) = breakout();
    let last = replay.steps() - 1;
    let conv_values = |model: &Model| -> Vec<Vec<f32>> {
        let maps = model.conv_maps().unwrap();
        (0..maps.length())
            .map(|i| js_sys::Float32Array::from(js_sys::Reflect::get(&maps.get(i), &"values".into()).unwrap()).to_vec())
            .collect()
    };
    let check = |model: &mut Model, replay: &mut Replay, plain: &mut Model, step: usize| {
        let shown: serde_json::Value = serde_wasm_bindgen::from_value(model.analyze_step(replay, step).unwrap()).unwrap();
        let observation = replay.observation(step).unwrap();
        let expected: serde_json::Value = serde_wasm_bindgen::from_value(plain.analyze(&observation).unwrap()).unwrap();
        assert_eq!(shown, expected, "step {step}");
        assert_eq!(conv_values(model), conv_values(plain), "step {step}: conv maps");
    };
    for step in 0..4 {
        check(&mut model, &mut replay, &mut plain, step);
        assert!(model.analyze_ahead(&mut replay).unwrap(), "step {} is analysed ahead", step + 1);
        assert!(!model.analyze_ahead(&mut replay).unwrap(), "and only once");
    }
    // Scrubbing elsewhere, and back to the step analysed ahead.
    check(&mut model, &mut replay, &mut plain, 40);
    check(&mut model, &mut replay, &mut plain, 4);
    assert!(model.analyze_ahead(&mut replay).unwrap());
    check(&mut model, &mut replay, &mut plain, 3);
    check(&mut model, &mut replay, &mut plain, 5);
    // Another copy of the recording is another recording: nothing of it was analysed.
    assert!(!model.analyze_ahead(&mut copy).unwrap());
    check(&mut model, &mut copy, &mut plain, 6);
    assert!(model.analyze_ahead(&mut copy).unwrap());
    check(&mut model, &mut replay, &mut plain, 7);
    // A new measurement drops what was analysed under the old one.
    assert!(model.analyze_ahead(&mut replay).unwrap());
    let noise = serde_json::json!({"noise": {"depolarizing": 0.01, "readout": 0.02}});
    let js = |v: &serde_json::Value| serde::Serialize::serialize(v, &serde_wasm_bindgen::Serializer::json_compatible()).unwrap();
    model.set_measurement(js(&noise)).unwrap();
    plain.set_measurement(js(&noise)).unwrap();
    check(&mut model, &mut replay, &mut plain, 8);
    // The head run again (the shots' spread) leaves the shown step's numbers to be made anew.
    model.q_draws(3).unwrap();
    check(&mut model, &mut replay, &mut plain, 8);
    // So does a Q-value surface, whose head pass leaves other features' expectations behind.
    model.q_surface(&[0.5; 7 * 7 * 64], 0, 1, -1.0, 1.0, 4).unwrap();
    check(&mut model, &mut replay, &mut plain, 8);
    assert!(model.analyze_ahead(&mut replay).unwrap());
    check(&mut model, &mut replay, &mut plain, 9);
    check(&mut model, &mut replay, &mut plain, last);
    assert!(!model.analyze_ahead(&mut replay).unwrap(), "the recording ends");
    // Under shots each forward pass is a draw of its own, in the order the steps are shown.
    model.set_measurement(js(&serde_json::json!({"shots": 100, "seed": 3}))).unwrap();
    model.analyze_step(&mut replay, 10).unwrap();
    assert!(!model.analyze_ahead(&mut replay).unwrap());
    assert!(model.analyze_step(&mut replay, last + 1).is_err());
}

#[wasm_bindgen_test]
fn a_recording_replays_with_the_native_q_values_on_every_step() {
    let (mut model, mut replay) = breakout();
    model.check_compatible(&replay).unwrap();
    assert!(replay.steps() > 50 && replay.frame_count() > 4 * replay.steps());
    let mut recorded_latent = vec![Vec::new(); 16];
    for step in 0..replay.steps() {
        let observation = replay.observation(step).unwrap();
        assert_eq!(observation.len(), 84 * 84 * 4);
        let a: Analysis = serde_wasm_bindgen::from_value(model.analyze(&observation).unwrap()).unwrap();
        let r: Recorded = serde_wasm_bindgen::from_value(replay.recorded(step).unwrap()).unwrap();
        assert!(max_abs_diff(&a.q, &r.q) <= 1e-4, "step {step}: {:?} vs native {:?}", a.q, r.q);
        assert!(a.greedy < 3 && r.action < 3);
        recorded_latent.iter_mut().zip(&r.latent).for_each(|(values, &v)| values.push(v));
        assert_eq!((a.latent.len(), a.expectations.len(), a.bloch.len()), (16, 4, 4));
        for (b, z) in a.bloch.iter().zip(&a.expectations) {
            assert!((b[2] - z).abs() < 1e-6 && b.iter().map(|v| v * v).sum::<f64>() <= 1.0 + 1e-9);
        }
        assert_eq!(replay.screen_rgba(r.screen).unwrap().len(), 210 * 160 * 4);
    }
    // The latent boxes summarise the recorded features: the median by its definition, the box and
    // whiskers in order inside the values' range.
    let boxes: Vec<LatentBox> = serde_wasm_bindgen::from_value(replay.latent_boxes().unwrap()).unwrap();
    assert_eq!(boxes.len(), 16);
    for (k, (b, values)) in boxes.iter().zip(&mut recorded_latent).enumerate() {
        values.sort_by(f64::total_cmp);
        let n = values.len();
        let median = if n % 2 == 1 { values[n / 2] } else { (values[n / 2 - 1] + values[n / 2]) / 2.0 };
        assert!((b.median - median).abs() <= 1e-6 * (1.0 + median.abs()), "feature {k}: median {} vs {median}", b.median);
        let ordered = [values[0], b.whisker_low, b.q1, b.median, b.q3, b.whisker_high, values[n - 1]];
        assert!(ordered.windows(2).all(|w| w[0] <= w[1]), "feature {k}: {ordered:?}");
    }
    assert!(replay.observation(replay.steps()).is_err());
    assert!(replay.recorded(replay.steps()).is_err());
    assert!(replay.screen_rgba(replay.frame_count()).is_err());
}

#[wasm_bindgen_test]
fn a_recording_of_another_game_and_damaged_recordings_are_refused() {
    let (_, replay) = breakout();
    let pong = Model::from_checkpoint(PARITY_CHECKPOINT).unwrap();
    let err = pong.check_compatible(&replay).err().map(|e| format!("{:?}", wasm_bindgen::JsValue::from(e)));
    assert!(err.is_some_and(|e| e.contains("the recording is of breakout, the model plays pong")));
    assert!(Replay::from_bytes(b"QRLREC01\x05\x00").is_err());
    assert!(Replay::from_bytes(PARITY_CHECKPOINT).is_err());
}

#[wasm_bindgen_test]
fn fine_tuning_in_wasm_runs_the_trainers_update_and_saves_a_loadable_checkpoint() {
    let (model, replay) = breakout();
    // As the page does: the trainer's defaults, some of them changed, as a plain object.
    let mut dqn: serde_json::Value = serde_wasm_bindgen::from_value(dqn_defaults().unwrap()).unwrap();
    assert_eq!((dqn["batch_size"].as_u64(), dqn["gamma"].as_f64()), (Some(64), Some(0.99)), "the paper's values");
    dqn["lr"] = serde_json::json!({"conv1": 0.0, "conv2": 0.0, "conv3": 0.0, "pre": 0.0, "pqc": 0.01, "hidden": 0.0, "post": 0.01});
    (dqn["reward_scale"], dqn["batch_size"]) = (10.0.into(), 8.into());
    let settings = serde_json::json!({ "dqn": dqn });
    let js = |v: &serde_json::Value| serde::Serialize::serialize(v, &serde_wasm_bindgen::Serializer::json_compatible()).unwrap();
    let mut tuner = FineTuner::new(&model, &replay, js(&settings)).unwrap();
    #[derive(Deserialize)]
    struct Progress {
        updates: u64,
        loss: f64,
        active_features: f64,
    }
    let first: Progress = serde_wasm_bindgen::from_value(tuner.step(3).unwrap()).unwrap();
    let later: Progress = serde_wasm_bindgen::from_value(tuner.step(3).unwrap()).unwrap();
    assert_eq!((first.updates, later.updates), (3, 6));
    assert!(first.loss.is_finite() && later.loss.is_finite());
    assert!(
        first.active_features > 0.0 && first.active_features < 1.0,
        "a trained model's conv stack is partly open: {}",
        first.active_features
    );
    let mut tuned = Model::from_checkpoint(&tuner.checkpoint()).unwrap();
    let mut original = Model::from_checkpoint(BREAKOUT_CHECKPOINT).unwrap();
    let observation = vec![7u8; 84 * 84 * 4];
    assert_ne!(tuned.forward(&observation).unwrap(), original.forward(&observation).unwrap(), "fine-tuning changed the model");
    // Under the noise panel's setting the same update runs on the density matrix, shots and all.
    let mut noisy_model = Model::from_checkpoint(BREAKOUT_CHECKPOINT).unwrap();
    let hardware = serde_json::json!({"noise": {"depolarizing": 0.001, "depolarizing_2q": 0.01, "amplitude_damping": 0.0003, "readout": 0.01}, "shots": 100});
    noisy_model.set_measurement(js(&hardware)).unwrap();
    let mut noisy = FineTuner::new(&noisy_model, &replay, js(&settings)).unwrap();
    let mut exact = FineTuner::new(&model, &replay, js(&settings)).unwrap();
    let (noisy, exact): (Progress, Progress) =
        (serde_wasm_bindgen::from_value(noisy.step(2).unwrap()).unwrap(), serde_wasm_bindgen::from_value(exact.step(2).unwrap()).unwrap());
    assert!(noisy.loss.is_finite() && noisy.loss != exact.loss, "the same batches, another loss: {} vs {}", noisy.loss, exact.loss);
    // The trainer's own range check, word for word.
    let mut bad = settings.clone();
    bad["dqn"]["lr"]["conv1"] = (-1.0).into();
    let err = FineTuner::new(&model, &replay, js(&bad)).err().map(|e| format!("{:?}", wasm_bindgen::JsValue::from(e)));
    assert!(err.as_ref().is_some_and(|e| e.contains("lr.conv1 must be a number >= 0 (0 freezes the group), got -1")), "{err:?}");
}

#[wasm_bindgen_test]
fn feature_means_add_up_the_same_in_any_slices_and_batches() {
    let (mut model, mut replay) = breakout();
    let steps = replay.steps();
    let mut whole = FeatureMean::new();
    whole.add(&mut model, &mut replay, 0, steps).unwrap();
    // One step per call is a forward pass of batch 1: the batched passes must agree with it.
    let mut one_by_one = FeatureMean::new();
    for t in 0..steps {
        one_by_one.add(&mut model, &mut replay, t, t + 1).unwrap();
    }
    let mut halves = FeatureMean::new();
    halves.add(&mut model, &mut replay, 0, 37).unwrap();
    halves.add(&mut model, &mut replay, 37, steps).unwrap();
    assert_eq!((whole.steps(), one_by_one.steps(), halves.steps()), (steps, steps, steps));
    let (a, b, c) = (whole.mean().unwrap(), one_by_one.mean().unwrap(), halves.mean().unwrap());
    assert_eq!(a.len(), 3136);
    assert!(a.iter().any(|&v| v > 0.0) && a.iter().all(|&v| v >= 0.0), "means of ReLU outputs");
    let diff = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0.0f32, f32::max);
    assert!(diff(&a, &b) < 1e-5 && diff(&a, &c) < 1e-5, "{} {}", diff(&a, &b), diff(&a, &c));
    assert!(FeatureMean::new().mean().is_err());
    assert!(whole.add(&mut model, &mut replay, 5, 5).is_err());
    assert!(whole.add(&mut model, &mut replay, 0, steps + 1).is_err());
}

#[wasm_bindgen_test]
#[cfg(target_feature = "simd128")]
fn the_browsers_vector_kernel_gives_its_orders_bits_and_the_true_product() {
    use qrl_core::linalg::{gemm, kernel_for, simd, Operand};
    let mut rng = qrl_core::rng::Rng::seed(3);
    // The paper's conv products at a batch of one, (positions, inputs, channels), and tiles cut short.
    for (m, k, n) in [(400, 256, 32), (81, 512, 64), (49, 576, 64), (13, 700, 16), (7, 129, 48)] {
        assert_eq!(kernel_for(m, k, n, false), "simd128");
        let a: Vec<f32> = (0..m * k).map(|_| rng.normal() as f32).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.normal() as f32).collect();
        let start: Vec<f32> = (0..m * n).map(|_| rng.normal() as f32).collect();
        for (alpha, beta) in [(1.0, 0.0), (0.5, 0.75)] {
            let mut c = start.clone();
            gemm(alpha, Operand::new(&a, m, k), Operand::new(&b, k, n), beta, &mut c);
            let mut in_order = start.clone();
            simd::in_kernel_order(alpha, &a, (m, k), &b, n, beta, &mut in_order);
            assert!(c.iter().zip(&in_order).all(|(x, y)| x.to_bits() == y.to_bits()), "({m}, {k}, {n}): not the kernel's order");
            for (index, &got) in c.iter().enumerate() {
                let (i, j) = (index / n, index % n);
                let exact: f64 = (0..k).map(|p| a[i * k + p] as f64 * b[p * n + j] as f64).sum();
                let exact = alpha as f64 * exact + beta as f64 * start[index] as f64;
                assert!((got as f64 - exact).abs() < 1e-3, "({m}, {k}, {n}) at ({i}, {j}): {got} vs {exact}");
            }
        }
    }
}
