// The page's per-frame path, measured: the bundled Pong replay stepped frame by frame in headless
// Chromium, one step per animation frame as playback does, timing the page's own `show` (raw
// screen, preprocessing, the forward pass, every panel); and live play at real time with every
// panel open, as the share of one core its two threads compute (the emulator worker's steps and the
// page's frames, as each times itself); and the forward pass alone, back to back and once a frame.
// Prints JSON lines like `train bench`.
// Run with nothing else busy: `node tests/e2e/bench.mjs` (after scripts/build-web); with
// `--profile` it also prints where the time goes (the functions with the most self time). With
// `--vs DIR/web` (another checkout's built page) it replays both in turn, 30 frames at a time, and
// prints the ratio of their per-frame medians pair by pair, which the machine's drift leaves
// meaningful (as whole commands run in turn are compared), and nothing else (no profile, no live play).
import { resolve } from "node:path";
import { launchChromium, openPlayground, serveWeb } from "./harness.mjs";

const FRAMES = 300;
const LIVE_SECONDS = 20;
const PROFILE = process.argv.includes("--profile");
const VS = process.argv.includes("--vs") ? resolve(process.argv[process.argv.indexOf("--vs") + 1]) : null;
const BLOCK = 30;

// Self time per function from a CDP CPU profile, largest first.
function selfTimes(profile, top = 20) {
  const nodes = new Map(profile.nodes.map((n) => [n.id, n]));
  const total = profile.timeDeltas.reduce((a, b) => a + b, 0);
  const byName = new Map();
  profile.samples.forEach((id, i) => {
    const { functionName, url } = nodes.get(id).callFrame;
    const name = `${functionName || "(anonymous)"} ${url.split("/").pop()}`.trim();
    byName.set(name, (byName.get(name) ?? 0) + profile.timeDeltas[i]);
  });
  return [...byName]
    .sort((a, b) => b[1] - a[1])
    .slice(0, top)
    .map(([name, t]) => ({ name, percent: +((100 * t) / total).toFixed(1) }));
}

// The page's own time for each of `frames` frames, scrubbing from step `from`, one per animation frame.
function replayFrames(page, frames, from) {
  return page.evaluate(
    async ([frames, from]) => {
      const scrub = document.getElementById("scrub");
      const timing = document.getElementById("timing");
      const steps = Number(scrub.max) + 1;
      const times = [];
      for (let i = from; i < from + frames; i++) {
        await new Promise(requestAnimationFrame);
        scrub.value = String(i % steps);
        scrub.dispatchEvent(new Event("input"));
        times.push(Number(timing.dataset.ms));
      }
      return times;
    },
    [frames, from],
  );
}

// The bundled model's forward pass alone in the page, run back to back and run once per animation
// frame as the replay runs it: on a virtual machine the second can take twice the first, the
// processor slowing down between frames, which no change to the page's code moves.
function forwardTimes(page, game, runs) {
  return page.evaluate(
    async ([game, runs]) => {
      const { Model } = await import("./pkg/qrl_wasm.js");
      const model = Model.fromCheckpoint(new Uint8Array(await (await fetch(`assets/${game}.safetensors`)).arrayBuffer()));
      const observation = Uint8Array.from({ length: 84 * 84 * 4 }, (_, i) => (i * 7) % 256);
      const timed = () => {
        const t0 = performance.now();
        model.forward(observation);
        return performance.now() - t0;
      };
      const [loop, perFrame] = [[], []];
      for (let i = 0; i < runs; i++) loop.push(timed());
      for (let i = 0; i < runs; i++) {
        await new Promise(requestAnimationFrame);
        perFrame.push(timed());
      }
      model.free();
      return { loop, perFrame };
    },
    [game, runs],
  );
}

// Opens the playground and makes sure its timer is the fine one (see harness.mjs's ISOLATED).
async function openIsolated(browser, base, hash) {
  const page = await openPlayground(browser, base, hash);
  if (!(await page.evaluate(() => crossOriginIsolated)))
    throw new Error(`${base} is not cross-origin isolated: its timer is 0.1 ms coarse`);
  return page;
}

const sortedOf = (values) => [...values].sort((a, b) => a - b);
const quantile = (sorted, p) => sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))];
const median = (values) => quantile(sortedOf(values), 0.5);

