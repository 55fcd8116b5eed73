// The Illumination Brush page: session, WebSocket stream, tools, panels, shortcuts.
import { Viewer } from "./viewer.js";
import { ColorPicker, EnvPreview, halfToFloat, hexToRgb, rgbToHex } from "./panels.js";
import { brightnessWarning, luminance, paintToHdr, toneMap, toCss } from "./tonemap.js";

const $ = (id) => document.getElementById(id);
const stats = { frames: 0, lastFrame: 0, refreshMs: null, paintFrames: [], viewSeconds: null, solveMs: null, errors: [] };
window.ibrushStats = stats; // read by the browser tests and shown in the status bar

const TOOLS = {
  navigate: { name: "Navigate", hint: "Drag to orbit · right-drag to pan · wheel to zoom" },
  diffuse: { name: "Diffuse brush", hint: "Drag on the model to paint soft lighting · drag off the model to orbit" },
  specular: { name: "Specular brush", hint: "Drag on the model to paint a highlight (adds a sharp light in the mirror direction)" },
  select: { name: "Select / drag stroke", hint: "Click a stroke to select it (the camera returns to where it was painted) · drag the selected stroke along the surface" },
  rotate: { name: "Rotate lighting", hint: "Grab a highlight or a shadow and drag it: the color under the cursor stays constant" },
  roi: { name: "Exposure from region", hint: "Drag a rubber band over the region to expose for" },
};

const app = {
  sid: null, ws: null, st: null, tool: "diffuse", selected: null, meshHash: null,
  brushSize: 24, intensity: 0, dtype: new URLSearchParams(location.search).get("dtype") === "f16" ? "f16" : "f32",
  gesture: null, busy: false, cameraTag: 0, pendingStops: new Map(), firstCamera: true, eyedropper: false,
  backdrop: "neutral", photoUrl: null,
};
window.ibrushApp = app;

// ------------------------------------------------------------------ helpers
const shownToasts = new Map(); // message -> {el, n, timer}: a message already on screen is not stacked again
function toast(msg, kind = "info", ms = 3800) {
  const same = shownToasts.get(msg);
  if (same) { // the same failure per mouse move: one toast, a count, a longer life
    same.n += 1;
    same.el.textContent = `${msg} (x${same.n})`;
    clearTimeout(same.timer);
    same.timer = setTimeout(() => { same.el.remove(); shownToasts.delete(msg); }, ms);
    return;
  }
  const el = document.createElement("div");
  el.className = `toast ${kind}`;
  el.textContent = msg;
  $("toasts").appendChild(el);
  const rec = { el, n: 1, timer: setTimeout(() => { el.remove(); shownToasts.delete(msg); }, ms) };
  shownToasts.set(msg, rec);
  if (kind === "error") stats.errors.push(msg);
}

// this tab's id: the server names it in the history entries its actions make (undo says whose it undid)
const TAB = Math.random().toString(36).slice(2, 10);

async function api(method, path, body, { raw = false, quiet = false } = {}) {
  const opt = { method, headers: { "X-Ibrush-Tab": TAB } };
  if (body instanceof FormData) opt.body = body;
  else if (body !== undefined) { opt.body = JSON.stringify(body); opt.headers["Content-Type"] = "application/json"; }
  let res;
  try { res = await fetch(path, opt); } catch (e) { if (!quiet) toast("The ibrush server is not reachable.", "error"); throw e; }
  if (!res.ok) {
    let msg = `${res.status} ${res.statusText}`;
    try { msg = (await res.json()).error || msg; } catch { /* not JSON */ }
    if (!quiet) toast(msg, "error");
    const err = new Error(msg); err.status = res.status; throw err;
  }
  return raw ? res : res.json();
}
const sapi = (method, path, body, opt) => api(method, `/api/sessions/${app.sid}${path}`, body, opt);
const gid = () => Math.random().toString(36).slice(2, 12) + Date.now().toString(36);

const throttles = [];
/** Resolves when no throttled request is pending (undo / redo wait for the edits before them). */
const allIdle = () => Promise.all(throttles.map((t) => t.idle()));
app.idle = allIdle;  // for the tests: resolves when every drag's last request has been answered

/** Run ``fn`` for the latest value only, at most ``depth`` calls in flight (the throttle of
 * every drag: the server is never flooded, and with depth 2 it works on the next update while
 * the page draws the last one). */
function latest(fn, depth = 1) {
  let inflight = 0, queued = null;
  const run = async (v) => {
    inflight++;
    try { await fn(v); } catch { /* reported by api() */ }
    inflight--;
    if (queued !== null && inflight < depth) { const q = queued; queued = null; run(q); }
  };
  const call = (v) => { if (inflight >= depth) queued = v; else run(v); };
  call.idle = () => new Promise((resolve) => { const t = () => (inflight || queued !== null ? setTimeout(t, 10) : resolve()); t(); });
  throttles.push(call);
  return call;
}

// ------------------------------------------------------------------ viewer and panels
const viewer = new Viewer($("view3d"));
const env = new EnvPreview($("latlong"), $("lightsphere"));
window.ibrushViewer = viewer; window.ibrushEnv = env;
const picker = new ColorPicker($("sv"), $("hue"), (rgb, final) => onColorChange(rgb, final));
picker.set(hexToRgb($("hex").value));

function tm() { return app.st?.tonemap || { key: 2, log_average: 1, saturation: 0.6, delta: 1e-4 }; }

let envQueued = false, envDrawn = 0;
/** Redraw the lat-long preview and the light sphere: at most once per animation frame, and
 * while a stroke is painted at most every 200 ms (the 3-D view has priority). */
function redrawEnv() {
  if (envQueued) return;
  envQueued = true;
  const wait = app.painting ? Math.max(0, 200 - (performance.now() - envDrawn)) : 0;
  setTimeout(() => requestAnimationFrame(() => {
    envQueued = false;
    envDrawn = performance.now();
    env.drawLatLong(tm());
    env.drawSphere(tm(), viewer.basis());
  }), wait);
}
viewer.addEventListener("camerachange", () => { if (env.img && !sphereDrag) redrawEnv(); });

// ------------------------------------------------------------------ session bootstrap
async function boot() {
  const q = new URLSearchParams(location.search);
  let sid = q.get("s");
  const scene = q.get("scene");
  if (sid) {
    try { await api("GET", `/api/sessions/${sid}`, undefined, { quiet: true }); } catch (e) {
      toast(e.status === 404 ? "That session no longer exists; starting a new one." : e.message, "error"); sid = null;
    }
  } else if (!scene) {
    const last = localStorage.getItem("ibrush.lastSession");
    if (last) {
      try {
        const s = await api("GET", `/api/sessions/${last}`, undefined, { quiet: true });
        if (!s.clients) sid = last; // reopen the last session unless another tab has it
      } catch { /* gone */ }
    }
  }
  if (!sid) {
    const s = await api("POST", "/api/sessions", scene ? { scene } : {});
    sid = s.id;
  }
  openSession(sid);
}

function openSession(sid) {
  app.sid = sid;
  localStorage.setItem("ibrush.lastSession", sid);
  const url = new URL(location.href);
  url.searchParams.delete("scene");
  url.searchParams.set("s", sid);
  history.replaceState(null, "", url);
  app.meshHash = null; app.firstCamera = true; app.selected = null; app.st = null;
  connect();
}

