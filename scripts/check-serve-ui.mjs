// Drives the operator page of `step serve` in headless Chromium over the DevTools
// protocol (no npm package: the browser's debugging pipe), as a person would: pick a
// dataset instance, Run, watch the stages stream in; then choose a PNG file, edit the
// steps, switch to the baseline, Run again. Checks what is on the screen, in whatever
// scenario the server serves (its arms, objects and step texts, from /v1/options); with
// $EXPECT_SCENARIO set, the page must name that scenario.
// Usage: node check-serve-ui.mjs SERVER_URL IMAGE_PNG [SCREENSHOT_PNG]
// (the browser is $CHROMIUM with a fresh profile in $PROFILE_DIR; see check-serve-ui.sh)
import { writeFileSync } from "node:fs";
import { spawn } from "node:child_process";

const [serverUrl, imagePath, shot] = process.argv.slice(2);
const fail = (msg) => {
  console.error("check-serve-ui: " + msg);
  try { browser.kill(); } catch (e) { /* already gone */ }
  process.exit(1);
};
const sleep = (ms) => new Promise((r) => setTimeout(r, ms));
const deadline = Date.now() + 120_000;

// The browser, driven over --remote-debugging-pipe: commands on its fd 3, answers and
// events on its fd 4, each a JSON message ended by NUL. Any Node since 12 can do this.
const browser = spawn(process.env.CHROMIUM, [
  "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
  "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-quic",
  "--user-data-dir=" + process.env.PROFILE_DIR, "--remote-debugging-pipe", "about:blank",
], { stdio: ["ignore", "ignore", "pipe", "pipe", "pipe"] });
let browserLog = "";
browser.stdio[2].on("data", (d) => { browserLog += d; });
browser.on("exit", (code) => { if (!finished) fail("the browser exited (" + code + "): " + browserLog.slice(-2000)); });
let finished = false;
let nextId = 1;
let sessionId;
const pending = new Map();
const consoleErrors = [];
let inbox = "";
browser.stdio[4].on("data", (chunk) => {
  inbox += chunk.toString("utf8");
  let i;
  while ((i = inbox.indexOf("\0")) >= 0) {
    const msg = JSON.parse(inbox.slice(0, i));
    inbox = inbox.slice(i + 1);
    if (msg.id && pending.has(msg.id)) {
      const { res, rej } = pending.get(msg.id);
      pending.delete(msg.id);
      if (msg.error) rej(new Error(msg.error.message)); else res(msg.result);
    } else if (msg.method === "Runtime.exceptionThrown") {
      consoleErrors.push(msg.params.exceptionDetails.text + " " + (msg.params.exceptionDetails.exception?.description || ""));
    }
  }
});
const sendTo = (session, method, params = {}) => new Promise((res, rej) => {
  const id = nextId++;
  pending.set(id, { res, rej });
  const msg = { id, method, params };
  if (session) msg.sessionId = session;
  browser.stdio[3].write(JSON.stringify(msg) + "\0");
});
const send = (method, params = {}) => sendTo(sessionId, method, params);
let page;
while (!page && Date.now() < deadline) {
  const { targetInfos } = await sendTo(undefined, "Target.getTargets");
  page = targetInfos.find((t) => t.type === "page");
  if (!page) await sleep(50);
}
if (!page) fail("no page target in the browser");
({ sessionId } = await sendTo(undefined, "Target.attachToTarget", { targetId: page.targetId, flatten: true }));
const evaluate = async (expr) => {
  const r = await send("Runtime.evaluate", { expression: expr, returnByValue: true, awaitPromise: true });
  if (r.exceptionDetails) throw new Error(expr + ": " + r.exceptionDetails.text);
  return r.result.value;
};
const waitFor = async (expr, what, ms = 30_000) => {
  const until = Math.min(deadline, Date.now() + ms);
  while (Date.now() < until) {
    if (await evaluate(expr)) return;
    await sleep(25);
  }
  const seen = await evaluate(`JSON.stringify({ status: document.getElementById("status").textContent, estimated: document.getElementById("estimated").alt, note: document.getElementById("note").textContent })`);
  fail("timed out waiting for " + what + " (" + seen + ")");
};
// A real mouse click at the centre of the element.
const click = async (selector) => {
  const r = await evaluate(`(() => { const b = document.querySelector(${JSON.stringify(selector)}).getBoundingClientRect(); return [b.x + b.width / 2, b.y + b.height / 2]; })()`);
  for (const type of ["mousePressed", "mouseReleased"]) {
    await send("Input.dispatchMouseEvent", { type, x: r[0], y: r[1], button: "left", clickCount: 1 });
  }
};
// Choose an option the way a keyboard user does: focus the select, then change it.
const choose = async (selector, value) => {
  await evaluate(`(() => { const s = document.querySelector(${JSON.stringify(selector)}); s.focus(); s.value = ${JSON.stringify(value)}; s.dispatchEvent(new Event("change", { bubbles: true })); return s.value; })()`);
};