function frameLine(game, times, build) {
  const sorted = sortedOf(times);
  const mean = sorted.reduce((s, v) => s + v, 0) / sorted.length;
  return JSON.stringify({
    name: "page_frame",
    game,
    ...(build ? { build } : {}),
    frames: sorted.length,
    mean_ms: +mean.toFixed(3),
    median_ms: +quantile(sorted, 0.5).toFixed(3),
    p90_ms: +quantile(sorted, 0.9).toFixed(3),
  });
}

const server = await serveWeb(undefined, { isolated: true });
const other = VS ? await serveWeb(VS, { isolated: true }) : null;
const browser = await launchChromium();
try {
  for (const game of ["pong", "breakout"]) {
    const page = await openIsolated(browser, server.base, `#game=${game}`);
    if (other) {
      // Both pages warm up, then take turns; the first of each pair alternates too.
      const vs = await openIsolated(browser, other.base, `#game=${game}`);
      await replayFrames(page, 20, 0);
      await replayFrames(vs, 20, 0);
      const [mine, theirs, ratios] = [[], [], []];
      for (let block = 0; block < FRAMES / BLOCK; block++) {
        const from = 20 + block * BLOCK;
        const order = block % 2 ? [vs, page] : [page, vs];
        const [first, second] = [await replayFrames(order[0], BLOCK, from), await replayFrames(order[1], BLOCK, from)];
        const [a, b] = block % 2 ? [second, first] : [first, second];
        mine.push(...a);
        theirs.push(...b);
        ratios.push(median(a) / median(b));
      }
      console.log(frameLine(game, mine, "this"));
      console.log(frameLine(game, theirs, VS));
      const sorted = sortedOf(ratios);
      console.log(
        JSON.stringify({
          name: "page_frame_ratio",
          game,
          pairs: ratios.length,
          median: +quantile(sorted, 0.5).toFixed(3),
          min: +sorted[0].toFixed(3),
          max: +sorted[sorted.length - 1].toFixed(3),
        }),
      );
      await vs.close();
      await page.close();
      continue;
    }
    const cdp = PROFILE ? await page.context().newCDPSession(page) : null;
    if (cdp) {
      await cdp.send("Profiler.enable");
      await cdp.send("Profiler.setSamplingInterval", { interval: 100 });
      await cdp.send("Profiler.start");
    }
    const ms = await replayFrames(page, FRAMES, 0);
    console.log(frameLine(game, ms.slice(20)));
    const forward = await forwardTimes(page, game, FRAMES);
    const mean = (values) => +(values.reduce((s, v) => s + v, 0) / values.length).toFixed(3);
    console.log(
      JSON.stringify({
        name: "page_forward",
        game,
        runs: FRAMES,
        back_to_back_mean_ms: mean(forward.loop),
        once_a_frame_mean_ms: mean(forward.perFrame),
      }),
    );
    if (cdp) {
      const { profile } = await cdp.send("Profiler.stop");
      for (const entry of selfTimes(profile)) console.log(JSON.stringify({ name: "page_profile", game, ...entry }));
    }
    await page.close();
  }
  // Live play, for this build alone.
  for (const game of other ? [] : ["pong", "breakout"]) {
    const page = await openIsolated(browser, server.base, `#game=${game}`);
    await page.evaluate(() => {
      for (const d of document.querySelectorAll("details.panel")) d.open = true;
    });
    await page.click("#live");
    await page.waitForFunction(() => Number(document.body.dataset.liveSteps) > 30, null, { timeout: 60_000 });
    const sample = () =>
      page.evaluate(() => ({
        wall: performance.now(),
        steps: Number(document.body.dataset.liveSteps),
        ...JSON.parse(document.body.dataset.liveBusyMs),
      }));
    const first = await sample();
    await new Promise((resolve) => setTimeout(resolve, LIVE_SECONDS * 1000));
    const last = await sample();
    const wall = last.wall - first.wall;
    console.log(
      JSON.stringify({
        name: "live_real_time",
        game,
        steps_per_s: +((1000 * (last.steps - first.steps)) / wall).toFixed(2),
        worker_core_share: +((last.worker - first.worker) / wall).toFixed(3),
        page_core_share: +((last.page - first.page) / wall).toFixed(3),
        core_share: +((last.worker - first.worker + last.page - first.page) / wall).toFixed(3),
      }),
    );
    await page.close();
  }
} finally {
  await browser.close();
  server.close();
  other?.close();
}
