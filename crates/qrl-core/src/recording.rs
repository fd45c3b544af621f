//! Game recordings for the playground: every emulator frame as palette indices, and for every
//! agent step the action, reward, and what the network computed (Q-values, latent features,
//! qubit expectations), so that the page can replay a game and check its own computation.
//!
//! A recording file is this payload compressed with gzip (which browsers decode natively with
//! `DecompressionStream`). The payload, version 2:
//!
//! ```text
//! "QRLREC01"                      8 bytes
//! header length                   u32, little-endian
//! header                          UTF-8 JSON, see RecordingHeader
//! sections                        back to back, in the order and sizes the header lists
//! ```
//!
//! | section          | type | shape                 | meaning |
//! |------------------|------|-----------------------|---------|
//! | `screen_runs`    | u8   | `[bytes]`             | every emulator screen in order, run-length encoded (see [`Screens`]) |
//! | `screen_lengths` | u32  | `[frames]`            | the bytes of `screen_runs` each screen takes |
//! | `obs_frame`      | u32  | `[steps]`             | the frame whose screen is the newest in step t's observation |
//! | `pooled`         | u8   | `[steps]`             | 1: that screen is max-pooled with the frame before it; 0 at a reset |
//! | `episode_start`  | u8   | `[steps]`             | 1: step t is the first of an episode |
//! | `action`         | u8   | `[steps]`             | the action taken (index into `actions`) |
//! | `reward`         | f32  | `[steps]`             | the raw reward of the step |
//! | `done`           | u8   | `[steps]`             | 1: the step ended the episode |
//! | `q`              | f32  | `[steps, actions]`    | Q-values the native model computed on step t's observation |
//! | `latent`         | f32  | `[steps, n*L]`        | its latent features (empty for `mnih`) |
//! | `expectations`   | f32  | `[steps, n]`          | its qubit expectations `<Z_i>` (hybrid only) |
//!
//! Version 1, still read, stored the screens raw: one section `frames`, u8 [frames, 210, 160],
//! in place of the first two. Raw, a long game of Pong (8,526 steps, four screens of 33,600 bytes
//! each) was 1.15 GB, in the browser too; encoded, it is 21 MB.
//!
//! Step t's observation is rebuilt from the frames exactly as the environment built it: each of
//! its four places is the preprocessed frame of one step, the newest last, repeating the
//! episode's first frame before the episode began.

use crate::model::ModelConfig;
use crate::noise::Measurement;
use crate::observation::{interleave, Preprocessing, FRAME_LEN, STACK};
use crate::preprocess::{FramePreprocessor, SCREEN_LEN};
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 8] = b"QRLREC01";
pub const RECORDING_VERSION: u32 = 2;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeSummary {
    pub first_step: usize,
    pub steps: usize,
    #[serde(rename = "return")]
    pub total: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Section {
    pub name: String,
    pub dtype: String,
    pub shape: Vec<usize>,
}

/// What a recording is of: the header's fields besides its section table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecordingInfo {
    pub game: String,
    pub model: ModelConfig,
    pub checkpoint_step: u64,
    pub preprocessing: Preprocessing,
    pub epsilon: f64,
    pub seed: u64,
    pub action_names: Vec<String>,
    pub episodes: Vec<EpisodeSummary>,
    /// How the circuit was read while the game was played; absent for the paper's exact circuit.
    #[serde(default, skip_serializing_if = "Measurement::is_exact")]
    pub measurement: Measurement,
}

/// Emulator screens, each run-length encoded on its own as (count 1..=255, palette index) byte
/// pairs: a screen of Pong takes about 600 bytes instead of 33,600, and any one decodes without
/// the others.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Screens {
    runs: Vec<u8>,
    /// Where each screen's runs end in `runs`.
    ends: Vec<usize>,
}

impl Screens {
    /// Appends one 210x160 screen of palette indices.
    pub fn push(&mut self, screen: &[u8]) {
        assert_eq!(screen.len(), SCREEN_LEN, "a screen is 210x160 palette indices");
        let mut rest = screen;
        while let [value, ..] = *rest {
            let run = rest.iter().take(255).take_while(|&&p| p == value).count();
            self.runs.extend_from_slice(&[run as u8, value]);
            rest = &rest[run..];
        }
        self.ends.push(self.runs.len());
    }

    pub fn len(&self) -> usize {
        self.ends.len()
    }

    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    fn runs_of(&self, index: usize) -> &[u8] {
        let start = if index == 0 { 0 } else { self.ends[index - 1] };
        &self.runs[start..self.ends[index]]
    }

