//! The paper's Atari environment: the Arcade Learning Environment (ALE 0.6 through `ale-sys`, with
//! the ROMs the `ale` crate bundles) driven as the authors' `*NoFrameskip-v4` +
//! `AtariPreprocessing(noop_max=0, frame_skip=4, screen_size=84, terminal_on_life_loss=False)` did:
//!
//! - no sticky actions, ALE's own frame skip 1, a fixed random seed;
//! - each agent step repeats its action for 4 emulator frames and sums their rewards;
//! - the observation frame is the max-pool of the grey screens of the last two of those frames,
//!   area-resized to 84x84 (in `qrl-core`, which the browser runs too);
//! - reset gives the reset screen alone; an episode ends only at game over;
//! - three actions, NOOP, RIGHT, LEFT (ALE 0, 3, 4);
//! - Breakout fires automatically after reset and after each lost life that does not end the game:
//!   one extra 4-frame FIRE step whose frame and reward the agent never sees (under sticky actions,
//!   repeated until the ball is in play, as the agent has no FIRE of its own).
//!
//! Rewards are the raw game score; the reward scale is applied by the learner.

mod ale_state;

use qrl_core::observation::FRAME_LEN;
use qrl_core::preprocess::{FramePreprocessor, SCREEN_HEIGHT, SCREEN_LEN, SCREEN_WIDTH};
use qrl_core::recording::Screens;
use serde::{Deserialize, Serialize};
use std::ffi::CString;
use std::fmt;

/// ALE action ids of the agent's three actions, in the order of the network's outputs.
pub const ACTIONS: [i32; 3] = [0, 3, 4];
pub const ACTION_NAMES: [&str; 3] = ["NOOP", "RIGHT", "LEFT"];
const FIRE: i32 = 1;
/// Breakout's RAM byte of the ball's height, 0 while no ball is in play (between a lost life and
/// the serve); the first FIRE frame serves it.
const BREAKOUT_BALL_Y: usize = 101;
/// FIRE steps tried at most for one serve: under sticky actions 0.25 one fails with probability
/// 0.25^4, so sixteen all fail with 0.25^64.
const MAX_SERVE_STEPS: usize = 16;
pub const FRAME_SKIP: usize = 4;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Game {
    Pong,
    Breakout,
}

impl Game {
    pub const ALL: [Game; 2] = [Game::Pong, Game::Breakout];

    pub fn name(self) -> &'static str {
        match self {
            Game::Pong => "pong",
            Game::Breakout => "breakout",
        }
    }
    fn rom(self) -> ale::BundledRom {
        match self {
            Game::Pong => ale::BundledRom::Pong,
            Game::Breakout => ale::BundledRom::Breakout,
        }
    }
    fn auto_fire(self) -> bool {
        self == Game::Breakout
    }
}

impl fmt::Display for Game {
    fn fmt(&self, f: &mut fmt::Formatter) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Game {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Game::ALL.into_iter().find(|g| g.name() == s.to_lowercase()).ok_or_else(|| format!("unknown game {s:?}: use pong or breakout"))
    }
}

/// The largest seed: the emulator gets `seed + 1` as its `random_seed`, a positive 32-bit integer,
/// because ALE takes 0 to mean "seed from the clock".
pub const MAX_SEED: u64 = i32::MAX as u64 - 1;

#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("could not write the {0} ROM for the emulator: {1}")]
    Rom(Game, std::io::Error),
    #[error("action {0} is not one of the agent's {n} actions", n = ACTIONS.len())]
    Action(usize),
    #[error("seed {0} is too large: the emulator's random_seed is a 32-bit integer, so use 0 to {max}", max = MAX_SEED)]
    Seed(u64),
    #[error("sticky actions must be a probability from 0 up to (not including) 1, got {0}")]
    Sticky(f32),
    #[error("the emulator could not be created: {0}")]
    Emulator(&'static str),
    #[error("a saved state of {found} cannot continue a game of {expected}")]
    OtherGame { found: Game, expected: Game },
}

/// What one agent step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Sum of the raw rewards of the step's emulator frames.
    pub reward: f32,
    /// The game is over.
    pub done: bool,
}

/// The parts of a saved environment: what [`EnvState::new`] checks and [`EnvState::parts`] gives.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvParts {
    pub game: Game,
    /// The emulator's system state as ALE serialises it.
    pub emulator: Vec<u8>,
    pub previous_screen: Vec<u8>,
    pub screen: Vec<u8>,
    pub frame: Vec<u8>,
    pub lives: i32,
    /// Not reset since the emulator was made.
    pub fresh: bool,
}

