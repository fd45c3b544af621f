// A bare Atari 2600 with a cartridge in, on 6502.ts's Stella core, driven one frame at a time the way
// ALE drives Stella: this is the page's `JsConsole` (crates/qrl-wasm/src/live.rs), and everything ALE
// does around the console (start sequence, paddle model, rewards) is the Rust side's. Bundled with
// 6502.ts by esbuild into web/pkg/atari-console.js (scripts/build-web), which the live worker and the
// Node parity test load.
//
// 6502.ts 1.1.4 is used below its public API in five places, each pinned by the parity test:
// its TIA's palette (replaced so that pixels are palette indices), its frame manager's VSYNC (to end
// a frame where Stella's `update()` ends one), its HMOVE blank (Stella 3.4 keeps one strobed outside
// the picture until the picture's first line, and blanks its x 0-7), its ball (see `PUSHED_ENABL_LEAD`)
// and its RIOT's RAM array.
import Board from "6502.ts/lib/machine/stella/Board";
import Config from "6502.ts/lib/machine/stella/Config";
import Cartridge2k from "6502.ts/lib/machine/stella/cartridge/Cartridge2k";

const WIDTH = 160;
const HEIGHT = 210; // ALE's screen; 6502.ts's frame has 2 lines more, below
const FRAME_LINES = 212;
// ALE's screen starts on scanline 34 of the frame; 6502.ts counts from the line after frameStart.
const FRAME_START = 33;
// A frame is at most this many CPU ticks apart from the next VSYNC; past it the cartridge has
// stopped producing frames.
const MAX_TICKS_PER_FRAME = 228 * 400;
// Stella 3.4 shows a push's change of the ball's enable bit this many pixels before 6502.ts does:
// Pong writes ENABL mid-line by PHP (through the stack page, which mirrors the TIA, at x 130-145),
// and ALE's ball starts or ends at the pixel where the PHP's first cycle is; 6502.ts applies the
// write a colour clock after its third. Measured: 0 gives 98.8% of Pong's screens exact, 7 gives
// 99.96%, 6 and 8 fewer. A store is not early: Breakout ends its ball on line 195 by STA ENABL at
// x 47 or 56, and ALE still shows the ball at x 41-44 there.
const PUSHED_ENABL_LEAD = 7;
// 6502.ts's faster CPU, which makes each instruction's bus accesses in one go on its cycles; Pong and
// Breakout play the same on it as on the cycle-by-cycle one.
const BATCHED_ACCESS_CPU = 1;

// Stella 3.4 (ALE's) sets a paddle's INPT bit floor(1.6 r · 0.01 µF · 1.19 MHz) CPU cycles after
// the dump transistor lets go, r the resistance in ohms. 6502.ts charges an RC circuit and crosses
// its threshold after 380·228/clock · (v·1e6 + 1800)/(1e6 + 1800) seconds for a position v in
// [0, 1]; this is the v that crosses half a cycle after Stella's cycle.
const CPU_HZ = (262 * 228 * 60) / 3;
function paddlePosition(resistance) {
  const cycles = Math.floor(1.6 * resistance * 0.01e-6 * 1.19e6) + 0.5;
  const seconds = cycles / CPU_HZ;
  return ((seconds / ((380 * 228) / (3 * CPU_HZ))) * (1e6 + 1800) - 1800) / 1e6;
}

// Repaints the `lead` pixels before the beam when a pushed ENABL changes the ball's enable bit, as
// if the change had come then: each pixel the ball's counter covered keeps its colour with and
// without the ball.
function showPushedEnablEarlier(tia, lead) {
  const ball = tia._ball;
  const frames = tia._frameManager;
  // The TIA applies ENABL a colour clock after the bus write, before the CPU's next access.
  let pushed = false;
  const write = tia.write.bind(tia);
  tia.write = (address, value) => {
    if ((address & 0x3f) === 0x1f) pushed = (address & 0x100) !== 0;
    write(address, value);
  };
  let byPush = false;
  const enabl = ball.enabl.bind(ball);
  ball.enabl = (value) => {
    byPush = pushed;
    enabl(value);
    byPush = false;
  };
  const covered = new Uint8Array(WIDTH);
  const withBall = new Uint32Array(WIDTH);
  const withoutBall = new Uint32Array(WIDTH);
  const tick = ball.tick.bind(ball);
  // The ball ticks last of the sprites, just before the TIA draws the pixel; ticks on an HMOVE's
  // movement clocks (false) draw nothing.
  ball.tick = (receivingHclock) => {
    const covers = ball._rendering && ball._renderCounter >= 0;
    tick(receivingHclock);
    if (!receivingHclock) return;
    const x = tia._hctr - 68 + tia._xDelta;
    if (x < 0 || x >= WIDTH) return;
    covered[x] = covers && frames.isRendering() && !frames.vblank;
    if (!covered[x]) return;
    const y = frames.getCurrentLine();
    const collision = ball.collision;
    ball.collision = 0;
    tia._renderPixel(x, y);
    withBall[x] = frames.surfaceBuffer[y * WIDTH + x];
    ball.collision = ball._collisionMask;
    tia._renderPixel(x, y);
    withoutBall[x] = frames.surfaceBuffer[y * WIDTH + x];
    ball.collision = collision;
  };
  const updateEnabled = ball._updateEnabled.bind(ball);
  ball._updateEnabled = () => {
    const was = ball._enabled;
    updateEnabled();
    // hstate 1: the beam is in the visible part of a line, so the pixels before it are this line's.
    if (!byPush || ball._enabled === was || !frames.isRendering() || tia._hstate !== 1) return;
    const y = frames.getCurrentLine();
    const x = tia._hctr - 68 + tia._xDelta;
    // Pixels under an HMOVE's blank were not drawn on this line.
    const first = Math.max(x - lead, tia._extendedHblank ? 8 : 0);
    for (let p = first; p < x; p++) {
      if (covered[p]) frames.surfaceBuffer[y * WIDTH + p] = ball._enabled ? withBall[p] : withoutBall[p];
    }
  };
}

