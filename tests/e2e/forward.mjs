// The page's forward pass alone, in Node: the bundled Pong model on one observation of its recording,
// `FRAMES` times through the same wasm module the page loads (after scripts/build-web), then the conv
// panel's maps of it and the preprocessing of one new frame. Prints each median in ms as a JSON line;
// as a whole process it is what a comparison of two builds times, the two run in turn
// (`node tests/e2e/forward.mjs DIR` runs DIR's web/pkg).
import { readFileSync } from "node:fs";
import { gunzipSync } from "node:zlib";

const FRAMES = 3000;
const root = process.argv[2] ?? new URL("../..", import.meta.url).pathname;
const wasm = await import(`${root}/web/pkg/qrl_wasm.js`);
await wasm.default({ module_or_path: readFileSync(`${root}/web/pkg/qrl_wasm_bg.wasm`) });
const model = wasm.Model.fromCheckpoint(readFileSync(`${root}/web/assets/pong.safetensors`));
const replay = wasm.Replay.fromBytes(gunzipSync(readFileSync(`${root}/web/assets/pong.qrlrec`)));
const observation = replay.observation(10);

// The median of `runs` calls of `f(i)`, in ms, as a JSON line.
function timed(name, runs, f) {
  const times = [];
  for (let i = 0; i < runs; i++) {
    const t0 = performance.now();
    f(i);
    times.push(performance.now() - t0);
  }
  times.sort((a, b) => a - b);
  console.log(JSON.stringify({ name, runs, median_ms: +times[runs >> 1].toFixed(3) }));
}

timed("wasm_forward", FRAMES, () => model.forward(observation));
timed("wasm_conv_maps", FRAMES, () => model.convMaps());
// Each step's observation made anew (a fresh recording: its frames are kept once made), as a replay
// playing forward makes one new frame a step.
const fresh = wasm.Replay.fromBytes(gunzipSync(readFileSync(`${root}/web/assets/pong.qrlrec`)));
timed("wasm_observation", Math.min(FRAMES, fresh.steps), (i) => fresh.observation(i));
