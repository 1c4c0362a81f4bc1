// Drives the installed Chromium through puppeteer-core: opens the quadapt
// web view, samples its state twice, collects console errors and page
// errors, saves a screenshot, prints one JSON object on stdout.
//
// usage: node web_view.js URL SCREENSHOT.png [GAP_MS]
// env: QUADAPT_PUPPETEER (the puppeteer-core package dir), QUADAPT_CHROMIUM
"use strict";
const puppeteer = require(process.env.QUADAPT_PUPPETEER);

async function main() {
  const [url, shot, gapArg] = process.argv.slice(2);
  const gap = Number(gapArg || 1500);
  const errors = [];
  const browser = await puppeteer.launch({
    executablePath: process.env.QUADAPT_CHROMIUM,
    headless: true,
    // Root in a container: no user namespace for the sandbox.
    args: ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
  });
  try {
    const page = await browser.newPage();
    await page.setViewport({ width: 1280, height: 1300 });
    page.on("console", (m) => {
      if (m.type() === "error") errors.push("console: " + m.text());
    });
    page.on("pageerror", (e) => errors.push("pageerror: " + (e && e.message ? e.message : String(e))));
    page.on("requestfailed", (r) => {
      // The stream is cut when the program ends; anything else is a fault.
      if (!r.url().endsWith("/api/stream")) errors.push("requestfailed: " + r.url() + " " + (r.failure() || {}).errorText);
    });
    page.on("response", (r) => {
      if (r.status() >= 400) errors.push("http " + r.status() + ": " + r.url());
    });
    await page.goto(url, { waitUntil: "load", timeout: 20000 });
    const read = () =>
      page.evaluate(() => {
        const q = window.quadapt;
        const canvases = document.querySelectorAll("canvas").length;
        return Object.assign({}, q, {
          canvases,
          readout_t: document.getElementById("r-t").textContent,
          readout_n: document.getElementById("r-n").textContent,
          xi_cells: Array.from(document.querySelectorAll("#xi-table tbody td")).map((td) => td.textContent),
          events: document.querySelectorAll("#events li").length,
        });
      });
    await page.waitForFunction(() => window.quadapt && window.quadapt.samples >= 5, { timeout: 30000 });
    const first = await read();
    await new Promise((r) => setTimeout(r, gap));
    const second = await read();
    await page.screenshot({ path: shot, fullPage: true });
    process.stdout.write(JSON.stringify({ first, second, errors }) + "\n");
  } finally {
    await browser.close();
  }
}

main().catch((e) => {
  process.stdout.write(JSON.stringify({ fatal: String(e && e.stack ? e.stack : e) }) + "\n");
  process.exit(2);
});