// ------------------------------------------------------------------ websocket
let retry = 0;
function connect() {
  if (app.ws) { app.ws.onclose = null; app.ws.close(); }
  const proto = location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${proto}://${location.host}/api/sessions/${app.sid}/ws?dtype=${app.dtype}`);
  ws.binaryType = "arraybuffer";
  app.ws = ws;
  ws.onopen = () => { retry = 0; setConn(true); };
  ws.onclose = () => {
    setConn(false);
    retry = Math.min(retry + 1, 8);
    setTimeout(connect, 250 * retry);
  };
  ws.onmessage = (ev) => {
    if (typeof ev.data === "string") {
      const m = JSON.parse(ev.data);
      if (m.type === "state") applyState(m.state);
      else if (m.type === "progress") { showProgress(m); if (m.mesh_hash && !app.st?.ready) loadPreview(m); }
      else if (m.type === "error") toast(m.error, "error");
      else if (m.type === "history" && m.by !== TAB) toast(`Another tab ${m.undone ? "undid" : "redid"}: ${m.action}${m.tab === TAB ? " (yours)" : ""}`);
    } else onFrame(ev.data);
  };
}
function setConn(ok) {
  const el = $("status-conn");
  el.textContent = ok ? "live" : "reconnecting…";
  el.className = `conn ${ok ? "ok" : "bad"}`;
}

// ------------------------------------------------------------------ state
async function applyState(st) {
  const prev = app.st;
  app.st = st;
  $("scene-name").textContent = st.scene?.name || st.scene_name || st.scene_id;
  document.title = `ibrush · ${st.scene?.name || "loading"}`;
  if (!st.ready) {
    const warn = (st.warnings || []).join("; ");
    showProgress(st.progress || (warn ? { error: warn } : { phase: "queued", fraction: 0, message: "waiting" }));
    if (st.progress?.mesh_hash) loadPreview(st.progress);
    return;
  }
  if (st.scene?.refining && st.progress) showProgress(st.progress, true); // the full visibility is still cast
  else if (st.scene && app.meshHash === st.scene.mesh_hash) $("loading").hidden = true;
  if (st.scene && app.meshHash !== st.scene.mesh_hash) {
    app.meshHash = st.scene.mesh_hash;
    app.awaitingFirstFrame = true;
    showProgress({ fraction: 0.97, message: "rendering the first view" }, true);
    const res = await sapi("GET", "/mesh", undefined, { raw: true });
    viewer.setMesh(await res.arrayBuffer());
    if (app.pendingRadiance) {
      viewer.setRadiance(app.pendingRadiance); app.pendingRadiance = null;
      app.awaitingFirstFrame = false; $("loading").hidden = true;
      viewer.nextFrame().then(() => { stats.ready = true; document.body.dataset.ready = "1"; });
    }
  }
  if (st.scene && app.meshHash === st.scene.mesh_hash && app.meshFromPreview === app.meshHash) {
    app.meshFromPreview = null; // the preview's mesh has no BRDFs: the session's payload brings them
    // the page counts as ready (ibrushStats.ready) once they are in
    app.materials = sapi("GET", "/mesh", undefined, { raw: true }).then((r) => r.arrayBuffer())
      .then((b) => viewer.setMaterialsFromPayload(b)).catch((e) => toast(`the materials could not be loaded: ${e.message || e}`, "error"));
  }
  if (app.firstCamera && st.camera) { app.firstCamera = false; viewer.setCamera(st.camera); }
  viewer.setToneMap(st.tonemap);
  syncToneSliders();
  $("undo").disabled = !st.can_undo; $("redo").disabled = !st.can_redo;
  $("undo").title = st.can_undo ? `Undo ${st.undo[0]} (Ctrl+Z)` : "Undo (Ctrl+Z)";
  $("redo").title = st.can_redo ? `Redo ${st.redo[0]} (Ctrl+Shift+Z)` : "Redo (Ctrl+Shift+Z)";
  $("lobe-count").textContent = `${st.lighting.n} L-SRBFs${st.lighting.n > st.lighting.n_base ? ` (${st.lighting.n - st.lighting.n_base} added)` : ""}` +
    (st.lighting.sharp ? ` + ${st.lighting.sharp} sharp` : "");
  if (st.solver) $("solver").value = st.solver;
  $("status-lobes").textContent = `${st.lighting.n} L-SRBFs`;
  $("status-scene").textContent = `${st.scene.name} · ${st.scene.vertices.toLocaleString()} vertices`;
  if (st.last_solve && st.last_solve.seconds !== undefined) {
    stats.solveMs = st.last_solve.seconds * 1000;
    $("solve-info").textContent = `last solve ${(st.last_solve.seconds * 1000).toFixed(0)} ms` +
      (st.last_solve.groups ? ` · ${st.last_solve.groups} group scales` : "") +
      (st.last_solve.painted ? ` · ${st.last_solve.painted} painted vertices` : "") +
      (st.last_solve.solver === "multiscale" ? " · multiscale" : "");
  } else $("solve-info").textContent = st.lighting.name ? `from “${st.lighting.name}”` : "";
  if (app.selected !== null && !st.strokes.some((s) => s.id === app.selected)) app.selected = null;
  renderStrokes();
  $("bg-clear").hidden = !st.background;
  renderEnvGroups(st.env);
  if (st.background !== prev?.background || !prev) loadBackground(st.background);
  for (const w of st.warnings || []) if (!prev || !(prev.warnings || []).includes(w)) toast(w, "error", 7000);
  redrawEnv();
}

function showProgress(p, force = false) {
  if (app.st?.ready && !force && !p.refining) return;
  if (app.st?.ready && !p.refining && !p.error) { $("loading").hidden = true; return; }
  $("loading").hidden = false;
  $("loading").classList.toggle("corner", !!app.meshHash); // the model is drawn: a small bar in the corner
  $("loading-scene").textContent = app.st?.scene?.name || app.st?.scene_name || "";
  $("loading-bar").style.width = `${Math.round((p.fraction || 0) * 100)}%`;
  $("loading-text").textContent = p.error ? `error: ${p.error}` : `${p.message || p.phase} · ${Math.round((p.fraction || 0) * 100)}%`;
  if (p.error) toast(p.error, "error", 10000);
}

// The model drawn at once, before the session is ready: the mesh as soon as the scene is read and the
// preview frame (flags bit 1: unshadowed radiance under the default lighting) the server sends with it.
// p: a progress message with the scene's mesh_hash and default camera (the session's own, if it has one, wins)
async function loadPreview(p) {
  const hash = p.mesh_hash;
  if (app.meshHash === hash || app.previewHash === hash) return;
  app.previewHash = hash;
  const res = await sapi("GET", "/mesh", undefined, { raw: true });
  const buf = await res.arrayBuffer();
  // the session got there first (checked after the last await: had the body been read after the check,
  // the ready session's mesh could be set first and replaced by this one, drawn blank until the next frame)
  if (app.st?.ready || app.meshHash) return;
  viewer.setMesh(buf);
  app.meshHash = hash;
  app.meshFromPreview = hash; // without the parts' BRDFs: fetched again once the session is ready
  const cam = app.st?.camera || p.camera;
  if (app.firstCamera && cam) { app.firstCamera = !app.st?.camera; viewer.setCamera(cam); }
  $("loading").classList.add("corner");
  if (app.pendingRadiance && viewer.setRadiance(app.pendingRadiance)) { app.pendingRadiance = null; previewDrawn(); }
}
function previewDrawn() { viewer.nextFrame().then(() => { if (!app.st?.ready) document.body.dataset.preview = "1"; }); }