await send("Page.enable");
await send("Runtime.enable");
await send("DOM.enable");
await send("Emulation.setDeviceMetricsOverride", { width: 1280, height: 1400, deviceScaleFactor: 1, mobile: false });
await send("Page.navigate", { url: serverUrl });
await waitFor(`document.readyState === "complete" && document.getElementById("instance").options.length > 1 && document.getElementById("method").options.length > 0`, "the page to load its options and instances");

const scenario = await evaluate(`fetch("/v1/options").then((r) => r.json()).then((o) => o.scenario)`);
const named = await evaluate(`document.body.dataset.scenario`);
if (named !== scenario.name) fail("the page names scenario " + named + ", the server serves " + scenario.name);
if (process.env.EXPECT_SCENARIO && named !== process.env.EXPECT_SCENARIO) fail("the page names scenario " + named + ", expected " + process.env.EXPECT_SCENARIO);
if (!(await evaluate(`document.getElementById("server").textContent`)).includes("scenario " + scenario.name)) fail("the header does not name the scenario");
const heads = await evaluate(`[...document.querySelectorAll("#plan-head th")].map((t) => t.textContent)`);
const armHeads = heads.slice(2, -1);
if (armHeads.length !== scenario.arms.length || !scenario.arms.every((a, i) => armHeads[i].startsWith(a))) fail("plan columns " + heads + " for the arms " + scenario.arms);
const armCols = scenario.arms.length;
const methods = await evaluate(`[...document.getElementById("method").options].map((o) => o.value)`);
const models = await evaluate(`[...document.getElementById("model").options].map((o) => o.value)`);
if (!methods.includes("step") || !methods.includes("baseline")) fail("methods offered: " + methods);
if (!models.includes("sim")) fail("models offered: " + models);

