//! What ALE 0.6 does around a bare Atari 2600 console, so that any emulator of the console can be
//! the [`Emulator`] of [`crate::atari`]'s environment (the page's is 6502.ts, in a Worker):
//!
//! - its start sequence (`StellaEnvironment::reset`): 60 NOOP frames, RESET held 4 frames, SELECT
//!   until the game's default mode, RESET 4 frames, RESET 4 frames again;
//! - its paddle model (`ALEState`): both paddles start at the middle resistance, RIGHT lowers
//!   player A's by 23,000 per frame and LEFT raises it, clamped; Pong's cartridge swaps the paddles;
//! - its per-game rules (`RomSettings::step` after every frame): the reward is the change of the
//!   score read from RAM, as are the lives and the game's end.
//!
//! Without sticky actions (the paper's setting), the only one the page plays.

use crate::atari::{Emulator, Game, FIRE, LEFT, NOOP, RIGHT};
use crate::preprocess::SCREEN_LEN;

/// ALE's paddle resistances and their step per frame (`ale_state.hpp`).
pub const PADDLE_MIN: i32 = 27_450;
pub const PADDLE_MAX: i32 = 790_196;
pub const PADDLE_DELTA: i32 = 23_000;
pub const PADDLE_START: i32 = (PADDLE_MIN + PADDLE_MAX) / 2;
const START_NOOP_FRAMES: usize = 60;
const RESET_FRAMES: usize = 4;
/// SELECT presses tried at most for the default mode (a game has a few dozen modes at most).
const MAX_SELECT_PRESSES: usize = 256;

/// What the console gets for one frame: the switches, and per physical paddle (the left port's
/// first, then its second) its resistance in ohms and its button.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConsoleInput {
    pub reset: bool,
    pub select: bool,
    pub resistance: [i32; 2],
    pub fire: [bool; 2],
}

/// A bare Atari 2600 with a cartridge in: difficulty switches on B, colour on, nothing pressed
/// until told.
pub trait Console {
    /// Emulates one frame with `input` held: from the end of one VSYNC to the end of the next,
    /// as Stella's `mediaSource().update()` does.
    fn frame(&mut self, input: &ConsoleInput);
    /// The last finished frame: 210x160 palette indices (the colour register's value, even).
    fn screen(&self) -> &[u8];
    /// The 128 bytes of RAM.
    fn ram(&self) -> [u8; 128];
}

/// One game's `RomSettings`: score, lives and game over read from RAM.
#[derive(Debug, Clone, PartialEq)]
pub struct Rules {
    game: Game,
    score: i32,
    lives: i32,
    terminal: bool,
    /// Breakout: its lives counter has shown 5 (before that it reads 0 and is no game over).
    started: bool,
}

impl Rules {
    pub fn new(game: Game) -> Self {
        let mut rules = Self { game, score: 0, lives: 0, terminal: false, started: false };
        rules.reset();
        rules
    }

    pub fn reset(&mut self) {
        self.score = 0;
        self.terminal = false;
        self.started = false;
        self.lives = match self.game {
            Game::Pong => 0,
            Game::Breakout => 5,
        };
    }

    /// Reads the frame's RAM; returns the frame's reward.
    pub fn step(&mut self, ram: &[u8; 128]) -> i32 {
        let byte = |address: usize| ram[address] as i32;
        let score = match self.game {
            Game::Pong => {
                let (cpu, player) = (byte(13), byte(14));
                self.terminal = cpu == 21 || player == 21;
                player - cpu
            }
            Game::Breakout => {
                let (low, high) = (byte(77), byte(76));
                let lives = byte(57);
                self.started |= lives == 5;
                self.terminal = self.started && lives == 0;
                self.lives = lives;
                (low & 0x0f) + 10 * ((low & 0xf0) >> 4) + 100 * (high & 0x0f)
            }
        };
        let reward = score - self.score;
        self.score = score;
        reward
    }

    /// The score as ALE reads it: Pong's player's points minus the computer's, Breakout's points.
    pub fn score(&self) -> i32 {
        self.score
    }

    pub fn terminal(&self) -> bool {
        self.terminal
    }

    pub fn lives(&self) -> i32 {
        self.lives
    }

