// What the end-to-end test and the page benchmark share: web/ served on an ephemeral localhost
// port, and Debian's Chromium started the way this machine needs it.

import { readFile } from "node:fs/promises";
import { createServer } from "node:http";
import { extname, join, normalize } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

export const WEB = fileURLToPath(new URL("../../web/", import.meta.url));
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".wasm": "application/wasm", ".svg": "image/svg+xml" };

// Headers that make the page cross-origin isolated, which gives it a timer of microseconds where
// it otherwise has one of 0.1 ms: the page benchmark times frames of about a millisecond.
const ISOLATED = { "cross-origin-opener-policy": "same-origin", "cross-origin-embedder-policy": "require-corp" };

/** Serves `root` (web/) statically, cross-origin isolated if `isolated`; resolves to { base, close }. */
export async function serveWeb(root = WEB, { isolated = false } = {}) {
  const server = createServer(async (req, res) => {
    const requested = normalize(decodeURIComponent(new URL(req.url, "http://x").pathname)).replace(/^\/+/, "");
    const path = requested === "" || requested === "." ? "index.html" : requested;
    try {
      if (path.startsWith("..")) throw new Error("outside web/");
      const body = await readFile(join(root, path));
      res.writeHead(200, { "content-type": TYPES[extname(path)] ?? "application/octet-stream", ...(isolated ? ISOLATED : {}) });
      res.end(body);
    } catch {
      res.writeHead(404).end();
    }
  });
  await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
  return { base: `http://127.0.0.1:${server.address().port}/`, close: () => server.close() };
}

/** A float32 tensor of a safetensors checkpoint, read from the file without the page's help. */
export async function checkpointTensor(path, tensor) {
  const bytes = await readFile(path);
  const headerLength = Number(bytes.readBigUInt64LE(0));
  const entry = JSON.parse(bytes.subarray(8, 8 + headerLength).toString())[tensor];
  if (entry?.dtype !== "F32") throw new Error(`${path}: no float32 tensor ${tensor}`);
  const [start, end] = entry.data_offsets.map((o) => 8 + headerLength + o);
  return Array.from({ length: (end - start) / 4 }, (_, i) => bytes.readFloatLE(start + 4 * i));
}

export function launchChromium() {
  return chromium.launch({
    executablePath: "/usr/bin/chromium",
    args: [
      "--no-sandbox",
      "--disable-gpu",
      "--disable-background-networking",
      "--disable-component-update",
      "--disable-sync",
      "--no-first-run",
    ],
  });
}

/** Collects in `errors` what goes wrong on `page`: an uncaught exception, or an error in its console,
 * where Chromium reports a file the page asked for and did not get, or a blocked resource. The page
 * itself never logs an error. */
export function collectErrors(page, errors, label = "") {
  const named = (text) => (label ? `${label}: ${text}` : text);
  page.on("pageerror", (e) => errors.push(named(e.message)));
  page.on("console", (m) => {
    if (m.type() === "error") errors.push(named(`${m.text()} (${m.location().url})`));
  });
}

/** Opens the playground (at `hash`, if given), its errors collected in `errors` when given, and waits
 * until it has drawn its first frame. */
export async function openPlayground(browser, base, hash = "", { errors, label } = {}) {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1800 } });
  if (errors) collectErrors(page, errors, label);
  await page.goto(base + hash);
  await page.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
  return page;
}
