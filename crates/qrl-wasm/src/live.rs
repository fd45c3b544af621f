//! Live play: the trainer's Atari environment (`qrl_core::atari`, with ALE's start sequence, paddles
//! and rules from `qrl_core::console`) around the page's emulator, 6502.ts, which runs in the
//! same Worker (`web/live-worker.js`) and is called once per frame; and the agent's ε-greedy choice,
//! drawing from the random stream `train eval` draws from.

use crate::to_js;
use qrl_core::atari::{Environment, Game, ACTIONS};
use qrl_core::console::{AleConsole, Console, ConsoleInput};
use qrl_core::model::{explore, greedy};
use qrl_core::observation::{FrameStack, OBS_LEN};
use qrl_core::preprocess::SCREEN_LEN;
use qrl_core::rng::Rng;
use serde::Serialize;
use wasm_bindgen::prelude::*;

#[wasm_bindgen]
extern "C" {
    /// The page's console (`web/emulator/console.js`): a cartridge in a bare Atari 2600.
    pub type JsConsole;

    /// Runs one frame with these inputs held (`resistance` in ohms, per physical paddle).
    #[wasm_bindgen(method, catch)]
    fn frame(
        this: &JsConsole,
        reset: bool,
        select: bool,
        resistance0: i32,
        resistance1: i32,
        fire0: bool,
        fire1: bool,
    ) -> Result<(), JsValue>;

    /// Copies the last finished frame's 210x160 palette indices into `out`.
    #[wasm_bindgen(method, js_name = readScreen)]
    fn read_screen(this: &JsConsole, out: &mut [u8]);

    /// Copies the 128 bytes of RAM into `out`.
    #[wasm_bindgen(method, js_name = readRam)]
    fn read_ram(this: &JsConsole, out: &mut [u8]);
}

/// The game a ROM is, by its md5 (ALE's), or an error naming what it is not.
#[wasm_bindgen(js_name = identifyRom)]
pub fn identify_rom(rom: &[u8]) -> Result<String, JsError> {
    let md5 = format!("{:x}", md5::compute(rom));
    Game::ALL.into_iter().find(|g| g.rom_md5() == md5).map(|g| g.name().to_string()).ok_or_else(|| {
        JsError::new(&format!(
            "this ROM (md5 {md5}, {} bytes) is not one ALE plays here: Pong's is {}, Breakout's {}",
            rom.len(),
            Game::Pong.rom_md5(),
            Game::Breakout.rom_md5()
        ))
    })
}

/// The JavaScript console with the last frame's screen and RAM kept on the Rust side.
struct PageConsole {
    js: JsConsole,
    screen: Vec<u8>,
    ram: [u8; 128],
    /// The first error the emulator threw; the game stops at it.
    failure: Option<String>,
}

impl Console for PageConsole {
    fn frame(&mut self, input: &ConsoleInput) {
        if self.failure.is_some() {
            return;
        }
        let [r0, r1] = input.resistance;
        let [f0, f1] = input.fire;
        if let Err(e) = self.js.frame(input.reset, input.select, r0, r1, f0, f1) {
            self.failure = Some(e.as_string().or_else(|| js_sys::Error::from(e).message().as_string()).unwrap_or_default());
            return;
        }
        self.js.read_screen(&mut self.screen);
        self.js.read_ram(&mut self.ram);
    }

    fn screen(&self) -> &[u8] {
        &self.screen
    }

    fn ram(&self) -> [u8; 128] {
        self.ram
    }
}

/// One game played live, as `train eval` plays it.
#[wasm_bindgen]
pub struct LiveGame {
    env: Environment<AleConsole<PageConsole>>,
    stack: FrameStack,
    score: f64,
    steps: u64,
    done: bool,
}

#[derive(Serialize)]
struct LiveStep {
    reward: f32,
    done: bool,
    /// The episode's return so far.
    score: f64,
    lives: i32,
    steps: u64,
}

