//! Game recordings for the playground: every emulator frame as palette indices, and for every
//! agent step the action, reward, and what the network computed (Q-values, latent features,
//! qubit expectations), so that the page can replay a game and check its own computation.
//!
//! A recording file is this payload compressed with gzip (which browsers decode natively with
//! `DecompressionStream`). The payload, version 1:
//!
//! ```text
//! "QRLREC01"                      8 bytes
//! header length                   u32, little-endian
//! header                          UTF-8 JSON, see RecordingHeader
//! sections                        back to back, in the order and sizes the header lists
//! ```
//!
//! | section         | type | shape                 | meaning |
//! |-----------------|------|-----------------------|---------|
//! | `frames`        | u8   | [frames, 210, 160]    | every emulator screen, palette indices, in order |
//! | `obs_frame`     | u32  | [steps]               | the frame whose screen is the newest in step t's observation |
//! | `pooled`        | u8   | [steps]               | 1: that screen is max-pooled with the frame before it; 0 at a reset |
//! | `episode_start` | u8   | [steps]               | 1: step t is the first of an episode |
//! | `action`        | u8   | [steps]               | the action taken (index into `actions`) |
//! | `reward`        | f32  | [steps]               | the raw reward of the step |
//! | `done`          | u8   | [steps]               | 1: the step ended the episode |
//! | `q`             | f32  | [steps, actions]      | Q-values the native model computed on step t's observation |
//! | `latent`        | f32  | [steps, n*L]          | its latent features (empty for `mnih`) |
//! | `expectations`  | f32  | [steps, n]            | its qubit expectations <Z_i> (hybrid only) |
//!
//! Step t's observation is rebuilt from the frames exactly as the environment built it: each of
//! its four places is the preprocessed frame of one step, the newest last, repeating the
//! episode's first frame before the episode began.

use crate::model::ModelConfig;
use crate::observation::{interleave, Preprocessing, FRAME_LEN, STACK};
use crate::preprocess::{FramePreprocessor, SCREEN_LEN};
use serde::{Deserialize, Serialize};

const MAGIC: &[u8; 8] = b"QRLREC01";
pub const RECORDING_VERSION: u32 = 1;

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
    pub frames: Vec<u8>,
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
        })
    }

    fn empty(info: RecordingInfo) -> Self {
        Self {
            info,
            frames: Vec::new(),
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
        self.frames.len() / SCREEN_LEN
    }
    pub fn actions(&self) -> usize {
        self.info.action_names.len()
    }
    /// The palette-index screen of frame `index`.
    pub fn screen(&self, index: usize) -> &[u8] {
        &self.frames[index * SCREEN_LEN..(index + 1) * SCREEN_LEN]
    }

    fn sections(&self) -> Vec<(Section, Vec<u8>)> {
        let (s, a) = (self.steps(), self.actions());
        let section = |name: &str, dtype: &str, shape: Vec<usize>| Section { name: name.into(), dtype: dtype.into(), shape };
        vec![
            (section("frames", "u8", vec![self.frame_count(), 210, 160]), self.frames.clone()),
            (section("obs_frame", "u32", vec![s]), self.obs_frame.iter().flat_map(|x| x.to_le_bytes()).collect()),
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
        let expected = ["frames", "obs_frame", "pooled", "episode_start", "action", "reward", "done", "q", "latent", "expectations"];
        let names: Vec<&str> = header.sections.iter().map(|s| s.name.as_str()).collect();
        if names != expected {
            return Err(RecordingError::Damaged(format!("sections {names:?}, expected {expected:?}")));
        }
        for (section, &len) in header.sections.iter().zip(&lens) {
            let data = take(len);
            match section.name.as_str() {
                "frames" => r.frames = data,
                "obs_frame" => r.obs_frame = data.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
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
        if lens.iter().any(|&l| l != s) || self.q.len() != s * self.actions() || self.frames.len() % SCREEN_LEN != 0 {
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
        if self.frames.iter().any(|&i| i % 2 == 1) {
            return damaged("a frame holds a palette index no NTSC screen uses".into());
        }
        Ok(())
    }

    /// The preprocessed frame of step t (the newest of its observation).
    pub fn step_frame(&self, t: usize, pre: &mut FramePreprocessor, out: &mut [u8]) {
        let f = self.obs_frame[t] as usize;
        let previous = if self.pooled[t] { f - 1 } else { f };
        pre.frame(self.screen(previous), self.screen(f), out);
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
    pub fn replay_memory(&self) -> crate::dqn::ReplayMemory {
        let mut pre = FramePreprocessor::default();
        let mut memory = crate::dqn::ReplayMemory::new(self.steps() + self.info.episodes.len().max(1) + 1, FRAME_LEN);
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
        cache.frames.resize(self.steps(), None);
        let steps = self.stack_steps(t);
        for &s in &steps {
            if cache.frames[s].is_none() {
                let mut frame = vec![0u8; FRAME_LEN];
                self.step_frame(s, &mut cache.pre, &mut frame);
                cache.frames[s] = Some(frame);
            }
        }
        let frame = |s: usize| cache.frames[s].as_deref().expect("filled above");
        interleave([frame(steps[0]), frame(steps[1]), frame(steps[2]), frame(steps[3])], out);
    }
}

/// The preprocessed frames of a recording's steps, made on first use (see [`Recording::observation`]).
#[derive(Debug, Clone, Default)]
pub struct FrameCache {
    pre: FramePreprocessor,
    frames: Vec<Option<Vec<u8>>>,
}
