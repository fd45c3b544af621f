// The page's per-frame path, measured: the bundled Pong replay stepped frame by frame in headless
// Chromium, one step per animation frame as playback does, timing the page's own `show` (raw
// screen, preprocessing, the forward pass, every panel); and live play at real time with every
// panel open, as the share of one core its two threads compute (the emulator worker's steps and the
// page's frames, as each times itself). Prints JSON lines like `train bench`.
// Run with nothing else busy: `node tests/e2e/bench.mjs` (after scripts/build-web); with
// `--profile` it also prints where the time goes (the functions with the most self time).
import { launchChromium, openPlayground, serveWeb } from "./harness.mjs";

const FRAMES = 300;
const LIVE_SECONDS = 20;
const PROFILE = process.argv.includes("--profile");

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
const server = await serveWeb();
const browser = await launchChromium();
try {
  for (const game of ["pong", "breakout"]) {
    const page = await openPlayground(browser, server.base, `#game=${game}`);
    const cdp = PROFILE ? await page.context().newCDPSession(page) : null;
    if (cdp) {
      await cdp.send("Profiler.enable");
      await cdp.send("Profiler.setSamplingInterval", { interval: 100 });
      await cdp.send("Profiler.start");
    }
    const ms = await page.evaluate(async (frames) => {
      const scrub = document.getElementById("scrub");
      const timing = document.getElementById("timing");
      const steps = Number(scrub.max) + 1;
      const times = [];
      for (let i = 0; i < frames; i++) {
        await new Promise(requestAnimationFrame);
        scrub.value = String(i % steps);
        scrub.dispatchEvent(new Event("input"));
        times.push(Number(timing.dataset.ms));
      }
      return times;
    }, FRAMES);
    const sorted = [...ms.slice(20)].sort((a, b) => a - b);
    const at = (p) => sorted[Math.min(sorted.length - 1, Math.floor(p * sorted.length))];
    const mean = sorted.reduce((s, v) => s + v, 0) / sorted.length;
    console.log(
      JSON.stringify({
        name: "page_frame",
        game,
        frames: sorted.length,
        mean_ms: +mean.toFixed(3),
        median_ms: +at(0.5).toFixed(3),
        p90_ms: +at(0.9).toFixed(3),
      }),
    );
    if (cdp) {
      const { profile } = await cdp.send("Profiler.stop");
      for (const entry of selfTimes(profile)) console.log(JSON.stringify({ name: "page_profile", game, ...entry }));
    }
    await page.close();
  }
  for (const game of ["pong", "breakout"]) {
    const page = await openPlayground(browser, server.base, `#game=${game}`);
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
}
