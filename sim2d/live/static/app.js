// cpad live: the map on a canvas, fed by the WebSocket at /ws (sim2d/live/state.py documents
// the two messages: "static" once per layout, "frame" at the page's rate), and the operator's
// controls over the HTTP API (/openapi.json). No build step, no dependency.
//
// window.__cpad_state mirrors what is drawn (robots with their canvas positions, the sim time,
// the frame rate, the errors shown), for tests and for anyone debugging the page.

const MODES = ["idle", "moving", "holding", "inside", "paused", "failed", "arrived"];
const MODE_COLOR = { idle: "#888888", moving: "#3b7dd8", holding: "#f08c00", inside: "#0b8a6f",
                     paused: "#d62728", failed: "#6a0dad", arrived: "#2b8a3e" };
const $ = (id) => document.getElementById(id);
const esc = (v) => String(v).replace(/[&<>"']/g, (c) => `&#${c.charCodeAt(0)};`);
const canvas = $("map");
const ctx = canvas.getContext("2d");

const state = window.__cpad_state = {
  connected: false, t: null, seq: null, frames: 0, fps: 0, source: null, staticVersion: null,
  robots: [], errors: [], lastError: null, scale: null,
};
let S = null;          // the static document
let F = null;          // the last frame
let cum = [];          // cumulative arc length of each robot's path
let regionById = new Map();
let dirty = false;
let sliding = false;
const frameTimes = [];

// -- the operator's token: from the page's #token=..., kept for the session ------------------
const fromHash = new URLSearchParams(location.hash.slice(1)).get("token");
if (fromHash) { sessionStorage.setItem("cpad-token", fromHash); history.replaceState(null, "", location.pathname); }
$("token").value = sessionStorage.getItem("cpad-token") || "";
$("token").addEventListener("change", () => sessionStorage.setItem("cpad-token", $("token").value.trim()));
const token = () => $("token").value.trim();

function showError(text) {
  const el = $("error");
  if (text) {
    el.textContent = text; el.hidden = false;
    state.lastError = text; state.errors.push(text);
    if (state.errors.length > 20) state.errors.shift();
  } else {
    el.hidden = true; el.textContent = "";
  }
}

async function api(method, path, body) {
  const headers = { "Accept": "application/json" };
  if (token()) headers["Authorization"] = "Bearer " + token();
  if (body !== undefined) headers["Content-Type"] = "application/json";
  let res;
  try {
    res = await fetch(path, { method, headers, body: body === undefined ? undefined :
                              (typeof body === "string" ? body : JSON.stringify(body)) });
  } catch (e) {
    showError(`${method} ${path}: ${e}`);
    return null;
  }
  let doc = null;
  try { doc = await res.json(); } catch (e) { doc = { error: `HTTP ${res.status}` }; }
  if (!res.ok) {
    showError(`${res.status} ${method} ${path}: ${doc.error || JSON.stringify(doc)}` +
              (doc.field ? ` [${doc.field}]` : ""));
    return null;
  }
  showError(null);
  return doc;
}

// -- geometry ----------------------------------------------------------------------------
let view = { scale: 1, ox: 0, oy: 0, x0: 0, y1: 0, dpr: 1 };
function fit() {
  const w = canvas.clientWidth, h = canvas.clientHeight, dpr = window.devicePixelRatio || 1;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr); canvas.height = Math.round(h * dpr);
  }
  if (!S) return;
  const [x0, y0, x1, y1] = S.bounds, m = 16;
  const scale = Math.min((w - 2 * m) / Math.max(x1 - x0, 1e-6), (h - 2 * m) / Math.max(y1 - y0, 1e-6));
  view = { scale, x0, y1, dpr, ox: (w - scale * (x1 - x0)) / 2, oy: (h - scale * (y1 - y0)) / 2 };
  state.scale = scale;
}
const px = (x) => view.ox + (x - view.x0) * view.scale;
const py = (y) => view.oy + (view.y1 - y) * view.scale;

function addPolyline(pts, g) {     // to the current path of context g
  if (pts.length === 1) { g.moveTo(px(pts[0][0]), py(pts[0][1])); g.lineTo(px(pts[0][0]) + 0.01, py(pts[0][1])); return; }
  pts.forEach((p, i) => (i ? g.lineTo(px(p[0]), py(p[1])) : g.moveTo(px(p[0]), py(p[1]))));
}

function polyline(pts, close, g = ctx) {
  g.beginPath();
  addPolyline(pts, g);
  if (close) g.closePath();
}

function cumulative(pts) {
  const c = [0];
  for (let i = 1; i < pts.length; i++) c.push(c[i - 1] + Math.hypot(pts[i][0] - pts[i - 1][0], pts[i][1] - pts[i - 1][1]));
  return c;
}

