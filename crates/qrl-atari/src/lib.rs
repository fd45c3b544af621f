//! The Arcade Learning Environment (ALE 0.6 through `ale-sys`, with the ROMs the `ale` crate
//! bundles) as the paper's Atari environment: no sticky actions, ALE's own frame skip 1, a fixed
//! random seed, and [`qrl_core::atari`]'s wrapper around it (frame skip 4, the pooled 84x84 frame,
//! Breakout's automatic FIRE), the wrapper the page runs around its own emulator.

mod ale_state;

use qrl_core::atari::{Emulator, Environment, WrapperState};
pub use qrl_core::atari::{Game, Step, ACTIONS, ACTION_NAMES, FRAME_SKIP};
use qrl_core::observation::FRAME_LEN;
use qrl_core::preprocess::{SCREEN_HEIGHT, SCREEN_LEN, SCREEN_WIDTH};
use qrl_core::recording::Screens;
use std::ffi::CString;

fn bundled_rom(game: Game) -> ale::BundledRom {
    match game {
        Game::Pong => ale::BundledRom::Pong,
        Game::Breakout => ale::BundledRom::Breakout,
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

/// ALE itself, as the wrapper's emulator.
struct Ale {
    /// Non-null, from `ALE_new`, with the game's ROM loaded and a 160x210 screen; freed only by
    /// `Drop`. This is the "valid ALE pointer" every call into ALE relies on.
    ale: *mut ale_sys::ALEInterface,
}

impl Emulator for Ale {
    fn act(&mut self, action: i32) -> i32 {
        // SAFETY: a valid ALE pointer; ALE takes any action id (an illegal one as NOOP).
        unsafe { ale_sys::act(self.ale, action) }
    }

    fn game_over(&self) -> bool {
        // SAFETY: a valid ALE pointer.
        unsafe { ale_sys::game_over(self.ale) }
    }

    fn lives(&self) -> i32 {
        // SAFETY: a valid ALE pointer.
        unsafe { ale_sys::lives(self.ale) }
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

    fn read_screen(&self, out: &mut [u8]) {
        assert_eq!(out.len(), SCREEN_LEN, "a screen buffer of 210x160");
        // SAFETY: getScreen writes width x height bytes, which `AtariEnv::with_sticky_actions`
        // checked are 160x210, into a buffer of SCREEN_LEN bytes (asserted above).
        unsafe { ale_sys::getScreen(self.ale, out.as_mut_ptr()) };
    }

    fn reset_game(&mut self) {
        // SAFETY: a valid ALE pointer.
        unsafe { ale_sys::reset_game(self.ale) };
    }
}

impl Drop for Ale {
    fn drop(&mut self) {
        // SAFETY: the pointer came from ALE_new and is freed once.
        unsafe { ale_sys::ALE_del(self.ale) };
    }
}

/// One emulator with the paper's wrapper around it.
pub struct AtariEnv(Environment<Ale>);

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
        let rom = bundled_rom(game);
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
            Ale { ale }
        };
        // SAFETY: a valid ALE pointer with a ROM loaded.
        let screen_size = unsafe { (ale_sys::getScreenWidth(ale.ale) as usize, ale_sys::getScreenHeight(ale.ale) as usize) };
        if screen_size != (SCREEN_WIDTH, SCREEN_HEIGHT) {
            return Err(EnvError::Emulator("ALE's screen is not 160x210"));
        }
        Ok(Self(Environment::new(ale, game)))
    }

    pub fn game(&self) -> Game {
        self.0.game()
    }

    /// Starts keeping every emulator screen (from the current one on), for recordings.
    pub fn start_recording(&mut self) {
        self.0.start_recording()
    }

    /// The screens kept since `start_recording`, and stops keeping them.
    pub fn take_recorded_screens(&mut self) -> Screens {
        self.0.take_recorded_screens()
    }

    /// Index, among the recorded screens, of the newest screen of the agent's current frame.
    pub fn agent_screen(&self) -> usize {
        self.0.agent_screen()
    }

    /// Starts an episode and returns its first 84x84 frame. The first reset uses the state
    /// loadROM left (as ale-py's reset does); later ones restart the game.
    pub fn reset(&mut self) -> &[u8] {
        self.0.reset()
    }

    /// One agent step with action index `action` (0 NOOP, 1 RIGHT, 2 LEFT).
    pub fn step(&mut self, action: usize) -> Result<Step, EnvError> {
        self.0.step(action).map_err(|e| EnvError::Action(e.0))
    }

    /// The agent's 84x84 frame of the last reset or step.
    pub fn frame(&self) -> &[u8] {
        self.0.frame()
    }

    /// The emulator's RAM.
    pub fn ram(&self) -> [u8; 128] {
        self.0.emulator().ram()
    }

    /// The lives ALE counted at the last reset or step (0 in Pong, which has none).
    pub fn lives(&self) -> i32 {
        self.0.lives()
    }

    /// Everything needed to continue this episode exactly: the emulator's system state (RAM,
    /// CPU, TIA and its pseudo-random generator) and the wrapper's own.
    pub fn save_state(&self) -> EnvState {
        let ale = self.0.emulator().ale;
        // SAFETY: cloneSystemState returns a new state, which is deleted once; encodeState writes
        // encodeStateLen bytes, the buffer's length.
        let emulator = unsafe {
            let state = ale_sys::cloneSystemState(ale);
            let len = ale_sys::encodeStateLen(state).max(0) as usize;
            let mut bytes = vec![0u8; len];
            ale_sys::encodeState(state, bytes.as_mut_ptr() as *mut _, len as i32);
            ale_sys::deleteState(state);
            bytes
        };
        let wrapper = self.0.wrapper_state().clone();
        EnvState(EnvParts {
            game: self.game(),
            emulator,
            previous_screen: wrapper.previous_screen,
            screen: wrapper.screen,
            frame: wrapper.frame,
            lives: wrapper.lives,
            fresh: wrapper.fresh,
        })
    }

    /// Continues from a saved state of an environment of the same game.
    pub fn restore_state(&mut self, state: &EnvState) -> Result<(), EnvError> {
        let state = state.parts();
        if state.game != self.game() {
            return Err(EnvError::OtherGame { found: state.game, expected: self.game() });
        }
        let len = i32::try_from(state.emulator.len()).map_err(|_| EnvError::Emulator("a saved emulator state over 2 GiB"))?;
        let ale = self.0.emulator().ale;
        // SAFETY: decodeState copies `len` bytes from the pointer into a new state, which is
        // deleted once. What ALE then reads from them, its reader throwing on nothing and counting
        // no RAM past its end, rests on their layout being the one ALE writes for this game's ROM:
        // an EnvState is made only by save_state or by EnvState::new, which checks exactly that
        // (`ale_state`), and its game is this emulator's.
        unsafe {
            let decoded = ale_sys::decodeState(state.emulator.as_ptr() as *const _, len);
            ale_sys::restoreSystemState(ale, decoded);
            ale_sys::deleteState(decoded);
        }
        // An EnvState's buffers have the wrapper's lengths (EnvState::new checks them).
        self.0.restore_wrapper_state(&WrapperState {
            previous_screen: state.previous_screen.clone(),
            screen: state.screen.clone(),
            frame: state.frame.clone(),
            lives: state.lives,
            fresh: state.fresh,
        });
        Ok(())
    }

    /// The emulator's last screen as 210x160 palette indices (what recordings store).
    pub fn screen(&self) -> &[u8] {
        self.0.screen()
    }
}
