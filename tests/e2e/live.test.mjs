// Live play in the page as a user meets it (headless Chromium, web/ served on localhost, the ROMs
// scripts/build-web copies): the shipped agents play whole games of Breakout and Pong at full speed,
// and their scores are checked against `train eval` of the same checkpoint with the same ε and seed.
// Breakout's emulator matches ALE frame for frame, so its game is the native one exactly; Pong's
// ball is drawn a line off on 1% of frames, so its score has to fall within ten native episodes.

import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { readFileSync } from "node:fs";
import { after, before, test } from "node:test";
import { fileURLToPath } from "node:url";
import { launchChromium, openPlayground, serveWeb } from "./harness.mjs";

const train = fileURLToPath(new URL("../../target/release/train", import.meta.url));
const checkpoint = (game) => fileURLToPath(new URL(`../../web/assets/${game}.safetensors`, import.meta.url));
const GAME_TIMEOUT_MS = 15 * 60_000;

let server, browser;
const pageErrors = [];

before(async () => {
  server = await serveWeb();
  browser = await launchChromium();
});

after(async () => {
  await browser?.close();
  server?.close();
});

function nativeEval(game, episodes) {
  const args = ["eval", "--checkpoint", checkpoint(game), "--episodes", String(episodes), "--seed", "0", "--epsilon", "0.01", "--json"];
  return JSON.parse(execFileSync(train, args, { encoding: "utf8" }).trim().split("\n").pop());
}

// Plays one live game of `game` to its end at full speed; returns {score, steps}.
async function playLive(game, { takeOver } = {}) {
  const page = await openPlayground(browser, server.base, `#game=${game}`, { errors: pageErrors, label: game });
  await page.click("#live");
  await page.waitForFunction(() => document.body.dataset.mode === "live");
  await page.selectOption("#live-speed", "max");
  if (takeOver) await takeOver(page);
  await page.waitForFunction(() => document.body.dataset.liveDone === "true", null, { timeout: GAME_TIMEOUT_MS, polling: 500 });
  const result = await page.evaluate(() => ({
    score: Number(document.body.dataset.liveScore),
    steps: Number(document.body.dataset.liveSteps),
    status: document.getElementById("status").textContent,
    q: [...document.querySelectorAll(".q-value")].map((e) => Number(e.value)),
  }));
  await page.close();
  return result;
}

test("the live Breakout agent plays train eval's game exactly (same ε and seed)", { timeout: GAME_TIMEOUT_MS }, async () => {
  const native = nativeEval("breakout", 1);
  const live = await playLive("breakout");
  console.log(`breakout: the page scored ${live.score} in ${live.steps} steps; train eval ${native.returns[0]} in ${native.lengths[0]}`);
  assert.match(live.status, /Game over/);
  assert.ok(live.q.every(Number.isFinite) && live.q.length === 3, `Q-values shown: ${live.q}`);
  assert.deepEqual([live.score, live.steps], [native.returns[0], native.lengths[0]], "page's score and steps vs train eval's");
});

test("the live Pong agent wins, within the spread of ten native episodes", { timeout: GAME_TIMEOUT_MS }, async () => {
  const native = nativeEval("pong", 10);
  const live = await playLive("pong");
  console.log(
    `pong: the page scored ${live.score} in ${live.steps} steps; train eval ${native.min} to ${native.max} (mean ${native.mean})`,
  );
  assert.ok(live.score >= native.min && live.score <= native.max, `page ${live.score}, train eval ${native.min} to ${native.max}`);
  assert.ok(live.score > 0, `the agent wins: ${live.score}`);
});

test("taking over hands the paddle to the keys, and the readout compares the player with the agent", async () => {
  const page = await openPlayground(browser, server.base, "#game=breakout", { errors: pageErrors, label: "takeover" });
  await page.click("#live");
  await page.waitForFunction(() => Number(document.body.dataset.liveSteps) > 5);
  await page.keyboard.press("t");
  await page.keyboard.down("ArrowLeft");
  await page.waitForFunction(
    () => /of \d+ steps/.test(document.getElementById("live-vs").textContent) && Number(document.body.dataset.liveSteps) > 40,
  );
  // The held key is the action taken: Breakout's LEFT, the third of NOOP, RIGHT, LEFT.
  const taken = await page.$$eval("#q-bars .tags", (tags) => tags.map((t) => t.textContent.includes("taken")));
  assert.deepEqual(taken, [false, false, true], "LEFT is taken while ← is held");
  await page.keyboard.up("ArrowLeft");
  const readout = await page.textContent("#live-vs");
  const [, agrees, steps] = /on (\d+) of (\d+) steps/.exec(readout).map(Number);
  assert.ok(steps > 0 && agrees <= steps, readout);
  assert.match(await page.textContent("#live-takeover"), /Hand back/);
  await page.keyboard.press("t");
  assert.match(await page.textContent("#live-takeover"), /Take over/);
  await page.close();
});

test("a ROM is taken by file and kept in the browser; a file that is no ROM ALE knows is refused and the page keeps working", async () => {
  const page = await openPlayground(browser, server.base, "", { errors: pageErrors, label: "roms" });
  const pong = readFileSync(fileURLToPath(new URL("../../web/roms/pong.bin", import.meta.url)));
  const wrong = Buffer.from(pong);
  wrong[7] ^= 0xff;
  await page.setInputFiles("#files", { name: "video-olympics.bin", mimeType: "application/octet-stream", buffer: wrong });
  await page.waitForFunction(() => /is not used/.test(document.getElementById("status").textContent));
  assert.match(
    await page.textContent("#status"),
    /video-olympics\.bin is not used: this ROM \(md5 [0-9a-f]{32}, 2048 bytes\) is not one ALE plays here/,
  );
  await page.setInputFiles("#files", { name: "pong.bin", mimeType: "application/octet-stream", buffer: pong });
  await page.waitForFunction(() => /kept in this browser/.test(document.getElementById("status").textContent));
  const kept = await page.evaluate(
    () =>
      new Promise((resolve, reject) => {
        const open = indexedDB.open("qrl-playground", 1);
        open.onerror = () => reject(open.error);
        open.onsuccess = () => {
          const get = open.result.transaction("roms").objectStore("roms").get("pong");
          get.onsuccess = () => resolve(get.result?.length ?? 0);
        };
      }),
  );
  assert.equal(kept, 2048, "the Pong ROM is in IndexedDB");
  // The page still replays after the refused file.
  await page.click("#forward");
  await page.waitForFunction(() => document.body.dataset.step === "1");
  await page.close();
});

test("the live pages raised no uncaught error and logged none", () => {
  assert.deepEqual(pageErrors, []);
});