// ------------------------------------------------------------------ radiance frames
function onFrame(buf) {
  const dv = new DataView(buf);
  if (String.fromCharCode(...new Uint8Array(buf, 0, 4)) !== "IBR1") return;
  const u = (i) => dv.getUint32(4 + 4 * i, true);
  const seq = u(0), n = u(1), code = u(2), nl = u(3), ph = u(4), pw = u(5), flags = u(6), tag = u(7), nBase = u(8);
  if ((flags & 2) && app.st?.ready) return; // a preview that the session's own frames have overtaken
  // a frame of the session on its full visibility (after a coarse first open, the one sent with the refined state):
  // what a test or measurement sets on the viewer from then on is not replaced by the refinement's frame
  if (!(flags & 2) && app.st?.ready && !app.st.scene?.refining) stats.full = true;
  let off = 48;
  let rad;
  if (code === 2) { rad = halfToFloat(new Uint16Array(buf, off, n * 3)); off += n * 6; off += (4 - (off % 4)) % 4; } else { rad = new Float32Array(buf, off, n * 3); off += n * 12; }
  const lobes = new Float32Array(buf.slice(off, off + nl * 28)); off += nl * 28;
  const half = new Uint16Array(buf.slice(off, off + ph * pw * 6)); off += ph * pw * 6; off += (4 - (off % 4)) % 4;
  const prevImg = halfToFloat(half);
  // the shadow-mapped suns (header slot 9: how many): each its direction, radius, power, the channels'
  // cosine vectors, unshadowed and per-vertex radiance
  const suns = [];
  for (let k = 0; k < u(9) && off + 80 <= buf.byteLength; k++) {
    const d = new Float32Array(buf.slice(off, off + 80)); off += 80;
    const vec = () => {
      let a;
      if (code === 2) { a = halfToFloat(new Uint16Array(buf.slice(off, off + n * 6))); off += n * 6; off += (4 - (off % 4)) % 4; } else { a = new Float32Array(buf.slice(off, off + n * 12)); off += n * 12; }
      return a;
    };
    const U = vec(), I = vec();
    suns.push({ dir: [d[0], d[1], d[2]], radius: d[3], power: [d[4], d[5], d[6]],
      cosv: [[d[8], d[9], d[10]], [d[12], d[13], d[14]], [d[16], d[17], d[18]]], U, I });
  }
  viewer.setSuns(suns);
  env.set(ph, pw, prevImg, lobes, nBase);
  env.half = half;
  if (app.backdrop === "envmap" || !app.painting) viewer.setEnvPreview(ph, pw, half);
  if (!viewer.setRadiance(rad)) app.pendingRadiance = new Float32Array(rad);
  else if (flags & 2) previewDrawn();
  else {
    if (app.awaitingFirstFrame) { app.awaitingFirstFrame = false; $("loading").hidden = true; }
    if (!stats.ready && app.st?.ready) Promise.resolve(app.materials).then(() => viewer.nextFrame()).then(() => { stats.ready = true; document.body.dataset.ready = "1"; });
  }
  stats.frames++; stats.lastFrame = performance.now(); stats.seq = seq;
  if (app.hover) updateReadout(); // the radiance under the cursor changed
  if (app.painting) app.painting.frames.push(performance.now());
  redrawEnv();
  if (flags & 1 && app.pendingStops.has(tag)) {
    const t0 = app.pendingStops.get(tag);
    app.pendingStops.delete(tag);
    viewer.nextFrame().then((t) => { stats.refreshMs = t - t0; $("status-view").textContent = `view refresh ${stats.refreshMs.toFixed(0)} ms`; });
  }
}

// ------------------------------------------------------------------ camera stop -> view rebuild
const sendCamera = latest(async (tag) => {
  await sapi("PUT", "/camera", { camera: viewer.getCamera(), tag });
});
let stopTimer = null;
function cameraStopped(delay = 30) {
  clearTimeout(stopTimer);
  const t0 = performance.now();
  stopTimer = setTimeout(() => {
    if (!app.st?.ready) return;
    const tag = ++app.cameraTag;
    app.pendingStops.clear();
    app.pendingStops.set(tag, t0);
    sendCamera(tag);
  }, delay);
}
viewer.addEventListener("camerastart", () => viewer.setInteractive(true));
viewer.addEventListener("cameraend", () => { viewer.setInteractive(false); cameraStopped(); });
viewer.addEventListener("resize", () => { if (app.st?.ready) cameraStopped(200); });
$("reset-view").onclick = () => resetView();
async function resetView() {
  if (!app.st?.scene) return;
  await viewer.animateTo(pageCamera(app.st.scene.camera));
  cameraStopped(0);
}
function pageCamera(c) {
  // scene camera (fov along fov_axis, resolution) -> vertical fov for this canvas
  let fov = c.fov;
  if ((c.fov_axis || "x") === "x") fov = 2 * Math.atan(Math.tan((c.fov * Math.PI) / 360) * c.resolution[1] / c.resolution[0]) * 180 / Math.PI;
  return { origin: c.origin, target: c.target, up: c.up, fov };
}

// ------------------------------------------------------------------ tools
function setTool(t) {
  if (!TOOLS[t]) return;
  if ((t === "diffuse" || t === "specular") && app.selected !== null) { app.selected = null; renderStrokes(); }
  app.tool = t;
  app.eyedropper = false;
  for (const b of document.querySelectorAll(".tool")) b.classList.toggle("active", b.dataset.tool === t);
  $("hud-tool").textContent = TOOLS[t].name;
  $("hud-hint").textContent = TOOLS[t].hint;
  $("view3d").style.cursor = t === "navigate" ? "grab" : t === "roi" ? "crosshair" : "default";
  updateCursor();
  hoverSoon();
}
for (const b of document.querySelectorAll(".tool")) b.onclick = () => setTool(b.dataset.tool);
$("roi-button").onclick = () => setTool("roi");

const cursor = $("brush-cursor");
let lastPointer = null;
function updateCursor(e) {
  if (e) lastPointer = e;
  const brush = app.tool === "diffuse" || app.tool === "specular";
  if (!brush || !lastPointer) { cursor.setAttribute("visibility", "hidden"); return; }
  const r = $("viewport").getBoundingClientRect();
  cursor.setAttribute("cx", lastPointer.clientX - r.left);
  cursor.setAttribute("cy", lastPointer.clientY - r.top);
  cursor.setAttribute("r", app.brushSize / 2);
  cursor.setAttribute("visibility", "visible");
  cursor.style.stroke = app.tool === "specular" ? "rgba(150,210,255,.95)" : "rgba(255,255,255,.85)";
}
$("viewport").addEventListener("pointermove", (e) => { updateCursor(e); hoverSoon(); });
$("viewport").addEventListener("pointerleave", () => { cursor.setAttribute("visibility", "hidden"); setHover(null); });

// the model point under the brush cursor (once per animation frame): the pre-paint warning
// compares the picked colour with the radiance shown there
let hoverQueued = false;
function hoverSoon() {
  if (hoverQueued) return;
  hoverQueued = true;
  requestAnimationFrame(() => {
    hoverQueued = false;
    const brush = app.tool === "diffuse" || app.tool === "specular";
    if (app.painting) return; // the stroke's own reply warns from here on
    setHover(brush && lastPointer && app.st?.ready ? viewer.pick(lastPointer.clientX, lastPointer.clientY) : null);
  });
}
function setHover(hit) {
  if (!hit && !app.hover) return;
  app.hover = hit;
  updateReadout();
}

