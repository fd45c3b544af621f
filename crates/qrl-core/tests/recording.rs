//! Recordings: real ones (one and two steps of Breakout, the fuzz seeds) parse and rebuild; cut
//! at every byte, or with a byte flipped anywhere in the header, one is an error, never a panic.

use qrl_core::recording::{FrameCache, Recording, RecordingError};

fn seed(name: &str) -> Vec<u8> {
    let path = format!("{}/../../fuzz/corpus/recording/{name}", env!("CARGO_MANIFEST_DIR"));
    std::fs::read(path).unwrap()
}

#[test]
fn the_seed_recording_parses_and_round_trips() {
    let bytes = seed("breakout-2-steps.bin");
    let recording = Recording::parse(&bytes).unwrap();
    assert_eq!((recording.info.game.as_str(), recording.steps(), recording.actions()), ("breakout", 2, 3));
    assert_eq!(Recording::parse(&recording.to_bytes()).unwrap(), recording);
    let mut obs = vec![0u8; 84 * 84 * 4];
    recording.observation(1, &mut FrameCache::default(), &mut obs);
    assert!(obs.iter().any(|&v| v > 0));
}

#[test]
fn a_recording_cut_at_every_byte_is_an_error_not_a_panic() {
    let bytes = seed("breakout-1-step.bin");
    assert!(Recording::parse(&bytes).is_ok());
    for cut in 0..bytes.len() {
        assert!(Recording::parse(&bytes[..cut]).is_err(), "cut at {cut}");
    }
}

#[test]
fn bit_flips_and_foreign_or_future_files_are_named() {
    let bytes = seed("breakout-1-step.bin");
    let header_len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    for at in 0..12 + header_len {
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x20;
        let _ = Recording::parse(&flipped); // must return, whatever it says
    }
    let mut magic = bytes.clone();
    magic[0] = b'X';
    assert_eq!(Recording::parse(&magic), Err(RecordingError::Magic));
    let mut header: serde_json::Value = serde_json::from_slice(&bytes[12..12 + header_len]).unwrap();
    header["version"] = 9.into();
    let text = header.to_string();
    let mut future = bytes[..8].to_vec();
    future.extend_from_slice(&(text.len() as u32).to_le_bytes());
    future.extend_from_slice(text.as_bytes());
    future.extend_from_slice(&bytes[12 + header_len..]);
    assert_eq!(Recording::parse(&future), Err(RecordingError::FutureVersion(9)));
    // A frame with an odd palette index is no screen of ours.
    let mut odd = bytes.clone();
    odd[12 + header_len] = 3;
    assert!(Recording::parse(&odd).unwrap_err().to_string().contains("palette index"));
}
