// The page's forward pass alone, in Node: the bundled Pong model on one observation of its recording,
// `FRAMES` times through the same wasm module the page loads (after scripts/build-web). Prints the
// median in ms as a JSON line; as a whole process it is what `farm-bench --vs` compares between two
// builds (`node tests/e2e/forward.mjs DIR` runs DIR's web/pkg).
import { readFileSync } from "node:fs";
import { gunzipSync } from "node:zlib";

const FRAMES = 3000;
const root = process.argv[2] ?? new URL("../..", import.meta.url).pathname;
const wasm = await import(`${root}/web/pkg/qrl_wasm.js`);
await wasm.default({ module_or_path: readFileSync(`${root}/web/pkg/qrl_wasm_bg.wasm`) });
const model = wasm.Model.fromCheckpoint(readFileSync(`${root}/web/assets/pong.safetensors`));
const replay = wasm.Replay.fromBytes(gunzipSync(readFileSync(`${root}/web/assets/pong.qrlrec`)));
const observation = replay.observation(10);
const times = [];
for (let i = 0; i < FRAMES; i++) {
  const t0 = performance.now();
  model.forward(observation);
  times.push(performance.now() - t0);
}
times.sort((a, b) => a - b);
console.log(JSON.stringify({ name: "wasm_forward", frames: FRAMES, median_ms: +times[FRAMES >> 1].toFixed(3) }));
