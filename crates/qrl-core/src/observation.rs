//! The agent's observation: the last 4 preprocessed 84x84 frames, stacked on the last axis
//! (`[84, 84, 4]`, newest last), as the authors' TF-Agents pipeline hands it to the network.

/// Side of a preprocessed frame: the screen area-resized to 84x84.
pub const FRAME_SIDE: usize = 84;
/// Bytes of one preprocessed frame.
pub const FRAME_LEN: usize = FRAME_SIDE * FRAME_SIDE;
/// Frames in an observation.
pub const STACK: usize = 4;
/// Bytes of one observation, `[84, 84, 4]`: frames stacked on the last axis, newest last.
pub const OBS_LEN: usize = FRAME_LEN * STACK;

/// Writes `frames` (oldest first, each `frame_len` bytes) interleaved as `[pixel][frame]`.
pub fn interleave(frames: [&[u8]; STACK], out: &mut [u8]) {
    let [a, b, c, d] = frames;
    debug_assert_eq!(out.len(), a.len() * STACK);
    // One pixel's four bytes at a time: a single pass over `out` the compiler vectorises (the
    // replay memory builds 128 of these per update).
    for ((((pixel, &a), &b), &c), &d) in out.as_chunks_mut::<STACK>().0.iter_mut().zip(a).zip(b).zip(c).zip(d) {
        *pixel = [a, b, c, d];
    }
}

/// The rolling stack an acting agent keeps: on reset the first frame fills all four places.
#[derive(Debug, Clone, PartialEq)]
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
    /// The four frames, oldest first (what a resumable run saves).
    pub fn frames(&self) -> &[Vec<u8>] {
        &self.frames
    }
    /// A stack of the given frames, oldest first.
    pub fn from_frames(frames: Vec<Vec<u8>>) -> Option<Self> {
        (frames.len() == STACK && frames.iter().all(|f| f.len() == frames[0].len())).then_some(Self { frames })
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

/// The preprocessing a model was trained with (docs/paper.md, "The environment"); stored in checkpoints and
/// recordings so that a model is never fed frames prepared another way.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Preprocessing {
    /// Emulator frames per agent step; the action repeats, the rewards add up.
    pub frame_skip: u32,
    /// Grayscale screens max-pooled over the last this-many frames of a step.
    pub max_pool: u32,
    /// Side of the square the 210x160 grayscale screen is area-resized to.
    pub screen_size: u32,
    /// Frames stacked into one observation, newest last.
    pub frame_stack: u32,
    /// Random no-op steps after reset (0: none).
    pub noop_max: u32,
    /// Probability that the emulator repeats the previous action (0: no sticky actions).
    pub repeat_action_probability: f32,
    /// Whether losing a life ends an episode.
    pub terminal_on_life_loss: bool,
}

impl Default for Preprocessing {
    fn default() -> Self {
        Self {
            frame_skip: 4,
            max_pool: 2,
            screen_size: 84,
            frame_stack: STACK as u32,
            noop_max: 0,
            repeat_action_probability: 0.0,
            terminal_on_life_loss: false,
        }
    }
}
