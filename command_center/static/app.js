// The command center's live site map. No library: SVG drawn from the documents of
// /api/site and /api/state, kept live by the server-sent events of /api/stream
// (docs/protocol.md, "Site map"). window.uwbMap exposes the transform and the model
// to the browser tests and the latency benchmark.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const WGS84_A = 6378137.0, WGS84_F = 1 / 298.257223563, WGS84_E2 = WGS84_F * (2 - WGS84_F);
const DEG = Math.PI / 180;

// ENU (m) at the site's origin -> WGS84 (deg, deg, m): the same chain as the command
// center (pymap3d): geodetic -> ECEF, rotate ENU into ECEF, ECEF -> geodetic.
function enuToWgs84(e, n, u, o) {
  const lat0 = o.lat_deg * DEG, lon0 = o.lon_deg * DEG;
  const sl = Math.sin(lat0), cl = Math.cos(lat0), so = Math.sin(lon0), co = Math.cos(lon0);
  const N0 = WGS84_A / Math.sqrt(1 - WGS84_E2 * sl * sl);
  const x0 = (N0 + o.alt_m) * cl * co, y0 = (N0 + o.alt_m) * cl * so, z0 = (N0 * (1 - WGS84_E2) + o.alt_m) * sl;
  const x = x0 - so * e - sl * co * n + cl * co * u;
  const y = y0 + co * e - sl * so * n + cl * so * u;
  const z = z0 + cl * n + sl * u;
  const lon = Math.atan2(y, x), p = Math.hypot(x, y);
  let lat = Math.atan2(z, p * (1 - WGS84_E2)), h = 0;
  for (let i = 0; i < 8; i++) {
    const s = Math.sin(lat), N = WGS84_A / Math.sqrt(1 - WGS84_E2 * s * s);
    h = p / Math.cos(lat) - N;
    lat = Math.atan2(z, p * (1 - WGS84_E2 * N / (N + h)));
  }
  return [lat / DEG, lon / DEG, h];
}

const svg = document.getElementById("map");
const layers = {};
for (const g of svg.querySelectorAll("g[id^=layer-]")) layers[g.id.slice(6)] = g;

const model = { site: null, robots: {}, anchors: {}, victims: [], warnings: [], evidence: null, evidenceVersion: 0 };
const stats = { latencies: [], frames: 0, events: 0, errors: [] };
const view = { scale: 1, e0: 0, n1: 0, zoom: 1, panX: 0, panY: 0, w: 0, h: 0 };
let pending = [];            // stored_unix_ms of robot events not drawn yet
let frameQueued = false;
let victimSort = { key: "id", up: true };

function el(tag, attrs, parent, text) {
  const x = document.createElementNS(SVGNS, tag);
  for (const k in attrs) x.setAttribute(k, attrs[k]);
  if (text !== undefined) x.textContent = text;
  if (parent) parent.appendChild(x);
  return x;
}
function clear(g) { while (g.firstChild) g.removeChild(g.firstChild); }
function utc(t) { return t == null ? "" : new Date(t * 1000).toISOString().replace(/\.\d+Z$/, "Z"); }
function ago(t) {
  const d = Date.now() / 1000 - t;
  if (d < 0) return "now";
  if (d < 120) return `${d.toFixed(0)} s ago`;
  if (d < 7200) return `${(d / 60).toFixed(0)} min ago`;
  return `${(d / 3600).toFixed(0)} h ago`;
}

// --- the transform: site ENU metres <-> SVG pixels (north up) ---
function bounds() {
  const f = model.site.floor_m;
  let lo = [0, 0], hi = [f[0], f[1]];
  for (const a of Object.values(model.anchors)) {
    lo = [Math.min(lo[0], a.enu_m[0]), Math.min(lo[1], a.enu_m[1])];
    hi = [Math.max(hi[0], a.enu_m[0]), Math.max(hi[1], a.enu_m[1])];
  }
  const m = 0.06 * Math.max(hi[0] - lo[0], hi[1] - lo[1]) + 0.5;
  return [[lo[0] - m, lo[1] - m], [hi[0] + m, hi[1] + m]];
}
function fit() {
  const r = svg.getBoundingClientRect();
  view.w = r.width; view.h = r.height;
  const [lo, hi] = bounds();
  view.scale = Math.min(view.w / (hi[0] - lo[0]), view.h / (hi[1] - lo[1]));
  view.e0 = (lo[0] + hi[0]) / 2 - view.w / 2 / view.scale;
  view.n1 = (lo[1] + hi[1]) / 2 + view.h / 2 / view.scale;
  view.zoom = 1; view.panX = 0; view.panY = 0;
}
function px() { return view.scale * view.zoom; }
function toScreen(e, n) {
  return [(e - view.e0) * view.scale * view.zoom + view.panX, (view.n1 - n) * view.scale * view.zoom + view.panY];
}
function toSite(x, y) {
  return [(x - view.panX) / px() + view.e0, view.n1 - (y - view.panY) / px()];
}

