// The playground. JavaScript here fetches files, reads controls and draws; every number it shows
// comes from the wasm module (the trainer's own Rust code): preprocessing, the network, the
// circuit, fine-tuning. This module holds what is shown and wires the others to it.
import init, { dqnDefaults, learningRateGroups, Model, Replay } from "../pkg/qrl_wasm.js";
import { $, isOpen, panels, say } from "./dom.js";
import { fetchBytes, gunzipIfNeeded, loadNamed, readUserFiles } from "./files.js";
import { createFineTune } from "./finetune.js";
import { createLive } from "./live.js";
import { createNoise } from "./noise.js";
import { drawLiveScreen, drawObservation, drawScreen } from "./panels/frames.js";
import { boxesExtent, drawLatent } from "./panels/latent.js";
import { bindConvHover, drawConvMaps, drawQ } from "./panels/network.js";
import { drawBloch, setupDiagram } from "./panels/qubits.js";
import { bindSurfaces } from "./panels/surface.js";
import { bindTimeline, drawTimeline, drawTimelineMarker } from "./panels/timeline.js";
import { createPlayback } from "./playback.js";
import { acceptRom, isRomFile } from "./roms.js";
import { readUrl, saveUrl } from "./url.js";

const GAMES = {
  pong: { checkpoint: "assets/pong.safetensors", recording: "assets/pong.qrlrec" },
  breakout: { checkpoint: "assets/breakout.safetensors", recording: "assets/breakout.qrlrec" },
};

// What the page shows: one model and one recording.
const shown = {
  game: "pong",
  model: null, // replaced by fine-tuned snapshots
  modelBytes: null,
  replay: null,
  info: null, // replay.info, which wasm builds on every read
  recordingBytes: null, // the recording's payload, for the worker
  recordedQ: null,
  latentBoxes: [],
  latentExtent: 0,
  showAngles: null, // the circuit diagram's, for a hybrid model
  step: 0,
  frameMs: undefined,
};

let fineTune = null;
let playback = null;
let noise = null;
let live = null;

// Each action's [lowest, highest] Q over re-drawn shots of the frame just analysed, or undefined
// without shots.
function qSpread(model, actions) {
  const draws = noise.spreadDraws;
  if (!draws) return undefined;
  const q = model.qDraws(draws);
  return Array.from({ length: actions }, (_, a) => {
    let [lo, hi] = [Infinity, -Infinity];
    for (let d = 0; d < draws; d++) [lo, hi] = [Math.min(lo, q[d * actions + a]), Math.max(hi, q[d * actions + a])];
    return [lo, hi];
  });
}

// The shown model's analysis `a` of an observation (`observation()` gives it) in the panels that
// need nothing else.
function drawAnalysis(a, observation) {
  const { model } = shown;
  if (isOpen("frames")) drawObservation(observation());
  if (isOpen("conv")) drawConvMaps(model);
  if (isOpen("qubits")) drawBloch(a.bloch);
  if (isOpen("circuit")) shown.showAngles?.(model.theta(), a.latent);
  if (isOpen("latent")) drawLatent(a.latent, shown.latentBoxes, shown.latentExtent);
  return a;
}

// How long drawing a frame takes, smoothed, and which frame each panel shows, so that a reader
// (and the e2e test) can tell a skipped panel from a drawn one.
function drawn(t0, label) {
  const ms = performance.now() - t0;
  shown.frameMs = shown.frameMs === undefined ? ms : 0.9 * shown.frameMs + 0.1 * ms;
  $("timing").textContent = `${shown.frameMs.toFixed(1)} ms per frame`;
  $("timing").dataset.ms = String(ms);
  for (const d of Object.values(panels)) if (d.open) d.dataset.drawnStep = label;
}

function show(step) {
  const t0 = performance.now();
  const { replay, model } = shown;
  shown.step = step;
  const recorded = replay.recorded(step);
  // A closed panel is not drawn; opening it draws the current frame (see the toggle handler).
  if (isOpen("screen")) drawScreen(replay, recorded.screen);
  const a = drawAnalysis(model.analyzeStep(replay, step), () => replay.observation(step));
  if (isOpen("q")) drawQ(a, recorded, shown.info.action_names, fineTune.updates, qSpread(model, a.q.length));
  drawTimelineMarker(step, replay.steps);
  $("scrub").value = String(step);
  $("step-label").value = `${step} / ${replay.steps - 1}`;
  $("reward-line").textContent =
    `reward ${recorded.reward}${recorded.done ? " · episode ends" : ""}${recorded.episode_start ? " · episode starts" : ""}`;
  document.body.dataset.step = String(step);
  drawn(t0, String(step));
  remember();
  analyseAhead();
  prepareFrames(step + 1);
}