// every tool decides in the capture phase whether the press is its own or the orbit's
$("viewport").addEventListener("pointerdown", (e) => {
  if (e.target.closest("#view-corner, #sphere-box") || !app.st?.ready) return;
  viewer.controls.enabled = true;
  if (e.button !== 0 || e.altKey) return;
  const hit = viewer.pick(e.clientX, e.clientY);
  let handler = null;
  if (app.eyedropper && hit) handler = eyedrop(hit);
  else if (app.tool === "roi") handler = roiGesture(e);
  else if ((app.tool === "diffuse" || app.tool === "specular") && hit) handler = paintGesture(e, hit);
  else if (app.tool === "rotate" && hit) handler = rotateGesture(e, hit);
  else if (app.tool === "select" && hit) handler = selectGesture(e, hit);
  if (!handler) return; // the orbit controls take it
  viewer.controls.enabled = false;
  viewer.setInteractive(true);
  e.preventDefault();
  $("view3d").setPointerCapture(e.pointerId);
  const move = (ev) => handler.move?.(ev);
  const up = (ev) => {
    $("view3d").removeEventListener("pointermove", move);
    $("view3d").removeEventListener("pointerup", up);
    $("view3d").removeEventListener("pointercancel", up);
    Promise.resolve(handler.up?.(ev)).finally(() => viewer.setInteractive(false));
    viewer.controls.enabled = true;
  };
  $("view3d").addEventListener("pointermove", move);
  $("view3d").addEventListener("pointerup", up);
  $("view3d").addEventListener("pointercancel", up);
}, { capture: true });

// --- painting (§3.1): the stroke grows while dragging, the lighting is re-solved continuously
function brushColor() { return { srgb: picker.rgb, intensity: app.intensity }; }
function paintGesture(e, hit) {
  if (!app.st.brushes) { toast("Painting needs the stroke solver (ibrush.strokes / ibrush.solve), which this server does not have yet.", "error"); return null; }
  const brush = app.tool;
  const gesture = gid();
  if (app.selected !== null) { app.selected = null; renderStrokes(); }
  const wpp = viewer.worldPerPixel(hit.point);
  const radius = (app.brushSize / 2) * wpp; // world units, for the point spacing only
  const radiusPx = Math.max(0.5, (app.brushSize / 2) * viewer.width / $("view3d").getBoundingClientRect().width);
  let failed = false;
  const pts = [hit];
  let sent = 0, strokeId = null;
  let liveQueued = false;
  const live = () => { // the local preview of the stroke, once per animation frame
    if (liveQueued) return;
    liveQueued = true;
    requestAnimationFrame(() => {
      liveQueued = false;
      if (app.painting) viewer.setLiveStroke(pts.map((h) => h.point.toArray()), pts.map((h) => h.normal.toArray()), rgbToHex(picker.rgb));
    });
  };
  const camera = viewer.getCamera();
  const pt = (h) => ({ p: h.point.toArray(), n: h.normal.toArray(), xy: viewer.canvasXY(h.clientX, h.clientY) });
  hit.clientX = e.clientX; hit.clientY = e.clientY;
  app.painting = { frames: [], t0: performance.now() };
  live();
  const flush = latest(async () => { // one request in flight: the points arrive in order
    if (sent >= pts.length || failed) return;
    const batch = pts.slice(sent).map(pt);
    const upto = pts.length;
    try {
      if (strokeId === null) {
        const r = await sapi("POST", "/strokes", { brush, color: brushColor(), radius: radiusPx, points: batch, camera, gesture });
        strokeId = r.stroke.id;
        if (r.warning) toast(`${r.warning} (Undo: Ctrl+Z)`, "warn", 8000);
      } else {
        await sapi("POST", `/strokes/${strokeId}/points`, { points: batch, gesture });
      }
    } catch (e) { failed = true; throw e; }
    sent = upto;
  });
  flush();
  return {
    move(ev) {
      const h = viewer.pick(ev.clientX, ev.clientY);
      if (!h) return;
      h.clientX = ev.clientX; h.clientY = ev.clientY;
      const last = pts[pts.length - 1];
      if (h.point.distanceTo(last.point) < radius * 0.35) return;
      if (pts.length >= 4000) return;
      pts.push(h);
      live();
      flush();
    },
    async up() {
      flush();
      await flush.idle();
      const p = app.painting; app.painting = null;
      viewer.setEnvPreview(env.h, env.w, env.half);
      redrawEnv();
      if (p && p.frames.length > 1) {
        const span = (p.frames[p.frames.length - 1] - p.t0) / 1000;
        stats.paintRate = p.frames.length / Math.max(span, 1e-3);
        stats.paintFrames.push(...p.frames);
        $("status-rate").textContent = `painting ${stats.paintRate.toFixed(1)} updates/s`;
      }
      viewer.setLiveStroke(null);
    },
  };
}

// --- rotation tool (§3.4, §4.4): the radiance under the cursor stays constant
function rotateGesture(e, hit) {
  if (!app.st.brushes) { toast("The rotation tool needs ibrush.rotation, which this server does not have yet.", "error"); return null; }
  const gesture = gid();
  const sp = (h) => ({ face: h.faceIndex, bary: [h.bary.x, h.bary.y, h.bary.z] });
  const grab = sp(hit);
  let last = hit;
  const step = latest(async ([h, final]) => { await sapi("POST", "/rotate", { grab, to: sp(h), gesture, final }); });
  return {
    move(ev) { const h = viewer.pick(ev.clientX, ev.clientY); if (h) { last = h; step([h, false]); } },
    async up() { await step.idle(); step([last, true]); await step.idle(); },
  };
}

// --- select / drag strokes (§3.2, §4.3)
function selectGesture(e, hit) {
  const tol = viewer.worldPerPixel(hit.point) * 8;
  const s = viewer.strokeNear(hit.point, tol);
  if (!s) { if (app.selected !== null) { app.selected = null; renderStrokes(); } return null; }
  if (s.id !== app.selected) { selectStroke(s.id, true); return { up() {} }; }
  const gesture = gid();
  const grab = hit.point.toArray();
  const camera = viewer.getCamera();
  const step = latest(async (h) => {
    await sapi("POST", `/strokes/${s.id}/move`, { grab, to: h.point.toArray(), camera, gesture });
  });
  return {
    move(ev) { const h = viewer.pick(ev.clientX, ev.clientY); if (h) step(h); },
    async up() { await step.idle(); },
  };
}

// --- ROI rubber band (§3.3)
function roiGesture(e) {
  const r = $("viewport").getBoundingClientRect();
  const x0 = e.clientX - r.left, y0 = e.clientY - r.top;
  const rect = $("rubber");
  let x1 = x0, y1 = y0;
  const draw = () => {
    rect.setAttribute("x", Math.min(x0, x1)); rect.setAttribute("y", Math.min(y0, y1));
    rect.setAttribute("width", Math.abs(x1 - x0)); rect.setAttribute("height", Math.abs(y1 - y0));
    rect.setAttribute("visibility", "visible");
  };
  draw();
  return {
    move(ev) { x1 = ev.clientX - r.left; y1 = ev.clientY - r.top; draw(); },
    async up() {
      setTimeout(() => rect.setAttribute("visibility", "hidden"), 500);
      if (Math.abs(x1 - x0) < 3 || Math.abs(y1 - y0) < 3) return;
      const k = viewer.width / r.width;
      try { await sapi("POST", "/tonemap/roi", { camera: viewer.getCamera(), rect: [x0 * k, y0 * k, x1 * k, y1 * k] }); } catch { /* toast shown */ }
    },
  };
}