/// A snapshot of an environment, from [`AtariEnv::save_state`] or checked by [`EnvState::new`]:
/// either way its screens have their sizes and its emulator bytes are a state of its game's ROM
/// in the layout ALE writes, so [`AtariEnv::restore_state`] can hand them to ALE.
#[derive(Debug, Clone, PartialEq)]
pub struct EnvState(EnvParts);

/// What is wrong with the parts of a saved environment; each names the part as
/// [`EnvState::new`] takes it.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvStateError {
    #[error("{part} has {found} bytes, expected {expected} ({what})")]
    Length { part: &'static str, found: usize, expected: usize, what: &'static str },
    #[error("emulator is not a saved {game} emulator: {problem}")]
    Emulator { game: Game, problem: String },
    #[error("lives is {found}, but the saved emulator has {expected}")]
    Lives { found: i32, expected: i32 },
}

impl EnvState {
    /// Checks the parts of a saved environment: the screens' and the frame's sizes, the emulator
    /// bytes' layout for the game's ROM, and that `lives` is what the emulator says (unless
    /// `fresh`, not yet reset).
    pub fn new(parts: EnvParts) -> Result<Self, EnvStateError> {
        const SCREEN: &str = "a 210x160 screen of palette indices";
        for (part, bytes, expected, what) in [
            ("previous_screen", &parts.previous_screen, SCREEN_LEN, SCREEN),
            ("screen", &parts.screen, SCREEN_LEN, SCREEN),
            ("frame", &parts.frame, FRAME_LEN, "an 84x84 observation frame"),
        ] {
            if bytes.len() != expected {
                return Err(EnvStateError::Length { part, found: bytes.len(), expected, what });
            }
        }
        let game = parts.game;
        let checked = ale_state::check(&parts.emulator, game).map_err(|problem| EnvStateError::Emulator { game, problem })?;
        if !parts.fresh && parts.lives != checked.lives {
            return Err(EnvStateError::Lives { found: parts.lives, expected: checked.lives });
        }
        Ok(Self(parts))
    }

    pub fn parts(&self) -> &EnvParts {
        &self.0
    }
}

/// One emulator with the paper's wrapper around it.
pub struct AtariEnv {
    /// Non-null, from `ALE_new`, with the game's ROM loaded and a 160x210 screen; freed only by
    /// `Drop`. This is the "valid ALE pointer" every call into ALE relies on.
    ale: *mut ale_sys::ALEInterface,
    game: Game,
    preprocessor: FramePreprocessor,
    previous_screen: Vec<u8>,
    screen: Vec<u8>,
    frame: Vec<u8>,
    lives: i32,
    fresh: bool,
    /// When recording: every screen since recording began, and the index of the screen that
    /// made the agent's current frame.
    recorded: Option<Screens>,
    agent_screen: usize,
}

impl AtariEnv {
    /// A new emulator for `game`, seeded, with ALE's console output silenced: the paper's, without
    /// sticky actions.
    pub fn new(game: Game, seed: u64) -> Result<Self, EnvError> {
        Self::with_sticky_actions(game, seed, 0.0)
    }

