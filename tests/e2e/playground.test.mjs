// The playground as a user meets it: web/ served on localhost, Debian's Chromium driven by
// playwright-core. The Q-values on the page are checked against the numbers the native trainer
// stored in the bundled recording, read here without the page's help.

import assert from "node:assert/strict";
import { execFileSync } from "node:child_process";
import { mkdir, readFile } from "node:fs/promises";
import { join } from "node:path";
import { after, before, test } from "node:test";
import { fileURLToPath } from "node:url";
import { gunzipSync, gzipSync } from "node:zlib";
import { checkpointTensor, collectErrors, launchChromium, serveWeb, WEB } from "./harness.mjs";

const OUT = fileURLToPath(new URL("../../target/e2e/", import.meta.url));

let server, browser, page, base;
const pageErrors = [];

// The native values: parse the recording's header and its `q` section.
async function nativeRecording(name) {
  const payload = gunzipSync(await readFile(join(WEB, "assets", name)));
  assert.equal(payload.subarray(0, 8).toString(), "QRLREC01");
  const headerLength = payload.readUInt32LE(8);
  const header = JSON.parse(payload.subarray(12, 12 + headerLength).toString());
  let at = 12 + headerLength;
  const sections = {};
  for (const s of header.sections) {
    const item = s.dtype === "u8" ? 1 : 4;
    const length = s.shape.reduce((a, b) => a * b, item);
    sections[s.name] = payload.subarray(at, at + length);
    at += length;
  }
  const q = sections.q;
  const actions = header.action_names.length;
  const latent = Array.from({ length: sections.latent.length / 4 }, (_, i) => sections.latent.readFloatLE(4 * i));
  return { header, q: (step, a) => q.readFloatLE((step * actions + a) * 4), latent };
}

async function shownQ() {
  return page.$$eval(".q-value", (els) => els.map((e) => Number(e.value)));
}

async function goTo(step) {
  await page.$eval(
    "#scrub",
    (el, s) => {
      el.value = String(s);
      el.dispatchEvent(new Event("input"));
    },
    step,
  );
  await page.waitForFunction((s) => document.body.dataset.step === String(s), step);
}

before(async () => {
  server = await serveWeb();
  base = server.base;
  browser = await launchChromium();
  page = await browser.newPage({ viewport: { width: 1400, height: 1800 } });
  collectErrors(page, pageErrors);
  await page.goto(base);
  await page.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
});

after(async () => {
  await browser?.close();
  server?.close();
});

test("the page shows the native model's Q-values on every frame it replays", async () => {
  const native = await nativeRecording("pong.qrlrec");
  assert.match(await page.textContent("#status"), /pong: hybrid model/);
  const steps = native.header.episodes.reduce((n, e) => n + e.steps, 0);
  for (const step of [0, 1, 2, 3, 50, Math.floor(steps / 2), steps - 1]) {
    await goTo(step);
    const shown = await shownQ();
    assert.equal(shown.length, 3);
    shown.forEach((v, a) => {
      assert.ok(Math.abs(v - native.q(step, a)) <= 1e-4, `step ${step} action ${a}: page ${v}, native ${native.q(step, a)}`);
    });
  }
  const maxDiff = Number(await page.getAttribute("#q-bars", "data-max-diff"));
  assert.ok(maxDiff <= 1e-4, `unrounded difference ${maxDiff}`);
  // The latent chart's scale is the recording's largest |feature| (its boxes reach every value), or π.
  const extent = native.latent.reduce((m, v) => Math.max(m, Math.abs(v)), Math.PI);
  assert.equal(await page.textContent("#latent-scale"), extent.toFixed(2));
  // The diagram shows the angles the simulation gets: the model's θ and the frame's latent features.
  const theta = await checkpointTensor(join(WEB, "assets", "pong.safetensors"), "pqc.theta");
  const labels = await page.$$eval("#diagram text[data-angle]", (els) =>
    Object.fromEntries(els.map((e) => [e.dataset.angle, e.textContent])),
  );
  theta.forEach((t, j) => {
    assert.equal(labels[`θ${j}`], t.toFixed(2), `the diagram's θ${j}`);
  });
  const bloch = await page.$$eval("#bloch figcaption", (els) => els.map((e) => Number(e.dataset.z)));
  assert.equal(bloch.length, 4);
  bloch.forEach((z) => {
    assert.ok(Math.abs(z) <= 1);
  });
});