export class AtariConsole {
  // A console powered on with `rom` in: a 2 KB cartridge without bank switching, as Pong's and
  // Breakout's are (the page checks a ROM's md5 before it gets here).
  constructor(rom) {
    if (rom.length !== 2048) throw new Error(`a 2 KB cartridge was expected, got ${rom.length} bytes`);
    const config = Config.create({
      tvMode: 0,
      enableAudio: false,
      randomSeed: 0,
      emulatePaddles: true,
      frameStart: FRAME_START,
      cpuType: BATCHED_ACCESS_CPU,
    });
    const board = new Board(config, new Cartridge2k(rom));
    this.board = board;
    const tia = board._tia;
    // Colour register values are even, 0-254; the palette is indexed by value / 2.
    tia._palette = Array.from({ length: 128 }, (_, i) => 2 * i);
    this.screen = new Uint8Array(WIDTH * HEIGHT);
    // One surface does: each finished frame is copied out before the next one starts drawing.
    const pixels = new Uint32Array(WIDTH * FRAME_LINES);
    const surface = { getWidth: () => WIDTH, getHeight: () => FRAME_LINES, getBuffer: () => pixels, getByteOrder: () => 0 };
    const video = board.getVideoOutput();
    video.setSurfaceFactory(() => surface);
    let hmoveBeforePicture = false;
    let blankFirstLine = false;
    video.newFrame.addHandler((finished) => {
      // Setting bytes from 32-bit pixels keeps each one's low byte, its palette index; blanked
      // pixels are 0xff000000, black, index 0.
      this.screen.set(finished.getBuffer().subarray(0, WIDTH * HEIGHT));
      if (blankFirstLine) this.screen.fill(0, 0, 8);
      blankFirstLine = false;
    });
    const frames = tia._frameManager;
    const clearHmoveComb = tia._clearHmoveComb.bind(tia);
    tia._clearHmoveComb = () => {
      clearHmoveComb();
      if (!frames.isRendering()) hmoveBeforePicture = true;
    };
    const nextLine = frames.nextLine.bind(frames);
    frames.nextLine = () => {
      nextLine();
      if (hmoveBeforePicture && frames.isRendering() && frames.getCurrentLine() === 0) {
        [blankFirstLine, hmoveBeforePicture] = [true, false];
      }
    };
    const setVsync = frames.setVsync.bind(frames);
    let vsync = false;
    frames.setVsync = (on) => {
      setVsync(on);
      if (vsync && !on) {
        this.frameEnded = true;
        board.triggerTrap(2, "frame"); // stops board.tick() after this cycle
      }
      vsync = on;
    };
    showPushedEnablEarlier(tia, PUSHED_ENABL_LEAD);
    board.trap.addHandler(() => {});
    board.boot();
  }

  // One frame with these inputs held: from the end of one VSYNC to the end of the next.
  frame(reset, select, resistance0, resistance1, fire0, fire1) {
    const board = this.board;
    const panel = board.getControlPanel();
    panel.getResetButton().toggle(reset);
    panel.getSelectSwitch().toggle(select);
    board.getPaddle(0).setValue(paddlePosition(resistance0));
    board.getPaddle(1).setValue(paddlePosition(resistance1));
    // The left port's paddle buttons are its joystick's right and left lines.
    board.getJoystick0().getRight().toggle(fire0);
    board.getJoystick0().getLeft().toggle(fire1);
    this.frameEnded = false;
    let ticks = 0;
    while (!this.frameEnded) {
      ticks += board.tick(MAX_TICKS_PER_FRAME);
      if (ticks >= MAX_TICKS_PER_FRAME && !this.frameEnded) throw new Error("the cartridge stopped producing frames");
    }
  }

  readScreen(out) {
    out.set(this.screen);
  }

  readRam(out) {
    out.set(this.board._pia.ram);
  }
}
