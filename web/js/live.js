// Live play: the emulator worker plays the game, the shown model picks each action (ε-greedy on the
// random stream `train eval --seed` uses), every panel shows what it computed, and a key hands the
// paddle to the player and back.
import { Explorer } from "../pkg/qrl_wasm.js";
import { $, say } from "./dom.js";
import { findRom } from "./roms.js";

const STEPS_PER_SECOND = 15; // real time: an agent step is 4 frames of a 60 Hz console
const RIGHT = 1;
const LEFT = 2;
const NOOP = 0;
// The player's keys per game: Pong's paddle moves up on RIGHT, Breakout's to the right.
const KEYS = {
  pong: { ArrowUp: RIGHT, ArrowDown: LEFT },
  breakout: { ArrowRight: RIGHT, ArrowLeft: LEFT },
};
const KEY_HINT = { pong: "↑ ↓", breakout: "← →" };

// `game()`: the shown game; `draw(frame, choose)`: runs the shown model on the frame's observation,
// draws every panel with the action `choose(analysis)` returns, and returns that action.
export function createLive({ game, draw, onChange }) {
  const state = {
    worker: null,
    on: false, // live mode (else the recording plays)
    playing: false,
    waiting: false, // a step is with the worker
    game: null,
    explorer: null,
    human: false,
    keys: new Set(),
    agrees: 0,
    humanSteps: 0,
    lastStep: 0,
    frame: null,
    speed: 1,
    busyMs: { worker: 0, page: 0 },
  };

  function worker() {
    if (state.worker) return state.worker;
    state.worker = new Worker("live-worker.js", { type: "module" });
    state.worker.onmessage = ({ data }) => (data.type === "frame" ? onFrame(data) : fail(data.message));
    state.worker.onerror = (e) => fail(e.message ?? "the emulator worker failed");
    return state.worker;
  }

  function fail(message) {
    setPlaying(false);
    state.waiting = false;
    say(`Live play stopped: ${message}`, true);
  }

  function humanAction() {
    const keys = KEYS[state.game];
    for (const key of [...state.keys].reverse()) if (key in keys) return keys[key];
    return NOOP;
  }

  function readout() {
    const step = state.frame?.step;
    const score = step
      ? `score ${step.score} · ${step.steps} steps${state.game === "breakout" ? ` · lives ${step.lives}` : ""}`
      : "new game";
    $("live-score").textContent = score;
    $("live-vs").textContent = state.humanSteps
      ? `you chose the agent's greedy action on ${state.agrees} of ${state.humanSteps} steps (${((100 * state.agrees) / state.humanSteps).toFixed(0)}%)`
      : "";
    $("live-takeover").textContent = state.human ? `Hand back (T)` : `Take over (T, then ${KEY_HINT[state.game]})`;
    document.body.dataset.liveSteps = String(step?.steps ?? 0);
    document.body.dataset.liveScore = String(step?.score ?? 0);
    document.body.dataset.liveDone = String(Boolean(step?.done));
  }

  function onFrame(frame) {
    state.waiting = false;
    state.frame = frame;
    const t0 = performance.now();
    state.next = draw(frame, choose);
    // Compute time on both threads, for tests/e2e/bench.mjs's share of a core.
    state.busyMs.worker += frame.ms;
    state.busyMs.page += performance.now() - t0;
    document.body.dataset.liveBusyMs = JSON.stringify(state.busyMs);
    readout();
    if (frame.step?.done) {
      setPlaying(false);
      say(`Game over: ${frame.step.score} in ${frame.step.steps} steps. "New game" plays the next episode.`);
      return;
    }
    if (state.playing) schedule();
  }

  // The action on a frame the model has analysed. The agent draws its ε-greedy action on every
  // step, also while the player plays, so that its random stream stays the one `train eval` draws.
  function choose(analysis) {
    const agent = state.explorer.choose(analysis.q, epsilon());
    if (!state.human) return agent;
    const action = humanAction();
    state.humanSteps++;
    state.agrees += action === analysis.greedy;
    return action;
  }

  function schedule() {
    const wait = state.speed === Infinity ? 0 : Math.max(0, state.lastStep + 1000 / (STEPS_PER_SECOND * state.speed) - performance.now());
    setTimeout(stepOnce, wait);
  }

  function stepOnce() {
    if (state.waiting || !state.frame || state.frame.step?.done) return;
    state.waiting = true;
    state.lastStep = performance.now();
    worker().postMessage({ type: "step", action: state.next });
  }

  function epsilon() {
    const value = Number($("live-epsilon").value);
    return Number.isFinite(value) && value >= 0 && value <= 1 ? value : 0.01;
  }

  function setPlaying(on) {
    state.playing = on;
    $("live-play").textContent = on ? "Pause" : "Play";
    if (on && !state.waiting) schedule();
  }

  async function start() {
    const name = game();
    const rom = await findRom(name);
    if (!rom) {
      say(
        `Live play needs the ${name} ROM (not shipped): open or drop your copy (a .bin whose md5 ALE knows), or run scripts/play, which copies the local ale crate's.`,
        true,
      );
      return false;
    }
    Object.assign(state, { on: true, game: name, frame: null, human: false, agrees: 0, humanSteps: 0, waiting: true });
    state.explorer?.free();
    state.explorer = new Explorer(BigInt(Math.max(0, Math.floor(Number($("live-seed").value) || 0))));
    document.body.dataset.mode = "live";
    for (const control of document.querySelectorAll("[data-replay]")) control.disabled = true;
    $("live").textContent = "Back to the recording";
    $("live-controls").hidden = false;
    worker().postMessage({ type: "start", game: name, rom });
    say(`Live ${name}: the agent plays; T takes the paddle (${KEY_HINT[name]}), T again hands it back.`);
    onChange();
    return true;
  }

  function stop() {
    setPlaying(false);
    state.on = false;
    document.body.dataset.mode = "replay";
    for (const control of document.querySelectorAll("[data-replay]")) control.disabled = false;
    $("live").textContent = "Play live";
    $("live-controls").hidden = true;
    onChange();
  }

  $("live").addEventListener("click", async () => {
    if (state.on) stop();
    else if (await start()) setPlaying(true);
  });
  $("live-play").addEventListener("click", () => setPlaying(!state.playing));
  $("live-step").addEventListener("click", () => {
    setPlaying(false);
    stepOnce();
  });
  $("live-new").addEventListener("click", () => {
    if (!state.on || state.waiting) return;
    state.waiting = true;
    worker().postMessage({ type: "reset" });
  });
  $("live-speed").addEventListener("change", (e) => {
    state.speed = e.target.value === "max" ? Infinity : Number(e.target.value);
    onChange();
  });
  const takeOver = () => {
    state.human = !state.human;
    readout();
  };
  $("live-takeover").addEventListener("click", takeOver);
  // In live mode the keys are the player's (capture phase: before the recording's own shortcuts).
  document.addEventListener(
    "keydown",
    (e) => {
      if (!state.on || e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
      if (e.key === "t" || e.key === "T") takeOver();
      else if (e.key === " ") setPlaying(!state.playing);
      else if (e.key in KEYS[state.game]) state.keys.add(e.key);
      // The recording's own shortcuts stay off while the live game has the keys.
      else if (!e.key.startsWith("Arrow")) return;
      e.preventDefault();
      e.stopImmediatePropagation();
    },
    true,
  );
  document.addEventListener("keyup", (e) => state.keys.delete(e.key));
  window.addEventListener("blur", () => state.keys.clear());

  return {
    get on() {
      return state.on;
    },
    stop,
    // Draws the shown frame again with the shown model, the action unchanged.
    redraw() {
      if (state.frame) draw(state.frame, () => state.next);
    },
    // The game changed under live play: play the new one.
    restart: () => state.on && start(),
    get speed() {
      return $("live-speed").value;
    },
    set speed(value) {
      $("live-speed").value = value;
      state.speed = value === "max" ? Infinity : Number(value) || 1;
    },
  };
}
