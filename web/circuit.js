// The circuit page: JavaScript only reads sliders and draws; the wasm module does all the maths.

import { drawDiagram } from "./diagram.js";
import init, { Circuit, Model } from "./pkg/qrl_wasm.js";

const QUBITS = 4;
const LAYERS = 4;
const status = document.getElementById("status");

// The θ of the playground's Pong model, read from its checkpoint by the wasm module.
async function trainedTheta() {
  const response = await fetch("assets/pong.safetensors");
  if (!response.ok) throw new Error(`assets/pong.safetensors: HTTP ${response.status}`);
  const model = Model.fromCheckpoint(new Uint8Array(await response.arrayBuffer()));
  try {
    return Array.from(model.theta());
  } finally {
    model.free();
  }
}

// θ for the radio buttons: the trained model's, or one the wasm module makes (a fresh seed each
// time for the random ones).
const newSeed = () => crypto.getRandomValues(new Uint32Array(1))[0];
async function presetTheta(circuit, preset) {
  return preset === "pong" ? trainedTheta() : Array.from(circuit.presetTheta(preset, BigInt(newSeed())));
}

function buildSliders(container, count, onInput) {
  const sliders = [];
  for (let k = 0; k < count; k++) {
    const id = `x${k}`;
    const label = Object.assign(document.createElement("label"), {
      htmlFor: id,
      textContent: `x${k} (layer ${Math.floor(k / QUBITS)}, q${k % QUBITS})`,
    });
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
  let theta = await presetTheta(circuit, "ramp");
  const showAngles = drawDiagram(document.getElementById("diagram"), circuit.layout(), QUBITS);
  const rows = document.querySelector("#qubits tbody");
  const sliders = buildSliders(document.getElementById("inputs"), circuit.numInputs, update);

  function update() {
    const inputs = sliders.map((s) => Number(s.input.value) / 100);
    sliders.forEach((s, k) => {
      s.out.value = inputs[k].toFixed(2);
    });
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
    sliders.forEach((s) => {
      s.input.value = 0;
    });
    update();
  });
  document.getElementById("random-inputs").addEventListener("click", () => {
    sliders.forEach((s) => {
      s.input.value = Math.round((Math.random() * 2 - 1) * 314);
    });
    update();
  });
  const ready = `Simulated in WebAssembly: ${QUBITS} qubits, ${LAYERS} layers, ${circuit.numTheta} variational angles.`;
  for (const radio of document.querySelectorAll('input[name="theta"]')) {
    radio.addEventListener("change", async () => {
      try {
        const next = await presetTheta(circuit, radio.value);
        if (next.length !== circuit.numTheta) throw new Error(`the model has ${next.length} angles θ, this circuit ${circuit.numTheta}`);
        theta = next;
        status.textContent = ready;
        status.classList.remove("error");
        update();
        document.body.dataset.theta = radio.value;
      } catch (err) {
        status.textContent = `θ not changed: ${err.message ?? err}`;
        status.classList.add("error");
      }
    });
  }
  update();
  status.textContent = ready;
  document.body.dataset.ready = "true";
}

main().catch((err) => {
  status.textContent = `The circuit could not start: ${err.message ?? err}`;
  status.classList.add("error");
});
