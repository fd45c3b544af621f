// The playground. JavaScript here fetches files, reads controls and draws; every number it shows
// comes from the wasm module (the trainer's own Rust code): preprocessing, the network, the
// circuit, fine-tuning (in finetune-worker.js).
import init, { Circuit, FeatureMean, Model, Replay, learningRateGroups } from "./pkg/qrl_wasm.js";
import { drawDiagram } from "./diagram.js";

const GAMES = {
  pong: { checkpoint: "assets/pong.safetensors", recording: "assets/pong.qrlrec" },
  breakout: { checkpoint: "assets/breakout.safetensors", recording: "assets/breakout.qrlrec" },
};
let GROUPS = []; // the trainer's learning-rate groups, from the wasm module once it is loaded
const MAX_FILE_BYTES = 64 * 1024 * 1024;
const MAX_UNPACKED_BYTES = 256 * 1024 * 1024;
const mib = (bytes) => `${Math.ceil(bytes / 2 ** 20)} MiB`;
const STEPS_PER_SECOND = 15; // 1× speed: the agent acts every 4 frames of a 60 Hz console
const ACTION_COLOURS = ["#7a869a", "#2b7bd6", "#d6552b"];
const SURFACE_SLICE = 256; // steps averaged between two repaints of the progress

const $ = (id) => document.getElementById(id);
const status = $("status");

const state = {
  game: "pong",
  model: null, // the model the panels show (replaced by fine-tuned snapshots)
  modelBytes: null, // its checkpoint bytes
  replay: null,
  replayInfo: null,
  recordingBytes: null, // the recording's payload, for the worker
  recordedQ: null,
  step: 0,
  playing: false,
  speed: 1,
  circuitAngles: null,
  episodeMean: null, // mean conv features of the current episode, for the Q-surface
  latentBoxes: null, // each latent feature's box over the recording
  latentExtent: 0,
  finetune: { worker: null, running: false, losses: [], meanQ: [], started: 0, updates: 0 },
};

function say(text, isError = false) {
  status.textContent = text;
  status.classList.toggle("error", isError);
}

// ---- loading -------------------------------------------------------------------------------

// Unpacks gzip (recordings ship compressed) while counting, so that a small file that unpacks to
// gigabytes is refused before it takes the tab's memory.
async function gunzipIfNeeded(bytes, name) {
  if (bytes[0] !== 0x1f || bytes[1] !== 0x8b) return bytes;
  const reader = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip")).getReader();
  const chunks = [];
  let length = 0;
  for (;;) {
    let chunk;
    try {
      chunk = await reader.read();
    } catch {
      throw new Error(`${name} looks gzip-compressed but does not decompress (truncated?)`);
    }
    if (chunk.done) break;
    length += chunk.value.length;
    if (length > MAX_UNPACKED_BYTES) {
      reader.cancel();
      throw new Error(`${name} unpacks to more than ${mib(MAX_UNPACKED_BYTES)}; the page takes files up to ${mib(MAX_UNPACKED_BYTES)} unpacked`);
    }
    chunks.push(chunk.value);
  }
  const unpacked = new Uint8Array(length);
  let at = 0;
  for (const chunk of chunks) {
    unpacked.set(chunk, at);
    at += chunk.length;
  }
  return unpacked;
}

