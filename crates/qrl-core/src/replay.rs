//! The replay memory: every preprocessed frame stored once, minibatches drawn uniformly with both
//! stacks of each transition rebuilt from the frames, and the memory as bytes, checked frame by
//! frame when it is read back.

use crate::dqn::Batch;
use crate::observation::STACK;
use crate::rng::Rng;

/// The replay memory. Each preprocessed frame is stored once, with the action, reward and
/// done flag of the step that produced it; a transition's two stacks are rebuilt from the
/// frames at sampling time. A frame that begins an episode is marked, and a stack never reaches
/// past it: the first frame fills the places before it, as at reset.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayMemory {
    capacity: usize,
    frame_len: usize,
    frames: Vec<u8>,
    actions: Vec<u8>,
    rewards: Vec<f32>,
    dones: Vec<bool>,
    starts: Vec<bool>,
    /// Slot the next frame goes into.
    next: usize,
    /// Slots filled (at most `capacity`).
    len: usize,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ReplayError {
    #[error("the replay memory holds no complete transition yet")]
    Empty,
    #[error("a step was added before any episode was started")]
    NoEpisode,
    #[error("not a saved replay memory: {0}")]
    Corrupt(String),
    #[error("frame {slot} of the saved replay memory {problem}")]
    Entry { slot: usize, problem: String },
    #[error("the saved replay memory is inconsistent: {0}")]
    Inconsistent(String),
}

const REPLAY_MAGIC: &[u8; 8] = b"QRLRPLY1";

impl ReplayMemory {
    /// Room for `capacity` frames (each transition needs one, each episode one more for its first frame).
    pub fn new(capacity: usize, frame_len: usize) -> Self {
        Self {
            capacity,
            frame_len,
            frames: vec![0; capacity * frame_len],
            actions: vec![0; capacity],
            rewards: vec![0.0; capacity],
            dones: vec![false; capacity],
            starts: vec![false; capacity],
            next: 0,
            len: 0,
        }
    }

    pub fn len(&self) -> usize {
        self.len
    }
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
    pub fn capacity(&self) -> usize {
        self.capacity
    }
    /// Bytes of each stored frame.
    pub fn frame_len(&self) -> usize {
        self.frame_len
    }
    /// The frame stored last.
    pub fn newest(&self) -> Option<&[u8]> {
        let slot = self.len.checked_sub(1).map(|age| self.slot(age))?;
        Some(&self.frames[slot * self.frame_len..(slot + 1) * self.frame_len])
    }