// While the page waits between frames, the model analyses the next step (at the latest
// ANALYSE_WITHIN_MS after this frame, idle or not) and the recording makes the frames of the steps
// after (as far as PREPARE_AHEAD, in idle time only), so that playing on only has to draw them.
const ANALYSE_WITHIN_MS = 8;
const PREPARE_AHEAD = 600;
let analysing = null;
let preparing = null;
function analyseAhead() {
  if (analysing !== null) cancelIdleCallback(analysing);
  analysing = requestIdleCallback(
    () => {
      analysing = null;
      shown.model.analyzeAhead(shown.replay);
    },
    { timeout: ANALYSE_WITHIN_MS },
  );
}

function prepareFrames(from) {
  if (preparing !== null) cancelIdleCallback(preparing);
  preparing = requestIdleCallback((deadline) => {
    preparing = null;
    const { replay } = shown;
    const end = Math.min(replay.steps, shown.step + 1 + PREPARE_AHEAD);
    let step = from;
    while (step < end && deadline.timeRemaining() > 1) step = replay.prepare(step, 4);
    if (step < end) prepareFrames(step);
  });
}

// A live frame: the emulator's screen, the model on the observation, and the action `choose(analysis)` takes.
function showLive(frame, choose) {
  const t0 = performance.now();
  const a = drawAnalysis(shown.model.analyze(frame.observation), () => frame.observation);
  const action = choose(a);
  if (isOpen("screen")) drawLiveScreen(frame.screen);
  if (isOpen("q")) drawQ(a, { action }, shown.info.action_names, fineTune.updates, qSpread(shown.model, a.q.length));
  const step = frame.step;
  $("reward-line").textContent = step ? `reward ${step.reward}${step.done ? " · game over" : ""}` : "live: a new game";
  drawn(t0, `live ${step?.steps ?? 0}`);
  return action;
}

// Draws the current frame again (the model or its measurement changed): the live game's, or the recording's.
function redraw() {
  if (live?.on) live.redraw();
  else show(shown.step);
}

// Installs a model and a recording together, or changes nothing and throws.
function install(modelBytes, recordingPayload) {
  const model = Model.fromCheckpoint(modelBytes);
  const replay = Replay.fromBytes(recordingPayload);
  model.checkCompatible(replay);
  fineTune.stop();
  shown.model?.free();
  shown.replay?.free();
  const info = replay.info;
  // A recording played on a noisy circuit is shown under that circuit.
  if (info.measurement) noise.showMeasurement(info.measurement);
  noise.applyTo(model);
  const latentBoxes = replay.latentBoxes();
  Object.assign(shown, {
    model,
    modelBytes,
    replay,
    info,
    recordingBytes: recordingPayload,
    recordedQ: replay.recordedQ(),
    latentBoxes,
    latentExtent: boxesExtent(latentBoxes),
    game: model.info.game,
    showAngles: setupDiagram(model.info.model),
  });
  const kind = model.info.model.kind;
  panels.latent.querySelector("summary").textContent =
    kind === "hybrid"
      ? "Latent features (the circuit's input angles)"
      : kind === "classical"
        ? "Latent features (the bottleneck's outputs)"
        : "Latent features (none: this model has no bottleneck)";
  fineTune.reset(model.groups);
  $("game").value = shown.game in GAMES ? shown.game : "pong";
  $("scrub").max = String(replay.steps - 1);
  drawTimeline(shown.recordedQ, shown.info.action_names.length, replay.steps);
  show(Math.min(shown.step, replay.steps - 1));
}

function describe() {
  const info = shown.model.info;
  const episodes = shown.info.episodes.map((e) => e.return).join(", ");
  const played = shown.info.measurement;
  const under = played
    ? `, played under noise ${Object.values(played.noise).join(",")}${played.shots ? ` with ${played.shots} shots` : ""} (the noise panel is set to it)`
    : "";
  say(
    `${info.game}: ${info.model.kind} model (n=${info.model.qubits}, L=${info.model.layers}, ${shown.model.parameterCount.toLocaleString()} parameters) trained ${info.step.toLocaleString()} steps; recording of ${shown.replay.steps} steps${under}, episode returns ${episodes}.`,
  );
}

async function loadGame(game, step = 0) {
  say(`Loading ${game}…`);
  const files = GAMES[game];
  const [checkpoint, recording] = await Promise.all([fetchBytes(files.checkpoint), fetchBytes(files.recording)]);
  shown.step = step;
  install(checkpoint, await gunzipIfNeeded(recording, files.recording));
  describe();
  await live?.restart();
}