    /// Writes screen `index` into `out` (`SCREEN_LEN` bytes).
    pub fn decode(&self, index: usize, out: &mut [u8]) {
        let mut at = 0;
        for pair in self.runs_of(index).chunks_exact(2) {
            let run = pair[0] as usize;
            out[at..at + run].fill(pair[1]);
            at += run;
        }
        debug_assert_eq!(at, SCREEN_LEN, "checked when the screens were read");
    }

    /// Screen `index`, decoded.
    pub fn screen(&self, index: usize) -> Vec<u8> {
        let mut out = vec![0u8; SCREEN_LEN];
        self.decode(index, &mut out);
        out
    }

    /// Screens from their encoded parts, checking that each decodes to one screen of NTSC colours.
    fn from_parts(runs: Vec<u8>, lengths: &[u32]) -> Result<Self, RecordingError> {
        let damaged = |what: String| Err(RecordingError::Damaged(what));
        let mut ends = Vec::with_capacity(lengths.len());
        let mut end = 0usize;
        for &length in lengths {
            end = end.saturating_add(length as usize);
            ends.push(end);
        }
        if end != runs.len() {
            return damaged(format!("its screens take {end} bytes of runs, the section holds {}", runs.len()));
        }
        let screens = Self { runs, ends };
        for index in 0..screens.len() {
            let runs = screens.runs_of(index);
            if !runs.len().is_multiple_of(2) {
                return damaged(format!("screen {index} is not a list of runs"));
            }
            let mut pixels = 0usize;
            for pair in runs.chunks_exact(2) {
                let (run, value) = (pair[0], pair[1]);
                if run == 0 {
                    return damaged(format!("screen {index} is not a list of runs"));
                }
                if value % 2 == 1 {
                    return damaged(format!("screen {index} holds a palette index no NTSC screen uses"));
                }
                pixels += run as usize;
            }
            if pixels != SCREEN_LEN {
                return damaged(format!("screen {index} has {pixels} pixels, not {SCREEN_LEN}"));
            }
        }
        Ok(screens)
    }

    /// Screens stored raw, back to back (version 1 recordings).
    fn from_raw(frames: &[u8]) -> Result<Self, RecordingError> {
        if !frames.len().is_multiple_of(SCREEN_LEN) {
            return Err(RecordingError::Damaged("its frames are not whole screens".into()));
        }
        if frames.iter().any(|&i| i % 2 == 1) {
            return Err(RecordingError::Damaged("a frame holds a palette index no NTSC screen uses".into()));
        }
        let mut screens = Self::default();
        frames.chunks_exact(SCREEN_LEN).for_each(|screen| screens.push(screen));
        Ok(screens)
    }

    fn lengths(&self) -> Vec<u32> {
        (0..self.len()).map(|index| self.runs_of(index).len() as u32).collect()
    }
}

