//! The paper's Atari environment around any emulator that acts as ALE does: the authors'
//! `*NoFrameskip-v4` + `AtariPreprocessing(noop_max=0, frame_skip=4, screen_size=84,
//! terminal_on_life_loss=False)`, one implementation for the trainer (ALE itself, in `qrl-atari`)
//! and for the page (a bare console with ALE's rules around it, [`crate::console`]):
//!
//! - each agent step repeats its action for 4 emulator frames and sums their rewards;
//! - the observation frame is the max-pool of the grey screens of the last two of those frames,
//!   area-resized to 84x84;
//! - reset gives the reset screen alone; an episode ends only at game over;
//! - three actions, NOOP, RIGHT, LEFT (ALE 0, 3, 4);
//! - Breakout fires automatically after reset and after each lost life that does not end the game:
//!   one extra 4-frame FIRE step whose frame and reward the agent never sees (under sticky actions,
//!   repeated until the ball is in play, as the agent has no FIRE of its own).
//!
//! Rewards are the raw game score; the reward scale is applied by the learner.

use crate::observation::FRAME_LEN;
use crate::preprocess::{FramePreprocessor, SCREEN_LEN};
use crate::recording::Screens;
use serde::{Deserialize, Serialize};
use std::fmt;

/// ALE action ids of the agent's three actions, in the order of the network's outputs.
pub const ACTIONS: [i32; 3] = [0, 3, 4];
pub const ACTION_NAMES: [&str; 3] = ["NOOP", "RIGHT", "LEFT"];
/// ALE's action ids the environment itself uses.
pub const NOOP: i32 = 0;
pub const FIRE: i32 = 1;
pub const RIGHT: i32 = 3;
pub const LEFT: i32 = 4;
pub const FRAME_SKIP: usize = 4;
/// Breakout's RAM byte of the ball's height, 0 while no ball is in play (between a lost life and
/// the serve); the first FIRE frame serves it.
const BREAKOUT_BALL_Y: usize = 101;
/// FIRE steps tried at most for one serve: under sticky actions 0.25 one fails with probability
/// 0.25^4, so sixteen all fail with 0.25^64.
const MAX_SERVE_STEPS: usize = 16;

/// Written lowercase (`pong`); read in any case, in files as on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase", try_from = "String")]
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

    /// The md5 of the game's ROM, the one ALE knows (and writes at the head of its saved states).
    pub fn rom_md5(self) -> &'static str {
        match self {
            Game::Pong => "60e0ea3cbe0913d39803477945e9e5ec",
            Game::Breakout => "f34f08e5eb96e500e851a80be3277a56",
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
        Game::ALL.into_iter().find(|g| g.name().eq_ignore_ascii_case(s)).ok_or_else(|| format!("unknown game {s:?}: use pong or breakout"))
    }
}

impl TryFrom<String> for Game {
    type Error = String;
    fn try_from(s: String) -> Result<Self, String> {
        s.parse()
    }
}

/// What the environment needs of an emulator: ALE's interface, one frame per `act`.
pub trait Emulator {
    /// Emulates one frame with ALE action `action`; the frame's reward.
    fn act(&mut self, action: i32) -> i32;
    fn game_over(&self) -> bool;
    fn lives(&self) -> i32;
    fn ram(&self) -> [u8; 128];
    /// The last frame's 210x160 palette indices.
    fn read_screen(&self, out: &mut [u8]);
    /// Starts a new game.
    fn reset_game(&mut self);
}

/// What one agent step returns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    /// Sum of the raw rewards of the step's emulator frames.
    pub reward: f32,
    /// The game is over.
    pub done: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("action {0} is not one of the agent's {n} actions", n = ACTIONS.len())]
pub struct UnknownAction(pub usize);

/// The wrapper's own state, beside the emulator's: what a saved environment keeps of it.
#[derive(Debug, Clone, PartialEq)]
pub struct WrapperState {
    pub previous_screen: Vec<u8>,
    pub screen: Vec<u8>,
    pub frame: Vec<u8>,
    pub lives: i32,
    /// Not reset since the emulator was made.
    pub fresh: bool,
}

/// The paper's wrapper around one emulator of `game`.
pub struct Environment<E> {
    emulator: E,
    game: Game,
    preprocessor: FramePreprocessor,
    state: WrapperState,
    /// When recording: every screen since recording began, and the index of the screen that
    /// made the agent's current frame.
    recorded: Option<Screens>,
    agent_screen: usize,
}

impl<E: Emulator> Environment<E> {
    /// The wrapper around a freshly loaded emulator of `game`.
    pub fn new(emulator: E, game: Game) -> Self {
        let mut env = Self {
            emulator,
            game,
            preprocessor: FramePreprocessor::default(),
            state: WrapperState {
                previous_screen: vec![0; SCREEN_LEN],
                screen: vec![0; SCREEN_LEN],
                frame: vec![0; FRAME_LEN],
                lives: 0,
                fresh: true,
            },
            recorded: None,
            agent_screen: 0,
        };
        env.read_screen();
        env
    }