// What the conv panel's canvases show: grey pixels are map cells (the gaps between tiles are bluish).
async function convPixels() {
  return page.$$eval("canvas.conv", (canvases) =>
    canvases.map((c) => {
      const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
      const cells = [];
      for (let p = 0; p < d.length; p += 4) if (d[p] === d[p + 1] && d[p + 1] === d[p + 2]) cells.push(d[p]);
      return { layer: c.dataset.layer, width: c.width, height: c.height, cells, caption: c.nextElementSibling.textContent };
    }),
  );
}

test("the conv panel draws every feature map of every layer on each frame", async () => {
  await goTo(60);
  const shown = await convPixels();
  const layers = [
    ["conv1", 32, 20],
    ["conv2", 64, 9],
    ["conv3", 64, 7],
  ];
  assert.deepEqual(
    shown.map((m) => m.layer),
    layers.map(([name]) => name),
  );
  for (const [[name, channels, side], map] of layers.map((l, i) => [l, shown[i]])) {
    const rows = Math.ceil(channels / 8);
    assert.deepEqual([map.width, map.height], [8 * (side + 1) - 1, rows * (side + 1) - 1], name);
    assert.equal(map.cells.length, channels * side * side, `${name}: one cell per value`);
    const caption = map.caption.match(
      new RegExp(`^${name}: ${channels} maps of ${side}×${side} · (\\d+)% above zero · largest ([\\d.e+-]+)$`),
    );
    assert.ok(caption, `${name} caption: ${map.caption}`);
    // The largest value is white; a lit cell is a value above zero (one below 1/510² of the largest rounds to black).
    assert.equal(Math.max(...map.cells), 255, name);
    const lit = map.cells.filter((v) => v > 0).length / map.cells.length;
    assert.ok(lit > 0 && lit <= Number(caption[1]) / 100 + 0.005, `${name}: ${lit} of the cells lit, ${caption[1]}% above zero`);
  }
  // Pointing at conv2's tile in row 1, column 1 names map 9.
  const canvas = await page.$('canvas.conv[data-layer="conv2"]');
  const box = await canvas.boundingBox();
  await canvas.hover({ position: { x: ((10 + 4.5) / 79) * box.width, y: ((10 + 4.5) / 79) * box.height } });
  assert.match(await canvas.getAttribute("title"), /^conv2 map 9: largest \d/);
  await goTo(61);
  const next = await convPixels();
  assert.notDeepEqual(next[0].cells, shown[0].cells, "the next frame's maps differ");
});

test("a closed panel is skipped, and shows the current frame when opened again", async () => {
  const native = await nativeRecording("pong.qrlrec");
  await goTo(30);
  await page.click("#panel-q > summary");
  assert.equal(await page.$eval("#panel-q", (d) => d.open), false);
  await goTo(31);
  await goTo(32);
  assert.equal(await page.$eval("#panel-q", (d) => d.dataset.drawnStep), "30");
  await page.click("#panel-q > summary");
  // The toggle event that redraws the panel comes after `open` is set: wait for the drawing itself.
  await page.waitForFunction(() => document.getElementById("panel-q").dataset.drawnStep === "32");
  const shown = await shownQ();
  shown.forEach((v, a) => {
    assert.ok(Math.abs(v - native.q(32, a)) <= 1e-4, `step 32 action ${a}: page ${v}, native ${native.q(32, a)}`);
  });
});

test("the other game loads with its own model and recording", async () => {
  const native = await nativeRecording("breakout.qrlrec");
  await page.selectOption("#game", "breakout");
  await page.waitForFunction(() => document.getElementById("status").textContent.startsWith("breakout"));
  await goTo(7);
  const shown = await shownQ();
  shown.forEach((v, a) => {
    assert.ok(Math.abs(v - native.q(7, a)) <= 1e-4, `breakout step 7 action ${a}`);
  });
  await page.selectOption("#game", "pong");
  await page.waitForFunction(() => document.getElementById("status").textContent.startsWith("pong"));
});