// --- drawing ---
function drawStatic() {
  clear(layers.floor); clear(layers.plan); clear(layers.furniture);
  const f = model.site.floor_m;
  const [x0, y0] = toScreen(0, f[1]), [x1, y1] = toScreen(f[0], 0);
  el("rect", { x: x0, y: y0, width: x1 - x0, height: y1 - y0, class: "floor" }, layers.floor);
  for (const s of model.site.plan) {
    const [a, b] = [toScreen(s.p0[0], s.p0[1]), toScreen(s.p1[0], s.p1[1])];
    const line = el("line", { x1: a[0], y1: a[1], x2: b[0], y2: b[1], class: `slab ${s.kind}`,
                              "stroke-width": Math.max(1.5, s.thickness_m * px()) }, layers.plan);
    el("title", {}, line, `${s.kind}: ${s.material}, ${(s.thickness_m * 100).toFixed(1)} cm`);
  }
  // a metre scale (a round length near a fifth of the width) and a north arrow
  const want = view.w / 5 / px();
  const steps = [0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 50, 100];
  const len = steps.reduce((b, s) => (s <= want ? s : b), steps[0]);
  const sx = 16, sy = view.h - 18;
  el("line", { x1: sx, y1: sy, x2: sx + len * px(), y2: sy, class: "scale-bar", id: "scale-bar" }, layers.furniture);
  el("text", { x: sx, y: sy - 5, class: "scale-text", id: "scale-text" }, layers.furniture, `${len} m`);
  const nx = view.w - 24, ny = 20;
  el("path", { d: `M ${nx} ${ny - 12} L ${nx - 7} ${ny + 8} L ${nx} ${ny + 3} L ${nx + 7} ${ny + 8} Z`,
               class: "north", id: "north-arrow" }, layers.furniture);
  el("text", { x: nx - 4, y: ny + 22, class: "north-text" }, layers.furniture, "N");
}

function ellipse(cov, g, cx, cy) {
  // 2-sigma ellipse of a 2x2 east-north covariance, in pixels (north up: the angle flips)
  const a = cov[0][0], b = cov[0][1], c = cov[1][1];
  const m = (a + c) / 2, d = Math.sqrt(((a - c) / 2) ** 2 + b * b);
  const l1 = Math.max(m + d, 0), l2 = Math.max(m - d, 0);
  const ang = 0.5 * Math.atan2(2 * b, a - c) / DEG;
  el("ellipse", { cx, cy, rx: Math.max(2 * Math.sqrt(l1) * px(), 1), ry: Math.max(2 * Math.sqrt(l2) * px(), 1),
                  transform: `rotate(${-ang} ${cx} ${cy})`, class: "ellipse" }, g);
}

