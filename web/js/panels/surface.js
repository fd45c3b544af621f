// Q-value surfaces: each action's Q as two latent inputs sweep a range, the others held at the
// episode's mean (the wasm module computes both).
import { FeatureMean, Model } from "../../pkg/qrl_wasm.js";
import { $ } from "../dom.js";

const SLICE = 256; // steps averaged between two repaints of the progress
const RESOLUTION = 48;

function episodeAt(info, step) {
  return info.episodes.find((e) => step >= e.first_step && step < e.first_step + e.steps) ?? info.episodes[0];
}

// The episode's mean conv features, summed in slices so that the page stays live and counts.
// A copy of the model does the sums: fine-tuning may replace the shown one meanwhile.
async function episodeFeatures(view, episode, out) {
  const { replay, modelBytes } = view();
  const model = Model.fromCheckpoint(modelBytes);
  const mean = new FeatureMean();
  try {
    const end = episode.first_step + episode.steps;
    for (let from = episode.first_step; from < end; from += SLICE) {
      out.textContent = `averaging the conv features over the episode: ${mean.steps.toLocaleString()} of ${episode.steps.toLocaleString()} steps…`;
      await new Promise((r) => setTimeout(r, 0));
      if (view().replay !== replay) throw new Error("another recording was loaded while the features were averaged: draw again");
      mean.add(model, replay, from, Math.min(end, from + SLICE));
    }
    return mean.mean();
  } finally {
    mean.free();
    model.free();
  }
}

function drawSurfaces(values, actionNames, range, i, j) {
  const actions = actionNames.length;
  let lo = Infinity;
  let hi = -Infinity;
  for (const v of values) {
    lo = Math.min(lo, v);
    hi = Math.max(hi, v);
  }
  const container = $("surfaces");
  container.replaceChildren(
    ...actionNames.map((name, a) => {
      const figure = document.createElement("figure");
      const canvas = Object.assign(document.createElement("canvas"), {
        width: RESOLUTION,
        height: RESOLUTION,
        className: "pixelated surface",
      });
      const img = new ImageData(RESOLUTION, RESOLUTION);
      for (let row = 0; row < RESOLUTION; row++) {
        for (let col = 0; col < RESOLUTION; col++) {
          const v = (values[(row * RESOLUTION + col) * actions + a] - lo) / (hi - lo || 1);
          // dark blue to yellow
          img.data.set(
            [Math.round(40 + 215 * v), Math.round(30 + 200 * v), Math.round(120 - 90 * v), 255],
            ((RESOLUTION - 1 - row) * RESOLUTION + col) * 4,
          );
        }
      }
      canvas.getContext("2d").putImageData(img, 0, 0);
      const caption = document.createElement("figcaption");
      caption.textContent = `Q(${name}): input ${i} up (0–${range}), input ${j} across`;
      figure.append(canvas, caption);
      return figure;
    }),
  );
  const legend = document.createElement("p");
  legend.className = "muted";
  legend.textContent = `colour from ${lo.toFixed(4)} (dark) to ${hi.toFixed(4)} (light)`;
  container.append(legend);
}

// `view()` gives the shown {model, modelBytes, replay, info, step}.
export function bindSurfaces(view) {
  let mean = null; // {model, episode, features}: belongs to one model and one episode
  $("surface-go").addEventListener("click", async () => {
    const out = $("surface-status");
    const v = view();
    try {
      const i = Number($("surface-i").value);
      const j = Number($("surface-j").value);
      const range = Number($("surface-range").value);
      const episode = episodeAt(v.info, v.step);
      if (mean?.model !== v.model || mean.episode !== episode.first_step) {
        $("surface-go").disabled = true;
        mean = { model: v.model, episode: episode.first_step, features: await episodeFeatures(view, episode, out) };
      }
      drawSurfaces(v.model.qSurface(mean.features, i, j, 0, range, RESOLUTION), v.info.action_names, range, i, j);
      out.textContent = "";
    } catch (err) {
      out.textContent = err.message;
    } finally {
      $("surface-go").disabled = false;
    }
  });
}