    fn write(&mut self, frame: &[u8], start: bool, action: u8, reward: f32, done: bool) {
        assert_eq!(frame.len(), self.frame_len, "replay: frame of the wrong size");
        let slot = self.next;
        self.frames[slot * self.frame_len..(slot + 1) * self.frame_len].copy_from_slice(frame);
        self.starts[slot] = start;
        self.actions[slot] = action;
        self.rewards[slot] = reward;
        self.dones[slot] = done;
        self.next = (slot + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
    }

    /// The first frame of an episode (the reset observation).
    pub fn start_episode(&mut self, frame: &[u8]) {
        self.write(frame, true, 0, 0.0, false);
    }

    /// The frame observed after taking `action`, with the step's raw reward and whether it ended the episode.
    pub fn push(&mut self, action: usize, reward: f32, done: bool, frame: &[u8]) -> Result<(), ReplayError> {
        let previous = (self.next + self.capacity - 1) % self.capacity;
        if self.len == 0 || self.dones[previous] {
            return Err(ReplayError::NoEpisode);
        }
        self.write(frame, false, action as u8, reward, done);
        Ok(())
    }

    /// Slot of the `age`-th oldest frame.
    fn slot(&self, age: usize) -> usize {
        (self.next + self.capacity - self.len + age) % self.capacity
    }

    /// The 4 slots of the stack ending at the frame of age `age`, oldest first, or None when it
    /// would need a frame the memory no longer holds.
    fn stack_slots(&self, age: usize) -> Option<[usize; STACK]> {
        let mut slots = [0; STACK];
        let mut cur = age;
        for k in (0..STACK).rev() {
            let slot = self.slot(cur);
            slots[k] = slot;
            if k > 0 && !self.starts[slot] {
                cur = cur.checked_sub(1)?;
            }
        }
        Some(slots)
    }

    fn write_stack(&self, slots: [usize; STACK], out: &mut [u8]) {
        let frame = |s: usize| &self.frames[s * self.frame_len..(s + 1) * self.frame_len];
        crate::observation::interleave([frame(slots[0]), frame(slots[1]), frame(slots[2]), frame(slots[3])], out);
    }

    /// The stacks (s, s') of the transition into the frame of age `age`, if it is one.
    fn transition(&self, age: usize) -> Option<([usize; STACK], [usize; STACK])> {
        if age == 0 || self.starts[self.slot(age)] {
            return None;
        }
        Some((self.stack_slots(age - 1)?, self.stack_slots(age)?))
    }

    /// The memory as bytes: a magic, the sizes, then every array (raw; compress them outside).
    pub fn write_to(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        out.write_all(REPLAY_MAGIC)?;
        for n in [self.capacity, self.frame_len, self.next, self.len] {
            out.write_all(&(n as u64).to_le_bytes())?;
        }
        out.write_all(&self.frames)?;
        out.write_all(&self.actions)?;
        for r in &self.rewards {
            out.write_all(&r.to_le_bytes())?;
        }
        let flags: Vec<u8> = self.dones.iter().zip(&self.starts).map(|(&d, &s)| d as u8 | (s as u8) << 1).collect();
        out.write_all(&flags)
    }

    /// Reads what [`ReplayMemory::write_to`] wrote for a game of `action_count` actions, checking
    /// every size and every stored frame (see [`ReplayMemory::check`]).
    pub fn read_from(input: &mut impl std::io::Read, action_count: usize) -> Result<Self, ReplayError> {
        use std::io::Read;
        let corrupt = |what: &str| ReplayError::Corrupt(what.to_string());
        let mut magic = [0u8; 8];
        input.read_exact(&mut magic).map_err(|_| corrupt("too short"))?;
        if &magic != REPLAY_MAGIC {
            return Err(corrupt("wrong magic"));
        }
        let mut sizes = [0usize; 4];
        for n in &mut sizes {
            let mut b = [0u8; 8];
            input.read_exact(&mut b).map_err(|_| corrupt("truncated header"))?;
            *n = u64::from_le_bytes(b) as usize;
        }
        let [capacity, frame_len, next, len] = sizes;
        if capacity == 0
            || frame_len == 0
            || next >= capacity
            || len > capacity
            || (capacity as u64).saturating_mul(frame_len as u64) > 1 << 34
        {
            return Err(corrupt("impossible sizes"));
        }
        // Read before allocating: a header that promises more than the input holds fails at its
        // end instead of reserving the memory it claims.
        let mut read = |len: usize, what: &str| -> Result<Vec<u8>, ReplayError> {
            let mut buffer = Vec::new();
            std::io::Read::take(&mut *input, len as u64).read_to_end(&mut buffer).map_err(|_| corrupt(what))?;
            if buffer.len() == len {
                Ok(buffer)
            } else {
                Err(corrupt(&format!("truncated {what}")))
            }
        };
        let frames = read(capacity * frame_len, "frames")?;
        let actions = read(capacity, "actions")?;
        let rewards = read(capacity * 4, "rewards")?;
        let flags = read(capacity, "flags")?;
        if let Some(slot) = flags.iter().position(|&f| f & !3 != 0) {
            return Err(ReplayError::Entry {
                slot,
                problem: format!("has flags {:#04x}: only done (1) and episode start (2) exist", flags[slot]),
            });
        }
        let memory = Self {
            capacity,
            frame_len,
            frames,
            actions,
            rewards: rewards.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            dones: flags.iter().map(|f| f & 1 != 0).collect(),
            starts: flags.iter().map(|f| f & 2 != 0).collect(),
            next,
            len,
        };
        memory.check(action_count)?;
        Ok(memory)
    }

    /// Checks that every stored frame is one that `start_episode` and `push` could have written
    /// for a game of `action_count` actions, so that sampling never hands the TD loss another
    /// sample's Q-value, a non-finite reward, or a stack reaching across an episode's end. A
    /// trainer starts an episode in an empty memory and after each terminal step, so a frame
    /// begins one exactly when the frame before it ended one (or it is the first ever stored).
    fn check(&self, action_count: usize) -> Result<(), ReplayError> {
        if self.len < self.capacity && self.next != self.len {
            return Err(ReplayError::Inconsistent(format!(
                "it holds {} of {} frames but would write the next into slot {}: a memory that is not full fills from slot 0",
                self.len, self.capacity, self.next
            )));
        }
        let entry = |slot: usize, problem: String| Err(ReplayError::Entry { slot, problem });
        for age in 0..self.len {
            let slot = self.slot(age);
            let (action, reward) = (self.actions[slot], self.rewards[slot]);
            let after_an_end = if age == 0 { (self.len < self.capacity).then_some(true) } else { Some(self.dones[self.slot(age - 1)]) };
            if self.starts[slot] {
                if self.dones[slot] || action != 0 || reward != 0.0 {
                    return entry(slot, format!("begins an episode, yet has done {}, action {action}, reward {reward}", self.dones[slot]));
                }
                if after_an_end == Some(false) {
                    return entry(slot, "begins an episode, yet the frame before it did not end one".into());
                }
            } else {
                if action as usize >= action_count {
                    return entry(slot, format!("has action {action}, but the game has {action_count} actions"));
                }
                if !reward.is_finite() {
                    return entry(slot, format!("has reward {reward}"));
                }
                match (age, after_an_end) {
                    (0, Some(true)) => return entry(slot, "is the first frame ever stored, yet does not begin an episode".into()),
                    (_, Some(true)) => return entry(slot, "follows the frame that ended an episode, yet does not begin one".into()),
                    _ => {}
                }
            }
        }
        Ok(())
    }

    /// A minibatch drawn uniformly from the stored transitions, written into `batch` (reused).
    pub fn sample(&self, rng: &mut Rng, size: usize, batch: &mut Batch) -> Result<(), ReplayError> {
        if !(1..self.len).any(|age| self.transition(age).is_some()) {
            return Err(ReplayError::Empty);
        }
        let obs_len = self.frame_len * STACK;
        batch.observations.resize(size * obs_len, 0);
        batch.next_observations.resize(size * obs_len, 0);
        batch.actions.clear();
        batch.rewards.clear();
        batch.dones.clear();
        for b in 0..size {
            // Rejection keeps the draw uniform over valid transitions; invalid ones are rare
            // (episode starts and the oldest few frames).
            let (age, (s, s_next)) = loop {
                let age = 1 + rng.below(self.len - 1);
                if let Some(t) = self.transition(age) {
                    break (age, t);
                }
            };
            self.write_stack(s, &mut batch.observations[b * obs_len..(b + 1) * obs_len]);
            self.write_stack(s_next, &mut batch.next_observations[b * obs_len..(b + 1) * obs_len]);
            let slot = self.slot(age);
            batch.actions.push(self.actions[slot] as usize);
            batch.rewards.push(self.rewards[slot]);
            batch.dones.push(self.dones[slot]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Frames of one byte each, valued by their number, so stacks can be read by eye.
    fn memory_with_two_episodes(capacity: usize) -> ReplayMemory {
        let mut m = ReplayMemory::new(capacity, 1);
        m.start_episode(&[1]);
        m.push(1, 0.5, false, &[2]).unwrap();
        m.push(2, -1.0, true, &[3]).unwrap();
        m.start_episode(&[4]);
        m.push(0, 2.0, false, &[5]).unwrap();
        m
    }

    /// (observation, action, reward, done, next observation)
    type Transition = (Vec<u8>, usize, f32, bool, Vec<u8>);

    fn sample_all(m: &ReplayMemory, draws: usize) -> Vec<Transition> {
        let mut rng = Rng::seed(3);
        let mut batch = Batch::default();
        m.sample(&mut rng, draws, &mut batch).unwrap();
        (0..draws)
            .map(|b| {
                let s = batch.observations[b * 4..(b + 1) * 4].to_vec();
                let s2 = batch.next_observations[b * 4..(b + 1) * 4].to_vec();
                (s, batch.actions[b], batch.rewards[b], batch.dones[b], s2)
            })
            .collect()
    }

    #[test]
    fn replay_rebuilds_stacks_by_hand_and_never_across_an_episode_boundary() {
        let m = memory_with_two_episodes(10);
        assert_eq!(m.len(), 5, "5 frames for 3 transitions");
        let expected = [
            (vec![1, 1, 1, 1], 1, 0.5, false, vec![1, 1, 1, 2]),
            (vec![1, 1, 1, 2], 2, -1.0, true, vec![1, 1, 2, 3]),
            (vec![4, 4, 4, 4], 0, 2.0, false, vec![4, 4, 4, 5]),
        ];
        let drawn = sample_all(&m, 600);
        for t in &drawn {
            assert!(expected.contains(t), "{t:?} is no stored transition");
        }
        for t in &expected {
            let count = drawn.iter().filter(|d| *d == t).count();
            assert!((150..250).contains(&count), "{t:?} drawn {count} times of 600: not uniform");
        }
    }

    #[test]
    fn replay_forgets_the_oldest_frames_and_never_uses_them() {
        // Capacity 4 keeps frames 2, 3, 4, 5. Into 3: s would be the stack [1, 1, 1, 2], whose
        // frame 1 is gone, so it is never drawn. Into 5: s = [4, 4, 4, 4], the only one left.
        let m = memory_with_two_episodes(4);
        assert_eq!(m.len(), 4);
        for t in sample_all(&m, 100) {
            assert_eq!(t, (vec![4, 4, 4, 4], 0, 2.0, false, vec![4, 4, 4, 5]));
        }
    }

    #[test]
    fn replay_refuses_steps_outside_an_episode_and_sampling_from_nothing() {
        let mut m = ReplayMemory::new(4, 1);
        assert_eq!(m.push(0, 0.0, false, &[1]), Err(ReplayError::NoEpisode));
        m.start_episode(&[1]);
        let mut batch = Batch::default();
        assert_eq!(m.sample(&mut Rng::seed(0), 1, &mut batch), Err(ReplayError::Empty));
        m.push(0, 0.0, true, &[2]).unwrap();
        assert_eq!(m.push(0, 0.0, false, &[3]), Err(ReplayError::NoEpisode), "after a terminal step");
        assert!(m.sample(&mut Rng::seed(0), 1, &mut batch).is_ok());
    }

    #[test]
    fn replay_round_trips_through_bytes_and_rejects_damage() {
        let m = memory_with_two_episodes(4);
        let mut bytes = Vec::new();
        m.write_to(&mut bytes).unwrap();
        assert_eq!(ReplayMemory::read_from(&mut &bytes[..], 3).unwrap(), m);
        for cut in 0..bytes.len() {
            assert!(ReplayMemory::read_from(&mut &bytes[..cut], 3).is_err(), "cut at {cut}");
        }
        bytes[0] = b'X';
        assert_eq!(ReplayMemory::read_from(&mut &bytes[..], 3), Err(ReplayError::Corrupt("wrong magic".into())));
    }

    /// The memory of `memory_with_two_episodes(10)` as bytes, passed through `edit`, read back.
    fn read_edited(edit: impl FnOnce(&mut Vec<u8>)) -> Result<ReplayMemory, ReplayError> {
        let mut bytes = Vec::new();
        memory_with_two_episodes(10).write_to(&mut bytes).unwrap();
        edit(&mut bytes);
        ReplayMemory::read_from(&mut &bytes[..], 3)
    }

    #[test]
    fn a_saved_memory_with_an_impossible_frame_is_refused_naming_it() {
        // Layout: magic, four sizes, 10 one-byte frames, 10 actions, 10 rewards, 10 flags; slots
        // 0-4 hold start, step, terminal step, start, step.
        let (actions, rewards, flags) = (8 + 32 + 10, 8 + 32 + 20, 8 + 32 + 60);
        let message = |edit: &dyn Fn(&mut Vec<u8>)| read_edited(edit).unwrap_err().to_string();
        assert_eq!(message(&|b| b[actions + 1] = 7), "frame 1 of the saved replay memory has action 7, but the game has 3 actions");
        assert_eq!(
            message(&|b| b[rewards + 4..rewards + 8].copy_from_slice(&f32::NAN.to_le_bytes())),
            "frame 1 of the saved replay memory has reward NaN"
        );
        assert_eq!(
            message(&|b| b[flags + 2] = 2 | 4),
            "frame 2 of the saved replay memory has flags 0x06: only done (1) and episode start (2) exist"
        );
        assert_eq!(
            message(&|b| b[flags + 3] = 3),
            "frame 3 of the saved replay memory begins an episode, yet has done true, action 0, reward 0"
        );
        assert_eq!(
            message(&|b| b[flags + 3] = 0),
            "frame 3 of the saved replay memory follows the frame that ended an episode, yet does not begin one"
        );
        assert_eq!(
            message(&|b| b[flags] = 0),
            "frame 0 of the saved replay memory is the first frame ever stored, yet does not begin an episode"
        );
        assert_eq!(
            message(&|b| b[8 + 16..8 + 24].copy_from_slice(&3u64.to_le_bytes())),
            "the saved replay memory is inconsistent: it holds 5 of 10 frames but would write the next into slot 3: \
             a memory that is not full fills from slot 0"
        );
        // A done flag of 2 on a step is an episode start there, and this one has an action.
        assert!(message(&|b| b[flags + 1] = 2).starts_with("frame 1 of the saved replay memory begins an episode, yet has"));
        assert_eq!(
            message(&|b| {
                b[flags + 4] = 2;
                b[rewards + 16..rewards + 20].copy_from_slice(&0f32.to_le_bytes());
            }),
            "frame 4 of the saved replay memory begins an episode, yet the frame before it did not end one"
        );
    }
}
