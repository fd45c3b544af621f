// The recording's Q-values over time, one line per action, with the current step marked.
import { $, ACTION_COLOURS } from "../dom.js";
import { drawLineChart } from "./chart.js";

export function drawTimeline(recordedQ, actions, steps) {
  const lines = Array.from({ length: actions }, (_, a) => ({
    colour: ACTION_COLOURS[a % ACTION_COLOURS.length],
    length: steps,
    value: (t) => recordedQ[t * actions + a],
  }));
  drawLineChart($("timeline"), lines);
}

// The current step is a thin element over the canvas, so moving it redraws nothing.
export function drawTimelineMarker(step, steps) {
  $("timeline-marker").style.left = `${(step / Math.max(1, steps - 1)) * 100}%`;
}

// Clicking the timeline goes to the step under the pointer.
export function bindTimeline(steps, go) {
  $("timeline").addEventListener("click", (e) => {
    const rect = e.target.getBoundingClientRect();
    const n = steps();
    go(Math.max(0, Math.min(n - 1, Math.round(((e.clientX - rect.left) / rect.width) * (n - 1)))));
  });
}