impl Section {
    /// Its size in bytes, checking its dtype and that the size is representable.
    fn byte_len(&self) -> Result<usize, RecordingError> {
        let item = match self.dtype.as_str() {
            "u8" => 1,
            "u32" | "f32" => 4,
            other => return Err(RecordingError::Damaged(format!("section {} has dtype {other}", self.name))),
        };
        self.shape
            .iter()
            .try_fold(item, |acc: usize, &d| acc.checked_mul(d))
            .ok_or_else(|| RecordingError::Damaged(format!("section {} is impossibly large", self.name)))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct RecordingHeader {
    version: u32,
    #[serde(flatten)]
    info: RecordingInfo,
    sections: Vec<Section>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RecordingError {
    #[error("not a recording of this project (bad magic)")]
    Magic,
    #[error("the recording is truncated")]
    Truncated,
    #[error("recording version {0} is newer than this build reads (up to {RECORDING_VERSION})")]
    FutureVersion(u32),
    #[error("the recording is damaged: {0}")]
    Damaged(String),
}

/// A recording in memory.
#[derive(Debug, Clone, PartialEq)]
pub struct Recording {
    pub info: RecordingInfo,
    pub screens: Screens,
    pub obs_frame: Vec<u32>,
    pub pooled: Vec<bool>,
    pub episode_start: Vec<bool>,
    pub action: Vec<u8>,
    pub reward: Vec<f32>,
    pub done: Vec<bool>,
    pub q: Vec<f32>,
    pub latent: Vec<f32>,
    pub expectations: Vec<f32>,
}

fn bools(v: &[bool]) -> Vec<u8> {
    v.iter().map(|&b| b as u8).collect()
}
fn f32s(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn u32s(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Recording {
    /// An empty recording for a model and game.
    pub fn new(game: &str, model: ModelConfig, checkpoint_step: u64, epsilon: f64, seed: u64, action_names: &[&str]) -> Self {
        Self::empty(RecordingInfo {
            game: game.into(),
            model,
            checkpoint_step,
            preprocessing: Preprocessing::default(),
            epsilon,
            seed,
            action_names: action_names.iter().map(|s| s.to_string()).collect(),
            episodes: Vec::new(),
            measurement: Measurement::default(),
        })
    }

    fn empty(info: RecordingInfo) -> Self {
        Self {
            info,
            screens: Screens::default(),
            obs_frame: Vec::new(),
            pooled: Vec::new(),
            episode_start: Vec::new(),
            action: Vec::new(),
            reward: Vec::new(),
            done: Vec::new(),
            q: Vec::new(),
            latent: Vec::new(),
            expectations: Vec::new(),
        }
    }

    pub fn steps(&self) -> usize {
        self.action.len()
    }
    pub fn frame_count(&self) -> usize {
        self.screens.len()
    }
    pub fn actions(&self) -> usize {
        self.info.action_names.len()
    }
    /// The palette-index screen of frame `index`.
    pub fn screen(&self, index: usize) -> Vec<u8> {
        self.screens.screen(index)
    }

    fn sections(&self) -> Vec<(Section, Vec<u8>)> {
        let (s, a) = (self.steps(), self.actions());
        let section = |name: &str, dtype: &str, shape: Vec<usize>| Section { name: name.into(), dtype: dtype.into(), shape };
        vec![
            (section("screen_runs", "u8", vec![self.screens.runs.len()]), self.screens.runs.clone()),
            (section("screen_lengths", "u32", vec![self.frame_count()]), u32s(&self.screens.lengths())),
            (section("obs_frame", "u32", vec![s]), u32s(&self.obs_frame)),
            (section("pooled", "u8", vec![s]), bools(&self.pooled)),
            (section("episode_start", "u8", vec![s]), bools(&self.episode_start)),
            (section("action", "u8", vec![s]), self.action.clone()),
            (section("reward", "f32", vec![s]), f32s(&self.reward)),
            (section("done", "u8", vec![s]), bools(&self.done)),
            (section("q", "f32", vec![s, a]), f32s(&self.q)),
            (section("latent", "f32", vec![s, self.latent.len() / s.max(1)]), f32s(&self.latent)),
            (section("expectations", "f32", vec![s, self.expectations.len() / s.max(1)]), f32s(&self.expectations)),
        ]
    }

    /// The uncompressed payload.
    pub fn to_bytes(&self) -> Vec<u8> {
        let sections = self.sections();
        let header = RecordingHeader {
            version: RECORDING_VERSION,
            info: self.info.clone(),
            sections: sections.iter().map(|(s, _)| s.clone()).collect(),
        };
        let json = serde_json::to_vec(&header).expect("header serialises");
        let mut out = Vec::with_capacity(12 + json.len() + sections.iter().map(|(_, b)| b.len()).sum::<usize>());
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(json.len() as u32).to_le_bytes());
        out.extend_from_slice(&json);
        for (_, bytes) in sections {
            out.extend_from_slice(&bytes);
        }
        out
    }

    /// Parses an uncompressed payload, checking every size and index.
    pub fn parse(bytes: &[u8]) -> Result<Self, RecordingError> {
        if bytes.len() < 12 {
            return Err(if bytes.len() < 8 || &bytes[..8] == MAGIC { RecordingError::Truncated } else { RecordingError::Magic });
        }
        if &bytes[..8] != MAGIC {
            return Err(RecordingError::Magic);
        }
        let header_len = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize;
        let json = bytes.get(12..12usize.saturating_add(header_len)).ok_or(RecordingError::Truncated)?;
        let version = serde_json::from_slice::<serde_json::Value>(json)
            .map_err(|e| RecordingError::Damaged(format!("header: {e}")))?
            .get("version")
            .and_then(|v| v.as_u64())
            .ok_or_else(|| RecordingError::Damaged("header has no version".into()))?;
        if version > RECORDING_VERSION as u64 {
            return Err(RecordingError::FutureVersion(version as u32));
        }
        let header: RecordingHeader = serde_json::from_slice(json).map_err(|e| RecordingError::Damaged(format!("header: {e}")))?;
        header.info.model.validate().map_err(|e| RecordingError::Damaged(e.to_string()))?;
        let mut r = Recording::empty(header.info.clone());
        let lens = header.sections.iter().map(Section::byte_len).collect::<Result<Vec<_>, _>>()?;
        // Check the total size before copying anything, so that a cut file fails at once.
        let total = lens
            .iter()
            .try_fold(12 + header_len, |total, &len| total.checked_add(len))
            .ok_or_else(|| RecordingError::Damaged("its sections are impossibly large".into()))?;
        if bytes.len() < total {
            return Err(RecordingError::Truncated);
        }
        let mut at = 12 + header_len;
        let mut take = |len: usize| {
            let data = bytes[at..at + len].to_vec();
            at += len;
            data
        };
        let to_f32 = |b: Vec<u8>| b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<f32>>();
        let to_u32 = |b: Vec<u8>| b.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect::<Vec<u32>>();
        let screen_sections: &[&str] = if version < 2 { &["frames"] } else { &["screen_runs", "screen_lengths"] };
        let step_sections = ["obs_frame", "pooled", "episode_start", "action", "reward", "done", "q", "latent", "expectations"];
        let expected: Vec<&str> = screen_sections.iter().copied().chain(step_sections).collect();
        let names: Vec<&str> = header.sections.iter().map(|s| s.name.as_str()).collect();
        if names != expected {
            return Err(RecordingError::Damaged(format!("sections {names:?}, expected {expected:?}")));
        }
        let mut screen_runs = Vec::new();
        for (section, &len) in header.sections.iter().zip(&lens) {
            let data = take(len);
            match section.name.as_str() {
                "frames" => r.screens = Screens::from_raw(&data)?,
                "screen_runs" => screen_runs = data,
                "screen_lengths" => r.screens = Screens::from_parts(std::mem::take(&mut screen_runs), &to_u32(data))?,
                "obs_frame" => r.obs_frame = to_u32(data),
                "pooled" => r.pooled = data.iter().map(|&b| b != 0).collect(),
                "episode_start" => r.episode_start = data.iter().map(|&b| b != 0).collect(),
                "action" => r.action = data,
                "reward" => r.reward = to_f32(data),
                "done" => r.done = data.iter().map(|&b| b != 0).collect(),
                "q" => r.q = to_f32(data),
                "latent" => r.latent = to_f32(data),
                _ => r.expectations = to_f32(data),
            }
        }
        r.check()?;
        Ok(r)
    }

    /// Every cross-reference points where it may.
    fn check(&self) -> Result<(), RecordingError> {
        let damaged = |what: String| Err(RecordingError::Damaged(what));
        let s = self.steps();
        if s == 0 {
            return damaged("it holds no steps".into());
        }
        let lens = [self.obs_frame.len(), self.pooled.len(), self.episode_start.len(), self.reward.len(), self.done.len()];
        if lens.iter().any(|&l| l != s) || self.q.len() != s * self.actions() {
            return damaged("its sections disagree on the number of steps".into());
        }
        if self.actions() != self.info.model.actions {
            return damaged(format!("{} action names for a model of {} actions", self.actions(), self.info.model.actions));
        }
        let frames = self.frame_count();
        for t in 0..s {
            let f = self.obs_frame[t] as usize;
            if f >= frames || (self.pooled[t] && f == 0) {
                return damaged(format!("step {t} points at frame {f} of {frames}"));
            }
            if self.action[t] as usize >= self.actions() {
                return damaged(format!("step {t} takes action {}", self.action[t]));
            }
        }
        if !self.episode_start[0] {
            return damaged("it does not begin with an episode".into());
        }
        Ok(())
    }

    /// The preprocessed frame of step t (the newest of its observation).
    pub fn step_frame(&self, t: usize, pre: &mut FramePreprocessor, out: &mut [u8]) {
        let f = self.obs_frame[t] as usize;
        let previous = if self.pooled[t] { f - 1 } else { f };
        pre.frame(&self.screen(previous), &self.screen(f), out);
    }

    /// The steps whose frames make step t's observation, oldest first.
    pub fn stack_steps(&self, t: usize) -> [usize; STACK] {
        let mut steps = [t; STACK];
        let mut cur = t;
        for k in (0..STACK - 1).rev() {
            if !self.episode_start[cur] {
                cur -= 1;
            }
            steps[k] = cur;
        }
        steps
    }

    /// The recording's transitions as a replay memory (for fine-tuning on them). A terminal
    /// step's next frame is never looked at (its target does not bootstrap), so the memory
    /// stores the step's own frame in its place.
    pub fn replay_memory(&self) -> crate::replay::ReplayMemory {
        let mut pre = FramePreprocessor::default();
        let mut memory = crate::replay::ReplayMemory::new(self.steps() + self.info.episodes.len().max(1) + 1, FRAME_LEN);
        let mut frame = vec![0u8; FRAME_LEN];
        let mut next = vec![0u8; FRAME_LEN];
        for t in 0..self.steps() {
            self.step_frame(t, &mut pre, &mut frame);
            if self.episode_start[t] {
                memory.start_episode(&frame);
            }
            let last_of_episode = t + 1 == self.steps() || self.episode_start[t + 1];
            if last_of_episode {
                next.copy_from_slice(&frame);
            } else {
                self.step_frame(t + 1, &mut pre, &mut next);
            }
            // A step cut off by the recording's length limit is stored as terminal too.
            let done = self.done[t] || last_of_episode;
            memory.push(self.action[t] as usize, self.reward[t], done, &next).expect("episodes start before their steps");
        }
        memory
    }

    /// Step t's observation `[84, 84, 4]`, rebuilt from the raw frames. The cache keeps each
    /// step's frame once made, since every frame appears in four neighbouring observations.
    pub fn observation(&self, t: usize, cache: &mut FrameCache, out: &mut [u8]) {
        let steps = self.stack_steps(t);
        for &s in &steps {
            self.prepare(s, cache);
        }
        let frame = |s: usize| cache.frames[s].as_deref().expect("prepared above");
        interleave([frame(steps[0]), frame(steps[1]), frame(steps[2]), frame(steps[3])], out);
    }

    /// Makes step t's frame into the cache unless it is there; returns whether it made it. A player
    /// calls this for the steps ahead while it waits, so that showing them finds their frames made.
    pub fn prepare(&self, t: usize, cache: &mut FrameCache) -> bool {
        cache.frames.resize(self.steps(), None);
        if cache.frames[t].is_some() {
            return false;
        }
        let mut frame = vec![0u8; FRAME_LEN];
        self.step_frame(t, &mut cache.pre, &mut frame);
        cache.frames[t] = Some(frame);
        true
    }
}

/// The preprocessed frames of a recording's steps, made on first use (see [`Recording::observation`]).
#[derive(Debug, Clone, Default)]
pub struct FrameCache {
    pre: FramePreprocessor,
    frames: Vec<Option<Vec<u8>>>,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn screens_are_runs_of_at_most_255_by_hand() {
        let mut screen = vec![0u8; SCREEN_LEN];
        // A uniform screen is 33,600 = 131 * 255 + 195 pixels: 132 runs. Then one of value 4 and
        // three pixels of 6 in the middle of the first row split its first run into four.
        let mut screens = Screens::default();
        screens.push(&screen);
        screen[10] = 4;
        screen[11..14].fill(6);
        screens.push(&screen);
        assert_eq!(screens.len(), 2);
        assert_eq!(screens.lengths(), vec![2 * 132, 2 * 135]);
        assert_eq!(&screens.runs_of(1)[..8], &[10, 0, 1, 4, 3, 6, 255, 0]);
        assert_eq!(screens.screen(0), vec![0u8; SCREEN_LEN]);
        assert_eq!(screens.screen(1), screen);
        let again = Screens::from_parts(screens.runs.clone(), &screens.lengths()).unwrap();
        assert_eq!(again, screens);
    }

    #[test]
    fn runs_that_do_not_make_one_ntsc_screen_are_named() {
        let mut screens = Screens::default();
        screens.push(&vec![2u8; SCREEN_LEN]);
        let (runs, lengths) = (screens.runs.clone(), screens.lengths());
        let message = |runs: Vec<u8>, lengths: &[u32]| Screens::from_parts(runs, lengths).unwrap_err().to_string();
        assert!(message(runs[..runs.len() - 2].to_vec(), &lengths).contains("the section holds"));
        let short = [&runs[..runs.len() - 2], &[1, 2]].concat();
        assert!(message(short, &lengths).contains("screen 0 has 33406 pixels"));
        let zero = [&runs[..runs.len() - 2], &[0, 2]].concat();
        assert!(message(zero, &lengths).contains("not a list of runs"));
        let odd = [&runs[..runs.len() - 2], &[195, 3]].concat();
        assert!(message(odd, &lengths).contains("palette index"));
    }
}
