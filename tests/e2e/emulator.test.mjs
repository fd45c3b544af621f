// The page's live game against the native trainer's recordings: 6502.ts (web/pkg/atari-console.js)
// under the wasm module's LiveGame (core's Atari environment with ALE's start sequence, paddles and
// rules) replays each bundled recording's actions (and tests/data/emulator's), and every emulator
// screen is compared with the one ALE gave the trainer (both palette indices), and the model's
// Q-values on the live observations with the recorded ones.
import assert from "node:assert/strict";
import { readFileSync } from "node:fs";
import { test } from "node:test";
import { gunzipSync } from "node:zlib";
import { AtariConsole } from "../../web/pkg/atari-console.js";
import { identifyRom, initSync, LiveGame, Model, Replay } from "../../web/pkg/qrl_wasm.js";

const web = new URL("../../web/", import.meta.url);
initSync({ module: readFileSync(new URL("pkg/qrl_wasm_bg.wasm", web)) });
const rom = (game) => new Uint8Array(readFileSync(new URL(`roms/${game}.bin`, web)));

const shipped = (game) => ({
  recording: new URL(`assets/${game}.qrlrec`, web),
  model: Model.fromCheckpoint(readFileSync(new URL(`assets/${game}.safetensors`, web))),
});

// Plays the recording's actions live; returns per-screen comparisons, and per-step ones of the
// model that made the recording when it is given.
function replayLive(game, { recording, model }) {
  const replay = Replay.fromBytes(gunzipSync(readFileSync(recording)));
  const live = new LiveGame(game, new AtariConsole(rom(game)));
  live.startRecording();
  live.reset();
  const qErrors = [];
  let sameGreedy = 0;
  let score = 0;
  for (let t = 0; t < replay.steps; t++) {
    const recorded = replay.recorded(t);
    if (t > 0 && recorded.episode_start) live.reset();
    const step = live.step(recorded.action);
    score = step.score;
    assert.equal(step.reward, recorded.reward, `${game} step ${t}: reward`);
    assert.equal(step.done, recorded.done, `${game} step ${t}: game over`);
    if (model && t + 1 < replay.steps) {
      const q = model.forward(live.observation());
      const next = replay.recorded(t + 1).q;
      qErrors.push(Math.max(...q.map((v, a) => Math.abs(v - next[a]))));
      sameGreedy += argmax(q) === argmax(next);
    }
  }
  const screens = { total: replay.frameCount, kept: live.recordedCount(), exact: 0, worst: 0 };
  for (let i = 0; i < Math.min(screens.total, screens.kept); i++) {
    const [ours, theirs] = [live.recordedScreen(i), replay.screen(i)];
    let differing = 0;
    for (let p = 0; p < theirs.length; p++) differing += ours[p] !== theirs[p];
    screens.exact += differing === 0;
    screens.worst = Math.max(screens.worst, differing);
  }
  return { screens, qErrors, sameGreedy, score, recordedReturn: replay.info.episodes.reduce((s, e) => s + e.return, 0) };
}

function assertEveryScreenExact(screens) {
  assert.equal(screens.kept, screens.total, "as many screens as ALE gave");
  assert.equal(screens.exact, screens.total, `${screens.total - screens.exact} of ${screens.total} screens differ`);
}

const share = (count, total) => count / total;
const argmax = (q) => q.reduce((best, v, a) => (v > q[best] ? a : best), 0);

test("Breakout live matches ALE on every screen, and the model's Q-values on every step", () => {
  const { screens, qErrors, score, recordedReturn } = replayLive("breakout", shipped("breakout"));
  assertEveryScreenExact(screens);
  assert.equal(Math.max(...qErrors) < 1e-4, true, `largest Q-value difference ${Math.max(...qErrors)}`);
  assert.equal(score, recordedReturn);
});

// Breakout ends its ball on line 195 by a store to ENABL, a few pixels after the ball, where a
// push's change would show early (console.js): the screens as ALE gave them must still show it.
test("Breakout's ball stays on the screen up to a stored ENABL, as in ALE", () => {
  const recording = new URL("../data/emulator/breakout-store-enabl.qrlrec", import.meta.url);
  const { screens } = replayLive("breakout", { recording });
  assertEveryScreenExact(screens);
});

// Pong writes the ball's enable bit mid-line, where Stella 3.4 shows it 7 pixels earlier than 6502.ts
// (console.js repaints them); a few screens still differ by a ball's pixels.
test("Pong live matches ALE on 99.9% of screens, the rest by a ball's 4 pixels, and the model's Q-values on 99% of steps", () => {
  const { screens, qErrors, sameGreedy, score, recordedReturn } = replayLive("pong", shipped("pong"));
  const closeQ = qErrors.filter((e) => e < 1e-4).length;
  console.log(
    `pong: ${screens.exact} of ${screens.total} screens exact, worst ${screens.worst} pixels; Q within 1e-4 on ${closeQ} of ${qErrors.length} steps, the same greedy action on ${sameGreedy}`,
  );
  assert.equal(screens.kept, screens.total, "as many screens as ALE gave");
  assert.ok(share(screens.exact, screens.total) >= 0.999, `${screens.exact} of ${screens.total} screens exact`);
  assert.ok(screens.worst <= 4, `a screen differs in ${screens.worst} pixels`);
  assert.ok(share(closeQ, qErrors.length) >= 0.99, `Q within 1e-4 on ${closeQ} of ${qErrors.length} steps`);
  assert.ok(share(sameGreedy, qErrors.length) >= 0.99, `the same greedy action on ${sameGreedy} of ${qErrors.length} steps`);
  assert.equal(score, recordedReturn);
});

test("a ROM is known by its md5, and another file is refused with a message naming it", () => {
  assert.equal(identifyRom(rom("pong")), "pong");
  assert.equal(identifyRom(rom("breakout")), "breakout");
  const damaged = rom("pong");
  damaged[100] ^= 1;
  assert.throws(() => identifyRom(damaged), /2048 bytes\) is not one ALE plays here/);
  assert.throws(() => new AtariConsole(new Uint8Array(4096)), /2 KB cartridge/);
});
