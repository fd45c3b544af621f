// Fine-tuning in a worker (finetune-worker.js): the trainer's own DQN update on the recording's
// transitions, from the trainer's hyperparameters (dqnDefaults), which the worker checks as the
// trainer does.
import { $ } from "./dom.js";
import { drawLineChart } from "./panels/chart.js";

const drawChart = (canvas, values) => drawLineChart(canvas, [{ colour: "#2b7bd6", length: values.length, value: (k) => values[k] }]);

// `groups`: the trainer's learning-rate groups; `defaults`: its DQN hyperparameters;
// `source()`: the {modelBytes, recordingBytes, measurement} to fine-tune; `onModel(bytes, final)`: takes
// each snapshot the worker sends and returns whether it could be shown; `onChange()`: a
// setting changed.
export function createFineTune({ groups, defaults, source, onModel, onChange }) {
  const ft = { worker: null, running: false, losses: [], meanQ: [], started: 0, updates: 0 };
  const status = $("ft-status");

  $("ft-groups").replaceChildren(
    ...groups.map((group) => {
      const label = document.createElement("label");
      const on = Object.assign(document.createElement("input"), {
        type: "checkbox",
        id: `ft-on-${group}`,
        checked: group === "pqc" || group === "post",
      });
      const rate = Object.assign(document.createElement("input"), {
        type: "number",
        id: `ft-lr-${group}`,
        min: "0",
        step: "any",
        value: String(defaults.lr[group]),
      });
      rate.className = "rate";
      label.append(on, ` ${group} `, rate);
      return label;
    }),
  );
  $("ft-scale").value = String(defaults.reward_scale);
  $("ft-batch").value = String(defaults.batch_size);

  // An unticked group is frozen (rate 0); a ticked one's rate goes to the trainer's checks as typed.
  const rates = () => Object.fromEntries(groups.map((g) => [g, $(`ft-on-${g}`).checked ? Number($(`ft-lr-${g}`).value) : 0]));
  const settings = () => ({
    dqn: { ...defaults, lr: rates(), reward_scale: Number($("ft-scale").value), batch_size: Number($("ft-batch").value) },
    seed: 0,
  });

  for (const input of $("ft-groups").querySelectorAll("input")) {
    input.addEventListener("change", () => {
      ft.worker?.postMessage({ type: "rates", rates: rates() });
      onChange();
    });
  }
  for (const id of ["ft-scale", "ft-batch"]) $(id).addEventListener("change", onChange);

  function stop() {
    if (ft.worker && ft.running) ft.worker.postMessage({ type: "stop" });
    ft.running = false;
    $("ft-start").disabled = false;
    $("ft-start").textContent = ft.worker ? "Resume" : "Start";
    $("ft-stop").disabled = true;
  }

  function end() {
    ft.worker?.terminate();
    ft.worker = null;
    stop();
  }

  function onMessage({ data }) {
    if (data.type === "error") {
      status.textContent = data.message;
      end();
      return;
    }
    if (data.type === "progress") {
      ft.updates = data.updates;
      ft.losses.push(data.loss);
      ft.meanQ.push(data.mean_max_q);
      drawChart($("ft-loss"), ft.losses);
      drawChart($("ft-q"), ft.meanQ);
      const seconds = (performance.now() - ft.started) / 1000;
      const live =
        data.active_features > 0
          ? `live conv features ${(100 * data.active_features).toFixed(1)}%`
          : "no live conv feature: the conv stack's ReLUs died, so the model no longer sees the screen (reload the model and lower the conv rates)";
      status.textContent = `${data.updates} updates · ${(data.updates / Math.max(seconds, 1e-3)).toFixed(1)} updates/s · loss ${data.loss.toPrecision(3)} · ${live}`;
      status.dataset.updates = String(data.updates);
      status.dataset.losses = JSON.stringify(ft.losses);
    }
    if (data.type === "checkpoint" && onModel(data.bytes, data.final)) {
      $("ft-download").disabled = false;
      if (data.final) {
        status.textContent += " · stopped; the panels show this model";
        status.dataset.stopped = "true";
      }
    }
  }

  function start() {
    if (ft.running) return;
    if (!ft.worker) {
      ft.worker = new Worker("finetune-worker.js", { type: "module" });
      ft.worker.onmessage = onMessage;
      ft.worker.onerror = (e) => {
        status.textContent = `the fine-tune worker failed: ${e.message}`;
        stop();
      };
      const { modelBytes, recordingBytes, measurement } = source();
      ft.worker.postMessage({ type: "start", checkpoint: modelBytes, recording: recordingBytes, settings: settings(), measurement });
      ft.started = performance.now();
    } else {
      ft.worker.postMessage({ type: "resume" });
    }
    ft.running = true;
    $("ft-start").disabled = true;
    $("ft-stop").disabled = false;
    status.textContent = "starting…";
    delete status.dataset.stopped;
  }

  $("ft-start").addEventListener("click", start);
  $("ft-stop").addEventListener("click", stop);

  return {
    stop,
    end,
    get updates() {
      return ft.updates;
    },

    // A new model: offer the groups it has (a classical model has `hidden`, not `pqc`) and clear the charts.
    reset(modelGroups) {
      const present = new Set(modelGroups);
      for (const g of groups) {
        const [on, rate] = [$(`ft-on-${g}`), $(`ft-lr-${g}`)];
        on.disabled = rate.disabled = !present.has(g);
        if (on.disabled) on.checked = false;
        on.parentElement.title = on.disabled ? `this model has no ${g} layer` : "";
      }
      Object.assign(ft, { losses: [], meanQ: [], updates: 0 });
      drawChart($("ft-loss"), []);
      drawChart($("ft-q"), []);
      $("ft-download").disabled = true;
      status.textContent = "";
    },

    // The settings as URL parameters, and back.
    saveTo(params) {
      params.set("train", groups.filter((g) => $(`ft-on-${g}`).checked).join(","));
      for (const g of groups) params.set(`lr.${g}`, $(`ft-lr-${g}`).value);
      params.set("scale", $("ft-scale").value);
      params.set("batch", $("ft-batch").value);
    },
    restoreFrom(params) {
      const train = params.get("train");
      if (train !== null) for (const g of groups) $(`ft-on-${g}`).checked = train.split(",").includes(g);
      for (const g of groups) if (params.has(`lr.${g}`)) $(`ft-lr-${g}`).value = params.get(`lr.${g}`);
      if (params.has("scale")) $("ft-scale").value = params.get("scale");
      if (params.has("batch")) $("ft-batch").value = params.get("batch");
    },
  };
}