// --- eyedropper: the displayed color under the cursor becomes the brush color
function eyedrop(hit) {
  const hdr = viewer.radianceAt(hit);
  const d = toneMap(tm(), hdr[0], hdr[1], hdr[2]);
  picker.set(d); app.intensity = 0; $("intensity").value = 0;
  onColorChange(d, true);
  app.eyedropper = false;
  $("eyedropper").classList.remove("active");
  setTool(app.tool);
  return { up() {} };
}
$("eyedropper").onclick = () => { app.eyedropper = !app.eyedropper; $("eyedropper").classList.toggle("active", app.eyedropper); if (app.eyedropper) $("view3d").style.cursor = "copy"; };

// ------------------------------------------------------------------ color panel
const recolor = latest(async ({ id, gesture }) => {
  await sapi("PATCH", `/strokes/${id}`, { color: brushColor(), gesture });
});
let recolorGesture = null;
function onColorChange(rgb, final) {
  $("hex").value = rgbToHex(rgb);
  $("swatch").style.background = rgbToHex(rgb);
  updateReadout();
  if (app.selected !== null && app.st?.ready && !app.painting) {
    recolorGesture = recolorGesture || gid();
    recolor({ id: app.selected, gesture: recolorGesture });
    if (final) recolorGesture = null;
  }
}
function updateReadout() {
  const rgb = picker.rgb;
  const h = paintToHdr(tm(), rgb[0], rgb[1], rgb[2], app.intensity);
  $("hdr-readout").textContent = `HDR  ${h.map((v) => v.toPrecision(3)).join("  ")}`;
  // before painting: compare with the radiance the view shows under the brush cursor (the picked
  // face, interpolated as drawn); off the model, with the exposure's level (the tone map's mid grey)
  const w = app.hover
    ? brightnessWarning(h, luminance(...viewer.radianceAt(app.hover)), "the model under the cursor")
    : brightnessWarning(h, tm().log_average, "the exposure's mid grey");
  $("hdr-warning").hidden = !w;
  $("hdr-warning").textContent = w ? `Warning: ${w}` : "";
  $("intensity-out").textContent = `${app.intensity >= 0 ? "+" : ""}${app.intensity.toFixed(1)} EV`;
}
$("hex").addEventListener("keydown", (e) => { if (e.key === "Enter" || e.key === "Escape") $("hex").blur(); });
$("hex").addEventListener("change", () => { const rgb = hexToRgb($("hex").value); if (rgb) { picker.set(rgb); onColorChange(rgb, true); } else $("hex").value = rgbToHex(picker.rgb); });
$("intensity").addEventListener("input", () => { app.intensity = parseFloat($("intensity").value); onColorChange(picker.rgb, false); });
$("intensity").addEventListener("change", () => { onColorChange(picker.rgb, true); });
$("swatch").style.background = $("hex").value;
updateReadout();

$("brush-size").addEventListener("input", () => setBrushSize(parseFloat($("brush-size").value)));
function setBrushSize(v) {
  app.brushSize = Math.max(2, Math.min(120, v));
  $("brush-size").value = app.brushSize;
  $("brush-size-out").textContent = `${Math.round(app.brushSize)} px`;
  updateCursor();
}

// ------------------------------------------------------------------ exposure
const sendTone = latest(async (body) => { await sapi("PUT", "/tonemap", body); });
let toneGesture = null, toneDragging = false;
function syncToneSliders() {
  if (toneDragging) return;
  const t = tm();
  $("key").value = Math.log(t.key); $("key-out").textContent = t.key.toFixed(2);
  const ev = -Math.log2(t.log_average);
  $("ev").value = Math.max(-10, Math.min(10, ev)); $("ev-out").textContent = `${ev >= 0 ? "+" : ""}${ev.toFixed(1)} EV`;
  updateReadout();
}
function toneInput(field, value, final) {
  toneDragging = !final;
  toneGesture = toneGesture || gid();
  const t = { ...tm(), [field]: value };
  app.st.tonemap = t;
  viewer.setToneMap(t);
  $("key-out").textContent = t.key.toFixed(2);
  const ev = -Math.log2(t.log_average); $("ev-out").textContent = `${ev >= 0 ? "+" : ""}${ev.toFixed(1)} EV`;
  redrawEnv(); renderStrokes(); updateReadout();
  sendTone({ [field]: value, gesture: toneGesture });
  if (final) toneGesture = null;
}
$("key").addEventListener("input", () => toneInput("key", Math.exp(parseFloat($("key").value)), false));
$("key").addEventListener("change", () => toneInput("key", Math.exp(parseFloat($("key").value)), true));
$("ev").addEventListener("input", () => toneInput("log_average", Math.pow(2, -parseFloat($("ev").value)), false));
$("ev").addEventListener("change", () => toneInput("log_average", Math.pow(2, -parseFloat($("ev").value)), true));
$("auto-exposure").onclick = async () => {
  const k = 1;
  try { await sapi("POST", "/tonemap/roi", { camera: viewer.getCamera(), rect: [0, 0, viewer.width * k, viewer.height * k] }); } catch { /* shown */ }
};

// ------------------------------------------------------------------ strokes panel
const ICON_EYE = '<svg viewBox="0 0 24 24"><path d="M2 12s3.5-6 10-6 10 6 10 6-3.5 6-10 6S2 12 2 12z" fill="none" stroke="currentColor" stroke-width="1.6"/><circle cx="12" cy="12" r="2.6" fill="currentColor"/></svg>';
const ICON_EYE_OFF = '<svg viewBox="0 0 24 24"><path d="M2 12s3.5-6 10-6 10 6 10 6-3.5 6-10 6S2 12 2 12z" fill="none" stroke="currentColor" stroke-width="1.6" opacity=".5"/><path d="M4 20L20 4" stroke="currentColor" stroke-width="1.8"/></svg>';
const ICON_DEL = '<svg viewBox="0 0 24 24"><path d="M5 7h14M10 7V4h4v3M7 7l1 13h8l1-13" fill="none" stroke="currentColor" stroke-width="1.6" stroke-linejoin="round"/></svg>';

