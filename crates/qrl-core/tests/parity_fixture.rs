//! The fixture the browser test compares against (tests/fixtures/): a checkpoint, and the
//! Q-values, latent features and expectations the native build computes from it on a fixed
//! observation. This test proves the stored numbers are the native build's; the browser test
//! (crates/qrl-wasm/tests/browser.rs) proves the wasm build gives the same.
//! `QRL_WRITE_FIXTURES=1 cargo test --release -p qrl-core --test parity_fixture` rewrites them.

use qrl_core::checkpoint::{load, save, CheckpointInfo};
use qrl_core::model::{ModelConfig, QNetwork, OBS_LEN};
use qrl_core::observation::Preprocessing;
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
        let info = CheckpointInfo { model, game: "pong".into(), preprocessing: Preprocessing::default(), step: 0, seed: 2024 };
        std::fs::write(&checkpoint, save(&net, &info)).unwrap();
        let (mut net, _) = load(&std::fs::read(&checkpoint).unwrap()).unwrap();
        let q = net.forward(&observation(), 1).unwrap().to_vec();
        let values = json!({
            "observation": "byte i of the 84x84x4 observation is (i * 31) % 251",
            "q_values": q,
            "latent": net.latent(),
            "expectations": net.expectations().unwrap(),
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
}
