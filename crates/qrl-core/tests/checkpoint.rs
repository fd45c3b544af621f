//! Checkpoints round-trip exactly, and every kind of bad file is a named error, never a panic.

use qrl_core::checkpoint::{load, load_expecting, read_info, save, CheckpointError, CheckpointInfo};
use qrl_core::model::{ModelConfig, QNetwork};
use qrl_core::observation::Preprocessing;
use qrl_core::observation::OBS_LEN;
use safetensors::tensor::{Dtype, SafeTensors, TensorView};
use std::collections::HashMap;

fn info(model: ModelConfig) -> CheckpointInfo {
    CheckpointInfo {
        model,
        game: "pong".into(),
        preprocessing: Preprocessing::default(),
        step: 1234,
        seed: 7,
        measurement: Default::default(),
    }
}

fn hybrid_checkpoint() -> (QNetwork, Vec<u8>) {
    let model = ModelConfig::hybrid(4, 4, 3);
    let net = QNetwork::new(model.clone(), 5).unwrap();
    let bytes = save(&net, &info(model));
    (net, bytes)
}

/// Rebuilds `bytes` with its tensors and metadata passed through `edit`.
fn rewrite(bytes: &[u8], edit: impl FnOnce(&mut Vec<(String, Dtype, Vec<usize>, Vec<u8>)>, &mut HashMap<String, String>)) -> Vec<u8> {
    let st = SafeTensors::deserialize(bytes).unwrap();
    let (_, meta) = SafeTensors::read_metadata(bytes).unwrap();
    let mut metadata = meta.metadata().clone().unwrap();
    let mut tensors: Vec<_> = st.tensors().into_iter().map(|(n, v)| (n, v.dtype(), v.shape().to_vec(), v.data().to_vec())).collect();
    edit(&mut tensors, &mut metadata);
    let views = tensors.iter().map(|(n, d, s, data)| (n.clone(), TensorView::new(*d, s.clone(), data).unwrap()));
    safetensors::serialize(views, Some(metadata)).unwrap()
}

#[test]
fn every_model_round_trips_exactly() {
    let obs: Vec<u8> = (0..OBS_LEN).map(|i| (i * 7 % 256) as u8).collect();
    for model in [ModelConfig::hybrid(4, 4, 3), ModelConfig::hybrid(6, 6, 3), ModelConfig::classical(4, 4, 3), ModelConfig::mnih(3)] {
        let mut net = QNetwork::new(model.clone(), 11).unwrap();
        let bytes = save(&net, &info(model.clone()));
        let (mut loaded, loaded_info) = load(&bytes).unwrap();
        assert_eq!(loaded_info, info(model));
        for (a, b) in net.params().iter().zip(loaded.params()) {
            assert_eq!((&a.name, &a.shape, &a.value), (&b.name, &b.shape, &b.value));
        }
        let q = net.forward(&obs, 1).unwrap().to_vec();
        assert_eq!(loaded.forward(&obs, 1).unwrap(), &q[..]);
    }
}

#[test]
fn the_same_weights_always_give_the_same_bytes() {
    let (_, a) = hybrid_checkpoint();
    let (_, b) = hybrid_checkpoint();
    assert!(a == b, "two saves of one model differ");
}

#[test]
fn tensors_are_named_and_shaped_like_the_authors_keras_model() {
    let (_, bytes) = hybrid_checkpoint();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let shape = |n: &str| st.tensor(n).unwrap().shape().to_vec();
    assert_eq!(shape("conv1.weight"), [8, 8, 4, 32]);
    assert_eq!(shape("conv3.bias"), [64]);
    assert_eq!(shape("pre.weight"), [3136, 16]);
    assert_eq!(shape("pqc.theta"), [60]);
    assert_eq!(shape("post.weight"), [4, 3]);
    assert_eq!(read_info(&bytes).unwrap().step, 1234);
}

#[test]
fn a_checkpoint_cut_at_every_byte_is_unreadable_not_a_panic() {
    let (_, bytes) = hybrid_checkpoint();
    for cut in 0..bytes.len() {
        let err = load(&bytes[..cut]).unwrap_err();
        assert!(matches!(err, CheckpointError::Unreadable(_)), "cut at {cut}: {err}");
    }
}

