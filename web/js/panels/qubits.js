// The circuit's panels: each qubit's Bloch vector and the circuit diagram with this frame's angles.

import { drawDiagram } from "../../diagram.js";
import { Circuit } from "../../pkg/qrl_wasm.js";
import { $ } from "../dom.js";

// A Bloch sphere in a simple oblique projection: x to the right, z up, y receding. The sphere is
// drawn once into `blochSphere`; a frame draws only the state's arrow over it.
const BLOCH = { size: 120, c: 60, r: 48 };
const blochSphere = (() => {
  const { size, c, r } = BLOCH;
  const canvas = Object.assign(document.createElement("canvas"), { width: size, height: size });
  const ctx = canvas.getContext("2d");
  ctx.strokeStyle = "#c5cbd6";
  ctx.beginPath();
  ctx.arc(c, c, r, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.beginPath();
  ctx.ellipse(c, c, r, r * 0.35, 0, 0, 2 * Math.PI);
  ctx.stroke();
  ctx.strokeStyle = "#e3e6ec";
  ctx.beginPath();
  ctx.moveTo(c, c - r);
  ctx.lineTo(c, c + r);
  ctx.stroke();
  ctx.fillStyle = "#5c6475";
  ctx.font = "10px sans-serif";
  ctx.fillText("|0⟩", c + 4, c - r + 10);
  ctx.fillText("|1⟩", c + 4, c + r - 2);
  return canvas;
})();

function blochFigure() {
  const figure = document.createElement("figure");
  const canvas = Object.assign(document.createElement("canvas"), { width: BLOCH.size, height: BLOCH.size });
  const ctx = canvas.getContext("2d");
  ctx.strokeStyle = ctx.fillStyle = "#2b7bd6";
  figure.append(canvas, document.createElement("figcaption"));
  return figure;
}

export function drawBloch(bloch) {
  const container = $("bloch");
  const { size, c, r } = BLOCH;
  if (container.children.length !== bloch.length) container.replaceChildren(...bloch.map(blochFigure));
  bloch.forEach(([x, y, z], q) => {
    const [canvas, caption] = container.children[q].children;
    const ctx = canvas.getContext("2d");
    const px = c + r * (x + 0.35 * y);
    const py = c - r * (z + 0.35 * y);
    ctx.clearRect(0, 0, size, size);
    ctx.drawImage(blochSphere, 0, 0);
    ctx.lineWidth = 3;
    ctx.beginPath();
    ctx.moveTo(c, c);
    ctx.lineTo(px, py);
    ctx.stroke();
    ctx.beginPath();
    ctx.arc(px, py, 4, 0, 2 * Math.PI);
    ctx.fill();
    caption.textContent = `q${q}: ⟨Z⟩ ${z.toFixed(3)} · |r| ${Math.hypot(x, y, z).toFixed(2)}`;
    caption.dataset.z = String(z);
  });
}

// Draws the model's circuit; returns the function that shows a frame's angles on it (the model's
// θ, which fine-tuning changes, and the frame's x), or null for a model without a circuit.
export function setupDiagram(modelConfig) {
  const container = $("diagram");
  if (modelConfig.kind !== "hybrid") {
    container.textContent = "This model has no circuit.";
    return null;
  }
  const circuit = new Circuit(modelConfig.qubits, modelConfig.layers);
  const showAngles = drawDiagram(container, circuit.layout(), modelConfig.qubits);
  circuit.free();
  return showAngles;
}