    pub fn game(&self) -> Game {
        self.game
    }

    pub fn emulator(&self) -> &E {
        &self.emulator
    }

    fn read_screen(&mut self) {
        let state = &mut self.state;
        std::mem::swap(&mut state.previous_screen, &mut state.screen);
        self.emulator.read_screen(&mut state.screen);
        if let Some(recorded) = &mut self.recorded {
            recorded.push(&state.screen);
        }
    }

    /// Starts keeping every emulator screen (from the current one on), for recordings.
    pub fn start_recording(&mut self) {
        let mut screens = Screens::default();
        screens.push(&self.state.screen);
        self.recorded = Some(screens);
        self.agent_screen = 0;
    }

    /// The screens kept since `start_recording`, and stops keeping them.
    pub fn take_recorded_screens(&mut self) -> Screens {
        self.recorded.take().unwrap_or_default()
    }

    /// The screens kept since `start_recording`, if it was called.
    pub fn recorded_screens(&self) -> Option<&Screens> {
        self.recorded.as_ref()
    }

    /// Index, among the recorded screens, of the newest screen of the agent's current frame.
    pub fn agent_screen(&self) -> usize {
        self.agent_screen
    }

    fn recorded_count(&self) -> usize {
        self.recorded.as_ref().map_or(0, Screens::len)
    }

    /// Starts an episode and returns its first 84x84 frame. The first reset uses the state
    /// the emulator was loaded in (as ale-py's reset does); later ones restart the game.
    pub fn reset(&mut self) -> &[u8] {
        if !self.state.fresh {
            self.emulator.reset_game();
            self.read_screen();
        }
        self.state.fresh = false;
        self.preprocessor.frame(&self.state.screen, &self.state.screen, &mut self.state.frame);
        self.agent_screen = self.recorded_count().saturating_sub(1);
        self.state.lives = self.emulator.lives();
        if self.game.auto_fire() {
            self.serve();
        }
        &self.state.frame
    }

    /// Repeats an ALE action for the frame skip; returns the reward sum and whether the game is over.
    fn repeat(&mut self, action: i32) -> (f32, bool) {
        let mut reward = 0;
        for _ in 0..FRAME_SKIP {
            reward += self.emulator.act(action);
            self.read_screen();
            if self.emulator.game_over() {
                break;
            }
        }
        (reward as f32, self.emulator.game_over())
    }

    /// Breakout's automatic FIRE: a FIRE step, again while no ball is in play. Without sticky
    /// actions the first always serves; with them each of its four frames may repeat the agent's
    /// last action instead, and an agent that has no FIRE would then wait for a serve forever.
    fn serve(&mut self) {
        for _ in 0..MAX_SERVE_STEPS {
            let (_, done) = self.repeat(FIRE);
            if done || self.emulator.ram()[BREAKOUT_BALL_Y] != 0 {
                break;
            }
        }
    }

    /// One agent step with action index `action` (0 NOOP, 1 RIGHT, 2 LEFT).
    pub fn step(&mut self, action: usize) -> Result<Step, UnknownAction> {
        let ale_action = *ACTIONS.get(action).ok_or(UnknownAction(action))?;
        let (reward, done) = self.repeat(ale_action);
        let state = &mut self.state;
        self.preprocessor.frame(&state.previous_screen, &state.screen, &mut state.frame);
        self.agent_screen = self.recorded_count().saturating_sub(1);
        let lives = self.emulator.lives();
        if self.game.auto_fire() && !done && lives < self.state.lives {
            self.serve();
        }
        self.state.lives = lives;
        Ok(Step { reward, done })
    }

    /// The agent's 84x84 frame of the last reset or step.
    pub fn frame(&self) -> &[u8] {
        &self.state.frame
    }

    /// The emulator's last screen as 210x160 palette indices (what recordings store).
    pub fn screen(&self) -> &[u8] {
        &self.state.screen
    }

    pub fn lives(&self) -> i32 {
        self.state.lives
    }

    pub fn wrapper_state(&self) -> &WrapperState {
        &self.state
    }

    /// Continues with a saved wrapper state, whose buffers have the sizes this one's have (the
    /// emulator's own state is its owner's to restore).
    pub fn restore_wrapper_state(&mut self, state: &WrapperState) {
        self.state.previous_screen.copy_from_slice(&state.previous_screen);
        self.state.screen.copy_from_slice(&state.screen);
        self.state.frame.copy_from_slice(&state.frame);
        self.state.lives = state.lives;
        self.state.fresh = state.fresh;
    }
}