test("play advances the replay and the URL keeps the view", async () => {
  await goTo(10);
  await page.click("#play");
  await page.waitForFunction(() => Number(document.body.dataset.step) >= 20, null, { timeout: 10_000 });
  await page.click("#play");
  const step = Number(await page.evaluate(() => document.body.dataset.step));
  await page.waitForFunction((s) => location.hash.includes(`step=${s}`), step);
  const again = await browser.newPage();
  await again.goto(page.url());
  await again.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
  assert.equal(await again.evaluate(() => document.body.dataset.step), String(step));
  await again.close();
  const timing = await page.textContent("#timing");
  console.log(`per-frame path in headless Chromium: ${timing}`);
});

test("fine-tuning in the worker trains the model the panels show", async () => {
  // Whether the loss falls depends on the model: a trained one already fits its recording. That
  // the update learns is tested where the right answer is known (qrl-core's tests/learning.rs);
  // here, that the page runs it off the main thread and shows what it made.
  const native = await nativeRecording("pong.qrlrec");
  await goTo(40);
  await page.fill("#ft-scale", "10");
  await page.click("#ft-start");
  await page.waitForFunction(() => Number(document.getElementById("ft-status").dataset.updates ?? 0) >= 120, null, { timeout: 120_000 });
  await page.click("#ft-stop");
  assert.match(await page.textContent("#ft-status"), /live conv features \d+\.\d%/);
  const losses = JSON.parse(await page.getAttribute("#ft-status", "data-losses"));
  assert.ok(losses.length >= 60 && losses.every(Number.isFinite), `every loss is a number: ${losses.slice(0, 5)}`);
  // After a stop the worker sends the model it ended with; the page says so when it has it.
  await page.waitForFunction(() => document.getElementById("ft-status").dataset.stopped === "true", null, { timeout: 10_000 });
  assert.match(await page.textContent("#ft-status"), /stopped; the panels show this model$/);
  assert.equal(await page.$eval("#ft-download", (b) => b.disabled), false);
  await goTo(41);
  await goTo(40);
  assert.match(await page.textContent("#q-parity"), /^fine-tuned model \(\d+ updates\)/);
  const shown = await shownQ();
  const moved = Math.max(...shown.map((v, a) => Math.abs(v - native.q(40, a))));
  assert.ok(moved > 1e-4, `the shown Q-values moved from the native ones by ${moved}`);
});

test("the Q-value surfaces draw one map per action", async () => {
  await page.click("#panel-surface > summary");
  await page.click("#surface-go");
  // A long episode takes a while to average: the page counts the steps as it goes.
  await page.waitForFunction(() =>
    /averaging the conv features over the episode: [1-9][\d,]* of [\d,]+ steps/.test(document.getElementById("surface-status").textContent),
  );
  assert.equal(await page.$eval("#surface-go", (b) => b.disabled), true);
  await page.waitForFunction(() => document.querySelectorAll("#surfaces canvas").length === 3, null, { timeout: 60_000 });
  assert.equal(await page.textContent("#surface-status"), "");
  assert.match(await page.textContent("#surfaces"), /colour from -?\d/);
});