function drawDynamic() {
  const showTracks = document.getElementById("show-tracks").checked;
  const showLinks = document.getElementById("show-links").checked;
  clear(layers.tracks); clear(layers.links); clear(layers.robots); clear(layers.anchors); clear(layers.victims);
  const colors = ["#00897b", "#5e35b1", "#f4511e", "#3949ab", "#6d4c41"];
  Object.values(model.robots).sort((p, q) => p.robot_id.localeCompare(q.robot_id)).forEach((r, i) => {
    const [x, y] = toScreen(r.enu_m[0], r.enu_m[1]);
    if (showTracks && r.track.length > 1)
      el("polyline", { points: r.track.map(p => toScreen(p[2], p[3]).join(",")).join(" "), class: "track",
                       stroke: colors[i % colors.length], id: `track-${r.robot_id}` }, layers.tracks);
    if (showLinks)
      for (const l of r.links) {
        const [ax, ay] = toScreen(l.anchor_enu_m[0], l.anchor_enu_m[1]);
        el("line", { x1: x, y1: y, x2: ax, y2: ay, class: `link ${l.class}`, "data-robot": r.robot_id,
                     "data-anchor": l.anchor_id }, layers.links);
      }
    const g = el("g", { id: `robot-${r.robot_id}`, class: "robot" + (r.alive ? "" : " gone") }, layers.robots);
    ellipse(r.cov_en_m2, g, x, y);
    el("circle", { cx: x, cy: y, r: 5, class: "robot-mark", "data-e": r.enu_m[0], "data-n": r.enu_m[1] }, g);
    el("text", { x: x + 8, y: y - 6, class: "label" }, g, r.robot_id);
    el("title", {}, g, `${r.robot_id}: fix ${utc(r.t)}, ${r.fixes} fixes`);
  });
  for (const a of Object.values(model.anchors)) {
    const [x, y] = toScreen(a.enu_m[0], a.enu_m[1]);
    const g = el("g", { id: `anchor-${a.anchor_id}`, class: "anchor" + (a.alive ? "" : " gone") +
                        (a.warning ? " warned" : "") }, layers.anchors);
    el("rect", { x: x - 6, y: y - 6, width: 12, height: 12, class: "anchor-mark" }, g);
    el("text", { x: x + 8, y: y + 4, class: "label" }, g,
       a.anchor_id + (a.alive ? "" : ` (gone ${a.left_unix ? utc(a.left_unix).slice(11, 19) : ""})`));
    el("title", {}, g, `${a.anchor_id}: ${a.lat_deg.toFixed(7)}, ${a.lon_deg.toFixed(7)}` +
       (a.warning ? `\nwarning: ${a.warning}` : ""));
  }
  for (const v of model.victims) {
    const [x, y] = toScreen(v.enu_m[0], v.enu_m[1]);
    const g = el("g", { id: `victim-${v.id}`, class: "victim" }, layers.victims);
    el("circle", { cx: x, cy: y, r: Math.max(2 * v.sigma_m * px(), 3), class: "victim-circle" }, g);
    el("circle", { cx: x, cy: y, r: 5, class: "victim-mark" }, g);
    el("text", { x: x + 8, y: y + 14, class: "label" }, g, `victim ${v.id}`);
    el("title", {}, g, `victim ${v.id}: ${v.detections} detections, sigma ${v.sigma_m.toFixed(2)} m`);
  }
}

function drawEvidence() {
  clear(layers.evidence);
  const ev = model.evidence;
  if (!document.getElementById("show-evidence").checked || !ev || !ev.shape[0]) return;
  const [nx, ny] = ev.shape;
  const c = document.createElement("canvas");
  c.width = nx; c.height = ny;
  const ctx = c.getContext("2d"), img = ctx.createImageData(nx, ny);
  // blocked evidence (red) and clear evidence (blue) each scaled by its own strongest cell
  let pos = 1e-9, neg = 1e-9;
  for (const v of ev.logodds) { if (v > pos) pos = v; if (-v > neg) neg = -v; }
  for (let i = 0; i < nx; i++)
    for (let j = 0; j < ny; j++) {
      const w = ev.logodds[i * ny + j], v = w > 0 ? w / pos : w / neg, k = 4 * ((ny - 1 - j) * nx + i);
      img.data[k] = v > 0 ? 211 : 30; img.data[k + 1] = v > 0 ? 47 : 100; img.data[k + 2] = v > 0 ? 47 : 200;
      img.data[k + 3] = Math.round(255 * Math.min(Math.abs(v), 1));
    }
  ctx.putImageData(img, 0, 0);
  const [x0, y0] = toScreen(ev.lo_m[0], ev.lo_m[1] + ny * ev.cell_m);
  const [x1, y1] = toScreen(ev.lo_m[0] + nx * ev.cell_m, ev.lo_m[1]);
  el("image", { href: c.toDataURL(), x: x0, y: y0, width: x1 - x0, height: y1 - y0, preserveAspectRatio: "none",
                class: "evidence", id: "evidence-image" }, layers.evidence);
}