function ahead(k, s) {   // robot k's path from arc length s on
  const pts = S.paths[k], c = cum[k];
  if (!pts || pts.length < 2) return [];
  let lo = 0, hi = c.length - 1;
  while (hi - lo > 1) { const mid = (lo + hi) >> 1; if (c[mid] <= s) lo = mid; else hi = mid; }
  const seg = c[hi] - c[lo], u = seg > 0 ? Math.min(Math.max((s - c[lo]) / seg, 0), 1) : 0;
  const first = [pts[lo][0] + u * (pts[hi][0] - pts[lo][0]), pts[lo][1] + u * (pts[hi][1] - pts[lo][1])];
  return [first, ...pts.slice(hi)];
}

function hexAlpha(hex, a) {
  const n = parseInt(hex.slice(1), 16);
  return `rgba(${n >> 16},${(n >> 8) & 255},${n & 255},${a})`;
}

// -- drawing: what does not move on a background canvas (built again when the layout or the
// size changes), the rest on top at each frame ---------------------------------------------
const bg = $("bg");   // under the map canvas: the browser composes the two
let bgKey = null;

function drawBackground() {
  const key = `${S.version}:${canvas.width}x${canvas.height}`;
  if (key === bgKey) return;
  bgKey = key;
  bg.width = canvas.width; bg.height = canvas.height;
  const g = bg.getContext("2d");
  g.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
  g.clearRect(0, 0, bg.width, bg.height);
  g.lineJoin = g.lineCap = "round";
  const [x0, y0, x1, y1] = S.bounds, sc = view.scale;
  g.strokeStyle = "#bbb"; g.lineWidth = 1;
  g.strokeRect(px(x0), py(y1), (x1 - x0) * sc, (y1 - y0) * sc);
  g.fillStyle = "#9a9a9a";
  for (const poly of S.obstacles) { polyline(poly, true, g); g.fill(); }
  for (const v of S.virtual) {       // people's virtual paths (given or learned)
    g.strokeStyle = "rgba(231,41,138,0.18)"; g.lineWidth = Math.max(2, 2 * v.radius * sc);
    polyline(v.points, false, g); g.stroke();
  }
  g.strokeStyle = "rgba(110,110,110,0.22)";   // every region, free: grey
  g.lineWidth = Math.max(3, 0.6 * sc);
  g.beginPath();
  for (const r of S.regions) for (const st of r.stretches) addPolyline(st, g);
  g.stroke();
  g.fillStyle = "#f08c00";           // hold points
  const hs = Math.max(2, Math.min(5, 0.25 * sc));
  for (const h of S.holds) g.fillRect(px(h[0]) - hs / 2, py(h[1]) - hs / 2, hs, hs);
}

// Owned regions, in the owner's colour, on their own layer: drawn again only when who owns what
// changes (far less often than robots move; thick translucent strokes are the costly part).
const owned = $("owned");
let ownedKey = null;
function drawOwned(sc) {
  const key = `${bgKey}|${JSON.stringify(F.owners)}`;
  if (key === ownedKey) return;
  ownedKey = key;
  owned.width = canvas.width; owned.height = canvas.height;
  const g = owned.getContext("2d");
  g.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
  g.lineJoin = g.lineCap = "round";
  const byOwner = new Map();
  for (const [rid, o] of Object.entries(F.owners)) {
    if (!byOwner.has(o)) byOwner.set(o, []);
    byOwner.get(o).push(regionById.get(Number(rid)));
  }
  g.lineWidth = Math.max(3, 0.6 * sc);
  for (const [o, regs] of byOwner) {
    g.strokeStyle = hexAlpha(S.robots[o].color, 0.3);
    g.beginPath();
    for (const r of regs) if (r) for (const st of r.stretches) addPolyline(st, g);
    g.stroke();
  }
}

