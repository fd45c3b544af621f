// What the end-to-end test and the page benchmark share: web/ served on an ephemeral localhost
// port, and Debian's Chromium started the way this machine needs it.
import { createServer } from "node:http";
import { readFile } from "node:fs/promises";
import { extname, join, normalize } from "node:path";
import { fileURLToPath } from "node:url";
import { chromium } from "playwright-core";

export const WEB = fileURLToPath(new URL("../../web/", import.meta.url));
const TYPES = { ".html": "text/html", ".js": "text/javascript", ".css": "text/css", ".wasm": "application/wasm" };

/** Serves web/ statically; resolves to { base, close }. */
export async function serveWeb() {
  const server = createServer(async (req, res) => {
    const requested = normalize(decodeURIComponent(new URL(req.url, "http://x").pathname)).replace(/^\/+/, "");
    const path = requested === "" || requested === "." ? "index.html" : requested;
    try {
      if (path.startsWith("..")) throw new Error("outside web/");
      const body = await readFile(join(WEB, path));
      res.writeHead(200, { "content-type": TYPES[extname(path)] ?? "application/octet-stream" });
      res.end(body);
    } catch {
      res.writeHead(404).end();
    }
  });
  await new Promise((resolve) => server.listen(0, "127.0.0.1", resolve));
  return { base: `http://127.0.0.1:${server.address().port}/`, close: () => server.close() };
}

export function launchChromium() {
  return chromium.launch({
    executablePath: "/usr/bin/chromium",
    args: ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update", "--disable-sync", "--no-first-run"],
  });
}

/** Opens the playground (at `hash`, if given) and waits until it has drawn its first frame. */
export async function openPlayground(browser, base, hash = "") {
  const page = await browser.newPage({ viewport: { width: 1400, height: 1800 } });
  await page.goto(base + hash);
  await page.waitForFunction(() => document.body.dataset.ready === "true", null, { timeout: 60_000 });
  return page;
}
