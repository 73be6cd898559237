// Opens a page in Debian's headless chromium with puppeteer-core (which never downloads a browser),
// waits for window.result or window.error, prints {"result": …} or {"error": …} as one JSON line.
// Usage: node drive.cjs CHROMIUM URL [timeout_ms]
const puppeteer = require("puppeteer-core");

(async () => {
  const [executablePath, url, timeout = "60000"] = process.argv.slice(2);
  const browser = await puppeteer.launch({
    executablePath, headless: true,
    args: ["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-first-run"],
  });
  const logs = [];
  try {
    const page = await browser.newPage();
    page.on("console", (m) => logs.push(`${m.type()}: ${m.text()}`));
    page.on("pageerror", (e) => logs.push(`pageerror: ${e.message}`));
    page.on("requestfailed", (r) => logs.push(`requestfailed: ${r.url()}`));
    await page.goto(url, { waitUntil: "load", timeout: Number(timeout) });
    await page.waitForFunction("window.result !== undefined || window.error !== undefined",
                               { timeout: Number(timeout) });
    const out = await page.evaluate(() => (window.error !== undefined ? { error: window.error } : { result: window.result }));
    out.logs = logs;
    console.log(JSON.stringify(out));
  } catch (e) {
    console.log(JSON.stringify({ error: String(e), logs }));
  } finally {
    await browser.close();
  }
})();