    /// As [`AtariEnv::new`], but on every emulator frame the previous action is repeated instead
    /// of the agent's with probability `sticky` (ALE's `repeat_action_probability`; 0.25 is
    /// Machado et al.'s evaluation protocol, under which no two games are the same); the repeats
    /// are drawn from `seed`, so the same seed plays the same games.
    pub fn with_sticky_actions(game: Game, seed: u64, sticky: f32) -> Result<Self, EnvError> {
        let ale_seed = if seed <= MAX_SEED { seed as i32 + 1 } else { return Err(EnvError::Seed(seed)) };
        if !(0.0..1.0).contains(&sticky) {
            return Err(EnvError::Sticky(sticky));
        }
        let dir = tempfile::tempdir().map_err(|e| EnvError::Rom(game, e))?;
        let rom = game.rom();
        let path = dir.path().join(rom.filename());
        std::fs::write(&path, rom.data()).map_err(|e| EnvError::Rom(game, e))?;
        let key = |k: &str| CString::new(k).expect("no NUL in a key");
        let path = CString::new(path.to_string_lossy().as_bytes()).expect("no NUL in a temp path");
        // SAFETY: the keys and the path are NUL-terminated strings that outlive the calls; every
        // call after ALE_new is on the non-null pointer it returned, and the settings come before
        // loadROM, as ALE requires.
        let ale = unsafe {
            ale_sys::setLoggerMode(2); // errors only
            let ale = ale_sys::ALE_new();
            if ale.is_null() {
                return Err(EnvError::Emulator("ALE_new returned no emulator"));
            }
            ale_sys::setInt(ale, key("random_seed").as_ptr(), ale_seed);
            ale_sys::setFloat(ale, key("repeat_action_probability").as_ptr(), sticky);
            ale_sys::setInt(ale, key("frame_skip").as_ptr(), 1);
            ale_sys::loadROM(ale, path.as_ptr());
            ale
        };
        // SAFETY: a valid ALE pointer with a ROM loaded.
        let screen_size = unsafe { (ale_sys::getScreenWidth(ale) as usize, ale_sys::getScreenHeight(ale) as usize) };
        if screen_size != (SCREEN_WIDTH, SCREEN_HEIGHT) {
            // SAFETY: the pointer came from ALE_new and is freed once, here, as no AtariEnv owns it.
            unsafe { ale_sys::ALE_del(ale) };
            return Err(EnvError::Emulator("ALE's screen is not 160x210"));
        }
        let mut env = Self {
            ale,
            game,
            preprocessor: FramePreprocessor::default(),
            previous_screen: vec![0; SCREEN_LEN],
            screen: vec![0; SCREEN_LEN],
            frame: vec![0; FRAME_LEN],
            lives: 0,
            fresh: true,
            recorded: None,
            agent_screen: 0,
        };
        env.read_screen();
        Ok(env)
    }

    pub fn game(&self) -> Game {
        self.game
    }

    fn read_screen(&mut self) {
        std::mem::swap(&mut self.previous_screen, &mut self.screen);
        // SAFETY: getScreen writes width x height bytes, which `new` checked are 160x210, into a
        // buffer that holds SCREEN_LEN bytes: both screen buffers are made that long and never
        // change length (`restore_state` copies into them).
        unsafe { ale_sys::getScreen(self.ale, self.screen.as_mut_ptr()) };
        if let Some(recorded) = &mut self.recorded {
            recorded.push(&self.screen);
        }
    }

    /// Starts keeping every emulator screen (from the current one on), for recordings.
    pub fn start_recording(&mut self) {
        let mut screens = Screens::default();
        screens.push(&self.screen);
        self.recorded = Some(screens);
        self.agent_screen = 0;
    }

    /// The screens kept since `start_recording`, and stops keeping them.
    pub fn take_recorded_screens(&mut self) -> Screens {
        self.recorded.take().unwrap_or_default()
    }

    /// Index, among the recorded screens, of the newest screen of the agent's current frame.
    pub fn agent_screen(&self) -> usize {
        self.agent_screen
    }

    fn recorded_count(&self) -> usize {
        self.recorded.as_ref().map_or(0, Screens::len)
    }

    fn lives_now(&self) -> i32 {
        // SAFETY: a valid ALE pointer.
        unsafe { ale_sys::lives(self.ale) }
    }

    fn game_over(&self) -> bool {
        // SAFETY: a valid ALE pointer.
        unsafe { ale_sys::game_over(self.ale) }
    }

    /// Starts an episode and returns its first 84x84 frame. The first reset uses the state
    /// loadROM left (as ale-py's reset does); later ones restart the game.
    pub fn reset(&mut self) -> &[u8] {
        if !self.fresh {
            // SAFETY: a valid ALE pointer.
            unsafe { ale_sys::reset_game(self.ale) };
            self.read_screen();
        }
        self.fresh = false;
        self.preprocessor.frame(&self.screen, &self.screen, &mut self.frame);
        self.agent_screen = self.recorded_count().saturating_sub(1);
        self.lives = self.lives_now();
        if self.game.auto_fire() {
            self.serve();
        }
        &self.frame
    }

    /// Repeats an ALE action for the frame skip; returns the reward sum and the pooled frame.
    fn repeat(&mut self, action: i32) -> (f32, bool) {
        let mut reward = 0;
        for _ in 0..FRAME_SKIP {
            // SAFETY: a valid ALE pointer and a legal action id.
            reward += unsafe { ale_sys::act(self.ale, action) };
            self.read_screen();
            if self.game_over() {
                break;
            }
        }
        (reward as f32, self.game_over())
    }

