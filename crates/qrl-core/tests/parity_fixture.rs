//! The fixture the browser test compares against (tests/fixtures/): a checkpoint, and the
//! Q-values, latent features and expectations the native build computes from it on a fixed
//! observation. This test proves the stored numbers are the native build's; the browser test
//! (crates/qrl-wasm/tests/browser.rs) proves the wasm build gives the same.
//! `QRL_WRITE_FIXTURES=1 cargo test --release -p qrl-core --test parity_fixture` rewrites them.

use qrl_core::checkpoint::{load, save, CheckpointInfo};
use qrl_core::model::{ModelConfig, QNetwork};
use qrl_core::observation::Preprocessing;
use qrl_core::observation::OBS_LEN;
use serde_json::{json, Value};

const DIR: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/fixtures");

/// The fixed observation: a byte pattern that exercises every pixel and every frame.
fn observation() -> Vec<u8> {
    (0..OBS_LEN).map(|i| (i * 31 % 251) as u8).collect()
}

#[test]
fn stored_parity_values_are_what_the_native_build_computes() {
    let checkpoint = format!("{DIR}/parity-hybrid.safetensors");
    let expected = format!("{DIR}/parity-hybrid.json");
    if std::env::var_os("QRL_WRITE_FIXTURES").is_some() {
        let model = ModelConfig::hybrid(4, 4, 3);
        let net = QNetwork::new(model.clone(), 2024).unwrap();
        let info = CheckpointInfo {
            model,
            game: "pong".into(),
            preprocessing: Preprocessing::default(),
            step: 0,
            seed: 2024,
            measurement: Default::default(),
        };
        std::fs::write(&checkpoint, save(&net, &info)).unwrap();
        let (mut net, _) = load(&std::fs::read(&checkpoint).unwrap()).unwrap();
        let q = net.forward(&observation(), 1).unwrap().to_vec();
        let values = json!({
            "observation": "byte i of the 84x84x4 observation is (i * 31) % 251",
            "q_values": q,
            "latent": net.latent(),
            "expectations": net.expectations().unwrap(),
            "conv_maps": conv_summaries(&net),
        });
        std::fs::write(&expected, serde_json::to_string_pretty(&values).unwrap()).unwrap();
    }
    let (mut net, _) = load(&std::fs::read(&checkpoint).unwrap()).unwrap();
    let stored: Value = serde_json::from_str(&std::fs::read_to_string(&expected).unwrap()).unwrap();
    let q = net.forward(&observation(), 1).unwrap().to_vec();
    let stored_q: Vec<f32> = serde_json::from_value(stored["q_values"].clone()).unwrap();
    assert_eq!(q, stored_q, "the native build no longer computes the stored values: rewrite the fixture");
    let stored_latent: Vec<f32> = serde_json::from_value(stored["latent"].clone()).unwrap();
    assert_eq!(net.latent(), &stored_latent[..]);
    // JSON keeps f64s to about 1e-15.
    let (computed, stored) = (conv_summaries(&net), &stored["conv_maps"]);
    assert_eq!(stored.as_array().map(Vec::len), Some(3), "the fixture has the three conv layers");
    for (layer, want) in computed.as_array().unwrap().iter().zip(stored.as_array().unwrap()) {
        assert_eq!(layer["name"], want["name"]);
        for key in ["max", "active", "sum"] {
            let (a, b) = (layer[key].as_f64().unwrap(), want[key].as_f64().unwrap());
            assert!((a - b).abs() <= 1e-12 * b.abs(), "{} {key}: {a} vs stored {b}", layer["name"]);
        }
    }
}

/// Each conv layer's output on the observation, in three numbers the browser test compares:
/// the largest value, the share above zero and the sum.
fn conv_summaries(net: &QNetwork) -> Value {
    let layers = net.conv_activations().map(|layer| {
        let values = layer.sample(0);
        json!({
            "name": layer.name,
            "max": values.iter().fold(0.0f32, |m, &v| m.max(v)),
            "active": values.iter().filter(|&&v| v > 0.0).count() as f64 / values.len() as f64,
            "sum": values.iter().map(|&v| v as f64).sum::<f64>(),
        })
    });
    json!(layers)
}