async function fetchBytes(url) {
  const response = await fetch(url);
  if (!response.ok) throw new Error(`${url}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

// Installs a model and a recording together, or changes nothing and throws.
function install(modelBytes, recordingPayload) {
  const model = Model.fromCheckpoint(modelBytes);
  const replay = Replay.fromBytes(recordingPayload);
  model.checkCompatible(replay);
  stopFinetune();
  state.model?.free();
  state.replay?.free();
  // replay.info is built in wasm on every read: keep it.
  Object.assign(state, {
    model,
    modelBytes,
    replay,
    replayInfo: replay.info,
    recordingBytes: recordingPayload,
    recordedQ: replay.recordedQ(),
    latentBoxes: replay.latentBoxes(),
    episodeMean: null,
  });
  // The largest recorded |feature|: the latent chart's scale for the whole recording.
  state.latentExtent = 0;
  for (const b of state.latentBoxes) if (b) for (const v of [b.whisker_low, b.whisker_high, ...b.outliers]) state.latentExtent = Math.max(state.latentExtent, Math.abs(v));
  const kind = model.info.model.kind;
  panels.latent.querySelector("summary").textContent =
    kind === "hybrid" ? "Latent features (the circuit's input angles)" : kind === "classical" ? "Latent features (the bottleneck's outputs)" : "Latent features (none: this model has no bottleneck)";
  // Fine-tuning offers the groups this model has (a classical model has `hidden`, not `pqc`).
  const present = new Set(model.groups);
  for (const g of GROUPS) {
    const [on, rate] = [$(`ft-on-${g}`), $(`ft-lr-${g}`)];
    on.disabled = rate.disabled = !present.has(g);
    if (on.disabled) on.checked = false;
    on.parentElement.title = on.disabled ? `this model has no ${g} layer` : "";
  }
  state.game = model.info.game;
  $("game").value = state.game in GAMES ? state.game : "pong";
  $("scrub").max = String(replay.steps - 1);
  setupCircuit();
  drawTimeline();
  resetCharts();
  show(Math.min(state.step, replay.steps - 1));
}

async function loadGame(game, step = 0) {
  say(`Loading ${game}…`);
  const files = GAMES[game];
  const [checkpoint, recording] = await Promise.all([fetchBytes(files.checkpoint), fetchBytes(files.recording)]);
  state.step = step;
  install(checkpoint, await gunzipIfNeeded(recording, files.recording));
  describe();
}

function describe() {
  const info = state.model.info;
  const r = state.replayInfo;
  const episodes = r.episodes.map((e) => e.return).join(", ");
  say(`${info.game}: ${info.model.kind} model (n=${info.model.qubits}, L=${info.model.layers}, ${state.model.parameterCount.toLocaleString()} parameters) trained ${info.step.toLocaleString()} steps; recording of ${state.replay.steps} steps, episode returns ${episodes}.`);
}

// ---- one frame -------------------------------------------------------------------------------

const screenCtx = $("screen").getContext("2d");
const panels = Object.fromEntries([...document.querySelectorAll("details.panel")].map((d) => [d.id.replace("panel-", ""), d]));
const isOpen = (panel) => panels[panel].open;
const obsCtx = [...document.querySelectorAll("canvas.obs")].map((c) => c.getContext("2d"));
const obsImages = obsCtx.map(() => new ImageData(84, 84));

function show(step) {
  const t0 = performance.now();
  const { replay, model } = state;
  state.step = step;
  const recorded = replay.recorded(step);
  // A closed panel is not drawn; opening it draws the current frame (see the toggle handler).
  if (isOpen("screen")) {
    const rgba = replay.screenRgba(recorded.screen);
    screenCtx.putImageData(new ImageData(new Uint8ClampedArray(rgba.buffer, rgba.byteOffset, rgba.length), 160, 210), 0, 0);
  }
  const observation = replay.observation(step);
  if (isOpen("frames")) drawObservation(observation);
  const a = model.analyze(observation);
  if (isOpen("conv")) drawConvMaps(model.convMaps());
  if (isOpen("q")) drawQ(a, recorded);
  if (isOpen("qubits")) drawBloch(a.bloch);
  if (isOpen("circuit")) state.circuitAngles?.(model.theta(), a.latent);
  if (isOpen("latent")) drawLatent(a.latent);
  drawTimelineMarker();
  $("scrub").value = String(step);
  $("step-label").value = `${step} / ${replay.steps - 1}`;
  $("reward-line").textContent = `reward ${recorded.reward}${recorded.done ? " · episode ends" : ""}${recorded.episode_start ? " · episode starts" : ""}`;
  const ms = performance.now() - t0;
  state.frameMs = state.frameMs === undefined ? ms : 0.9 * state.frameMs + 0.1 * ms;
  $("timing").textContent = `${state.frameMs.toFixed(1)} ms per frame`;
  $("timing").dataset.ms = String(ms);
  document.body.dataset.step = String(step);
  // Which frame each panel shows, so a reader (and the e2e test) can tell a skipped panel from a drawn one.
  for (const d of Object.values(panels)) if (d.open) d.dataset.drawnStep = String(step);
  saveUrl();
}

function drawObservation(observation) {
  for (let k = 0; k < 4; k++) {
    const img = obsImages[k];
    const data = img.data;
    for (let p = 0; p < 84 * 84; p++) {
      const v = observation[p * 4 + k];
      data[4 * p] = data[4 * p + 1] = data[4 * p + 2] = v;
      data[4 * p + 3] = 255;
    }
    obsCtx[k].putImageData(img, 0, 0);
  }
}

// Each layer's maps as a grid of tiles, 8 to a row, one pixel apart.
const convViews = new Map([...document.querySelectorAll("canvas.conv")].map((c) => [c.dataset.layer, { canvas: c, ctx: c.getContext("2d"), image: null }]));
const CONV_COLUMNS = 8;
const CONV_GAP = [216, 221, 230]; // the colour between tiles

function drawConvMaps(maps) {
  for (const { name, height, width, channels, values, max, active, channel_max } of maps) {
    const view = convViews.get(name);
    if (!view) continue;
    Object.assign(view, { name, height, width, channels, channelMax: channel_max });
    const rows = Math.ceil(channels / CONV_COLUMNS);
    const [w, h] = [CONV_COLUMNS * (width + 1) - 1, rows * (height + 1) - 1];
    if (view.image?.width !== w || view.image?.height !== h) {
      view.canvas.width = w;
      view.canvas.height = h;
      view.image = new ImageData(w, h);
      const data = view.image.data;
      for (let p = 0; p < w * h; p++) data.set([...CONV_GAP, 255], 4 * p);
    }
    const data = view.image.data;
    // The square root lifts the many weak values out of the black that a few strong ones would leave them in.
    const scale = max > 0 ? 1 / max : 0;
    for (let c = 0; c < channels; c++) {
      const left = (c % CONV_COLUMNS) * (width + 1);
      const top = Math.floor(c / CONV_COLUMNS) * (height + 1);
      for (let y = 0; y < height; y++) {
        for (let x = 0; x < width; x++) {
          const v = 255 * Math.sqrt(values[(y * width + x) * channels + c] * scale);
          const p = 4 * ((top + y) * w + left + x);
          data[p] = data[p + 1] = data[p + 2] = v;
        }
      }
    }
    view.ctx.putImageData(view.image, 0, 0);
    const caption = `${name}: ${channels} maps of ${height}×${width} · ${(100 * active).toFixed(0)}% above zero · largest ${max.toPrecision(3)}`;
    const figcaption = view.canvas.nextElementSibling;
    if (figcaption.textContent !== caption) figcaption.textContent = caption;
  }
}

// Pointing at a tile names its map and its largest value on this frame.
for (const view of convViews.values()) {
  view.canvas.addEventListener("mousemove", (e) => {
    if (!view.channelMax) return;
    const rect = view.canvas.getBoundingClientRect();
    const x = ((e.clientX - rect.left) / rect.width) * view.canvas.width;
    const y = ((e.clientY - rect.top) / rect.height) * view.canvas.height;
    const c = Math.floor(y / (view.height + 1)) * CONV_COLUMNS + Math.floor(x / (view.width + 1));
    view.canvas.title = c < view.channels ? `${view.name} map ${c}: largest ${view.channelMax[c].toPrecision(3)} on this frame${view.channelMax[c] > 0 ? "" : " (dead here)"}` : "";
  });
}

function drawQ(analysis, recorded) {
  const names = state.replayInfo.action_names;
  const container = $("q-bars");
  const q = analysis.q;
  if (container.children.length !== q.length) {
    container.replaceChildren(...q.map((_, a) => {
      const row = document.createElement("div");
      row.className = "qrow";
      const label = document.createElement("span");
      const bar = document.createElement("div");
      bar.className = "bar";
      const fill = document.createElement("span");
      fill.style.background = ACTION_COLOURS[a % ACTION_COLOURS.length];
      bar.append(fill);
      const number = document.createElement("output");
      number.className = "q-value";
      number.dataset.action = String(a);
      const tags = document.createElement("span");
      tags.className = "tags";
      row.append(label, bar, number, tags);
      return row;
    }));
  }
  const scale = Math.max(...q.map(Math.abs), ...recorded.q.map(Math.abs), 1e-6);
  q.forEach((value, a) => {
    const [label, bar, number, tags] = container.children[a].children;
    if (label.textContent !== names[a]) label.textContent = names[a];
    bar.firstChild.style.left = `${50 + Math.min(0, value / scale) * 50}%`;
    bar.firstChild.style.width = `${(Math.abs(value) / scale) * 50}%`;
    number.value = value.toFixed(5);
    tags.textContent = [a === analysis.greedy ? "greedy" : "", a === recorded.action ? "taken" : ""].filter(Boolean).join(" · ");
  });
  const diff = Math.max(...q.map((v, a) => Math.abs(v - recorded.q[a])));
  container.dataset.maxDiff = String(diff);
  $("q-parity").textContent = state.finetune.updates > 0
    ? `fine-tuned model (${state.finetune.updates} updates); the native model recorded ${recorded.q.map((v) => v.toFixed(4)).join(", ")}`
    : `the native trainer recorded ${recorded.q.map((v) => v.toFixed(5)).join(", ")}: largest difference ${diff.toExponential(1)}`;
}

// A Bloch sphere in a simple oblique projection: x to the right, z up, y receding. The sphere is
// drawn once into `blochSphere`; a frame draws only the state's arrow over it.
const BLOCH = { size: 120, c: 60, r: 48 };
const blochSphere = (() => {
  const { size, c, r } = BLOCH;
  const canvas = Object.assign(document.createElement("canvas"), { width: size, height: size });
  const ctx = canvas.getContext("2d");
  ctx.strokeStyle = "#c5cbd6";
  ctx.beginPath(); ctx.arc(c, c, r, 0, 2 * Math.PI); ctx.stroke();
  ctx.beginPath(); ctx.ellipse(c, c, r, r * 0.35, 0, 0, 2 * Math.PI); ctx.stroke();
  ctx.strokeStyle = "#e3e6ec";
  ctx.beginPath(); ctx.moveTo(c, c - r); ctx.lineTo(c, c + r); ctx.stroke();
  ctx.fillStyle = "#5c6475"; ctx.font = "10px sans-serif"; ctx.fillText("|0⟩", c + 4, c - r + 10); ctx.fillText("|1⟩", c + 4, c + r - 2);
  return canvas;
})();

function drawBloch(bloch) {
  const container = $("bloch");
  const { size, c, r } = BLOCH;
  if (container.children.length !== bloch.length) {
    container.replaceChildren(...bloch.map(() => {
      const figure = document.createElement("figure");
      const canvas = Object.assign(document.createElement("canvas"), { width: size, height: size });
      const ctx = canvas.getContext("2d");
      ctx.strokeStyle = ctx.fillStyle = "#2b7bd6";
      figure.append(canvas, document.createElement("figcaption"));
      return figure;
    }));
  }
  bloch.forEach(([x, y, z], q) => {
    const [canvas, caption] = container.children[q].children;
    const ctx = canvas.getContext("2d");
    const px = c + r * (x + 0.35 * y), py = c - r * (z + 0.35 * y);
    ctx.clearRect(0, 0, size, size);
    ctx.drawImage(blochSphere, 0, 0);
    ctx.lineWidth = 3;
    ctx.beginPath(); ctx.moveTo(c, c); ctx.lineTo(px, py); ctx.stroke();
    ctx.beginPath(); ctx.arc(px, py, 4, 0, 2 * Math.PI); ctx.fill();
    caption.textContent = `q${q}: ⟨Z⟩ ${z.toFixed(3)} · |r| ${Math.hypot(x, y, z).toFixed(2)}`;
    caption.dataset.z = String(z);
  });
}

function setupCircuit() {
  const config = state.model.info.model;
  const container = $("diagram");
  if (config.kind !== "hybrid") {
    state.circuitAngles = null;
    container.textContent = "This model has no circuit.";
    return;
  }
  const circuit = new Circuit(config.qubits, config.layers);
  const showAngles = drawDiagram(container, circuit.layout(), config.qubits);
  circuit.free();
  // The diagram shows every angle the simulation gets: the model's θ (fine-tuning changes them) and the frame's x.
  state.circuitAngles = (theta, latent) => showAngles(theta, latent);
}

// The background (axis, ±π, feature names and the recording's box per feature) is drawn into
// `latentAxes` once per recording and scale; a frame draws only its bars over it.
let latentAxes = null;

function drawLatentAxes(canvas, count, scale) {
  const axes = Object.assign(document.createElement("canvas"), { width: canvas.width, height: canvas.height });
  const a = axes.getContext("2d");
  const w = canvas.width / count, mid = canvas.height / 2;
  const y = (v) => mid - (v / scale) * (mid - 12);
  (state.latentBoxes ?? []).forEach((b, k) => {
    if (!b) return;
    a.strokeStyle = "#b4bccb";
    a.beginPath(); a.moveTo(k * w + w / 2, y(b.whisker_low)); a.lineTo(k * w + w / 2, y(b.whisker_high)); a.stroke();
    a.fillStyle = "#e3e7ee";
    a.fillRect(k * w + 1, y(b.q3), w - 2, y(b.q1) - y(b.q3));
    a.fillStyle = "#5c6475";
    a.fillRect(k * w + 1, y(b.median) - 1, w - 2, 2);
  });
  a.strokeStyle = "#9aa3b5"; a.beginPath(); a.moveTo(0, mid); a.lineTo(canvas.width, mid); a.stroke();
  a.setLineDash([4, 3]);
  for (const v of [Math.PI, -Math.PI]) { a.beginPath(); a.moveTo(0, y(v)); a.lineTo(canvas.width, y(v)); a.stroke(); }
  a.setLineDash([]);
  a.fillStyle = "#5c6475"; a.font = "9px sans-serif";
  for (let k = 0; k < count; k++) a.fillText(`x${k}`, k * w + 3, canvas.height - 1);
  return { count, scale, boxes: state.latentBoxes, canvas: axes };
}

function drawLatent(latent) {
  const canvas = $("latent");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!latent.length) return;
  const w = canvas.width / latent.length, mid = canvas.height / 2;
  // One scale for the recording, widened only by a frame (of a fine-tuned model) beyond it.
  const scale = Math.max(Math.PI, state.latentExtent, ...latent.map(Math.abs));
  if (latentAxes?.count !== latent.length || latentAxes.scale !== scale || latentAxes.boxes !== state.latentBoxes) {
    latentAxes = drawLatentAxes(canvas, latent.length, scale);
  }
  ctx.drawImage(latentAxes.canvas, 0, 0);
  latent.forEach((v, k) => {
    const h = (v / scale) * (mid - 12);
    ctx.fillStyle = v >= 0 ? "#2b7bd6" : "#d6552b";
    ctx.fillRect(k * w + w / 4, mid - Math.max(h, 0), w / 2, Math.abs(h));
  });
  const label = scale.toFixed(2);
  if ($("latent-scale").value !== label) $("latent-scale").value = label;
}

// ---- the episode timeline ----------------------------------------------------------------------

function drawTimeline() {
  const canvas = $("timeline");
  const ctx = canvas.getContext("2d");
  const q = state.recordedQ, actions = state.replayInfo.action_names.length, steps = state.replay.steps;
  let lo = Infinity, hi = -Infinity; // no spread: a long recording has more values than a call takes
  for (const v of q) { lo = Math.min(lo, v); hi = Math.max(hi, v); }
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  for (let a = 0; a < actions; a++) {
    ctx.strokeStyle = ACTION_COLOURS[a % ACTION_COLOURS.length];
    ctx.beginPath();
    for (let t = 0; t < steps; t++) {
      const x = (t / Math.max(1, steps - 1)) * canvas.width;
      const y = canvas.height - 6 - ((q[t * actions + a] - lo) / (hi - lo || 1)) * (canvas.height - 12);
      t === 0 ? ctx.moveTo(x, y) : ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  ctx.fillStyle = "#5c6475"; ctx.font = "10px sans-serif";
  ctx.fillText(hi.toFixed(3), 2, 10); ctx.fillText(lo.toFixed(3), 2, canvas.height - 2);
}

// The current step is a thin element over the canvas, so moving it redraws nothing.
function drawTimelineMarker() {
  const fraction = state.step / Math.max(1, state.replay.steps - 1);
  $("timeline-marker").style.left = `${fraction * 100}%`;
}

$("timeline").addEventListener("click", (e) => {
  const rect = e.target.getBoundingClientRect();
  const step = Math.round(((e.clientX - rect.left) / rect.width) * (state.replay.steps - 1));
  show(Math.max(0, Math.min(state.replay.steps - 1, step)));
});

// ---- playback ------------------------------------------------------------------------------------

let lastTick = 0, carry = 0;
function tick(now) {
  if (!state.playing) return;
  carry += ((now - lastTick) / 1000) * STEPS_PER_SECOND * state.speed;
  lastTick = now;
  if (carry >= 1) {
    const advance = Math.floor(carry);
    carry -= advance;
    const next = state.step + advance;
    if (next >= state.replay.steps) {
      setPlaying(false);
      show(state.replay.steps - 1);
      return;
    }
    show(next);
  }
  requestAnimationFrame(tick);
}

function setPlaying(on) {
  state.playing = on;
  $("play").textContent = on ? "Pause" : "Play";
  if (on) {
    if (state.step >= state.replay.steps - 1) state.step = 0;
    lastTick = performance.now();
    carry = 0;
    requestAnimationFrame(tick);
  }
}

$("play").addEventListener("click", () => setPlaying(!state.playing));
$("back").addEventListener("click", () => show(Math.max(0, state.step - 1)));
$("forward").addEventListener("click", () => show(Math.min(state.replay.steps - 1, state.step + 1)));
$("scrub").addEventListener("input", (e) => show(Number(e.target.value)));
$("speed").addEventListener("change", (e) => { state.speed = Number(e.target.value); saveUrl(); });
$("game").addEventListener("change", (e) => loadGame(e.target.value).catch((err) => say(`Could not load ${e.target.value}: ${err.message}`, true)));
document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
  if (e.key === "ArrowLeft") show(Math.max(0, state.step - 1));
  if (e.key === "ArrowRight") show(Math.min(state.replay.steps - 1, state.step + 1));
  if (e.key === " ") { e.preventDefault(); setPlaying(!state.playing); }
});

// ---- Q-value surfaces --------------------------------------------------------------------------

function currentEpisode() {
  const episodes = state.replayInfo.episodes;
  return episodes.find((e) => state.step >= e.first_step && state.step < e.first_step + e.steps) ?? episodes[0];
}

$("surface-go").addEventListener("click", async () => {
  const out = $("surface-status");
  try {
    const i = Number($("surface-i").value), j = Number($("surface-j").value), range = Number($("surface-range").value);
    const episode = currentEpisode();
    // Fine-tuning may change the conv layers: the mean belongs to one model and one episode.
    if (state.episodeMean?.model !== state.model || state.episodeMean.episode !== episode.first_step) {
      $("surface-go").disabled = true;
      state.episodeMean = { model: state.model, episode: episode.first_step, features: await episodeFeatures(episode, out) };
    }
    const resolution = 48;
    const values = state.model.qSurface(state.episodeMean.features, i, j, 0, range, resolution);
    drawSurfaces(values, resolution, range, i, j);
    out.textContent = "";
  } catch (err) {
    out.textContent = err.message;
  } finally {
    $("surface-go").disabled = false;
  }
});

// The episode's mean conv features, summed in slices so that the page stays live and counts.
// A copy of the model does the sums: fine-tuning may replace the shown one meanwhile.
async function episodeFeatures(episode, out) {
  const replay = state.replay;
  const model = Model.fromCheckpoint(state.modelBytes);
  const mean = new FeatureMean();
  try {
    const end = episode.first_step + episode.steps;
    for (let from = episode.first_step; from < end; from += SURFACE_SLICE) {
      out.textContent = `averaging the conv features over the episode: ${mean.steps.toLocaleString()} of ${episode.steps.toLocaleString()} steps…`;
      await new Promise((r) => setTimeout(r, 0));
      if (state.replay !== replay) throw new Error("another recording was loaded while the features were averaged: draw again");
      mean.add(model, replay, from, Math.min(end, from + SURFACE_SLICE));
    }
    return mean.mean();
  } finally {
    mean.free();
    model.free();
  }
}

function drawSurfaces(values, resolution, range, i, j) {
  const actions = state.replayInfo.action_names.length;
  const lo = Math.min(...values), hi = Math.max(...values);
  const container = $("surfaces");
  container.replaceChildren(...state.replayInfo.action_names.map((name, a) => {
    const figure = document.createElement("figure");
    const canvas = Object.assign(document.createElement("canvas"), { width: resolution, height: resolution, className: "pixelated surface" });
    const ctx = canvas.getContext("2d");
    const img = new ImageData(resolution, resolution);
    for (let row = 0; row < resolution; row++) {
      for (let col = 0; col < resolution; col++) {
        const v = (values[(row * resolution + col) * actions + a] - lo) / (hi - lo || 1);
        // dark blue to yellow
        img.data.set([Math.round(40 + 215 * v), Math.round(30 + 200 * v), Math.round(120 - 90 * v), 255], ((resolution - 1 - row) * resolution + col) * 4);
      }
    }
    ctx.putImageData(img, 0, 0);
    const caption = document.createElement("figcaption");
    caption.textContent = `Q(${name}): input ${i} up (0–${range}), input ${j} across`;
    figure.append(canvas, caption);
    return figure;
  }));
  const legend = document.createElement("p");
  legend.className = "muted";
  legend.textContent = `colour from ${lo.toFixed(4)} (dark) to ${hi.toFixed(4)} (light)`;
  container.append(legend);
}

// ---- fine-tuning in a worker ---------------------------------------------------------------------

function buildGroupControls() {
  const container = $("ft-groups");
  container.replaceChildren(...GROUPS.map((group) => {
    const label = document.createElement("label");
    const on = Object.assign(document.createElement("input"), { type: "checkbox", id: `ft-on-${group}`, checked: group === "pqc" || group === "post" });
    const rate = Object.assign(document.createElement("input"), { type: "number", id: `ft-lr-${group}`, min: "0", max: "0.5", step: "0.0001", value: "0.0025" });
    rate.className = "rate";
    label.append(on, ` ${group} `, rate);
    return label;
  }));
  for (const input of container.querySelectorAll("input")) input.addEventListener("change", () => { sendRates(); saveUrl(); });
}

function rates() {
  return Object.fromEntries(GROUPS.map((g) => [g, $(`ft-on-${g}`).checked ? Math.max(0, Number($(`ft-lr-${g}`).value) || 0) : 0]));
}

function sendRates() {
  if (state.finetune.worker) state.finetune.worker.postMessage({ type: "rates", rates: rates() });
}

function resetCharts() {
  Object.assign(state.finetune, { losses: [], meanQ: [], updates: 0 });
  drawChart($("ft-loss"), []);
  drawChart($("ft-q"), []);
  $("ft-download").disabled = true;
  $("ft-status").textContent = "";
}

function drawChart(canvas, values) {
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (values.length < 2) return;
  const lo = Math.min(...values), hi = Math.max(...values);
  ctx.strokeStyle = "#2b7bd6";
  ctx.beginPath();
  values.forEach((v, k) => {
    const x = (k / (values.length - 1)) * canvas.width;
    const y = canvas.height - 4 - ((v - lo) / (hi - lo || 1)) * (canvas.height - 16);
    k === 0 ? ctx.moveTo(x, y) : ctx.lineTo(x, y);
  });
  ctx.stroke();
  ctx.fillStyle = "#5c6475"; ctx.font = "10px sans-serif";
  ctx.fillText(hi.toPrecision(3), 2, 10); ctx.fillText(lo.toPrecision(3), 2, canvas.height - 2);
}

function startFinetune() {
  const ft = state.finetune;
  if (ft.running) return;
  if (!ft.worker) {
    ft.worker = new Worker("finetune-worker.js", { type: "module" });
    ft.worker.onmessage = onWorkerMessage;
    ft.worker.onerror = (e) => { $("ft-status").textContent = `the fine-tune worker failed: ${e.message}`; stopFinetune(); };
    const settings = { rates: rates(), reward_scale: Number($("ft-scale").value), batch_size: Number($("ft-batch").value), seed: 0 };
    ft.worker.postMessage({ type: "start", checkpoint: state.modelBytes, recording: state.recordingBytes, settings });
    ft.started = performance.now();
    ft.startUpdates = ft.updates;
  } else {
    ft.worker.postMessage({ type: "resume" });
  }
  ft.running = true;
  $("ft-start").disabled = true;
  $("ft-stop").disabled = false;
  $("ft-status").textContent = "starting…";
  delete $("ft-status").dataset.stopped;
}

function stopFinetune() {
  const ft = state.finetune;
  if (ft.worker && ft.running) ft.worker.postMessage({ type: "stop" });
  ft.running = false;
  $("ft-start").disabled = false;
  $("ft-start").textContent = ft.worker ? "Resume" : "Start";
  $("ft-stop").disabled = true;
}

function endFinetune() {
  const ft = state.finetune;
  ft.worker?.terminate();
  ft.worker = null;
  stopFinetune();
}

function onWorkerMessage({ data }) {
  const ft = state.finetune;
  if (data.type === "error") {
    $("ft-status").textContent = data.message;
    endFinetune();
    return;
  }
  if (data.type === "progress") {
    ft.updates = data.updates;
    ft.losses.push(data.loss);
    ft.meanQ.push(data.mean_max_q);
    drawChart($("ft-loss"), ft.losses);
    drawChart($("ft-q"), ft.meanQ);
    const seconds = (performance.now() - ft.started) / 1000;
    const live = data.active_features > 0
      ? `live conv features ${(100 * data.active_features).toFixed(1)}%`
      : "no live conv feature: the conv stack's ReLUs died, so the model no longer sees the screen (reload the model and lower the conv rates)";
    $("ft-status").textContent = `${data.updates} updates · ${(data.updates / Math.max(seconds, 1e-3)).toFixed(1)} updates/s · loss ${data.loss.toPrecision(3)} · ${live}`;
    $("ft-status").dataset.updates = String(data.updates);
    $("ft-status").dataset.losses = JSON.stringify(ft.losses);
  }
  if (data.type === "checkpoint") {
    try {
      const model = Model.fromCheckpoint(data.bytes);
      state.model.free();
      state.model = model;
      state.modelBytes = data.bytes;
      $("ft-download").disabled = false;
      show(state.step);
      if (data.final) {
        $("ft-status").textContent += " · stopped; the panels show this model";
        $("ft-status").dataset.stopped = "true";
      }
    } catch (err) {
      $("ft-status").textContent = `the fine-tuned model could not be loaded: ${err.message}`;
    }
  }
}

$("ft-start").addEventListener("click", startFinetune);
$("ft-stop").addEventListener("click", stopFinetune);
$("ft-download").addEventListener("click", () => {
  const url = URL.createObjectURL(new Blob([state.modelBytes], { type: "application/octet-stream" }));
  const link = Object.assign(document.createElement("a"), { href: url, download: `${state.game}-finetuned.safetensors` });
  link.click();
  setTimeout(() => URL.revokeObjectURL(url), 1000);
});
for (const id of ["ft-scale", "ft-batch"]) $(id).addEventListener("change", saveUrl);

// ---- bring your own files -------------------------------------------------------------------------

// A safetensors file begins with its header's length (8 bytes) and then the header, a JSON object.
const looksLikeSafetensors = (bytes) => bytes.length > 8 && bytes[8] === 0x7b;
const isRecording = (bytes) => new TextDecoder().decode(bytes.slice(0, 8)) === "QRLREC01";

// Runs a loader, naming the file in what it throws.
function loadNamed(name, load) {
  try {
    return load();
  } catch (err) {
    throw new Error(`${name}: ${err.message ?? err}`);
  }
}

async function openFiles(files) {
  let checkpoint = { name: "the current checkpoint", bytes: state.modelBytes };
  let recording = { name: "the current recording", bytes: state.recordingBytes };
  try {
    for (const file of files) {
      if (file.size > MAX_FILE_BYTES) throw new Error(`${file.name} is ${mib(file.size)}; the page takes files up to ${mib(MAX_FILE_BYTES)}`);
      const bytes = await gunzipIfNeeded(new Uint8Array(await file.arrayBuffer()), file.name);
      if (isRecording(bytes)) recording = { name: file.name, bytes };
      else if (looksLikeSafetensors(bytes)) checkpoint = { name: file.name, bytes };
      else throw new Error(`${file.name} is neither a checkpoint (.safetensors) nor a recording (.qrlrec)`);
    }
    // Check before replacing anything, so that a bad file leaves the current state.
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
    endFinetune();
    state.step = 0;
    install(checkpoint.bytes, recording.bytes);
    describe();
  } catch (err) {
    say(`Not loaded: ${err.message}. The current model and recording are unchanged.`, true);
  }
}

$("files").addEventListener("change", (e) => { openFiles([...e.target.files]); e.target.value = ""; });
const drop = $("drop");
window.addEventListener("dragover", (e) => { e.preventDefault(); drop.hidden = false; });
window.addEventListener("dragleave", (e) => { if (e.relatedTarget === null) drop.hidden = true; });
window.addEventListener("drop", (e) => { e.preventDefault(); drop.hidden = true; openFiles([...e.dataTransfer.files]); });

// ---- state in the URL -----------------------------------------------------------------------------

let urlTimer = 0;
function saveUrl() {
  clearTimeout(urlTimer);
  urlTimer = setTimeout(() => {
    const params = new URLSearchParams();
    params.set("game", state.game);
    params.set("step", String(state.step));
    params.set("speed", String(state.speed));
    params.set("open", Object.keys(panels).filter(isOpen).join(","));
    params.set("train", GROUPS.filter((g) => $(`ft-on-${g}`).checked).join(","));
    for (const g of GROUPS) params.set(`lr.${g}`, $(`ft-lr-${g}`).value);
    params.set("scale", $("ft-scale").value);
    params.set("batch", $("ft-batch").value);
    history.replaceState(null, "", `#${params}`);
  }, 150);
}