    /// Breakout's automatic FIRE: a FIRE step, again while no ball is in play. Without sticky
    /// actions the first always serves; with them each of its four frames may repeat the agent's
    /// last action instead, and an agent that has no FIRE would then wait for a serve forever.
    fn serve(&mut self) {
        for _ in 0..MAX_SERVE_STEPS {
            let (_, done) = self.repeat(FIRE);
            if done || self.ram()[BREAKOUT_BALL_Y] != 0 {
                break;
            }
        }
    }

    fn ram(&self) -> [u8; 128] {
        let mut ram = [0; 128];
        // SAFETY: a valid ALE pointer; the Atari 2600 has 128 bytes of RAM, what getRAM writes.
        unsafe {
            debug_assert_eq!(ale_sys::getRAMSize(self.ale), 128);
            ale_sys::getRAM(self.ale, ram.as_mut_ptr());
        }
        ram
    }

    /// One agent step with action index `action` (0 NOOP, 1 RIGHT, 2 LEFT).
    pub fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        let ale_action = *ACTIONS.get(action).ok_or(EnvError::Action(action))?;
        let (reward, done) = self.repeat(ale_action);
        self.preprocessor.frame(&self.previous_screen, &self.screen, &mut self.frame);
        self.agent_screen = self.recorded_count().saturating_sub(1);
        let lives = self.lives_now();
        if self.game.auto_fire() && !done && lives < self.lives {
            self.serve();
        }
        self.lives = lives;
        Ok(Step { reward, done })
    }

    /// The agent's 84x84 frame of the last reset or step.
    pub fn frame(&self) -> &[u8] {
        &self.frame
    }

    /// Everything needed to continue this episode exactly: the emulator's system state (RAM,
    /// CPU, TIA and its pseudo-random generator) and the wrapper's own.
    pub fn save_state(&self) -> EnvState {
        // SAFETY: cloneSystemState returns a new state, which is deleted once; encodeState writes
        // encodeStateLen bytes, the buffer's length.
        let emulator = unsafe {
            let state = ale_sys::cloneSystemState(self.ale);
            let len = ale_sys::encodeStateLen(state).max(0) as usize;
            let mut bytes = vec![0u8; len];
            ale_sys::encodeState(state, bytes.as_mut_ptr() as *mut _, len as i32);
            ale_sys::deleteState(state);
            bytes
        };
        EnvState(EnvParts {
            game: self.game,
            emulator,
            previous_screen: self.previous_screen.clone(),
            screen: self.screen.clone(),
            frame: self.frame.clone(),
            lives: self.lives,
            fresh: self.fresh,
        })
    }

    /// Continues from a saved state of an environment of the same game.
    pub fn restore_state(&mut self, state: &EnvState) -> Result<(), EnvError> {
        let state = state.parts();
        if state.game != self.game {
            return Err(EnvError::OtherGame { found: state.game, expected: self.game });
        }
        let len = i32::try_from(state.emulator.len()).map_err(|_| EnvError::Emulator("a saved emulator state over 2 GiB"))?;
        // SAFETY: decodeState copies `len` bytes from the pointer into a new state, which is
        // deleted once. What ALE then reads from them, its reader throwing on nothing and counting
        // no RAM past its end, rests on their layout being the one ALE writes for this game's ROM:
        // an EnvState is made only by save_state or by EnvState::new, which checks exactly that
        // (`ale_state`), and its game is this emulator's.
        unsafe {
            let decoded = ale_sys::decodeState(state.emulator.as_ptr() as *const _, len);
            ale_sys::restoreSystemState(self.ale, decoded);
            ale_sys::deleteState(decoded);
        }
        // An EnvState's buffers have the lengths of ours (EnvState::new checks them).
        self.previous_screen.copy_from_slice(&state.previous_screen);
        self.screen.copy_from_slice(&state.screen);
        self.frame.copy_from_slice(&state.frame);
        self.lives = state.lives;
        self.fresh = state.fresh;
        Ok(())
    }

    /// The emulator's last screen as 210x160 palette indices (what recordings store).
    pub fn screen(&self) -> &[u8] {
        &self.screen
    }
}

impl Drop for AtariEnv {
    fn drop(&mut self) {
        // SAFETY: the pointer came from ALE_new and is freed once.
        unsafe { ale_sys::ALE_del(self.ale) };
    }
}