// 1. A dataset instance at 50 %, STEP, streamed. The simulated model makes perception
// errors; an estimate that breaks a rule cannot be drawn (the page says so), and its
// predictions neither: then the next instance is tried, as a person would, up to five.
async function runInstance(option) {
  const instance = await evaluate(`document.getElementById("instance").options[${option}].value`);
  await choose("#instance", instance);
  await waitFor(`document.getElementById("steps").value.trim().length > 0 && document.getElementById("camera").complete && document.getElementById("camera").naturalWidth > 0`, "the instance's steps and image");
  await choose("#method", "step");
  await click("#run");
  await waitFor(`document.getElementById("status").dataset.state === "running"`, "the run to start");
  // Watch the screen while it runs: a step row must appear before the status says done.
  let stepWhileRunning = false;
  let stagesWhileRunning = 0;
  while (Date.now() < deadline) {
    const s = await evaluate(`({ state: document.getElementById("status").dataset.state, rows: document.querySelectorAll("#plan tr").length, stages: document.querySelectorAll("#stages li").length })`);
    if (s.state === "running") {
      stagesWhileRunning = Math.max(stagesWhileRunning, s.stages);
      if (s.rows > 0) stepWhileRunning = true;
    }
    if (s.state !== "running") break;
    await sleep(10);
  }
  const r1 = await evaluate(`(() => {
    const $ = (id) => document.getElementById(id);
    const stages = [...document.querySelectorAll("#stages li")];
    const at = (cls) => { const li = stages.find((l) => l.className === cls); return li ? Number(li.dataset.at) : null; };
    return {
      state: $("status").dataset.state, status: $("status").textContent,
      task: $("task").textContent, label: $("label").textContent,
      rows: [...document.querySelectorAll("#plan tr")].map((tr) => [...tr.children].map((td) => td.textContent)),
      stages: stages.map((l) => l.textContent),
      firstStepAt: at("step"), doneAt: at("done"),
      estimated: $("estimated").dataset.rendered,
      estimatedCaption: $("estimated-caption").textContent,
      stateText: $("state-text").textContent,
      timings: $("timings").textContent,
    };
  })()`);
  if (r1.state !== "done") fail("run 1 ended with: " + r1.status);
  // The simulated model errs as a model does: a plan may keep no step; the next
  // instance is tried then.
  if (!r1.rows.length) return { instance, empty: "its plan kept no step" };
  if (!r1.stages.some((s) => s.includes("task estimated")) || !r1.stages.some((s) => s.includes("state estimated"))) fail("run 1: stages " + r1.stages);
  if (!r1.stages.some((s) => s.includes("rollout 1"))) fail("run 1: no rollout stage: " + r1.stages);
  if (!(r1.firstStepAt < r1.doneAt)) fail(`run 1: the first step (${r1.firstStepAt} ms) did not arrive before done (${r1.doneAt} ms)`);
  // The estimated state, rendered beside the camera image; a state the model got wrong
  // enough to break a rule cannot be drawn, and the page says which rule instead.
  await waitFor(`(() => { const i = document.getElementById("estimated"); return (i.dataset.rendered === "1" && i.complete && i.naturalWidth > 0) || i.dataset.rendered === "error"; })()`, "the estimated state beside the camera image");
  const estimated = await evaluate(`document.getElementById("estimated").dataset.rendered === "1" ? "rendered" : document.getElementById("estimated-caption").textContent`);
  if (estimated !== "rendered" && !/cannot render: state: .*cannot be drawn/.test(estimated)) fail("run 1: estimated state: " + estimated);
  // The storyboard: one figure per step with a predicted state, each drawn or saying why not.
  await waitFor(`[...document.querySelectorAll("#storyboard img")].every((i) => (i.dataset.rendered === "1" && i.complete && i.naturalWidth > 0) || i.dataset.rendered === "error")`, "the storyboard images");
  const board = await evaluate(`[...document.querySelectorAll("#storyboard img")].map((i) => i.dataset.rendered)`);
  if (board.length !== r1.rows.length) fail(`run 1: ${board.length} storyboard figures for ${r1.rows.length} steps`);
  if (!/cost/.test(r1.timings) || !/calls/.test(r1.timings)) fail("run 1: timings and cost missing: " + r1.timings);
  if (!/simulated model/.test(r1.label)) fail("run 1: label " + r1.label);
  // The estimated state as text, one line per object of the scenario's JSON.
  const lines = r1.stateText.split("\n");
  if (lines.length !== scenario.objects.length || !scenario.objects.every((o, i) => lines[i].startsWith(o + ": "))) fail("run 1: the state as text is not the scenario's objects: " + r1.stateText);
  const withParams = r1.rows.filter((r) => r.slice(2, 2 + armCols).some((c) => c !== "–")).length;
  if (!withParams) return { instance, empty: "no step of its plan has assistance parameters (every predicted state flagged)" };
  return { instance, r1, estimated, board, withParams, stagesWhileRunning, stepWhileRunning };
}
// A step is streamed once it is final (before the first minimum of d_T so far); a plan
// whose steps only become final as its last rollout ends shows them with `done`, so the
// streamed update is looked for over the instances too.
let run1 = null;
let streamed = null;
const options = await evaluate(`document.getElementById("instance").options.length`);
for (let option = 1; option < Math.min(options, 6); option++) {
  const r = await runInstance(option);
  if (r.empty) {
    console.error(`check-serve-ui: instance ${r.instance}: ${r.empty}; trying the next`);
    continue;
  }
  run1 = r;
  if (run1.stepWhileRunning && !streamed) streamed = run1.instance;
  if (run1.board.includes("1") && run1.estimated === "rendered" && streamed) break;
  if (!run1.stepWhileRunning) console.error(`check-serve-ui: instance ${run1.instance}: its steps became final only as the plan ended; trying the next`);
  else console.error(`check-serve-ui: instance ${run1.instance}: the estimated state breaks a rule (${run1.estimated}); trying the next`);
}
if (!run1) fail("run 1: in five instances, no plan kept a step with assistance parameters");
if (!run1.board.includes("1")) fail("run 1: no predicted state was drawn in five instances");
if (!streamed) fail("run 1: in five instances, no step was on screen while its plan was still running (no streamed update seen)");
console.error(`check-serve-ui: streamed steps seen on screen while running (instance ${streamed})`);
const { instance, r1, estimated, board, withParams, stagesWhileRunning } = run1;
if (shot) {
  const png = await send("Page.captureScreenshot", { format: "png", captureBeyondViewport: true });
  writeFileSync(shot, Buffer.from(png.data, "base64"));
}