function drawTables() {
  const tb = document.querySelector("#victims tbody");
  tb.textContent = "";
  const vs = model.victims.slice().sort((p, q) => {
    const a = p[victimSort.key], b = q[victimSort.key];
    return (a < b ? -1 : a > b ? 1 : 0) * (victimSort.up ? 1 : -1);
  });
  for (const v of vs) {
    const tr = tb.insertRow();
    tr.id = `victim-row-${v.id}`;
    const ll = `${v.lat_deg.toFixed(7)}, ${v.lon_deg.toFixed(7)}`;
    tr.insertCell().textContent = v.id;
    const cell = tr.insertCell();
    const span = document.createElement("span");
    span.className = "latlon"; span.textContent = ll; cell.appendChild(span);
    const btn = document.createElement("button");
    btn.className = "copy"; btn.textContent = "copy"; btn.title = "copy lat, lon";
    btn.addEventListener("click", () => copyText(ll, span));
    cell.appendChild(document.createTextNode(" ")); cell.appendChild(btn);
    // times of day in UTC (the date is in the header's clock; the whole time in the tooltip)
    for (const [t, cls, full] of [[v.sigma_m.toFixed(2), "num", ""], [v.detections, "num", ""],
                                  [utc(v.first_seen).slice(11), "", utc(v.first_seen)],
                                  [`${utc(v.last_seen).slice(11)} (${ago(v.last_seen)})`, "", utc(v.last_seen)]]) {
      const c = tr.insertCell(); c.textContent = t; if (cls) c.className = cls; if (full) c.title = full;
    }
  }
  document.getElementById("n-victims").textContent = model.victims.length;
  for (const th of document.querySelectorAll("#victims th"))
    th.className = th.dataset.key === victimSort.key ? "sorted" + (victimSort.up ? " up" : "") : "";
  const rb = document.querySelector("#robots tbody");
  rb.textContent = "";
  for (const r of Object.values(model.robots)) {
    const tr = rb.insertRow();
    for (const t of [r.robot_id + (r.alive ? "" : " (gone)"), `${r.enu_m[0].toFixed(2)}, ${r.enu_m[1].toFixed(2)}`,
                     r.fixes, `${utc(r.t).slice(11)} (${ago(r.t)})`]) tr.insertCell().textContent = t;
    // its real-time status (schema 5): an overloaded robot drops epochs, its fixes thin out
    const rt = tr.insertCell();
    if (r.busy === null || r.busy === undefined) rt.textContent = "-";
    else {
      rt.textContent = `${r.overloaded ? "OVERLOADED" : "keeps up"}, busy ${Math.round(100 * r.busy)} %, ` +
                       `lost ${(100 * r.lost_fraction).toFixed(1)} %`;
      if (r.overloaded) rt.className = "overloaded";
    }
  }
  const ab = document.querySelector("#anchors tbody");
  ab.textContent = "";
  for (const a of Object.values(model.anchors).sort((p, q) => p.anchor_id.localeCompare(q.anchor_id))) {
    const tr = ab.insertRow();
    for (const t of [a.anchor_id, a.alive ? "alive" : `gone ${a.left_unix ? utc(a.left_unix).slice(11) : ""}`,
                     a.warning || ""]) tr.insertCell().textContent = t;
  }
  const wl = document.getElementById("warnings");
  wl.textContent = "";
  for (const w of model.warnings.slice(-10).reverse()) {
    const li = document.createElement("li");
    li.textContent = `${utc(w.t).slice(11)} ${w.robot_id}: ${w.anchor_id || "-"} ${w.kind}: ${w.detail}`;
    wl.appendChild(li);
  }
}

function copyText(text, span) {
  if (navigator.clipboard && window.isSecureContext) { navigator.clipboard.writeText(text).catch(() => {}); return; }
  const r = document.createRange(); r.selectNodeContents(span);
  const s = window.getSelection(); s.removeAllRanges(); s.addRange(r);
}

let tablesDue = 0;
function frame() {
  frameQueued = false;
  if (!model.site) return;
  drawDynamic();
  const now = performance.timeOrigin + performance.now();
  for (const t of pending) stats.latencies.push(now - t);
  if (stats.latencies.length > 20000) stats.latencies.splice(0, stats.latencies.length - 20000);
  pending = [];
  stats.frames++;
  if (now > tablesDue) { drawTables(); tablesDue = now + 500; }   // tables at 2 Hz: people read them
}
function redraw() { if (!frameQueued) { frameQueued = true; requestAnimationFrame(frame); } }
function redrawAll() { if (!model.site) return; drawStatic(); drawEvidence(); tablesDue = 0; redraw(); }