let strokesDrawn = null;
function renderStrokes() {
  const list = $("stroke-list");
  const strokes = app.st?.strokes || [];
  const sig = JSON.stringify([strokes, app.selected, tm(), keyMarks()]);
  if (sig === strokesDrawn) return; // nothing changed
  strokesDrawn = sig;
  list.innerHTML = "";
  $("stroke-empty").hidden = strokes.length > 0;
  $("stroke-count").textContent = strokes.length ? `${strokes.length}` : "";
  const over = [];
  const roles = keyRoles(strokes);
  for (const s of strokes) {
    const css = viewer.displayCss(s.hdr);
    over.push({ ...s, display: css });
    const li = document.createElement("li");
    li.dataset.id = s.id;
    li.className = (s.id === app.selected ? "selected " : "") + (s.enabled ? "" : "off");
    const res = s.delta ? `<small title="rendered vs painted">Δ ${s.delta}</small>` : (s.residual !== undefined && s.residual !== null ? `<small>Δ ${(100 * s.residual).toFixed(0)}%</small>` : "");
    li.innerHTML = `<span class="sw" style="background:${css}"></span><span class="name">${s.brush === "specular" ? "Specular" : "Diffuse"} ${s.id}${res}${s.unreachable ? ' <small title="no lighting can reach these vertices">unreachable</small>' : ""}</span>` +
      keyButton(s, roles) +
      `<button class="tog" title="${s.enabled ? "Turn off (E)" : "Turn on (E)"}">${s.enabled ? ICON_EYE : ICON_EYE_OFF}</button><button class="del" title="Delete (Del)">${ICON_DEL}</button>`;
    li.onclick = (ev) => {
      if (ev.target.closest(".key")) { cycleKeyMark(s.id); return; }
      if (ev.target.closest(".tog")) { toggleStroke(s.id); return; }
      if (ev.target.closest(".del")) { deleteStroke(s.id); return; }
      selectStroke(s.id, true);
    };
    list.appendChild(li);
  }
  viewer.setStrokes(over, app.selected);
}
viewer.refreshStrokeColors = () => { if (app.st?.strokes?.length) renderStrokes(); };

async function selectStroke(id, fly) {
  if (app.tool === "diffuse" || app.tool === "specular") setTool("select");
  app.selected = id;
  renderStrokes();
  const s = app.st.strokes.find((x) => x.id === id);
  if (!s) return;
  // the picker shows the stroke's color under the current exposure
  const d = toneMap(tm(), s.hdr[0], s.hdr[1], s.hdr[2]);
  picker.set(d); $("hex").value = rgbToHex(d); $("swatch").style.background = rgbToHex(d);
  app.intensity = 0; $("intensity").value = 0; updateReadout();
  if (fly && s.camera) {
    await viewer.animateTo(s.camera);
    cameraStopped(0);
  }
}
async function toggleStroke(id) {
  const s = app.st.strokes.find((x) => x.id === id);
  if (s) await sapi("PATCH", `/strokes/${id}`, { enabled: !s.enabled }).catch(() => {});
}
async function deleteStroke(id) {
  await sapi("DELETE", `/strokes/${id}`).catch(() => {});
  if (app.selected === id) app.selected = null;
}

$("show-strokes").onclick = () => toggleStrokesVisible();
function toggleStrokesVisible() {
  const on = !viewer.strokesVisible;
  viewer.setStrokesVisible(on);
  $("show-strokes").classList.toggle("on", on);
}

// ------------------------------------------------------------------ lighting panel
// the solver of the strokes (POST /solver: re-solved, one undoable state, saved with the session)
$("solver").addEventListener("change", async () => {
  const solver = $("solver").value;
  await sapi("POST", "/solver", { solver }).catch(() => { if (app.st) $("solver").value = app.st.solver || "paper"; });
});
$("preset").addEventListener("change", async () => {
  const name = $("preset").value;
  $("preset").value = "";
  if (!name) return;
  if (app.st.strokes.length && !confirm("Starting from a preset removes the strokes (undo brings them back). Continue?")) return;
  await sapi("POST", "/lighting/preset", { name, count: 162 }).catch(() => {});
});
// imported env map and mask groups (issue 6): upload, busy indicator, errors shown under the preview
async function envUpload(input, path, busy, confirmText) {
  const f = $(input).files[0];
  $(input).value = "";
  if (!f) return;
  if (confirmText && app.st.strokes.length && !confirm(confirmText)) return;
  const fd = new FormData(); fd.append("file", f);
  $("env-msg").hidden = true;
  $("env-busy-text").textContent = busy(f.name);
  $("env-busy").hidden = false;
  $("envmap-button").disabled = $("mask-button").disabled = true;
  const t0 = performance.now();
  try {
    const r = await sapi("POST", path, fd, { quiet: true });
    if (r?.mask?.warning) { $("env-msg").textContent = r.mask.warning; $("env-msg").hidden = false; }
    if (r?.fit) {  // what the loading rule clamped, and what the import kept (issue 21)
      if (r.warning) { $("env-msg").textContent = `${f.name}: ${r.warning}`; $("env-msg").hidden = false; }
      $("env-kept").textContent = `${f.name}: ${r.fit.summary}.`; $("env-kept").hidden = false;
    }
    toast(r?.fit ? `Fitted ${r.fit.count} L-SRBFs in ${((performance.now() - t0) / 1000).toFixed(1)} s` : `Mask ${f.name}: ${r?.mask?.groups} groups`);
  } catch (e) {
    $("env-msg").textContent = `${f.name}: ${e.message}`; $("env-msg").hidden = false;
    toast(e.message, "error", 7000);
  } finally {
    $("env-busy").hidden = true;
    $("envmap-button").disabled = false;
    $("mask-button").disabled = !app.st?.env;
  }
}
$("envmap-button").onclick = () => $("envmap-file").click();
$("envmap-file").addEventListener("change", () => envUpload("envmap-file", "/lighting/envmap",
  (n) => `Fitting 642 L-SRBFs to ${n}…`, "Importing an env map removes the strokes (undo brings them back). Continue?"));
$("mask-button").onclick = () => $("mask-file").click();
$("mask-file").addEventListener("change", () => envUpload("mask-file", "/lighting/mask", (n) => `Grouping by ${n}…`));