function restoreUrl() {
  const params = new URLSearchParams(location.hash.slice(1));
  const open = params.get("open");
  if (open !== null) {
    const ids = new Set(open.split(","));
    for (const [name, d] of Object.entries(panels)) d.open = ids.has(name);
  }
  const train = params.get("train");
  if (train !== null) for (const g of GROUPS) $(`ft-on-${g}`).checked = train.split(",").includes(g);
  for (const g of GROUPS) if (params.has(`lr.${g}`)) $(`ft-lr-${g}`).value = params.get(`lr.${g}`);
  if (params.has("scale")) $("ft-scale").value = params.get("scale");
  if (params.has("batch")) $("ft-batch").value = params.get("batch");
  if (params.has("speed")) { state.speed = Number(params.get("speed")) || 1; $("speed").value = String(state.speed); }
  return { game: params.get("game") in GAMES ? params.get("game") : "pong", step: Math.max(0, Number(params.get("step")) || 0) };
}
for (const d of Object.values(panels)) {
  d.addEventListener("toggle", () => {
    saveUrl();
    if (d.open && state.replay) show(state.step);
  });
}

// ---- start ----------------------------------------------------------------------------------------

async function main() {
  await init();
  GROUPS = learningRateGroups();
  buildGroupControls();
  const { game, step } = restoreUrl();
  await loadGame(game, step);
  document.body.dataset.ready = "true";
}

main().catch((err) => say(`The playground could not start: ${err.message ?? err}`, true));