// --- the model, from the documents and the stream ---
function setState(s) {
  model.robots = {}; model.anchors = {};
  for (const r of s.robots) model.robots[r.robot_id] = r;
  for (const a of s.anchors) model.anchors[a.anchor_id] = a;
  model.victims = s.victims; model.warnings = s.warnings;
  document.getElementById("run-id").textContent = s.run_id;
  const refit = !view.w;
  if (refit || view.zoom === 1) fit();
  if (s.evidence_version !== model.evidenceVersion) fetchEvidence(s.evidence_version);
  redrawAll();
}
function onRobot(r) {
  const old = model.robots[r.robot_id];
  let track = old ? old.track : [];
  const last = track.length ? track[track.length - 1][0] : -1;
  track = track.concat(r.track_tail.filter(p => p[0] > last)).slice(-600);
  delete r.track_tail;
  r.track = track;
  model.robots[r.robot_id] = r;
  if (r.stored_unix_ms != null) pending.push(r.stored_unix_ms);
  redraw();
}
function onAnchor(a) {
  const isNew = !model.anchors[a.anchor_id];
  model.anchors[a.anchor_id] = a;
  if (isNew && view.zoom === 1) { fit(); redrawAll(); } else { tablesDue = 0; redraw(); }
}
async function fetchEvidence(version) {
  model.evidenceVersion = version;
  if (!document.getElementById("show-evidence").checked) return;
  try {
    const r = await fetch("/api/evidence");
    if (r.ok) { model.evidence = await r.json(); drawEvidence(); }
  } catch (e) { stats.errors.push(String(e)); }
}

function connect() {
  const conn = document.getElementById("conn");
  const es = new EventSource("/api/stream");
  const on = (name, fn) => es.addEventListener(name, ev => {
    stats.events++;
    try { fn(JSON.parse(ev.data)); } catch (e) { stats.errors.push(`${name}: ${e}`); console.warn(e); }
  });
  on("state", s => { conn.textContent = "live"; conn.className = "conn up"; setState(s); });
  on("robot", onRobot);
  on("anchor", onAnchor);
  on("victims", v => { model.victims = v.victims; tablesDue = 0; redraw(); });
  on("warnings", w => { model.warnings = w.warnings; tablesDue = 0; redraw(); });
  on("evidence", e => fetchEvidence(e.version));
  es.onerror = () => { conn.textContent = "reconnecting"; conn.className = "conn down"; };
}

// --- the pointer: WGS84 under the cursor, zoom, pan ---
let drag = null;
svg.addEventListener("mousemove", ev => {
  if (!model.site) return;
  const r = svg.getBoundingClientRect(), x = ev.clientX - r.left, y = ev.clientY - r.top;
  if (drag) { view.panX = drag.px + x - drag.x; view.panY = drag.py + y - drag.y; redrawAll(); }
  const [e, n] = toSite(x, y);
  const [lat, lon] = enuToWgs84(e, n, 0, model.site.origin);
  document.getElementById("cursor").textContent =
    `E ${e.toFixed(2)} m, N ${n.toFixed(2)} m | ${lat.toFixed(7)}, ${lon.toFixed(7)} (WGS84)`;
});
svg.addEventListener("mousedown", ev => {
  const r = svg.getBoundingClientRect();
  drag = { x: ev.clientX - r.left, y: ev.clientY - r.top, px: view.panX, py: view.panY };
});
window.addEventListener("mouseup", () => { drag = null; });
svg.addEventListener("wheel", ev => {
  ev.preventDefault();
  const r = svg.getBoundingClientRect(), x = ev.clientX - r.left, y = ev.clientY - r.top;
  const [e, n] = toSite(x, y);
  view.zoom = Math.min(Math.max(view.zoom * Math.exp(-ev.deltaY / 500), 0.2), 50);
  const [sx, sy] = toScreen(e, n);
  view.panX += x - sx; view.panY += y - sy;
  redrawAll();
}, { passive: false });
svg.addEventListener("dblclick", () => { fit(); redrawAll(); });
window.addEventListener("resize", () => { fit(); redrawAll(); });
for (const id of ["show-tracks", "show-links"]) document.getElementById(id).addEventListener("change", redraw);
document.getElementById("show-evidence").addEventListener("change", () => {
  // off, or the image in hand is the newest: draw (or clear) it; else fetch the newest
  if (!document.getElementById("show-evidence").checked ||
      (model.evidence && model.evidence.version === model.evidenceVersion)) drawEvidence();
  else fetchEvidence(model.evidenceVersion);
});
for (const th of document.querySelectorAll("#victims th[data-key]"))
  th.addEventListener("click", () => {
    victimSort = { key: th.dataset.key, up: victimSort.key === th.dataset.key ? !victimSort.up : true };
    tablesDue = 0; redraw();
  });
setInterval(() => { document.getElementById("clock").textContent = utc(Date.now() / 1000); }, 1000);

window.uwbMap = { toScreen, toSite, enuToWgs84, model, stats, view, ready: false };
fetch("/api/site").then(r => r.json()).then(site => {
  model.site = site;
  document.getElementById("site-id").textContent = site.site_id;
  document.getElementById("run-id").textContent = site.run_id;
  window.uwbMap.ready = true;
  connect();
}).catch(e => { stats.errors.push(String(e)); });