test("a damaged, foreign or oversized file is refused with a message that names it, and changes nothing", async () => {
  await goTo(5);
  const before = await shownQ();
  const status = await page.textContent("#status");
  const checkpoint = await readFile(join(WEB, "assets", "pong.safetensors"));
  const recording = await readFile(join(WEB, "assets", "pong.qrlrec"));
  const bomb = gzipSync(Buffer.alloc(300 * 2 ** 20)); // 300 KB that unpack to 300 MiB
  const damaged = [
    [
      "half.safetensors",
      checkpoint.subarray(0, checkpoint.length / 2),
      /half\.safetensors: not a readable checkpoint \(truncated or corrupt safetensors\)/,
    ],
    ["notes.txt", Buffer.from("hello, not a model"), /notes\.txt is neither a checkpoint \(\.safetensors\) nor a recording \(\.qrlrec\)/],
    ["half.qrlrec", recording.subarray(0, recording.length / 2), /half\.qrlrec looks gzip-compressed but does not decompress/],
    ["bomb.qrlrec", bomb, /bomb\.qrlrec unpacks to more than 256 MiB/],
    ["breakout.qrlrec", await readFile(join(WEB, "assets", "breakout.qrlrec")), /the recording is of breakout, the model plays pong/],
  ];
  for (const [name, bytes, message] of damaged) {
    await page.setInputFiles("#files", { name, mimeType: "application/octet-stream", buffer: bytes });
    await page.waitForFunction(() => document.getElementById("status").classList.contains("error"));
    assert.match(await page.textContent("#status"), /Not loaded: .*unchanged/);
    assert.match(await page.textContent("#status"), message);
    assert.deepEqual(await shownQ(), before);
    await page.evaluate((s) => {
      const el = document.getElementById("status");
      el.textContent = s;
      el.classList.remove("error");
    }, status);
  }
});

test("a checkpoint and a recording dropped together replace the pair", async () => {
  const files = await Promise.all(
    ["breakout.safetensors", "breakout.qrlrec"].map(async (name) => ({
      name,
      mimeType: "application/octet-stream",
      buffer: await readFile(join(WEB, "assets", name)),
    })),
  );
  await page.setInputFiles("#files", files);
  await page.waitForFunction(() => document.getElementById("status").textContent.startsWith("breakout"));
  await goTo(3);
  const native = await nativeRecording("breakout.qrlrec");
  (await shownQ()).forEach((v, a) => {
    assert.ok(Math.abs(v - native.q(3, a)) <= 1e-4, `breakout step 3 action ${a}`);
  });
  await page.selectOption("#game", "pong");
  await page.waitForFunction(() => document.getElementById("status").textContent.startsWith("pong"));
});

test("under noise the page's qubits are the native density matrix's, and the setting survives a reload", async () => {
  const native = await nativeRecording("pong.qrlrec");
  const theta = await checkpointTensor(join(WEB, "assets", "pong.safetensors"), "pqc.theta");
  await goTo(40);
  await page.click("#panel-noise > summary");
  const hardware = { depolarizing: 1e-3, depolarizing_2q: 1e-2, amplitude_damping: 3e-4, readout: 1e-2 };
  await page.click("#noise-hardware");
  await page.fill("#noise-shots", "");
  await page.dispatchEvent("#noise-shots", "change");
  const shownZ = () => page.$$eval("#bloch figcaption", (els) => els.map((e) => Number(e.dataset.z)));
  // The native trainer's density matrix on the recording's latent features of step 40.
  const train = fileURLToPath(new URL("../../target/release/train", import.meta.url));
  const input = { qubits: 4, layers: 4, theta, inputs: native.latent.slice(40 * 16, 41 * 16), noise: hardware };
  const expected = JSON.parse(execFileSync(train, ["circuit", "eval"], { input: JSON.stringify(input) })).expectations;
  // The page shows <Z> before readout (the state's Bloch vector): the native value over (1 - 2r).
  const z = await shownZ();
  z.forEach((v, i) => {
    assert.ok(Math.abs(v * (1 - 2 * hardware.readout) - expected[i]) < 1e-4, `q${i}: page ${v}, native ${expected[i]}`);
  });
  const length = await page.$$eval("#bloch figcaption", (els) => els.map((e) => Number(/\|r\| ([\d.]+)/.exec(e.textContent)[1])));
  assert.ok(
    length.every((r) => r < 1),
    `mixed states sit inside the sphere: ${length}`,
  );
  // With shots, each bar shows the range of its re-draws, around the value shown.
  await page.fill("#noise-shots", "100");
  await page.dispatchEvent("#noise-shots", "change");
  await page.waitForFunction(() =>
    [...document.querySelectorAll("#q-bars .range")].every((r) => !r.hidden && r.dataset.low !== r.dataset.high),
  );
  // The setting is in the address: a reload keeps it.
  await page.waitForFunction(() => location.hash.includes("shots=100") && location.hash.includes("noise="));
  const again = await browser.newPage();
  await again.goto(page.url());
  await again.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
  assert.deepEqual(await again.$$eval(".noise-controls input", (els) => els.map((e) => e.value)), [
    "100",
    "0.001",
    "0.01",
    "0.0003",
    "0.01",
  ]);
  await again.close();
  await page.click("#noise-off");
  await page.click("#panel-noise > summary");
});