// A user's checkpoint and/or recording, each checked (and against the other) before anything is
// replaced, so that a bad file leaves the current state.
async function openFiles(files) {
  const roms = files.filter((f) => isRomFile(f.name));
  for (const rom of roms) {
    try {
      const game = await acceptRom(new Uint8Array(await rom.arrayBuffer()));
      say(`${rom.name} is the ${game} ROM ALE plays: kept in this browser for live play.`);
      if (game !== shown.game) await loadGame(game);
    } catch (err) {
      say(`${rom.name} is not used: ${err.message}`, true);
    }
  }
  files = files.filter((f) => !isRomFile(f.name));
  if (files.length === 0) return;
  try {
    const found = await readUserFiles(files);
    const checkpoint = found.checkpoint ?? { name: "the current checkpoint", bytes: shown.modelBytes };
    const recording = found.recording ?? { name: "the current recording", bytes: shown.recordingBytes };
    const model = loadNamed(checkpoint.name, () => Model.fromCheckpoint(checkpoint.bytes));
    try {
      const replay = loadNamed(recording.name, () => Replay.fromBytes(recording.bytes));
      try {
        model.checkCompatible(replay);
      } finally {
        replay.free();
      }
    } finally {
      model.free();
    }
    fineTune.end();
    shown.step = 0;
    install(checkpoint.bytes, recording.bytes);
    describe();
  } catch (err) {
    say(`Not loaded: ${err.message}. The current model and recording are unchanged.`, true);
  }
}

// A snapshot from fine-tuning becomes the shown model; false if it cannot be loaded.
function showFineTuned(bytes) {
  try {
    const model = Model.fromCheckpoint(bytes);
    noise.applyTo(model);
    shown.model.free();
    Object.assign(shown, { model, modelBytes: bytes });
    redraw();
    return true;
  } catch (err) {
    $("ft-status").textContent = `the fine-tuned model could not be loaded: ${err.message}`;
    return false;
  }
}

function download() {
  const url = URL.createObjectURL(new Blob([shown.modelBytes], { type: "application/octet-stream" }));
  const link = Object.assign(document.createElement("a"), { href: url, download: `${shown.game}-finetuned.safetensors` });
  link.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
}

function remember() {
  saveUrl((params) => {
    params.set("game", shown.game);
    params.set("step", String(shown.step));
    params.set("speed", String(playback.speed));
    params.set("open", Object.keys(panels).filter(isOpen).join(","));
    fineTune.saveTo(params);
    noise.saveTo(params);
  });
}

// Restores the panels and settings from the URL; returns the game and step it names.
function restore() {
  const params = readUrl();
  const open = params.get("open");
  if (open !== null) {
    const ids = new Set(open.split(","));
    for (const [name, d] of Object.entries(panels)) d.open = ids.has(name);
  }
  fineTune.restoreFrom(params);
  noise.restoreFrom(params);
  if (params.has("speed")) playback.speed = Number(params.get("speed")) || 1;
  return { game: params.get("game") in GAMES ? params.get("game") : "pong", step: Math.max(0, Number(params.get("step")) || 0) };
}

function bindFiles() {
  $("files").addEventListener("change", (e) => {
    openFiles([...e.target.files]);
    e.target.value = "";
  });
  const drop = $("drop");
  window.addEventListener("dragover", (e) => {
    e.preventDefault();
    drop.hidden = false;
  });
  window.addEventListener("dragleave", (e) => {
    if (e.relatedTarget === null) drop.hidden = true;
  });
  window.addEventListener("drop", (e) => {
    e.preventDefault();
    drop.hidden = true;
    openFiles([...e.dataTransfer.files]);
  });
}

async function main() {
  await init();
  fineTune = createFineTune({
    groups: learningRateGroups(),
    defaults: dqnDefaults(),
    source: () => ({ ...shown, measurement: noise.settings() }),
    onModel: showFineTuned,
    onChange: remember,
  });
  noise = createNoise({
    onChange: () => {
      if (!shown.model) return;
      noise.applyTo(shown.model);
      redraw();
    },
  });
  playback = createPlayback({ steps: () => shown.replay.steps, step: () => shown.step, go: show, onSpeed: remember });
  live = createLive({ game: () => shown.game, draw: showLive, onChange: remember });
  bindTimeline(() => shown.replay.steps, show);
  bindConvHover();
  bindSurfaces(() => ({ ...shown }));
  bindFiles();
  $("ft-download").addEventListener("click", download);
  $("game").addEventListener("change", (e) =>
    loadGame(e.target.value).catch((err) => say(`Could not load ${e.target.value}: ${err.message}`, true)),
  );
  for (const d of Object.values(panels)) {
    d.addEventListener("toggle", () => {
      remember();
      if (d.open && shown.replay) redraw();
    });
  }
  const { game, step } = restore();
  await loadGame(game, step);
  document.body.dataset.ready = "true";
}

main().catch((err) => say(`The playground could not start: ${err.message ?? err}`, true));
