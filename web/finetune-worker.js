// Fine-tuning off the main thread: the trainer's own DQN update (wasm) on a recording's
// transitions. Messages in: start {checkpoint, recording, settings, measurement}, stop, resume, rates {rates};
// `measurement` is how the circuit is read (the noise panel's setting), as in training.
// Messages out: progress {updates, loss, mean_max_q, active_features}, checkpoint {bytes, final}, error {message};
// `final` marks the checkpoint sent after a stop, the last one until the next resume.
import init, { FineTuner, Model, Replay } from "./pkg/qrl_wasm.js";

const UPDATES_PER_MESSAGE = 2;
const CHECKPOINT_EVERY_MS = 1000;

let tuner = null;
let running = false;
let lastCheckpoint = 0;

function fail(err) {
  running = false;
  postMessage({ type: "error", message: `fine-tuning stopped: ${err.message ?? err}` });
}

function sendCheckpoint(final) {
  const bytes = tuner.checkpoint();
  postMessage({ type: "checkpoint", bytes, final }, [bytes.buffer]);
  lastCheckpoint = performance.now();
}

async function loop() {
  while (running) {
    try {
      postMessage({ type: "progress", ...tuner.step(UPDATES_PER_MESSAGE) });
      if (performance.now() - lastCheckpoint > CHECKPOINT_EVERY_MS) sendCheckpoint(false);
    } catch (err) {
      fail(err);
      return;
    }
    await new Promise((resolve) => setTimeout(resolve, 0)); // let stop and rates messages in
  }
  if (tuner) sendCheckpoint(true);
}

self.onmessage = async ({ data }) => {
  try {
    if (data.type === "start") {
      await init();
      const model = Model.fromCheckpoint(data.checkpoint);
      model.setMeasurement(data.measurement ?? {});
      const replay = Replay.fromBytes(data.recording);
      tuner = new FineTuner(model, replay, data.settings);
      model.free();
      replay.free();
      running = true;
      lastCheckpoint = performance.now();
      loop();
    } else if (data.type === "resume" && tuner && !running) {
      running = true;
      loop();
    } else if (data.type === "stop") {
      running = false;
    } else if (data.type === "rates" && tuner) {
      tuner.setRates(data.rates);
    }
  } catch (err) {
    fail(err);
  }
};