#[test]
fn foreign_future_and_damaged_metadata_are_named() {
    let (_, bytes) = hybrid_checkpoint();
    let plain = rewrite(&bytes, |_, meta| meta.clear());
    assert_eq!(load(&plain).unwrap_err(), CheckpointError::NotOurs);
    let edit_header = |edit: &dyn Fn(&mut serde_json::Value)| {
        rewrite(&bytes, |_, meta| {
            let mut header: serde_json::Value = serde_json::from_str(&meta["qrl.checkpoint"]).unwrap();
            edit(&mut header);
            meta.insert("qrl.checkpoint".into(), header.to_string());
        })
    };
    let future = edit_header(&|h| h["version"] = 2.into());
    assert_eq!(
        load(&future).unwrap_err().to_string(),
        "checkpoint format version 2 is newer than this build reads (up to 1); update the program"
    );
    let garbled = edit_header(&|h| h["info"]["model"] = 3.into());
    assert!(matches!(load(&garbled).unwrap_err(), CheckpointError::Info(_)));
    let not_json = rewrite(&bytes, |_, meta| {
        meta.insert("qrl.checkpoint".into(), "{oops".into());
    });
    assert!(matches!(load(&not_json).unwrap_err(), CheckpointError::Info(_)));
    let zero_qubits = edit_header(&|h| h["info"]["model"]["qubits"] = 0.into());
    let err = load(&zero_qubits).unwrap_err();
    assert!(err.to_string().contains("qubits must be between 1 and 12"), "{err}");
}

#[test]
fn tensors_that_do_not_fit_the_model_are_named() {
    let (_, bytes) = hybrid_checkpoint();
    let missing = rewrite(&bytes, |t, _| t.retain(|(n, ..)| n != "pqc.theta"));
    assert_eq!(load(&missing).unwrap_err(), CheckpointError::MissingTensor("pqc.theta".into()));

    let reshaped = rewrite(&bytes, |t, _| {
        let post = t.iter_mut().find(|(n, ..)| n == "post.weight").unwrap();
        post.2 = vec![3, 4];
    });
    let err = load(&reshaped).unwrap_err();
    assert_eq!(err.to_string(), "tensor post.weight has shape [3, 4], the model needs [4, 3]");

    let extra = rewrite(&bytes, |t, _| t.push(("hidden.weight".into(), Dtype::F32, vec![1], vec![0; 4])));
    assert_eq!(load(&extra).unwrap_err(), CheckpointError::UnexpectedTensor("hidden.weight".into()));

    let nan = rewrite(&bytes, |t, _| {
        let theta = t.iter_mut().find(|(n, ..)| n == "pqc.theta").unwrap();
        theta.3[8..12].copy_from_slice(&f32::NAN.to_le_bytes());
    });
    let err = load(&nan).unwrap_err();
    assert_eq!(err.to_string(), "tensor pqc.theta[2] is NaN, not a finite number");

    let halves = rewrite(&bytes, |t, _| {
        let bias = t.iter_mut().find(|(n, ..)| n == "post.bias").unwrap();
        bias.1 = Dtype::F16;
        bias.3.truncate(6);
    });
    assert!(matches!(load(&halves).unwrap_err(), CheckpointError::Dtype { .. }));
}

#[test]
fn loading_for_a_purpose_checks_architecture_and_game() {
    let (_, bytes) = hybrid_checkpoint();
    assert!(load_expecting(&bytes, &ModelConfig::hybrid(4, 4, 3), "pong").is_ok());
    let err = load_expecting(&bytes, &ModelConfig::classical(4, 4, 3), "pong").unwrap_err();
    assert_eq!(err.to_string(), "checkpoint holds a hybrid n=4 L=4 actions=3 model, expected classical n=4 L=4 actions=3");
    let err = load_expecting(&bytes, &ModelConfig::hybrid(4, 4, 3), "breakout").unwrap_err();
    assert_eq!(err.to_string(), "checkpoint is for pong, expected breakout");
}

#[test]
fn arbitrary_bytes_are_errors() {
    for junk in [&b""[..], b"hello", &[0xff; 64], &[8, 0, 0, 0, 0, 0, 0, 0, b'{', b'}', b' ', b' ', b' ', b' ', b' ', b' ']] {
        assert!(load(junk).is_err());
    }
}
