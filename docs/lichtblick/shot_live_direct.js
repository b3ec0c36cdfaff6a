// Lichtblick connected DIRECTLY (no subproto_proxy.py) to a live `quadstep fly --live` (Foxglove WebSocket),
// layout imported; saves the Problems tab text (-problems.txt) while the flight runs.
// usage: node shot_live_direct.js WS_URL OUT_PNG [WAIT_S] [LAYOUT_JSON]
const fs = require("fs");
const { launch, stubFilePicker, importLayoutViaMenu, collectPanelErrors } = require("./lib");
const APP = process.env.APP ?? "http://127.0.0.1:8080/";
const [ws = "ws://127.0.0.1:8765", out = "/work/fox/shots/live-direct-front.png", waitS = "20",
       layoutPath = "/work/main/docs/foxglove-layout.json"] = process.argv.slice(2);
const base = out.replace(/\.png$/, "");
(async () => {
  const { ctx, page, logs } = await launch();
  await stubFilePicker(ctx, [{ name: "foxglove-layout.json", content: fs.readFileSync(layoutPath, "utf8") }]);
  const url = `${APP}?ds=foxglove-websocket&ds.url=${encodeURIComponent(ws)}`;
  console.log("open", url);
  await page.goto(url);
  await page.waitForSelector('[data-testid="AppMenuButton"]', { timeout: 60000 });
  await page.waitForTimeout(3000);
  await importLayoutViaMenu(page);
  let fly;
  if (process.env.FLY_CMD) {
    // start the flight only now: Lichtblick retries the connection every 3 s, so it sees the take-off
    await page.waitForTimeout(2000);
    console.log("start flight:", process.env.FLY_CMD, new Date().toISOString());
    fly = require("child_process").spawn("bash", ["-c", process.env.FLY_CMD], { stdio: "ignore" });
    // wait for the first /truth data: the player's source name shows the server's name
    await page.getByText(/quadstep run-/).first().waitFor({ timeout: 30000 }).catch(() => {});
    console.log("connected", new Date().toISOString());
  }
  await page.waitForTimeout(Number(waitS) * 1000);
  await page.evaluate(() => { document.activeElement?.blur(); window.getSelection()?.removeAllRanges(); });
  await page.keyboard.press("[");
  await page.waitForTimeout(2500);
  await page.screenshot({ path: out });
  console.log("main shot taken", new Date().toISOString());
  await page.keyboard.press("[");
  await page.waitForTimeout(1000);
  await page.getByRole("tab", { name: /Problems/ }).first().click();
  await page.waitForTimeout(1000);
  await page.screenshot({ path: base + "-problems.png" });
  console.log("=== top bar ===\n" + (await page.locator("header, [class*=AppBar]").first().innerText().catch(() => "")));
  console.log("=== Problems tab === 'No problems found' shown:", await page.getByText("No problems found").count());
  const sidebarText = await page.evaluate(() => {
    const t = Array.from(document.querySelectorAll('[role="tab"]')).find((e) => /Problems/.test(e.textContent));
    let e = t; let best = "";
    for (let d = 0; d < 10 && e; d++) { e = e.parentElement; if (e && e.getBoundingClientRect().width < 600) best = e.innerText; }
    return best;
  });
  console.log("=== left sidebar ===\n" + sidebarText);
  const noProblems = await page.getByText("No problems found").count();
  const failed = await page.getByText(/Connection failed/).count();
  fs.writeFileSync(base + "-problems.txt", `taken ${new Date().toISOString()} (flight running)\n` +
    `'No problems found' shown: ${noProblems}\n'Connection failed' shown: ${failed}\n--- top bar ---\n` +
    (await page.locator("header, [class*=AppBar]").first().innerText().catch(() => "")) +
    "\n--- left sidebar (Problems tab) ---\n" + sidebarText + "\n");
  console.log("=== 'Connection failed' shown:", failed);
  if (process.env.PANEL_ERRORS) {
    const errs = await collectPanelErrors(page, base);
    fs.writeFileSync(base + "-panel-errors.json", JSON.stringify(errs, null, 2));
    for (const e of errs) console.log(`=== panel ${e.panel}: ${e.header} === ERRORS: ` + JSON.stringify(e.errors));
  }
  console.log("=== console (deduplicated) ===\n" + [...new Set(logs.filter((l) => !/GPU stall|Renderer initialized|renderer \(/.test(l)))].join("\n"));
  await ctx.close();
})().catch((e) => { console.error(e); process.exit(1); });
