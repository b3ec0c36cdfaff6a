// Lichtblick showing a real quadstep run's trace.mcap with docs/foxglove-layout.json imported.
// usage: node shot_mcap.js [MCAP_URL] [PLAY_TO_SECONDS] [LAYOUT_JSON] [OUT_PNG]
// The app and the mcap are served by scripts/serve.py (HTTP Range support) on 127.0.0.1:8080.
// Opens ds=remote-file at the start, imports the layout (Layouts tab → Import), plays to mid-flight
// (so the Log panel has received the /log messages), pauses, screenshots.
const fs = require("fs");
const { launch, stubFilePicker, importLayoutViaMenu, playUntil, collectPanelErrors } = require("./lib");
const APP = process.env.APP ?? "http://127.0.0.1:8080/";
const [mcapUrl = "http://127.0.0.1:8080/data/run1/trace.mcap",
       playTo = "3",
       layoutPath = "/work/main/docs/foxglove-layout.json",
       out = "/work/fox/shots/mcap.png"] = process.argv.slice(2);
const base = out.replace(/\.png$/, "");

(async () => {
  const { ctx, page, logs } = await launch();
  await stubFilePicker(ctx, [{ name: "foxglove-layout.json", content: fs.readFileSync(layoutPath, "utf8") }]);
  const url = `${APP}?ds=remote-file&ds.url=${encodeURIComponent(mcapUrl)}&time=1970-01-01T00:00:00.000Z`;
  console.log("open", url);
  await page.goto(url);
  await page.waitForSelector('[data-testid="AppMenuButton"]', { timeout: 60000 });
  await page.waitForTimeout(3000);
  await importLayoutViaMenu(page);
  await page.waitForTimeout(12000); // let the plots preload the whole file
  const reached = await playUntil(page, Number(playTo));
  console.log("paused at", reached, "s");
  await page.waitForTimeout(4000);
  // Problems tab
  await page.getByRole("tab", { name: /Problems/ }).first().click();
  await page.waitForTimeout(1000);
  await page.screenshot({ path: base + "-problems.png" });
  console.log("=== Problems tab === 'No problems found' shown:", await page.getByText("No problems found").count());
  // Topics tab
  await page.getByRole("tab", { name: /Topics/ }).first().click();
  await page.waitForTimeout(1000);
  await page.screenshot({ path: base + "-topics.png" });
  // per-panel settings and their errors
  const errs = await collectPanelErrors(page, base);
  fs.writeFileSync(base + "-panel-errors.json", JSON.stringify(errs, null, 2));
  for (const e of errs) console.log(`=== panel ${e.panel}: ${e.header} ===\n` + e.treeText + "\nERRORS: " + JSON.stringify(e.errors));
  await page.locator('button[title="Settings"]').first().click(); // 3D settings for a shot
  await page.waitForTimeout(1000);
  await page.screenshot({ path: base + "-3d-settings.png" });
  // main shot without the sidebar
  await page.evaluate(() => { document.activeElement?.blur(); window.getSelection()?.removeAllRanges(); });
  await page.keyboard.press("[");
  await page.waitForTimeout(3000);
  await page.screenshot({ path: out });
  console.log("=== console (deduplicated) ===\n" + [...new Set(logs.filter((l) => !/GPU stall|onnection @/.test(l)))].join("\n"));
  await ctx.close();
})().catch((e) => { console.error(e); process.exit(1); });
