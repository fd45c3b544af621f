// The network's panels: each conv layer's feature maps and the Q-values of the actions.
import { $, ACTION_COLOURS } from "../dom.js";

// Each layer's maps as a grid of tiles, 8 to a row, one pixel apart, drawn by wasm.
const convViews = [...document.querySelectorAll("canvas.conv")].map((canvas) => ({ canvas, ctx: canvas.getContext("2d") }));
const CONV_COLUMNS = 8;

export function drawConvMaps(model) {
  const maps = model.drawConvMaps(
    convViews.map((v) => v.ctx),
    CONV_COLUMNS,
  );
  maps.forEach(({ name, height, width, channels, max, active, channel_max }, i) => {
    const view = convViews[i];
    Object.assign(view, { name, height, width, channels, channelMax: channel_max });
    const caption = `${name}: ${channels} maps of ${height}×${width} · ${(100 * active).toFixed(0)}% above zero · largest ${max.toPrecision(3)}`;
    const figcaption = view.canvas.nextElementSibling;
    if (figcaption.textContent !== caption) figcaption.textContent = caption;
  });
}

// Pointing at a tile names its map and its largest value on this frame.
export function bindConvHover() {
  for (const view of convViews) {
    view.canvas.addEventListener("mousemove", (e) => {
      if (!view.channelMax) return;
      const rect = view.canvas.getBoundingClientRect();
      const x = ((e.clientX - rect.left) / rect.width) * view.canvas.width;
      const y = ((e.clientY - rect.top) / rect.height) * view.canvas.height;
      const c = Math.floor(y / (view.height + 1)) * CONV_COLUMNS + Math.floor(x / (view.width + 1));
      view.canvas.title =
        c < view.channels
          ? `${view.name} map ${c}: largest ${view.channelMax[c].toPrecision(3)} on this frame${view.channelMax[c] > 0 ? "" : " (dead here)"}`
          : "";
    });
  }
}

function qRow(a) {
  const row = document.createElement("div");
  row.className = "qrow";
  const label = document.createElement("span");
  const bar = document.createElement("div");
  bar.className = "bar";
  const fill = document.createElement("span");
  fill.style.background = ACTION_COLOURS[a % ACTION_COLOURS.length];
  const range = document.createElement("i");
  range.className = "range";
  bar.append(fill, range);
  const number = document.createElement("output");
  number.className = "q-value";
  number.dataset.action = String(a);
  const tags = document.createElement("span");
  tags.className = "tags";
  row.append(label, bar, number, tags);
  return row;
}

// The model's Q-values beside the ones the native trainer recorded (`recorded.q`; a live game has
// none, only the action taken); `fineTuneUpdates` > 0 says the shown model is no longer the
// recorded one; `spread`, if given, is each action's [lowest, highest] over re-drawn shots.
export function drawQ(analysis, recorded, actionNames, fineTuneUpdates, spread) {
  const container = $("q-bars");
  const q = analysis.q;
  if (container.children.length !== q.length) container.replaceChildren(...q.map((_, a) => qRow(a)));
  const scale = Math.max(...q.map(Math.abs), ...(recorded.q ?? []).map(Math.abs), ...(spread ?? []).flat().map(Math.abs), 1e-6);
  const at = (v) => 50 + (v / scale) * 50;
  q.forEach((value, a) => {
    const [label, bar, number, tags] = container.children[a].children;
    if (label.textContent !== actionNames[a]) label.textContent = actionNames[a];
    const [fill, range] = bar.children;
    fill.style.left = `${50 + Math.min(0, value / scale) * 50}%`;
    fill.style.width = `${(Math.abs(value) / scale) * 50}%`;
    range.hidden = !spread;
    if (spread) {
      range.style.left = `${at(spread[a][0])}%`;
      range.style.width = `${at(spread[a][1]) - at(spread[a][0])}%`;
      range.dataset.low = String(spread[a][0]);
      range.dataset.high = String(spread[a][1]);
    }
    number.value = value.toFixed(5);
    tags.textContent = [a === analysis.greedy ? "greedy" : "", a === recorded.action ? "taken" : ""].filter(Boolean).join(" · ");
  });
  if (!recorded.q) {
    delete container.dataset.maxDiff;
    $("q-parity").textContent = "live: the shown model's Q-values on the emulator's frames";
    return;
  }
  const diff = Math.max(...q.map((v, a) => Math.abs(v - recorded.q[a])));
  container.dataset.maxDiff = String(diff);
  $("q-parity").textContent =
    fineTuneUpdates > 0
      ? `fine-tuned model (${fineTuneUpdates} updates); the native model recorded ${recorded.q.map((v) => v.toFixed(4)).join(", ")}`
      : `the native trainer recorded ${recorded.q.map((v) => v.toFixed(5)).join(", ")}: largest difference ${diff.toExponential(1)}`;
}