function draw() {
  dirty = false;
  fit();
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!S) return;
  drawBackground();
  ctx.setTransform(view.dpr, 0, 0, view.dpr, 0, 0);
  ctx.lineJoin = ctx.lineCap = "round";
  if (!F) return;
  const sc = view.scale;
  drawOwned(sc);
  // One path per colour, not one per robot: 200 robots are some 25 strokes and fills.
  const batch = (m, key) => { let p = m.get(key); if (!p) { p = new Path2D(); m.set(key, p); } return p; };
  const aheadPaths = new Map(), fills = new Map(), rings = new Map(), heads = new Path2D();
  S.robots.forEach((r, k) => {         // each robot's path ahead
    if (MODES[F.mode[k]] === "arrived") return;
    const pts = ahead(k, F.s[k]);
    if (pts.length < 2) return;
    const p = batch(aheadPaths, r.color);
    pts.forEach((q, i) => (i ? p.lineTo(px(q[0]), py(q[1])) : p.moveTo(px(q[0]), py(q[1]))));
  });
  ctx.lineWidth = 1.2;
  for (const [color, p] of aheadPaths) { ctx.strokeStyle = hexAlpha(color, 0.55); ctx.stroke(p); }
  ctx.fillStyle = "#e7298a";           // people
  const people = new Path2D();
  for (let i = 0; i < F.people.length; i += 3) {
    const x = px(F.people[i]), y = py(F.people[i + 1]), rad = Math.max(2, F.people[i + 2] * sc);
    people.moveTo(x + rad, y); people.arc(x, y, rad, 0, 2 * Math.PI);
  }
  ctx.fill(people);
  const out = [];
  S.robots.forEach((r, k) => {
    const x = px(F.x[k]), y = py(F.y[k]), yaw = F.yaw[k], mode = MODES[F.mode[k]];
    const rad = Math.max(4, r.radius * sc);
    const f = batch(fills, r.color);
    if (r.polygon) {
      const c = Math.cos(yaw), s = Math.sin(yaw);
      r.polygon.forEach(([a, b], i) => {
        const X = px(F.x[k] + c * a - s * b), Y = py(F.y[k] + s * a + c * b);
        i ? f.lineTo(X, Y) : f.moveTo(X, Y);
      });
      f.closePath();
    } else {
      f.moveTo(x + rad, y); f.arc(x, y, rad, 0, 2 * Math.PI);
    }
    const ring = batch(rings, MODE_COLOR[mode]);
    ring.moveTo(x + rad + 2, y); ring.arc(x, y, rad + 2, 0, 2 * Math.PI);
    heads.moveTo(x + 0.4 * rad * Math.cos(yaw), y - 0.4 * rad * Math.sin(yaw));
    heads.lineTo(x + rad * Math.cos(yaw), y - rad * Math.sin(yaw));
    out.push({ id: r.id, x: F.x[k], y: F.y[k], yaw, mode, s: F.s[k], px: x, py: y, radius_px: rad,
               color: r.color });
  });
  for (const [color, p] of fills) { ctx.fillStyle = color; ctx.fill(p); }
  ctx.lineWidth = 3;
  for (const [color, p] of rings) { ctx.strokeStyle = color; ctx.stroke(p); }
  ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5; ctx.stroke(heads);
  if (S.robots.length <= 60 || sc > 12) {      // labels, where they fit
    ctx.font = "11px system-ui, sans-serif"; ctx.textAlign = "center"; ctx.fillStyle = "#222";
    for (const r of out) ctx.fillText(`${r.id} ${r.mode}`, r.px, r.py - r.radius_px - 6);
  }
  state.robots = out;
  state.t = F.t; state.seq = F.seq; state.frames += 1;   // what is drawn, for tests
  const now = performance.now();
  frameTimes.push(now);
  while (frameTimes.length && now - frameTimes[0] > 2000) frameTimes.shift();
  state.fps = frameTimes.length > 1 ? 1000 * (frameTimes.length - 1) / (now - frameTimes[0]) : 0;
}

function schedule() {   // one drawing of the latest frame once the messages waiting are read
  // (a timer, not requestAnimationFrame: a busy or headless browser throttles that one)
  if (!dirty) { dirty = true; setTimeout(() => dirty && draw(), 0); }
}
window.addEventListener("resize", schedule);
window.__cpad_draw = draw;   // for timing the drawing (benchmarks/bench_live.py)

// -- the side panel: one row per robot, built once per layout, its cells updated in place
// (a button replaced under the pointer loses the click) ---------------------------------------
let rows = [];
function buildTable() {
  const tbody = $("robots");
  tbody.textContent = "";
  const controls = (S.controls || []).includes("pause");
  rows = S.robots.map((r) => {
    const tr = document.createElement("tr");
    tr.dataset.robot = r.id;
    tr.innerHTML = `<td><span class="chip" style="background:${esc(r.color)}"></span></td>` +
                   `<td><span class="chip"></span></td><td></td><td></td><td></td>`;
    tr.cells[0].firstChild.textContent = r.id;
    const btn = document.createElement("button");
    btn.type = "button"; btn.dataset.robot = r.id; btn.dataset.act = "pause"; btn.textContent = "pause";
    if (controls) tr.cells[4].appendChild(btn);
    tbody.appendChild(tr);
    return { mode: tr.cells[1].firstChild, s: tr.cells[2], task: tr.cells[3], btn, last: {} };
  });
}

