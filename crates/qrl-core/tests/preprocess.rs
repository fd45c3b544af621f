//! Preprocessing against OpenCV and ALE (tests/data/preprocess): bit for bit.

use qrl_core::npy::Array;
use qrl_core::preprocess::{gray, rgb, FramePreprocessor, SCREEN_LEN};

fn load(name: &str) -> Array {
    let path = format!("{}/../../tests/data/preprocess/{name}.npy", env!("CARGO_MANIFEST_DIR"));
    Array::parse(&std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))).unwrap()
}

#[test]
fn grey_levels_are_ales_palette() {
    let palette = load("gray_palette");
    assert_eq!(palette.shape, [256]);
    for index in 0..=255u8 {
        assert_eq!(gray(index), palette.data[index as usize], "palette index {index}");
    }
    assert_eq!(rgb(0), [0, 0, 0]);
    assert_eq!(rgb(14), [0xec, 0xec, 0xec]);
    for game in ["pong", "breakout"] {
        for (indices, grays) in [("palette_idx", "gray"), ("palette_idx_prev", "gray_prev")] {
            let (i, g) = (load(&format!("{game}_{indices}")), load(&format!("{game}_{grays}")));
            assert!(i.data.iter().zip(&g.data).all(|(&i, &g)| gray(i) == g), "{game} {indices}");
        }
    }
}

#[test]
fn frames_match_opencv_inter_area_bit_for_bit() {
    let mut pre = FramePreprocessor::default();
    let mut frame = vec![0u8; 84 * 84];
    for game in ["pong", "breakout"] {
        let (prev, cur, obs) = (load(&format!("{game}_gray_prev")), load(&format!("{game}_gray")), load(&format!("{game}_obs")));
        let (prev_idx, cur_idx) = (load(&format!("{game}_palette_idx_prev")), load(&format!("{game}_palette_idx")));
        assert_eq!(obs.shape, [12, 84, 84]);
        for k in 0..12 {
            let screen = |a: &Array| a.data[k * SCREEN_LEN..(k + 1) * SCREEN_LEN].to_vec();
            let expected = &obs.data[k * 84 * 84..(k + 1) * 84 * 84];
            pre.frame_from_gray(&screen(&prev), &screen(&cur), &mut frame);
            let differing = frame.iter().zip(expected).filter(|(a, b)| a != b).count();
            assert_eq!(differing, 0, "{game} frame {k}: {differing} pixels differ from OpenCV");
            pre.frame(&screen(&prev_idx), &screen(&cur_idx), &mut frame);
            assert_eq!(frame, expected, "{game} frame {k} from palette indices");
        }
    }
}