// key light (issue 13): each enabled stroke is lit side or shadow for the Key light button. A stroke
// marked in the stroke list (its sun / shadow button: auto -> lit -> shadow -> auto) keeps its mark;
// the others go by brightness (luminance below a third of the brightest enabled stroke = shadow).
// Marks live in the page (localStorage, per session); the server gets explicit ids (POST /lighting/keylight).
const ICON_SUN = '<svg viewBox="0 0 24 24"><circle cx="12" cy="12" r="4.2" fill="currentColor"/><path d="M12 2.5v3M12 18.5v3M2.5 12h3M18.5 12h3M5.3 5.3l2.1 2.1M16.6 16.6l2.1 2.1M5.3 18.7l2.1-2.1M16.6 7.4l2.1-2.1" stroke="currentColor" stroke-width="1.6"/></svg>';
const ICON_SHADE = '<svg viewBox="0 0 24 24"><circle cx="12" cy="12" r="8" fill="none" stroke="currentColor" stroke-width="1.6"/><path d="M12 4a8 8 0 0 1 0 16z" fill="currentColor"/></svg>';
const markKey = () => `ibrush-keymarks-${app.sid}`;
function keyMarks() {
  if (!app.keyMarks || app.keyMarks.sid !== app.sid) {
    let m = {};
    try { m = JSON.parse(localStorage.getItem(markKey()) || "{}") || {}; } catch { m = {}; }
    app.keyMarks = { sid: app.sid, marks: m };
  }
  return app.keyMarks.marks;
}
function cycleKeyMark(id) {
  const m = keyMarks();
  const next = { undefined: "lit", lit: "shadow", shadow: undefined }[m[id]];
  if (next) m[id] = next; else delete m[id];
  try { localStorage.setItem(markKey(), JSON.stringify(m)); } catch { /* private mode: the page keeps them */ }
  renderStrokes();
}
// {id: {role: "lit" | "shadow", explicit: bool}} for the enabled strokes
function keyRoles(strokes) {
  const lum = (c) => luminance(...c);
  const on = strokes.filter((s) => s.enabled);
  const top = Math.max(0, ...on.map((s) => lum(s.hdr)));
  const m = keyMarks(), out = {};
  for (const s of on) {
    out[s.id] = m[s.id] ? { role: m[s.id], explicit: true } : { role: lum(s.hdr) < top / 3 ? "shadow" : "lit", explicit: false };
  }
  return out;
}
function keyButton(s, roles) {
  const r = roles[s.id];
  if (!r) return '<span class="key-none"></span>';
  const what = r.role === "lit" ? "lit side" : "shadow";
  const title = r.explicit ? `Key light: marked as ${what} (click: ${r.role === "lit" ? "mark as shadow" : "back to automatic"})`
    : `Key light: ${what} by brightness (click: mark as lit side)`;
  return `<button class="key ${r.role}${r.explicit ? " marked" : ""}" data-role="${r.role}" data-marked="${r.explicit}" title="${title}">${r.role === "lit" ? ICON_SUN : ICON_SHADE}</button>`;
}
$("keylight-button").onclick = async () => {
  const strokes = (app.st?.strokes || []).filter((s) => s.enabled);
  const roles = keyRoles(strokes);
  const shadow = strokes.filter((s) => roles[s.id].role === "shadow").map((s) => s.id);
  const lit = strokes.filter((s) => roles[s.id].role === "lit").map((s) => s.id);
  $("env-msg").hidden = true;
  if (!lit.length || !shadow.length) {
    $("env-msg").textContent = "Key light: paint at least one bright stroke where the sun should fall and one dark stroke where its shadow should be (or mark them in the stroke list).";
    $("env-msg").hidden = false;
    return;
  }
  $("env-busy-text").textContent = "Searching the key light…";
  $("env-busy").hidden = false;
  $("keylight-button").disabled = true;
  try {
    const r = await sapi("POST", "/lighting/keylight", { lit: lit.slice(0, 64), shadow: shadow.slice(0, 64) }, { quiet: true });
    const d = r.direction, el = (Math.asin(Math.max(-1, Math.min(1, d[1]))) * 180 / Math.PI).toFixed(1);
    const size = `${(2 * r.radius_deg).toFixed(2)}° ${r.radius_fitted ? "wide (fitted)" : "wide"}`;
    toast(`Key light ${el}° up, ${size}, found in ${r.seconds.toFixed(1)} s (fit ${(100 * r.residual).toFixed(1)} %)`);
  } catch (e) {
    $("env-msg").textContent = `Key light: ${e.message}`; $("env-msg").hidden = false;
    toast(e.message, "error", 7000);
  } finally {
    $("env-busy").hidden = true;
    $("keylight-button").disabled = false;
  }
};

function renderEnvGroups(e) {
  $("mask-button").disabled = !e || !$("env-busy").hidden;
  const box = $("env-groups");
  if (!e || !e.masked) {
    box.hidden = true; box.textContent = "";
    if (env.overlay) { env.overlay = null; env.overlayKey = null; }
    return;
  }
  if (env.overlayKey !== e.key) {
    env.overlayKey = e.key;
    const img = new Image();
    img.onload = () => { if (env.overlayKey === e.key) { env.overlay = img; redrawEnv(); } };
    img.src = `/api/sessions/${app.sid}/lighting/groups.png?k=${e.key}`;
  }
  box.hidden = false;
  box.textContent = "";
  const head = document.createElement("div"); head.className = "head";
  const a = document.createElement("span"); a.textContent = `${e.groups.length} groups · ${e.mask_name || "mask"}`;
  const tog = document.createElement("label"); const cb = document.createElement("input"); cb.type = "checkbox";
  cb.id = "show-groups"; cb.checked = env.showGroups !== false;
  cb.onchange = () => { env.showGroups = cb.checked; redrawEnv(); };
  tog.append(cb, " show"); head.append(a, tog); box.append(head);
  e.groups.forEach((g, i) => {
    const sw = document.createElement("span"); sw.className = "sw"; sw.style.background = g.color; sw.title = g.color;
    const sc = document.createElement("span"); sc.className = "sc";
    sc.textContent = `× ${g.scale.map((x) => x.toFixed(2)).join("  ")}`;
    sc.title = `group ${i}: RGB scale of the original map`;
    const n = document.createElement("span"); n.className = "n"; n.textContent = `${g.lobes} lobes`;
    box.append(sw, sc, n);
  });
}

// light sphere: drag to rotate the whole environment (trackball in view space)
let sphereDrag = null;
const sendRotation = latest(async ({ matrix, gesture, final }) => { await sapi("POST", "/lighting/rotate", { matrix, gesture, final }); });
function spherePoint(ev) {
  const r = $("lightsphere").getBoundingClientRect();
  const R = r.width / 2 - 3;
  let x = (ev.clientX - r.left - r.width / 2) / R, y = -(ev.clientY - r.top - r.height / 2) / R;
  const q = x * x + y * y;
  if (q > 1) { const s = 1 / Math.sqrt(q); x *= s; y *= s; return [x, y, 0]; }
  return [x, y, Math.sqrt(1 - q)];
}
function rotationBetween(a, b) {
  const c = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const v = [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  if (c < -0.999) return null;
  const k = 1 / (1 + c);
  const vx = [[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]];
  const M = [[1, 0, 0], [0, 1, 0], [0, 0, 1]];
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) {
    let s = 0; for (let l = 0; l < 3; l++) s += vx[i][l] * vx[l][j];
    M[i][j] += vx[i][j] + s * k;
  }
  return M;
}
$("lightsphere").addEventListener("pointerdown", (ev) => {
  if (!app.st?.ready || !env.img) return;
  $("lightsphere").setPointerCapture(ev.pointerId);
  $("lightsphere").classList.add("dragging");
  sphereDrag = { p0: spherePoint(ev), basis: viewer.basis(), gesture: gid() };
  env.freeze();
});
$("lightsphere").addEventListener("pointermove", (ev) => {
  if (!sphereDrag) return;
  const Rv = rotationBetween(sphereDrag.p0, spherePoint(ev));
  if (!Rv) return;
  const [r, u, b] = sphereDrag.basis; // world = B view, B = [r u b] columns
  const B = [[r.x, u.x, b.x], [r.y, u.y, b.y], [r.z, u.z, b.z]];
  const W = [[0, 0, 0], [0, 0, 0], [0, 0, 0]];
  for (let i = 0; i < 3; i++) for (let j = 0; j < 3; j++) {
    let s = 0; for (let k = 0; k < 3; k++) for (let l = 0; l < 3; l++) s += B[i][k] * Rv[k][l] * B[j][l];
    W[i][j] = s;
  }
  sphereDrag.matrix = W;
  env.rot = W.flat();
  env.drawSphere(tm(), viewer.basis());
  sendRotation({ matrix: W, gesture: sphereDrag.gesture, final: false });
});
const endSphere = async () => {
  if (!sphereDrag) return;
  const d = sphereDrag; sphereDrag = null;
  $("lightsphere").classList.remove("dragging");
  await sendRotation.idle();
  if (d.matrix) sendRotation({ matrix: d.matrix, gesture: d.gesture, final: true });
  await sendRotation.idle();
  env.thaw();
  redrawEnv();
};
$("lightsphere").addEventListener("pointerup", endSphere);
$("lightsphere").addEventListener("pointercancel", endSphere);