let lastTable = 0;
function table(force) {
  const now = performance.now();
  if (!S || !F || (!force && now - lastTable < 250)) return;
  lastTable = now;
  if (rows.length !== S.robots.length) buildTable();
  const paused = new Set(F.paused);
  const counts = {};
  S.robots.forEach((r, k) => {
    const row = rows[k], mode = MODES[F.mode[k]];
    counts[mode] = (counts[mode] || 0) + 1;
    const task = F.tasks[String(k)];
    const act = paused.has(k) ? "resume" : "pause";
    const s = F.s[k].toFixed(1), t = task == null ? "" : String(task);
    if (row.last.mode !== mode) { row.mode.className = `chip ${mode}`; row.mode.textContent = mode; }
    if (row.last.s !== s) row.s.textContent = s;
    if (row.last.task !== t) row.task.textContent = t;
    if (row.last.act !== act) { row.btn.dataset.act = act; row.btn.textContent = act; }
    row.last = { mode, s, task: t, act };
  });
  $("counts").textContent = Object.entries(counts).map(([m, n]) => `${n} ${m}`).join(", ");
}

$("robots").addEventListener("click", async (ev) => {
  const b = ev.target.closest("button[data-act]");
  if (!b) return;
  const doc = await api("POST", `/api/robots/${encodeURIComponent(b.dataset.robot)}/${b.dataset.act}`);
  if (doc) table(true);
});
$("stop").addEventListener("click", () => api("POST", "/api/stop"));
$("resume-all").addEventListener("click", () => api("POST", "/api/resume"));
$("task-form").addEventListener("submit", async (ev) => {
  ev.preventDefault();
  const doc = await api("POST", "/api/tasks", $("task").value);
  $("task-result").textContent = doc ? `accepted ${doc.id}` : "refused";
  if (doc) pollTasks();
});

async function pollTasks() {
  const res = await fetch("/api/tasks", { headers: token() ? { "Authorization": "Bearer " + token() } : {} });
  if (!res.ok) return;
  const doc = await res.json();
  const items = (doc.queue || []).map((id) => `<li>${esc(id)} (waiting)</li>`);
  for (const [rid, row] of Object.entries(doc.robots || {})) {
    if (row.task != null) items.push(`<li>${esc(row.task)} → ${esc(rid)} (${esc(row.phase || row.mode)})</li>`);
  }
  $("queue").innerHTML = doc.accepts_tasks
    ? `<li>finished ${doc.finished}, refused ${doc.refused}, to come ${doc.future}</li>` + items.join("")
    : "<li>this run takes no tasks: each robot drives its own path</li>";
}
setInterval(pollTasks, 2000);

// -- a replay's time slider ----------------------------------------------------------------
const slider = $("slider");
slider.addEventListener("input", () => { sliding = true; $("replay-t").textContent = `${(+slider.value).toFixed(1)} s`; });
slider.addEventListener("change", async () => { await api("POST", "/api/replay", { t: +slider.value }); sliding = false; });
let playing = true;
$("play").addEventListener("click", async () => {
  const doc = await api("POST", "/api/replay", { playing: !playing });
  if (doc) { playing = doc.playing; $("play").textContent = playing ? "pause" : "play"; }
});

// -- the WebSocket ---------------------------------------------------------------------------
function status() {
  const el = $("status");
  if (!state.connected) { el.textContent = "disconnected: reconnecting…"; return; }
  const t = F ? F.t.toFixed(2) : "-";
  el.textContent = `${S ? S.source : ""} t = ${t} s  ·  ${state.fps.toFixed(0)} frames/s` +
                   (F && F.done ? "  ·  finished" : "");
}

function onStatic(doc) {
  S = doc;
  cum = S.paths.map(cumulative);
  regionById = new Map(S.regions.map((g) => [g.id, g]));
  state.source = S.source; state.staticVersion = S.version;
  $("scenario").textContent = S.scenario ? `· ${S.scenario}` : "";
  const rp = $("replay");
  rp.hidden = !S.replay;
  if (S.replay) { slider.max = S.replay.duration; }
  $("controls").querySelector(".row").hidden = !(S.controls || []).includes("stop");
  buildTable();
  pollTasks();
  schedule();
}

function onFrame(doc) {
  F = doc;
  state.received = (state.received || 0) + 1;
  if (S && S.replay && !sliding) { slider.value = F.t; $("replay-t").textContent = `${F.t.toFixed(1)} s`; }
  schedule();
  table(false);
  status();
}

function connect() {
  const q = token() ? `?token=${encodeURIComponent(token())}` : "";
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws${q}`);
  ws.onopen = () => { state.connected = true; status(); };
  ws.onmessage = (ev) => {
    const doc = JSON.parse(ev.data);
    if (doc.type === "static") onStatic(doc);
    else if (doc.type === "frame") onFrame(doc);
  };
  ws.onclose = (ev) => {
    state.connected = false; status();
    if (ev.code === 1008) showError(`the live view needs the token: ${ev.reason}`);
    setTimeout(connect, 1000);
  };
}
connect();
