// The circuit page (web/circuit.html) against cirq: its sliders and θ presets are set to the first
// two cases of tests/data/pqc, and every qubit's <Z> the page shows must be cirq's; the
// diagram must show the angles the simulation was given.

import assert from "node:assert/strict";
import { readFile } from "node:fs/promises";
import { join } from "node:path";
import { after, before, test } from "node:test";
import { fileURLToPath } from "node:url";
import { checkpointTensor, collectErrors, launchChromium, serveWeb, WEB } from "./harness.mjs";

const CASES = fileURLToPath(new URL("../data/pqc/cases.json", import.meta.url));

let server, browser, page;
const pageErrors = [];

before(async () => {
  server = await serveWeb();
  browser = await launchChromium();
  page = await browser.newPage({ viewport: { width: 1400, height: 1200 } });
  collectErrors(page, pageErrors);
  await page.goto(`${server.base}circuit.html`);
  await page.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
});

after(async () => {
  await browser?.close();
  server?.close();
});

const shownZ = () => page.$$eval("#qubits tbody tr", (rows) => rows.map((r) => Number(r.dataset.z)));

async function setInputs(inputs) {
  await page.$$eval(
    "#inputs input[type=range]",
    (sliders, values) =>
      sliders.forEach((s, k) => {
        s.value = String(Math.round(values[k] * 100));
        s.dispatchEvent(new Event("input"));
      }),
    inputs,
  );
}

test("the circuit page shows cirq's <Z> for the reference cases, and the diagram its angles", async () => {
  const cases = JSON.parse(await readFile(CASES, "utf8"));
  // Cases 1 and 0: θ_j = 0.01 (j+1) (the page's default), x = 0, then x_k = 0.1 (k+1) - 0.8.
  for (const c of [cases[1], cases[0]]) {
    assert.deepEqual([c.qubits, c.layers], [4, 4]);
    c.theta.forEach((t, j) => {
      assert.ok(Math.abs(t - 0.01 * (j + 1)) < 1e-12, "the case uses the page's θ ramp");
    });
    await setInputs(c.inputs);
    const z = await shownZ();
    assert.equal(z.length, 4);
    z.forEach((v, i) => {
      assert.ok(Math.abs(v - c.expectations[i]) <= 1e-6, `q${i}: page ${v}, cirq ${c.expectations[i]}`);
    });
    const labels = await page.$$eval("#diagram text[data-angle^=x]", (els) =>
      Object.fromEntries(els.map((e) => [e.dataset.angle, e.textContent])),
    );
    assert.equal(Object.keys(labels).length, 16);
    c.inputs.forEach((x, k) => {
      assert.equal(labels[`x${k}`], x.toFixed(2), `the diagram's x${k}`);
    });
    assert.equal(await page.textContent('#diagram text[data-angle="θ59"]'), (0.6).toFixed(2), "the diagram's last θ");
  }
  // The trained Pong model's θ, as its checkpoint file holds them, under the diagram's gates.
  const before = await shownZ();
  await page.check('input[name="theta"][value="pong"]');
  await page.waitForFunction(() => document.body.dataset.theta === "pong");
  const theta = await checkpointTensor(join(WEB, "assets", "pong.safetensors"), "pqc.theta");
  assert.equal(theta.length, 60);
  const labels = await page.$$eval("#diagram text[data-angle^=θ]", (els) =>
    Object.fromEntries(els.map((e) => [e.dataset.angle, e.textContent])),
  );
  theta.forEach((t, j) => {
    assert.equal(labels[`θ${j}`], t.toFixed(2), `the diagram's θ${j}`);
  });
  assert.notDeepEqual(await shownZ(), before, "other angles θ, other <Z>");
  // A slider moved alone changes the state: the values are live, not a table.
  const trained = await shownZ();
  await page.$eval("#x0", (s) => {
    s.value = "157";
    s.dispatchEvent(new Event("input"));
  });
  assert.notDeepEqual(await shownZ(), trained);
  assert.deepEqual(pageErrors, []);
});