// ------------------------------------------------------------------ background photograph
$("bg-button").onclick = () => $("bg-file").click();
$("bg-file").addEventListener("change", async () => {
  const f = $("bg-file").files[0];
  $("bg-file").value = "";
  if (!f) return;
  const fd = new FormData(); fd.append("file", f);
  await sapi("POST", "/background", fd).catch(() => {});
  setBackdrop("photo");
});
$("bg-clear").onclick = () => sapi("DELETE", "/background").catch(() => {});
function loadBackground(has) {
  if (app.photoUrl) URL.revokeObjectURL(app.photoUrl);
  app.photoUrl = null;
  if (!has) { if (app.backdrop === "photo") setBackdrop("neutral"); else setBackdrop(app.backdrop); return; }
  fetch(`/api/sessions/${app.sid}/background`).then((r) => r.blob()).then((b) => {
    app.photoUrl = URL.createObjectURL(b);
    setBackdrop("photo");
  });
}
function setBackdrop(mode) {
  if (mode === "photo" && !app.photoUrl) mode = "neutral";
  app.backdrop = mode;
  $("backdrop-mode").value = mode;
  $("viewport").classList.toggle("photo", mode === "photo");
  $("backdrop").style.backgroundImage = mode === "photo" ? `url(${app.photoUrl})` : "";
  viewer.setEnvBackdrop(mode === "envmap");
}
$("backdrop-mode").addEventListener("change", () => setBackdrop($("backdrop-mode").value));

// ------------------------------------------------------------------ menus: scenes, export
function menu(anchor, items) {
  const m = $("menu");
  m.innerHTML = "";
  for (const it of items) {
    if (it === "-") { m.appendChild(document.createElement("hr")); continue; }
    const el = document.createElement("div");
    if (it.head) { el.className = "head"; el.textContent = it.head; m.appendChild(el); continue; }
    el.className = "item";
    el.innerHTML = `<span>${it.label}</span><small>${it.note || ""}</small>`;
    el.onclick = () => { m.hidden = true; it.run(); };
    m.appendChild(el);
  }
  const r = anchor.getBoundingClientRect();
  m.style.top = `${r.bottom + 6}px`;
  m.hidden = false;
  const w = m.offsetWidth;
  m.style.left = `${Math.min(r.left, window.innerWidth - w - 8)}px`;
  setTimeout(() => document.addEventListener("pointerdown", function close(ev) {
    if (!m.contains(ev.target)) { m.hidden = true; document.removeEventListener("pointerdown", close); }
  }), 0);
}
const esc = (s) => String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
$("scene-button").onclick = async () => {
  const [{ scenes }, { sessions }] = await Promise.all([api("GET", "/api/scenes"), api("GET", "/api/sessions")]);
  const items = [];
  let group = null;
  for (const s of scenes) {
    if (s.group !== group) { group = s.group; items.push({ head: group }); }
    items.push({ label: esc(s.name), note: s.id === app.st?.scene_id ? "current" : "new session", run: () => newSession(s.id) });
  }
  const others = sessions.filter((x) => x.id !== app.sid).slice(0, 8);
  if (others.length) {
    items.push("-", { head: "recent sessions" });
    for (const x of others) items.push({ label: esc(x.scene_id.replace(/^builtin:/, "")), note: `${x.strokes} strokes · ${new Date(x.updated * 1000).toLocaleString()}`, run: () => openSession(x.id) });
  }
  menu($("scene-button"), items);
};
async function newSession(sceneId) {
  const s = await api("POST", "/api/sessions", { scene: sceneId });
  openSession(s.id);
}
function download(path) {
  const a = document.createElement("a");
  a.href = `/api/sessions/${app.sid}${path}`;
  a.download = "";
  document.body.appendChild(a); a.click(); a.remove();
}
$("export-button").onclick = () => menu($("export-button"), [
  { label: "Environment map (EXR)", note: app.st?.env && (app.st.env.masked || !app.st.strokes.some((x) => x.enabled))
    ? `edited original, ${app.st.env.size[0]} × ${app.st.env.size[1]}` : "lat-long, 1024 × 512", run: () => download("/export/env.exr?height=512") },
  { label: "Environment map (PNG)", note: "tone-mapped", run: () => download("/export/env.png?height=512") },
  { label: "Mitsuba scene (zip)", note: "XML + PLY + EXR", run: () => download("/export/mitsuba.zip") },
  "-",
  { label: "View as image (PNG)", note: "over the backdrop", run: () => saveViewImage() },
  { label: "Strokes (JSON)", note: "for ibrush solve", run: () => download("/export/strokes.json") },
  { label: "Session folder (zip)", note: "strokes, lighting, history: ibrush solve / validate read it", run: () => download("/export/session.zip") },
]);
async function saveViewImage() {
  await viewer.nextFrame();
  const c = document.createElement("canvas");
  c.width = viewer.width; c.height = viewer.height;
  const ctx = c.getContext("2d");
  if (app.backdrop === "photo" && app.photoUrl) {
    const img = new Image(); img.src = app.photoUrl; await img.decode();
    const s = Math.max(c.width / img.width, c.height / img.height);
    ctx.drawImage(img, (c.width - img.width * s) / 2, (c.height - img.height * s) / 2, img.width * s, img.height * s);
  } else if (app.backdrop === "neutral") {
    const g = ctx.createRadialGradient(c.width / 2, c.height * 0.4, 0, c.width / 2, c.height * 0.4, Math.max(c.width, c.height) * 0.7);
    g.addColorStop(0, "#3b3f46"); g.addColorStop(0.6, "#26292e"); g.addColorStop(1, "#1d1f23");
    ctx.fillStyle = g; ctx.fillRect(0, 0, c.width, c.height);
  }
  ctx.drawImage($("view3d"), 0, 0);
  const a = document.createElement("a");
  a.href = c.toDataURL("image/png"); a.download = `${app.st?.scene?.name || "ibrush"}_view.png`; a.click();
}

// ------------------------------------------------------------------ history and keys
$("undo").onclick = async () => { await allIdle(); sapi("POST", "/undo").catch(() => {}); };
$("redo").onclick = async () => { await allIdle(); sapi("POST", "/redo").catch(() => {}); };
$("help-button").onclick = () => $("help").showModal();

document.addEventListener("keydown", (e) => {
  if (e.target.matches("input[type=text], input:not([type]), select, textarea")) return;
  const k = e.key.toLowerCase();
  const mod = e.ctrlKey || e.metaKey;
  if (mod && k === "z" && !e.shiftKey) { e.preventDefault(); $("undo").click(); return; }
  if (mod && ((k === "z" && e.shiftKey) || k === "y")) { e.preventDefault(); $("redo").click(); return; }
  if (mod) return;
  const tools = { n: "navigate", b: "diffuse", s: "specular", v: "select", r: "rotate", t: "roi" };
  if (tools[k]) { setTool(tools[k]); return; }
  if (k === "i") { $("eyedropper").click(); return; }
  if (k === "[") { setBrushSize(app.brushSize / 1.15); return; }
  if (k === "]") { setBrushSize(app.brushSize * 1.15); return; }
  if (k === "h") { toggleStrokesVisible(); return; }
  if (k === "home") { resetView(); return; }
  if (k === "?") { $("help").showModal(); return; }
  if ((k === "delete" || k === "backspace") && app.selected !== null) { deleteStroke(app.selected); return; }
  if (k === "e" && app.selected !== null) { toggleStroke(app.selected); return; }
  if (k === "escape") { app.selected = null; renderStrokes(); }
});

setTool("diffuse");
setBrushSize(24);
boot().catch((e) => toast(`Could not start: ${e.message}`, "error", 15000));