#[wasm_bindgen]
impl LiveGame {
    /// Starts `game` on `console` (a powered-on console with the game's cartridge) as ALE's
    /// loadROM does; `reset` starts the first episode.
    #[wasm_bindgen(constructor)]
    pub fn new(game: &str, console: JsConsole) -> Result<LiveGame, JsError> {
        let game: Game = game.parse().map_err(|e: String| JsError::new(&e))?;
        let console = PageConsole { js: console, screen: vec![0; SCREEN_LEN], ram: [0; 128], failure: None };
        let env = Environment::new(AleConsole::new(console, game), game);
        let stack = FrameStack::new(env.frame());
        let live = LiveGame { env, stack, score: 0.0, steps: 0, done: true };
        live.check()?;
        Ok(live)
    }

    fn check(&self) -> Result<(), JsError> {
        match &self.env.emulator().console().failure {
            Some(message) => Err(JsError::new(&format!("the emulator failed: {message}"))),
            None => Ok(()),
        }
    }

    /// Starts an episode: the first on the state the console was started in, later ones by ALE's
    /// reset_game.
    pub fn reset(&mut self) -> Result<(), JsError> {
        self.stack.reset(self.env.reset());
        (self.score, self.steps, self.done) = (0.0, 0, false);
        self.check()
    }

    /// One agent step with action index `action` (0 NOOP, 1 RIGHT, 2 LEFT):
    /// `{reward, done, score, lives, steps}`.
    pub fn step(&mut self, action: usize) -> Result<JsValue, JsError> {
        if self.done {
            return Err(JsError::new("no episode is running: reset first"));
        }
        let step = self.env.step(action).map_err(|e| JsError::new(&e.to_string()))?;
        self.check()?;
        self.stack.push(self.env.frame());
        self.score += step.reward as f64;
        self.steps += 1;
        self.done = step.done;
        to_js(&LiveStep { reward: step.reward, done: step.done, score: self.score, lives: self.env.lives(), steps: self.steps })
    }

    /// The observation the network sees now, 84x84x4 bytes.
    pub fn observation(&self) -> Vec<u8> {
        let mut out = vec![0; OBS_LEN];
        self.stack.observation(&mut out);
        out
    }

    /// The emulator's last screen, 210x160 palette indices.
    pub fn screen(&self) -> Vec<u8> {
        self.env.screen().to_vec()
    }

    /// Starts keeping every emulator screen, from the current one on (before the first `reset`,
    /// as `train record` does: for the parity test against recordings).
    #[wasm_bindgen(js_name = startRecording)]
    pub fn start_recording(&mut self) {
        self.env.start_recording();
    }

    /// How many screens were kept since `startRecording`.
    #[wasm_bindgen(js_name = recordedCount)]
    pub fn recorded_count(&self) -> usize {
        self.env.recorded_screens().map_or(0, |screens| screens.len())
    }

    /// Kept screen `index`, 210x160 palette indices.
    #[wasm_bindgen(js_name = recordedScreen)]
    pub fn recorded_screen(&self, index: usize) -> Result<Vec<u8>, JsError> {
        let screens = self.env.recorded_screens().filter(|screens| index < screens.len());
        screens.map(|screens| screens.screen(index)).ok_or_else(|| JsError::new(&format!("screen {index} was not kept")))
    }
}

/// The agent's ε-greedy choice on the stream of random numbers `train eval --seed` uses.
#[wasm_bindgen]
pub struct Explorer {
    rng: Rng,
}

#[wasm_bindgen]
impl Explorer {
    #[wasm_bindgen(constructor)]
    pub fn new(seed: u64) -> Explorer {
        Explorer { rng: Rng::stream(seed, "eval") }
    }

    /// With probability `epsilon` a random action, else the greedy one of `q`.
    pub fn choose(&mut self, q: &[f32], epsilon: f64) -> Result<usize, JsError> {
        if q.len() != ACTIONS.len() {
            return Err(JsError::new(&format!("{} Q-values for {} actions", q.len(), ACTIONS.len())));
        }
        if !(0.0..=1.0).contains(&epsilon) {
            return Err(JsError::new(&format!("ε must be a probability from 0 to 1, got {epsilon}")));
        }
        Ok(explore(&mut self.rng, epsilon).unwrap_or_else(|| greedy(q)))
    }
}