// 2. Choose a PNG file, edit the steps (drop the last), the baseline.
const doc = await send("DOM.getDocument");
const input = await send("DOM.querySelector", { nodeId: doc.root.nodeId, selector: "#image" });
await evaluate(`document.getElementById("camera").removeAttribute("src"), true`);
await send("DOM.setFileInputFiles", { nodeId: input.nodeId, files: [imagePath] });
await waitFor(`document.getElementById("camera").complete && document.getElementById("camera").naturalWidth > 0`, "the chosen image");
const kept = await evaluate(`(() => { const t = document.getElementById("steps"); const lines = t.value.trim().split("\\n"); t.focus(); t.select(); return lines.slice(0, Math.max(1, lines.length - 1)).join("\\n"); })()`);
await send("Input.insertText", { text: kept });
const typed = await evaluate(`document.getElementById("steps").value`);
if (typed !== kept) fail("the steps editor did not take the typed text");
await choose("#method", "baseline");
await click("#run");
await waitFor(`document.getElementById("status").dataset.state !== "running" && document.getElementById("status").dataset.state !== "idle"`, "run 2 to end");
const r2 = await evaluate(`({ state: document.getElementById("status").dataset.state, status: document.getElementById("status").textContent, rows: document.querySelectorAll("#plan tr").length, stages: [...document.querySelectorAll("#stages li")].map((l) => l.textContent) })`);
if (r2.state !== "done") fail("run 2 ended with: " + r2.status);
if (!r2.rows) fail("run 2: the baseline put no steps on screen");
if (r2.stages.some((s) => s.includes("state estimated"))) fail("run 2: the baseline estimated a state: " + r2.stages);
if (consoleErrors.length) fail("script errors on the page: " + consoleErrors.join("; "));
console.log(`operator page works (scenario ${scenario.name}): run 1 (${instance}, step): ${r1.rows.length} steps, ${withParams} with assistance parameters, estimated state ${estimated === "rendered" ? "rendered" : "not drawable (named)"}, ${board.filter((b) => b === "1").length}/${board.length} storyboard states drawn, first step at ${r1.firstStepAt.toFixed(0)} ms before done at ${r1.doneAt.toFixed(0)} ms, ${stagesWhileRunning} stages on screen while running; run 2 (chosen image, edited steps, baseline): ${r2.rows} steps`);
finished = true;
browser.kill();
process.exit(0);
