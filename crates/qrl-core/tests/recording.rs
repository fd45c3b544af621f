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
    let original = Recording::parse(&bytes).unwrap().info;
    for at in 0..12 + header_len {
        let mut flipped = bytes.clone();
        flipped[at] ^= 0x20;
        // An error, or a header that says something else (a letter's case in a name): never the
        // same recording read from other bytes.
        if let Ok(parsed) = Recording::parse(&flipped) {
            assert_ne!(parsed.info, original, "the flip of byte {at} went unnoticed");
        }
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

#[test]
fn a_version_1_recording_reads_into_version_2_and_plays_the_same() {
    let bytes = seed("breakout-2-steps.bin");
    let header_len = u32::from_le_bytes(bytes[8..12].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[12..12 + header_len]).unwrap();
    assert_eq!(header["version"], 1, "the seed is of the raw-frames format");
    let old = Recording::parse(&bytes).unwrap();
    let new_bytes = old.to_bytes();
    let new_header_len = u32::from_le_bytes(new_bytes[8..12].try_into().unwrap()) as usize;
    let new_header: serde_json::Value = serde_json::from_slice(&new_bytes[12..12 + new_header_len]).unwrap();
    assert_eq!(new_header["version"], 2);
    assert_eq!(new_header["sections"][0]["name"], "screen_runs");
    assert!(new_bytes.len() * 10 < bytes.len(), "{} bytes encoded, {} raw", new_bytes.len(), bytes.len());
    let new = Recording::parse(&new_bytes).unwrap();
    assert_eq!(new, old);
    // The screens are the raw frames of the file, byte for byte.
    let frames = &bytes[12 + header_len..12 + header_len + new.frame_count() * 210 * 160];
    for f in 0..new.frame_count() {
        assert_eq!(new.screen(f), &frames[f * 210 * 160..(f + 1) * 210 * 160], "frame {f}");
    }
    let (mut a, mut b) = (vec![0u8; 84 * 84 * 4], vec![0u8; 84 * 84 * 4]);
    old.observation(1, &mut FrameCache::default(), &mut a);
    new.observation(1, &mut FrameCache::default(), &mut b);
    assert_eq!(a, b);
    for cut in (0..new_bytes.len()).step_by(7) {
        assert!(Recording::parse(&new_bytes[..cut]).is_err(), "cut at {cut}");
    }
}
