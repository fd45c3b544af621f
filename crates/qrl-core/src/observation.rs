//! The agent's observation: the last 4 preprocessed 84x84 frames, stacked on the last axis
//! (`[84, 84, 4]`, newest last), as the authors' TF-Agents pipeline hands it to the network.

/// Bytes of one preprocessed frame.
pub const FRAME_LEN: usize = 84 * 84;
pub const STACK: usize = 4;

/// Writes `frames` (oldest first, each `frame_len` bytes) interleaved as `[pixel][frame]`.
pub fn interleave(frames: [&[u8]; STACK], out: &mut [u8]) {
    let frame_len = frames[0].len();
    debug_assert_eq!(out.len(), frame_len * STACK);
    for (k, frame) in frames.iter().enumerate() {
        for (pixel, &v) in frame.iter().enumerate() {
            out[pixel * STACK + k] = v;
        }
    }
}

/// The rolling stack an acting agent keeps: on reset the first frame fills all four places.
#[derive(Debug, Clone)]
pub struct FrameStack {
    frames: Vec<Vec<u8>>,
}

impl FrameStack {
    pub fn new(first: &[u8]) -> Self {
        Self { frames: vec![first.to_vec(); STACK] }
    }
    pub fn reset(&mut self, first: &[u8]) {
        self.frames.iter_mut().for_each(|f| f.copy_from_slice(first));
    }
    pub fn push(&mut self, frame: &[u8]) {
        self.frames.rotate_left(1);
        self.frames[STACK - 1].copy_from_slice(frame);
    }
    pub fn newest(&self) -> &[u8] {
        &self.frames[STACK - 1]
    }
    /// The observation `[84, 84, 4]`.
    pub fn observation(&self, out: &mut [u8]) {
        interleave([&self.frames[0], &self.frames[1], &self.frames[2], &self.frames[3]], out);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reset_repeats_the_first_frame_and_the_newest_is_last() {
        let mut stack = FrameStack::new(&[1, 2]);
        let mut obs = [0u8; 8];
        stack.observation(&mut obs);
        assert_eq!(obs, [1, 1, 1, 1, 2, 2, 2, 2]);
        stack.push(&[5, 6]);
        stack.observation(&mut obs);
        assert_eq!(obs, [1, 1, 1, 5, 2, 2, 2, 6]);
        stack.reset(&[9, 9]);
        stack.observation(&mut obs);
        assert_eq!(obs, [9; 8]);
    }
}
