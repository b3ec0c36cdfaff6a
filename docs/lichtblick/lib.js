// Shared helpers for driving Lichtblick (web build) in headless Chromium with playwright-core.
const { chromium } = require("/work/fox/node_modules/playwright-core");
const fs = require("fs");
const os = require("os");
const path = require("path");

async function launch({ width = 1600, height = 1000 } = {}) {
  const userDataDir = fs.mkdtempSync(path.join(os.tmpdir(), "lb-chrome-"));
  const ctx = await chromium.launchPersistentContext(userDataDir, {
    executablePath: "/usr/bin/chromium",
    headless: true,
    viewport: { width, height },
    deviceScaleFactor: 1,
    args: [
      "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
      "--disable-background-networking", "--disable-component-update", "--disable-sync",
      "--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
    ],
  });
  const page = ctx.pages()[0] ?? (await ctx.newPage());
  const logs = [];
  page.on("console", (m) => logs.push(`[${m.type()}] ${m.text()}`));
  page.on("pageerror", (e) => logs.push(`[pageerror] ${e.message}`));
  ctx.on("page", (p) => p.on("console", (m) => logs.push(`[popup ${m.type()}] ${m.text()}`)));
  return { ctx, page, logs, userDataDir };
}

// Lichtblick imports layouts through window.showOpenFilePicker (File System Access API), which a
// headless browser cannot answer; replace it with one that hands over the given files.
async function stubFilePicker(ctx, files /* [{name, content}] */) {
  await ctx.addInitScript((files) => {
    window.showOpenFilePicker = async () =>
      files.map((f) => ({
        kind: "file",
        name: f.name,
        getFile: async () => new File([f.content], f.name, { type: "application/json" }),
      }));
  }, files);
}

// Note: App menu → View → "Import layout from file…" does nothing in this Lichtblick build
// (CurrentLayoutProvider's setCurrentLayout is a no-op `() => {}`), so use the Layouts sidebar tab's
// "Import layout" button (LayoutBrowser: layoutManager.saveNewLayout + select), the path that works.
async function importLayoutViaMenu(page) {
  await page.getByRole("tab", { name: "Layouts" }).first().click();
  await page.waitForTimeout(500);
  await page.locator('button[aria-label="Import layout"]').or(page.getByText("Import from file…")).first().click();
}

module.exports = { launch, stubFilePicker, importLayoutViaMenu };

// Seconds shown by the playback time display ("1970-01-01 12:00:05.000 AM GMT" → 5.0 since midnight).
async function playbackSeconds(page) {
  const t = await page.locator('[data-testid="PlaybackTime-text"] input').first().inputValue().catch(() => "");
  const m = t.match(/(\d+):(\d+):(\d+(?:\.\d+)?)\s*(AM|PM)?/);
  if (!m) return NaN;
  let h = Number(m[1]) % 12; if (m[4] === "PM") h += 12; if (!m[4]) h = Number(m[1]);
  return h * 3600 + Number(m[2]) * 60 + Number(m[3]);
}

async function playUntil(page, seconds, timeoutMs = 120000) {
  await page.locator('button[title="Play"]').first().click();
  const t0 = Date.now();
  while (Date.now() - t0 < timeoutMs) {
    const s = await playbackSeconds(page);
    if (s >= seconds) break;
    await page.waitForTimeout(100);
  }
  await page.locator('button[title="Pause"]').first().click().catch(() => {});
  return playbackSeconds(page);
}

// Open each panel's settings (left sidebar "Panel" tab), expand every node of its settings tree,
// and collect the tree's text and the tooltips of its error icons.
async function collectPanelErrors(page, shotPrefix) {
  const out = [];
  const gears = page.locator('button[title="Settings"]');
  const n = await gears.count();
  for (let i = 0; i < n; i++) {
    await gears.nth(i).click();
    await page.waitForTimeout(1200);
    for (let pass = 0; pass < 4; pass++) {
      const closed = page.locator('[data-testid^="settings__nodeHeaderToggle__"]:has(> div > [data-testid="ArrowRightIcon"])');
      const c = await closed.count();
      let clicked = 0;
      for (let j = 0; j < c; j++) { await closed.first().click().catch(() => {}); clicked++; await page.waitForTimeout(150); }
      if (!clicked) break;
    }
    await page.waitForTimeout(500);
    const treeText = await page.evaluate(() => {
      const t = document.querySelector('[data-testid^="settings__nodeHeaderToggle__"]');
      let e = t, best = "";
      for (let d = 0; d < 14 && e; d++) { e = e.parentElement; if (e && / panel\n/.test(e.innerText) && e.getBoundingClientRect().width < 600) best = e.innerText; }
      return best;
    });
    if (shotPrefix) await page.screenshot({ path: `${shotPrefix}-settings-${i}.png` });
    const errIcons = page.locator('.MuiSvgIcon-colorError');
    const k = await errIcons.count();
    const errs = [];
    for (let j = 0; j < k; j++) {
      const ic = errIcons.nth(j);
      if (!(await ic.isVisible().catch(() => false))) continue;
      await ic.hover().catch(() => {});
      await page.waitForTimeout(500);
      const tip = await page.locator('[role="tooltip"]').allInnerTexts().catch(() => []);
      const row = await ic.evaluate((el) => {
        let e = el; for (let d = 0; d < 6 && e; d++) { e = e.parentElement; if (e && e.innerText && e.innerText.trim()) return e.innerText.trim().split("\n")[0]; }
        return "";
      }).catch(() => "");
      errs.push({ row, tooltip: tip.join(" | ") });
      await page.mouse.move(5, 995);
      await page.waitForTimeout(200);
    }
    out.push({ panel: i, header: treeText.split("\n")[0], treeText, errors: errs });
  }
  return out;
}

module.exports.playbackSeconds = playbackSeconds;
module.exports.playUntil = playUntil;
module.exports.collectPanelErrors = collectPanelErrors;
