// The noise panel: shots and the four channels' strengths, which the wasm model runs its circuit
// under (its own checks refuse a bad value, and the panel says which).
import { $ } from "./dom.js";

const CHANNELS = { depolarizing: "noise-p1", depolarizing_2q: "noise-p2", amplitude_damping: "noise-gamma", readout: "noise-r" };
const HARDWARE = { depolarizing: 1e-3, depolarizing_2q: 1e-2, amplitude_damping: 3e-4, readout: 1e-2, shots: 1000 };
const SPREAD_DRAWS = 20;

// `onChange()`: the setting changed (the caller applies it and redraws).
export function createNoise({ onChange }) {
  const inputs = [...Object.values(CHANNELS), "noise-shots"].map($);
  const note = $("noise-status").textContent;
  const fill = (values) => {
    for (const [channel, id] of Object.entries(CHANNELS)) $(id).value = String(values[channel] ?? 0);
    $("noise-shots").value = values.shots ? String(values.shots) : "";
  };
  const set = (values) => {
    fill(values);
    onChange();
  };
  for (const input of inputs) input.addEventListener("change", onChange);
  $("noise-hardware").addEventListener("click", () => set(HARDWARE));
  $("noise-off").addEventListener("click", () => set({}));

  const settings = () => ({
    noise: Object.fromEntries(Object.entries(CHANNELS).map(([channel, id]) => [channel, Number($(id).value) || 0])),
    shots: $("noise-shots").value === "" ? null : Number($("noise-shots").value),
    seed: 0,
  });

  return {
    settings,
    // How many re-draws show the spread of the Q-values: with shots only.
    get spreadDraws() {
      return settings().shots ? SPREAD_DRAWS : 0;
    },
    // Applies the setting to `model`; on a refused value, says why and keeps the exact circuit.
    applyTo(model) {
      try {
        model.setMeasurement(settings());
        $("noise-status").textContent = note;
        $("noise-status").classList.remove("error");
      } catch (err) {
        model.setMeasurement({});
        $("noise-status").textContent = `not applied: ${err.message}`;
        $("noise-status").classList.add("error");
      }
    },
    // Sets the panel to the measurement a recording was played under (`{noise, shots}`), for the
    // caller to apply to the model it installs.
    showMeasurement(measurement) {
      fill({ ...measurement.noise, shots: measurement.shots });
    },
    saveTo(params) {
      const s = settings();
      if (Object.values(s.noise).some((v) => v > 0)) params.set("noise", Object.values(s.noise).join(","));
      if (s.shots) params.set("shots", String(s.shots));
    },
    restoreFrom(params) {
      const strengths = params.get("noise")?.split(",").map(Number) ?? [];
      for (const [k, id] of Object.values(CHANNELS).entries()) $(id).value = String(strengths[k] ?? 0);
      $("noise-shots").value = params.get("shots") ?? "";
    },
  };
}
