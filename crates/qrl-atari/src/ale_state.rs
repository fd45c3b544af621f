//! ALE 0.6's serialized emulator state, read in Rust before ALE is given it.
//!
//! ALE cannot check a state it is handed. Its reader throws C++ exceptions on a bad flag or a
//! string that runs past the end, and through the C API an exception aborts the process; it
//! trusts every count (a RAM size above 128 writes past the RIOT's RAM). So a state is accepted
//! only when it has, field for field, the layout ALE 0.6 writes with `cloneSystemState` for the
//! game's own ROM:
//!
//! ```text
//! ALEState       6 ints (paddles, frame numbers, mode, difficulty), the system string, 2 ints (paddle range)
//! system string  bool true (system state follows), then
//!   System       the ROM's md5 ("System", cycles)
//!   M6502Low     6 registers, 7 flags, execution status
//!   M6532        RAM size 128 and 128 bytes, timer (4 ints, a bool, 2 ints)
//!   TIA          its 54 registers, then TIASound (7 ints)
//!   Cartridge2K  its name alone (no bank switching, no cartridge RAM)
//!   random       the emulator's mt19937 as text: 624 words and an index
//!   settings     the game's: Pong reward, score, terminal; Breakout also started, lives
//! ```
//!
//! (`Serializer.cxx`: an int is 4 bytes little-endian, a bool one of two 4-byte patterns, a
//! string its length then its bytes.) What this does not check is the registers' values: a state
//! that passes is one ALE could have written for this ROM, and the CRC32 the trainer stores beside
//! it guards those values against damage.

use crate::Game;

/// ALE's bool patterns.
const TRUE: u32 = 0xfab1_fab2;
const FALSE: u32 = 0xbad1_bad2;

/// What the rest of the wrapper needs from a checked state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Checked {
    /// What ALE's `lives()` answers once the state is restored.
    pub lives: i32,
}

/// Reads the fields of one serialized state, naming the first that is not what ALE wrote.
struct Reader<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn fail(&self, what: &str) -> String {
        format!("{what} at byte {}", self.at)
    }

    fn take(&mut self, len: usize, what: &str) -> Result<&'a [u8], String> {
        let end = self.at.checked_add(len).filter(|&end| end <= self.bytes.len()).ok_or_else(|| self.fail(&format!("{what} cut short")))?;
        let taken = &self.bytes[self.at..end];
        self.at = end;
        Ok(taken)
    }

    fn int(&mut self, what: &str) -> Result<i32, String> {
        let b = self.take(4, what)?;
        Ok(i32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn ints(&mut self, count: usize, what: &str) -> Result<(), String> {
        (0..count).try_for_each(|_| self.int(what).map(drop))
    }

    fn bool(&mut self, what: &str) -> Result<bool, String> {
        let start = self.at;
        match self.int(what)? as u32 {
            TRUE => Ok(true),
            FALSE => Ok(false),
            other => Err(format!("{what} at byte {start} is {other:#x}, not one of ALE's two bool patterns")),
        }
    }

    fn bools(&mut self, count: usize, what: &str) -> Result<(), String> {
        (0..count).try_for_each(|_| self.bool(what).map(drop))
    }

    fn string(&mut self, what: &str) -> Result<&'a [u8], String> {
        let start = self.at;
        let len = self.int(what)?;
        let len = usize::try_from(len).map_err(|_| format!("{what} at byte {start} has length {len}"))?;
        self.take(len, what)
    }

    /// A device's name, which ALE writes before its fields.
    fn name(&mut self, expected: &str) -> Result<(), String> {
        let start = self.at;
        let found = self.string(expected)?;
        if found == expected.as_bytes() {
            Ok(())
        } else {
            Err(format!("expected the {expected} device at byte {start}, found {:?}", String::from_utf8_lossy(found)))
        }
    }

    fn end(&self, what: &str) -> Result<(), String> {
        if self.at == self.bytes.len() {
            Ok(())
        } else {
            Err(format!("{} bytes follow the end of the {what}", self.bytes.len() - self.at))
        }
    }
}

