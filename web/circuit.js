// The circuit page: JavaScript only reads sliders and draws; the wasm module does all the maths.
import init, { Circuit } from "./pkg/qrl_wasm.js";

const QUBITS = 4;
const LAYERS = 4;
const status = document.getElementById("status");

function gaussian(sigma) {
  const u = 1 - Math.random();
  return sigma * Math.sqrt(-2 * Math.log(u)) * Math.cos(2 * Math.PI * Math.random());
}

const thetaPresets = {
  ramp: (n) => Array.from({ length: n }, (_, j) => 0.01 * (j + 1)),
  init: (n) => Array.from({ length: n }, () => gaussian(0.01 * Math.PI)),
  random: (n) => Array.from({ length: n }, () => gaussian(1)),
};

const svgNS = "http://www.w3.org/2000/svg";
function svg(tag, attrs, text) {
  const el = document.createElementNS(svgNS, tag);
  for (const [k, v] of Object.entries(attrs)) el.setAttribute(k, v);
  if (text !== undefined) el.textContent = text;
  return el;
}

// Draws the gates where the simulation's own layout puts them; returns a function that writes
// the current angle values under the gates.
function drawDiagram(container, layout, qubits) {
  const colWidth = 46, rowHeight = 44, left = 34, top = 18;
  const columns = Math.max(...layout.map((g) => g.column)) + 1;
  const width = left + columns * colWidth + 30, height = top + qubits * rowHeight;
  const root = svg("svg", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img" });
  const y = (q) => top + q * rowHeight + 12;
  const x = (c) => left + c * colWidth + colWidth / 2;
  for (let q = 0; q < qubits; q++) {
    root.append(svg("line", { class: "wire", x1: left - 6, y1: y(q), x2: width - 8, y2: y(q) }));
    root.append(svg("text", { class: "label", x: 14, y: y(q) }, `q${q}`));
    root.append(svg("text", { class: "label", x: width - 16, y: y(q) - 11 }, "Z"));
  }
  const valueLabels = [];
  for (const g of layout) {
    if (g.gate === "cz") {
      root.append(svg("line", { class: "cz", x1: x(g.column), y1: y(g.control), x2: x(g.column), y2: y(g.target) }));
      for (const q of [g.control, g.target]) root.append(svg("circle", { class: "dot", cx: x(g.column), cy: y(q), r: 4 }));
      continue;
    }
    const isInput = g.angle.source === "input";
    root.append(svg("rect", { class: isInput ? "box input" : "box", x: x(g.column) - 19, y: y(g.qubit) - 11, width: 38, height: 22, rx: 3 }));
    const name = isInput ? `x${g.angle.index}` : `θ${g.angle.index}`;
    root.append(svg("text", { class: "label", x: x(g.column), y: y(g.qubit) }, `R${g.axis.toLowerCase()}`));
    const value = svg("text", { class: "value", x: x(g.column), y: y(g.qubit) + 21 }, name);
    valueLabels.push({ el: value, angle: g.angle });
    root.append(value);
  }
  container.replaceChildren(root);
  return (theta, inputs) => {
    for (const { el, angle } of valueLabels) {
      const v = angle.source === "input" ? inputs[angle.index] : theta[angle.index];
      el.textContent = v.toFixed(2);
    }
  };
}

function buildSliders(container, count, onInput) {
  const sliders = [];
  for (let k = 0; k < count; k++) {
    const id = `x${k}`;
    const label = Object.assign(document.createElement("label"), { htmlFor: id, textContent: `x${k} (layer ${Math.floor(k / QUBITS)}, q${k % QUBITS})` });
    // Whole hundredths of a radian, so that 0 is a position the slider can take.
    const input = Object.assign(document.createElement("input"), { type: "range", id, min: -314, max: 314, step: 1, value: 0 });
    const out = document.createElement("output");
    input.addEventListener("input", onInput);
    container.append(label, input, out);
    sliders.push({ input, out });
  }
  return sliders;
}

function barSpan(value) {
  const span = document.createElement("span");
  span.style.background = value >= 0 ? "var(--pos)" : "var(--neg)";
  span.style.left = `${50 + Math.min(0, value) * 50}%`;
  span.style.width = `${Math.abs(value) * 50}%`;
  return span;
}

async function main() {
  await init();
  const circuit = new Circuit(QUBITS, LAYERS);
  let theta = thetaPresets.ramp(circuit.numTheta);
  const showAngles = drawDiagram(document.getElementById("diagram"), circuit.layout(), QUBITS);
  const rows = document.querySelector("#qubits tbody");
  const sliders = buildSliders(document.getElementById("inputs"), circuit.numInputs, update);

  function update() {
    const inputs = sliders.map((s) => Number(s.input.value) / 100);
    sliders.forEach((s, k) => (s.out.value = inputs[k].toFixed(2)));
    const bloch = circuit.bloch(theta, inputs);
    rows.replaceChildren(
      ...Array.from({ length: QUBITS }, (_, q) => {
        const [bx, by, bz] = [bloch[3 * q], bloch[3 * q + 1], bloch[3 * q + 2]];
        const tr = document.createElement("tr");
        const bar = document.createElement("div");
        bar.className = "bar";
        bar.append(barSpan(bz));
        const cells = [`q${q}`, bz.toFixed(4), bar, bx.toFixed(3), by.toFixed(3)];
        for (const c of cells) {
          const td = document.createElement("td");
          td.append(c);
          tr.append(td);
        }
        tr.dataset.z = String(bz);
        return tr;
      }),
    );
    showAngles(theta, inputs);
  }

  document.getElementById("zero-inputs").addEventListener("click", () => {
    sliders.forEach((s) => (s.input.value = 0));
    update();
  });
  document.getElementById("random-inputs").addEventListener("click", () => {
    sliders.forEach((s) => (s.input.value = Math.round((Math.random() * 2 - 1) * 314)));
    update();
  });
  for (const radio of document.querySelectorAll('input[name="theta"]')) {
    radio.addEventListener("change", () => {
      theta = thetaPresets[radio.value](circuit.numTheta);
      update();
    });
  }
  update();
  status.textContent = `Simulated in WebAssembly: ${QUBITS} qubits, ${LAYERS} layers, ${circuit.numTheta} variational angles.`;
  document.body.dataset.ready = "true";
}

main().catch((err) => {
  status.textContent = `The circuit could not start: ${err.message ?? err}`;
  status.classList.add("error");
});