test("a recording played under noise sets the noise panel to its setting", async () => {
  const train = fileURLToPath(new URL("../../target/release/train", import.meta.url));
  await mkdir(OUT, { recursive: true });
  const file = join(OUT, "pong-noisy.qrlrec");
  const checkpoint = join(WEB, "assets", "pong.safetensors");
  const noise = ["--noise", "0.001,0.01,0.0003,0.01", "--shots", "1000", "--max-steps", "20"];
  execFileSync(train, ["record", "--quiet", "--checkpoint", checkpoint, "--out", file, ...noise]);
  const files = [
    { name: "pong.safetensors", mimeType: "application/octet-stream", buffer: await readFile(checkpoint) },
    { name: "pong-noisy.qrlrec", mimeType: "application/octet-stream", buffer: await readFile(file) },
  ];
  await page.setInputFiles("#files", files);
  await page.waitForFunction(() => document.getElementById("status").textContent.includes("played under noise"));
  assert.match(await page.textContent("#status"), /played under noise 0\.001,0\.01,0\.0003,0\.01 with 1000 shots/);
  assert.deepEqual(await page.$$eval(".noise-controls input", (els) => els.map((e) => e.value)), [
    "1000",
    "0.001",
    "0.01",
    "0.0003",
    "0.01",
  ]);
  await page.click("#panel-noise > summary");
  await page.click("#noise-off");
  await page.click("#panel-noise > summary");
  const { header } = await nativeRecording("pong.qrlrec");
  const steps = header.sections.find((s) => s.name === "action").shape[0];
  await page.selectOption("#game", "pong");
  await page.waitForFunction(
    (steps) => new RegExp(`^pong: .*recording of ${steps} steps, episode`).test(document.getElementById("status").textContent),
    steps,
  );
});

test("at 1440x900 and 1920x1080 the screen, the Q-values, the qubits and the circuit are on one screen, replaying and live", async () => {
  for (const viewport of [
    { width: 1440, height: 900 },
    { width: 1920, height: 1080 },
  ]) {
    const view = await browser.newPage({ viewport });
    collectErrors(view, pageErrors, `${viewport.width}x${viewport.height}`);
    await view.goto(`${base}#step=300`);
    await view.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
    const assertOneScreen = async (mode) => {
      for (const id of ["panel-screen", "panel-q", "panel-qubits", "panel-circuit"]) {
        const box = await view.locator(`#${id}`).boundingBox();
        const inside = box.x >= 0 && box.y >= 0 && box.x + box.width <= viewport.width && box.y + box.height <= viewport.height;
        assert.ok(inside, `${mode}: #${id} at ${JSON.stringify(box)} is inside ${viewport.width}x${viewport.height}`);
      }
      // The whole circuit in its panel: no part of it scrolled out of view.
      const { scroll, client } = await view.$eval("#diagram", (d) => ({ scroll: d.scrollWidth, client: d.clientWidth }));
      assert.ok(scroll <= client, `${mode}: the diagram is ${scroll} px wide in a panel of ${client}`);
    };
    await assertOneScreen("replay");
    await view.screenshot({ path: join(OUT, `dashboard-${viewport.width}x${viewport.height}.png`) });
    await view.click("#live");
    await view.waitForFunction(() => Number(document.body.dataset.liveSteps) > 60, null, { timeout: 60_000 });
    await assertOneScreen("live");
    await view.screenshot({ path: join(OUT, `live-${viewport.width}x${viewport.height}.png`) });
    await view.close();
  }
});

test("the page raised no uncaught error and logged none (a screenshot of it is left in target/e2e)", async () => {
  await mkdir(OUT, { recursive: true });
  await page.screenshot({ path: join(OUT, "playground.png"), fullPage: true });
  assert.deepEqual(pageErrors, []);
});