    /// The RAM byte of the game's mode, and the mode ALE plays.
    fn mode_byte(&self) -> usize {
        match self.game {
            Game::Pong => 0x96 & 0x7f,
            Game::Breakout => 0xb2 & 0x7f,
        }
    }

    /// Frames SELECT is held for each press when choosing the mode (as each game's `setMode` asks).
    fn select_frames(&self) -> usize {
        match self.game {
            Game::Pong => 2,
            Game::Breakout => 1,
        }
    }

    /// Pong's cartridge reads player A on the left port's second paddle.
    fn player_paddle(&self) -> usize {
        match self.game {
            Game::Pong => 1,
            Game::Breakout => 0,
        }
    }
}

/// A console with ALE around it: an [`Emulator`] for [`crate::atari::Environment`].
pub struct AleConsole<C> {
    console: C,
    rules: Rules,
    /// Player A's and player B's paddle resistance.
    paddles: [i32; 2],
}

impl<C: Console> AleConsole<C> {
    /// Starts `game` on `console` (just powered on, with the game's cartridge) as ALE's loadROM does.
    pub fn new(console: C, game: Game) -> Self {
        let mut ale = Self { console, rules: Rules::new(game), paddles: [PADDLE_START; 2] };
        ale.reset_game();
        ale
    }

    pub fn console(&self) -> &C {
        &self.console
    }

    fn input(&self, action: Action) -> ConsoleInput {
        let player = self.rules.player_paddle();
        let mut input = ConsoleInput { reset: false, select: false, resistance: [0; 2], fire: [false; 2] };
        input.resistance[player] = self.paddles[0];
        input.resistance[1 - player] = self.paddles[1];
        match action {
            Action::Reset => input.reset = true,
            Action::Select => input.select = true,
            Action::Player(a) => input.fire[player] = a == FIRE,
        }
        input
    }

    /// One frame as ALE's `emulate` runs it: the paddles move, the console runs, the rules read RAM.
    fn emulate(&mut self, action: Action) -> i32 {
        if let Action::Player(a) = action {
            let delta = match a {
                RIGHT => -PADDLE_DELTA,
                LEFT => PADDLE_DELTA,
                _ => 0,
            };
            self.paddles[0] = (self.paddles[0] + delta).clamp(PADDLE_MIN, PADDLE_MAX);
        }
        self.console.frame(&self.input(action));
        self.rules.step(&self.console.ram())
    }

    fn emulate_for(&mut self, action: Action, frames: usize) {
        for _ in 0..frames {
            self.emulate(action);
        }
    }
}

/// What a frame's input is: the agent's ALE action, or a console switch pressed.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Action {
    Player(i32),
    Reset,
    Select,
}

impl<C: Console> Emulator for AleConsole<C> {
    fn act(&mut self, action: i32) -> i32 {
        if self.rules.terminal() {
            return 0;
        }
        self.emulate(Action::Player(action))
    }

    fn game_over(&self) -> bool {
        self.rules.terminal()
    }

    fn lives(&self) -> i32 {
        self.rules.lives()
    }

    fn ram(&self) -> [u8; 128] {
        self.console.ram()
    }

    fn read_screen(&self, out: &mut [u8]) {
        out.copy_from_slice(&self.console.screen()[..SCREEN_LEN]);
    }

    fn reset_game(&mut self) {
        self.paddles = [PADDLE_START; 2];
        self.emulate_for(Action::Player(NOOP), START_NOOP_FRAMES);
        self.emulate_for(Action::Reset, RESET_FRAMES);
        self.rules.reset();
        // ALE's setMode: SELECT (held without the rules reading RAM) until the default mode, 0.
        let mode_byte = self.rules.mode_byte();
        for _ in 0..MAX_SELECT_PRESSES {
            if self.console.ram()[mode_byte] == 0 {
                break;
            }
            let select = self.input(Action::Select);
            for _ in 0..self.rules.select_frames() {
                self.console.frame(&select);
            }
            self.emulate(Action::Player(NOOP));
        }
        self.emulate_for(Action::Reset, RESET_FRAMES);
        self.emulate_for(Action::Reset, RESET_FRAMES);
    }
}