/// Checks that `bytes` is a system state of `game`'s ROM as ALE 0.6 writes it.
pub(crate) fn check(bytes: &[u8], game: Game) -> Result<Checked, String> {
    let mut outer = Reader { bytes, at: 0 };
    outer.ints(6, "ALEState's paddles, frame numbers, mode and difficulty")?;
    let system = outer.string("ALEState's system string")?;
    outer.ints(2, "ALEState's paddle range")?;
    outer.end("ALEState")?;

    let mut r = Reader { bytes: system, at: 0 };
    if !r.bool("the system-state flag")? {
        return Err("the state holds no system state (not one of cloneSystemState's)".into());
    }
    let md5 = r.string("the ROM's md5")?;
    if md5 != game.rom_md5().as_bytes() {
        let other = Game::ALL.into_iter().find(|&g| g.rom_md5().as_bytes() == md5);
        return Err(match other {
            Some(other) => format!("it is a state of {other}, not of {game}"),
            None => format!("it is a state of another ROM (md5 {:?}), not of {game}", String::from_utf8_lossy(md5)),
        });
    }
    r.name("System")?;
    r.int("the system's cycle count")?;
    r.name("M6502Low")?;
    r.ints(6, "M6502Low's registers")?;
    r.bools(7, "M6502Low's flags")?;
    r.int("M6502Low's execution status")?;
    r.name("M6532")?;
    let ram_start = r.at;
    let ram = r.int("M6532's RAM size")?;
    if ram != 128 {
        return Err(format!("M6532's RAM size at byte {ram_start} is {ram}, the Atari 2600 has 128 bytes"));
    }
    r.ints(128, "M6532's RAM")?;
    r.ints(4, "M6532's timer")?;
    r.bool("M6532's timer-read flag")?;
    r.ints(2, "M6532's data directions")?;
    r.name("TIA")?;
    // TIA::save: clocks, scan lines, objects and colours; reflections; playfield and graphics;
    // enables; motion; delays and resets; collisions and positions; HMOVE; Cosmic Ark; dumps.
    for (ints, bools) in [(19, 2), (5, 4), (5, 5), (9, 2), (1, 1), (1, 0)] {
        r.ints(ints, "TIA's registers")?;
        r.bools(bools, "TIA's flags")?;
    }
    r.name("TIASound")?;
    r.ints(7, "TIASound's registers")?;
    r.name("Cartridge2K")?;
    check_random(r.string("the emulator's random generator")?)?;
    let settings = r.at;
    r.ints(2, "the game's reward and score")?;
    let terminal = r.bool("the game's terminal flag")?;
    let lives = match game {
        Game::Pong => 0,
        Game::Breakout => {
            r.bool("Breakout's started flag")?;
            let lives = r.int("Breakout's lives")?;
            if terminal {
                0
            } else {
                lives
            }
        }
    };
    r.end(&format!("{game}'s settings (which begin at byte {settings} of the system string)"))?;
    Ok(Checked { lives })
}

/// libstdc++ writes an mt19937 as its 624 state words and its index, separated by spaces.
fn check_random(text: &[u8]) -> Result<(), String> {
    let text = std::str::from_utf8(text).map_err(|_| "the emulator's random generator is not text".to_string())?;
    let numbers: Vec<&str> = text.split(' ').collect();
    if numbers.len() != 625 {
        return Err(format!("the emulator's random generator has {} numbers, mt19937 has 625", numbers.len()));
    }
    for (i, n) in numbers.iter().enumerate() {
        let value = n.parse::<u32>().map_err(|_| format!("the emulator's random generator's number {i} is {n:?}"))?;
        if i == 624 && value > 624 {
            return Err(format!("the emulator's random generator's index is {value}, past its 624 words"));
        }
    }
    Ok(())
}
