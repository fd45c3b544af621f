// The latent features of a frame (a hybrid model's circuit inputs) over the recording's box plot
// of each feature.
import { $ } from "../dom.js";

// The background (axis, ±π, feature names and the boxes) is drawn once per recording and scale;
// a frame draws only its bars over it.
let axes = null;

function drawAxes(canvas, count, scale, boxes) {
  const background = Object.assign(document.createElement("canvas"), { width: canvas.width, height: canvas.height });
  const a = background.getContext("2d");
  const w = canvas.width / count;
  const mid = canvas.height / 2;
  const y = (v) => mid - (v / scale) * (mid - 12);
  boxes.forEach((b, k) => {
    if (!b) return;
    a.strokeStyle = "#b4bccb";
    a.beginPath();
    a.moveTo(k * w + w / 2, y(b.whisker_low));
    a.lineTo(k * w + w / 2, y(b.whisker_high));
    a.stroke();
    a.fillStyle = "#e3e7ee";
    a.fillRect(k * w + 1, y(b.q3), w - 2, y(b.q1) - y(b.q3));
    a.fillStyle = "#5c6475";
    a.fillRect(k * w + 1, y(b.median) - 1, w - 2, 2);
  });
  a.strokeStyle = "#9aa3b5";
  a.beginPath();
  a.moveTo(0, mid);
  a.lineTo(canvas.width, mid);
  a.stroke();
  a.setLineDash([4, 3]);
  for (const v of [Math.PI, -Math.PI]) {
    a.beginPath();
    a.moveTo(0, y(v));
    a.lineTo(canvas.width, y(v));
    a.stroke();
  }
  a.setLineDash([]);
  a.fillStyle = "#5c6475";
  a.font = "9px sans-serif";
  for (let k = 0; k < count; k++) a.fillText(`x${k}`, k * w + 3, canvas.height - 1);
  return { count, scale, boxes, canvas: background };
}

// The largest |value| the recording's boxes reach: the chart's scale for the whole recording.
export function boxesExtent(boxes) {
  let extent = 0;
  for (const b of boxes) if (b) for (const v of [b.whisker_low, b.whisker_high, ...b.outliers]) extent = Math.max(extent, Math.abs(v));
  return extent;
}

export function drawLatent(latent, boxes, extent) {
  const canvas = $("latent");
  const ctx = canvas.getContext("2d");
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!latent.length) return;
  const w = canvas.width / latent.length;
  const mid = canvas.height / 2;
  // One scale for the recording, widened only by a frame (of a fine-tuned model) beyond it.
  const scale = Math.max(Math.PI, extent, ...latent.map(Math.abs));
  if (axes?.count !== latent.length || axes.scale !== scale || axes.boxes !== boxes) axes = drawAxes(canvas, latent.length, scale, boxes);
  ctx.drawImage(axes.canvas, 0, 0);
  latent.forEach((v, k) => {
    const h = (v / scale) * (mid - 12);
    ctx.fillStyle = v >= 0 ? "#2b7bd6" : "#d6552b";
    ctx.fillRect(k * w + w / 4, mid - Math.max(h, 0), w / 2, Math.abs(h));
  });
  const label = scale.toFixed(2);
  if ($("latent-scale").value !== label) $("latent-scale").value = label;
}
