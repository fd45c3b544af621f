// The recording's Q-values over time, one line per action, with the current step marked.
import { $, ACTION_COLOURS } from "../dom.js";

export function drawTimeline(recordedQ, actions, steps) {
  const canvas = $("timeline");
  const ctx = canvas.getContext("2d");
  let lo = Infinity;
  let hi = -Infinity; // no spread: a long recording has more values than a call takes
  for (const v of recordedQ) {
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
  }
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  for (let a = 0; a < actions; a++) {
    ctx.strokeStyle = ACTION_COLOURS[a % ACTION_COLOURS.length];
    ctx.beginPath();
    for (let t = 0; t < steps; t++) {
      const x = (t / Math.max(1, steps - 1)) * canvas.width;
      const y = canvas.height - 6 - ((recordedQ[t * actions + a] - lo) / (hi - lo || 1)) * (canvas.height - 12);
      if (t === 0) ctx.moveTo(x, y);
      else ctx.lineTo(x, y);
    }
    ctx.stroke();
  }
  ctx.fillStyle = "#5c6475";
  ctx.font = "10px sans-serif";
  ctx.fillText(hi.toFixed(3), 2, 10);
  ctx.fillText(lo.toFixed(3), 2, canvas.height - 2);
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
