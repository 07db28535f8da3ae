// The operator's page: one WebSocket (a hello, then frames at the push rate), one redraw per
// frame in a requestAnimationFrame, φ decoded in the browser from the station's own coding
// (zlib of delta-coded rows, u16 as a plane of high bytes then one of low bytes).
import uPlot from "./vendor/uPlot.esm.js";

const $ = (sel) => document.querySelector(sel);
const SERIES_KEPT = 3000;
const LOG_KEPT = 300;
const FSM_SHORT = {
  charging: "CHG", taking_off: "TKO", airborne: "AIR", returning: "RTN", holding: "HLD",
  landing: "LND", overridden: "OVR", link_lost: "LNK", idle: "IDL",
};
const COVERING = new Set(["airborne", "returning", "holding"]);  // footprints that watch ground (Fsm.covers)
const FSM_COLOUR = {
  airborne: "#5cc87a", returning: "#e6b450", taking_off: "#e6b450", landing: "#e6b450",
  holding: "#f0605a", overridden: "#f0605a", link_lost: "#f0605a", charging: "#6cb6ff", idle: "#8a94a6",
};

// what the tests and the benchmark read: redraws and their cost, φ blocks painted and the cost
// of painting each push's (inflating runs off the main thread), pushes received
const stats = { frames: 0, frameMs: [], pushes: 0, pushAt: [], blocks: 0, paintMs: [] };
window.gwStats = stats;

let hello = null;       // the connection's first message: field, pads, limits
let frame = null;       // the latest frame
let phi = null;         // { canvas, ctx, image } at one pixel per cell, north up
let phiDirty = false;
let chart = null;
const series = [[], [], [], []];  // t, J, γ, J_ub
let seriesDirty = false;
let drawPending = false;
let decoding = false;             // φ blocks being inflated
const queued = new Map();         // window → the newest block for it not yet inflated
const rows = new Map();           // drone id → its table row's cells
let pendingGamma = null;          // a set_gamma awaiting the station's globals
let lastJub;                      // the last J_ub published: the station checks γ against it while nobody searches

// --- colour map: inferno-like stops, φ = 1 (unwatched) hot
const LUT = (() => {
  const stops = [[0, 13, 8, 135], [0.25, 126, 3, 168], [0.5, 204, 71, 120], [0.75, 248, 149, 64], [1, 240, 249, 33]];
  const lut = new Uint8ClampedArray(256 * 3);
  for (let i = 0; i < 256; i++) {
    const x = i / 255;
    let k = 0;
    while (k < stops.length - 2 && x > stops[k + 1][0]) k++;
    const [x0, ...a] = stops[k], [x1, ...b] = stops[k + 1];
    const f = (x - x0) / (x1 - x0);
    for (let c = 0; c < 3; c++) lut[i * 3 + c] = a[c] + f * (b[c] - a[c]);
  }
  return lut;
})();

// --- the connection

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => setLink(true);
  ws.onclose = () => { setLink(false); setTimeout(connect, 1000); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") setup(msg);
    else if (msg.type === "frame") onFrame(msg);
  };
}

function setLink(up) {
  const el = $("#link");
  el.textContent = up ? "live" : "disconnected";
  el.className = `badge ${up ? "on" : "off"}`;
}

function setup(h) {
  hello = h;
  $("#mission").textContent = h.mission;
  if (!h.commands) status("commands are off: this deployment names no dashboard.token_file", "bad");
  const f = h.field;
  const canvas = document.createElement("canvas");
  canvas.width = f.nx;
  canvas.height = f.ny;
  const ctx = canvas.getContext("2d");
  phi = { canvas, ctx, image: ctx.createImageData(f.nx, f.ny) };
  phi.image.data.fill(40);  // grey until the first tiles: unknown, not "watched"
  phiDirty = true;
  for (const a of series) a.length = 0;
  for (const [t, J, g, ub] of h.series) pushSample(t, J, g, ub);
  makeChart();
  for (const r of rows.values()) r.tr.remove();
  rows.clear();
  $("#log").replaceChildren();
  schedule();
}

function onFrame(f) {
  stats.pushes++;
  stats.pushAt.push(performance.now());
  if (stats.pushAt.length > 10000) stats.pushAt.splice(0, 5000);
  frame = f;
  const g = f.globals;
  if (g && g.J_ub !== null) lastJub = g.J_ub;
  if (g && (series[0].length === 0 || g.t > series[0][series[0].length - 1])) pushSample(g.t, g.J, g.gamma, g.J_ub);
  logEvents(f.events);
  checkGamma(g);
  if (f.blocks.length) queueBlocks(f.blocks);  // redrawn once its φ is painted
  else schedule();
}

function pushSample(t, J, g, ub) {
  series[0].push(t); series[1].push(J); series[2].push(g); series[3].push(ub);
  if (series[0].length > SERIES_KEPT) for (const a of series) a.splice(0, a.length - SERIES_KEPT);
  seriesDirty = true;
}

// --- φ blocks

async function inflate(b64) {
  const bin = atob(b64);
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  // "deflate" is the zlib format (RFC 1950): what Python's zlib.compress writes
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("deflate"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}

// blocks that came while others were inflating wait, the newest of each window only: a slow
// machine paints less often, it never falls behind
function queueBlocks(blocks) {
  for (const b of blocks) {
    const key = `${b.ix0},${b.iy0},${b.nx},${b.ny}`;
    queued.delete(key);  // to the end: painted in the order they came (a whole map, then tiles)
    queued.set(key, b);
  }
  if (!decoding) drainBlocks();
}

async function drainBlocks() {
  decoding = true;
  try {
    while (queued.size) {
      const blocks = [...queued.values()];
      queued.clear();
      await applyBlocks(blocks);
    }
  } catch (e) {
    console.error("φ block", e);
  } finally {
    decoding = false;
    schedule();
  }
}

async function applyBlocks(blocks) {
  const raws = await Promise.all(blocks.map((b) => inflate(b.d)));
  const t0 = performance.now();
  blocks.forEach((b, k) => paintBlock(b, raws[k]));
  stats.paintMs.push(performance.now() - t0);
  if (stats.paintMs.length > 10000) stats.paintMs.splice(0, 5000);
  stats.blocks += blocks.length;
  phiDirty = true;
}

function paintBlock(b, raw) {
  const n = b.nx * b.ny, u16 = b.q === "u16";
  if (raw.length !== n * (u16 ? 2 : 1)) throw new Error(`block of ${raw.length} bytes for ${b.nx}×${b.ny} ${b.q}`);
  const px = phi.image.data, width = hello.field.nx, height = hello.field.ny;
  const mask = u16 ? 0xffff : 0xff, shift = u16 ? 8 : 0;  // levels 65535 or 255 → LUT index 0..255
  for (let y = 0; y < b.ny; y++) {
    let acc = 0;  // each row is differences to its left neighbour, modulo the level count
    let o = ((height - 1 - (b.iy0 + y)) * width + b.ix0) * 4;  // row iy = 0 is the south edge: the bottom
    for (let x = 0, i = y * b.nx; x < b.nx; x++, i++, o += 4) {
      acc = (acc + (u16 ? (raw[i] << 8) | raw[n + i] : raw[i])) & mask;
      const c = (acc >> shift) * 3;
      px[o] = LUT[c]; px[o + 1] = LUT[c + 1]; px[o + 2] = LUT[c + 2]; px[o + 3] = 255;
    }
  }
}

// --- the redraw: at most one per animation frame, only when something came

function schedule() {
  if (!drawPending) { drawPending = true; requestAnimationFrame(redraw); }
}

function redraw() {
  drawPending = false;
  if (!hello) return;
  const t0 = performance.now();
  drawMap();
  if (seriesDirty && chart) { chart.setData(series); seriesDirty = false; }
  if (frame) { drawHeader(frame); drawTable(frame); drawSide(frame); }
  const ms = performance.now() - t0;
  stats.frames++;
  stats.frameMs.push(ms);
  if (stats.frameMs.length > 10000) stats.frameMs.splice(0, 5000);
  document.body.dataset.frames = String(stats.frames);
  document.body.dataset.blocks = String(stats.blocks);
  document.body.dataset.points = String(series[0].length);
}

function mapGeometry(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.round(canvas.clientWidth * dpr), h = Math.round(canvas.clientHeight * dpr);
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const f = hello.field, pad = 24 * dpr;
  const s = Math.min((w - 2 * pad) / (f.x_max - f.x_min), (h - 2 * pad) / (f.y_max - f.y_min));
  const ox = (w - s * (f.x_max - f.x_min)) / 2, oy = (h - s * (f.y_max - f.y_min)) / 2;
  return { dpr, w, h, s, x: (x) => ox + (x - f.x_min) * s, y: (y) => oy + (f.y_max - y) * s };
}

function drawMap() {
  const canvas = $("#map"), ctx = canvas.getContext("2d"), g = mapGeometry(canvas), f = hello.field;
  if (phiDirty) { phi.ctx.putImageData(phi.image, 0, 0); phiDirty = false; }
  ctx.clearRect(0, 0, g.w, g.h);
  ctx.imageSmoothingEnabled = false;
  const x0 = g.x(f.x_min), y0 = g.y(f.y_max), fw = g.x(f.x_max) - x0, fh = g.y(f.y_min) - y0;
  ctx.drawImage(phi.canvas, x0, y0, fw, fh);
  ctx.lineWidth = 2 * g.dpr;
  ctx.strokeStyle = "#d8dee9";
  ctx.strokeRect(x0, y0, fw, fh);
  ctx.font = `${11 * g.dpr}px system-ui, sans-serif`;
  ctx.textBaseline = "middle";
  const half = 0.08 * g.s;
  ctx.lineWidth = 1.5 * g.dpr;
  for (const [px, py] of Object.values(hello.pads)) {  // pads: squares
    ctx.strokeStyle = "#6cb6ff";
    ctx.strokeRect(g.x(px) - half, g.y(py) - half, 2 * half, 2 * half);
  }
  if (!frame) return;
  const byId = new Map(frame.drones.map((d) => [d.id, d]));
  for (const c of frame.custody) {  // objects: diamonds, a line to the holder
    const cx = g.x(c.pos[0]), cy = g.y(c.pos[1]), r = 7 * g.dpr;
    const holder = c.holder && byId.get(c.holder);
    if (holder) {
      ctx.strokeStyle = "#f0f921"; ctx.setLineDash([4 * g.dpr, 3 * g.dpr]);
      ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(g.x(holder.pos[0]), g.y(holder.pos[1])); ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.fillStyle = c.holder ? "#f0f921" : "#8a94a6";
    ctx.beginPath(); ctx.moveTo(cx, cy - r); ctx.lineTo(cx + r, cy); ctx.lineTo(cx, cy + r); ctx.lineTo(cx - r, cy); ctx.closePath(); ctx.fill();
    ctx.fillText(`${c.object}${c.holder ? " ← " + c.holder : ""}`, cx + r + 3, cy);
  }
  const R = hello.R * g.s;
  for (const d of frame.drones) {
    const cx = g.x(d.pos[0]), cy = g.y(d.pos[1]), colour = d.stale ? "#555" : FSM_COLOUR[d.fsm] || "#fff";
    ctx.strokeStyle = colour;
    ctx.lineWidth = 2 * g.dpr;
    ctx.setLineDash(d.stale ? [4 * g.dpr, 4 * g.dpr] : []);
    if (COVERING.has(d.fsm)) { ctx.beginPath(); ctx.arc(cx, cy, R, 0, 2 * Math.PI); ctx.stroke(); }
    ctx.setLineDash([]);
    if (d.heading !== null && COVERING.has(d.fsm)) {  // screen y grows downwards: the heading's sine flips
      ctx.beginPath(); ctx.moveTo(cx, cy); ctx.lineTo(cx + R * Math.cos(d.heading), cy - R * Math.sin(d.heading)); ctx.stroke();
    }
    ctx.fillStyle = colour;
    ctx.beginPath(); ctx.arc(cx, cy, 3 * g.dpr, 0, 2 * Math.PI); ctx.fill();
    ctx.fillStyle = "#fff";
    ctx.fillText(`${d.id} ${FSM_SHORT[d.fsm] || d.fsm}${d.delta ? " Δ" : ""}`, cx + 5 * g.dpr, cy - 9 * g.dpr);
  }
}

function makeChart() {
  const box = $("#chart");
  if (chart) chart.destroy();
  chart = new uPlot({
    width: Math.max(300, box.clientWidth), height: 220,
    scales: { x: { time: true } },
    series: [
      {},
      { label: "J", stroke: "#6cb6ff", width: 1.5, points: { show: false } },
      { label: "γ", stroke: "#f0605a", width: 1.5, dash: [6, 4], points: { show: false } },
      { label: "J_ub", stroke: "#e6b450", width: 1, dash: [2, 3], points: { show: false } },
    ],
    axes: [{ stroke: "#8a94a6", grid: { stroke: "#2c333f" } }, { stroke: "#8a94a6", grid: { stroke: "#2c333f" } }],
    legend: { live: false },
  }, series, box);
  window.gwChart = chart;
}

// --- the text around the map

const fmt = (x, digits = 3) => (x === null || x === undefined ? "–" : Number(x).toFixed(digits));

function setText(el, text) { if (el.textContent !== text) el.textContent = text; }

function drawHeader(f) {
  const g = f.globals;
  if (!g) return;
  setText($("#g-J"), fmt(g.J));
  setText($("#g-gamma"), fmt(g.gamma, 2));
  setText($("#g-Jub"), fmt(g.J_ub));
  setText($("#g-n"), String(g.n));
  const seekers = $("#g-searching"), names = g.searching.join(" ");
  setText(seekers, g.searching.length > 8 ? `${g.searching.length} drones` : names || "nobody");
  if (seekers.title !== names) seekers.title = names;
  setText($("#g-force"), g.in_force ? "in force" : g.over_subscribed ? "over-subscribed" : "not in force");
  setText($("#g-paused"), g.paused ? "PAUSED" : "running");
  const mine = Object.values(f.drops).reduce((a, b) => a + b, 0);
  setText($("#g-drops"), `station ${g.drops} · page ${mine}`);
  const at = stats.pushAt, n = at.length;
  if (n > 5) setText($("#g-rate"), `${((Math.min(n, 50) - 1) * 1000 / (at[n - 1] - at[n - Math.min(n, 50)])).toFixed(1)} Hz`);
}

function drawSide(f) {
  const r = f.rota;
  setText($("#rota"), r ? `take off: ${r.take_off.join(", ") || "–"} · go home early: ${r.go_home.join(", ") || "–"}` : "no rota");
  const text = f.custody.length
    ? f.custody.map((c) => `${c.object}: ${c.holder ? "held by " + c.holder : "nobody holds it"} (${c.action}) at ${fmt(c.pos[0], 2)}, ${fmt(c.pos[1], 2)}`)
    : ["none seen"];
  const ul = $("#custody");
  if (ul.dataset.text !== text.join("|")) {
    ul.dataset.text = text.join("|");
    ul.replaceChildren(...text.map((t) => Object.assign(document.createElement("li"), { textContent: t })));
  }
}

// a signed value as a bar from the middle: log scale, so that 0.01 and 100 both show
function setBar(bar, v, slack) {
  const none = v === null || v === undefined;
  bar.el.classList.toggle("none", none);
  const mag = none ? 0 : Math.min(1, Math.log10(1 + Math.abs(v) * 100) / 4);
  const width = `${(mag * (slack ? 100 : 50)).toFixed(1)}%`;
  if (bar.v.style.width !== width) bar.v.style.width = width;
  const cls = `v ${slack || v >= 0 ? "pos" : "neg"}`;
  if (bar.v.className !== cls) bar.v.className = cls;
  const title = none ? "n/a" : String(v);
  if (bar.el.title !== title) bar.el.title = title;
}

const byName = new Intl.Collator(undefined, { numeric: true }).compare;  // d2 before d10

const BARS = ["h_J_share", "h_avd", "h_chg", "h_sur"], SLACKS = ["lambda", "mu", "nu"];

function makeRow(id) {
  const tr = document.createElement("tr");
  tr.dataset.drone = id;
  const td = () => tr.appendChild(document.createElement("td"));
  td().textContent = id;
  const state = td();
  const fsm = state.appendChild(Object.assign(document.createElement("span"), { className: "fsm" }));
  // why its companion refuses the station's globals, while it does (it holds as with no station)
  const refused = state.appendChild(Object.assign(document.createElement("span"), { className: "refused" }));
  const delta = td();
  const gauge = td().appendChild(Object.assign(document.createElement("div"), { className: "gauge" }));
  const fill = gauge.appendChild(Object.assign(document.createElement("div"), { className: "fill" }));
  const mark = gauge.appendChild(Object.assign(document.createElement("div"), { className: "mark" }));
  mark.style.left = `${(100 * hello.E_min / hello.E_max).toFixed(1)}%`;
  const num = gauge.appendChild(Object.assign(document.createElement("span"), { className: "num" }));
  const bar = (slack) => {
    const el = td().appendChild(Object.assign(document.createElement("div"), { className: slack ? "bar slack" : "bar" }));
    return { el, v: el.appendChild(Object.assign(document.createElement("div"), { className: "v" })) };
  };
  const bars = BARS.map(() => bar(false)), slacks = SLACKS.map(() => bar(true));
  const solver = td();
  const actions = td();
  for (const [verb, label] of [["land", "Land"], ["take_off", "Take off"]]) {
    const b = actions.appendChild(Object.assign(document.createElement("button"), { textContent: label }));
    b.dataset.verb = verb;
    b.dataset.drone = id;
  }
  const row = { tr, fsm, refused, delta, fill, num, bars, slacks, solver };
  const body = $("#drones tbody"), after = [...rows.keys()].sort(byName).find((k) => byName(k, id) > 0);
  body.insertBefore(tr, after ? rows.get(after).tr : null);
  rows.set(id, row);
  return row;
}

function drawTable(f) {
  for (const d of f.drones) {
    const r = rows.get(d.id) || makeRow(d.id);
    if (r.tr.dataset.fsm !== d.fsm) {
      r.tr.dataset.fsm = d.fsm;
      r.fsm.textContent = d.fsm.toUpperCase();
      r.fsm.className = `fsm fsm-${d.fsm}`;
    }
    r.tr.classList.toggle("stale", d.stale);
    setText(r.refused, d.refused ? `refuses the station's globals: ${d.refused}` : "");
    setText(r.delta, d.delta ? "surveil" : "search");
    const width = `${Math.max(0, Math.min(100, 100 * d.E / hello.E_max)).toFixed(1)}%`;
    if (r.fill.style.width !== width) r.fill.style.width = width;
    r.fill.classList.toggle("low", d.E < hello.E_min);
    setText(r.num, fmt(d.E, 0));
    BARS.forEach((k, i) => setBar(r.bars[i], d.cert[k], false));
    SLACKS.forEach((k, i) => setBar(r.slacks[i], d.cert[k], true));
    setText(r.solver, d.cert.ok ? d.cert.solver : `FAILED ${d.cert.solver}`);
  }
}

function logEvents(events) {
  if (!events.length) return;
  const log = $("#log");
  const items = events.map((e) => {
    const li = document.createElement("li");
    li.dataset.kind = e.kind;
    const t = new Date(e.t * 1000).toISOString().slice(11, 19);
    li.append(
      Object.assign(document.createElement("span"), { className: "t", textContent: t }),
      Object.assign(document.createElement("span"), { className: `k k-${e.kind}`, textContent: e.kind }),
      e.text,
    );
    return li;
  });
  log.prepend(...items.reverse());  // newest first
  while (log.childElementCount > LOG_KEPT) log.lastElementChild.remove();
}

// --- commands

function status(text, cls = "") {
  const el = $("#cmd-status");
  el.textContent = text;
  el.className = cls;
}

function token() {
  let t = sessionStorage.getItem("gw-token");
  if (!t) {
    t = window.prompt("Operators' token (kept for this tab only)") || "";
    if (t) sessionStorage.setItem("gw-token", t);
  }
  return t;
}

async function command(body) {
  const operator = $("#operator").value || "operator";
  const res = await fetch("/api/command", {
    method: "POST",
    headers: { "Content-Type": "application/json", Authorization: `Bearer ${token()}` },
    body: JSON.stringify({ ...body, operator }),
  });
  const answer = await res.json().catch(() => ({}));
  const what = `${body.verb}${body.drone ? " " + body.drone : ""}`;
  if (res.status === 202) {
    status(`${what} sent (t = ${answer.t.toFixed(3)}); the acks come in the event log`, "ok");
    if (body.verb === "set_gamma") {
      pendingGamma = { gamma: body.gamma, t: answer.t, force: body.force, J_ub: lastJub };
    }
  } else if (res.status === 401) {
    sessionStorage.removeItem("gw-token");
    status(`${what} refused: ${answer.error || "no valid token"}`, "bad");
  } else {
    status(`${what} refused: ${answer.error || res.status}`, "bad");
  }
}

// the station answers set_gamma in its globals alone: it flies the new γ, or it kept the old
function checkGamma(g) {
  if (!pendingGamma || !g) return;
  // the bound the station checked against: the last it published (J_ub is none while nobody searches)
  if (g.J_ub !== null) pendingGamma.J_ub = g.J_ub;
  if (g.t <= pendingGamma.t) return;
  if (g.gamma === pendingGamma.gamma) {
    status(`the station flies γ = ${g.gamma}`, "ok");
    pendingGamma = null;
  } else if (g.t > pendingGamma.t + 2) {
    const bound = pendingGamma.J_ub;
    const above = bound !== undefined && pendingGamma.gamma > bound && !pendingGamma.force;
    status(`the station kept γ = ${g.gamma}` + (above
      ? `: ${pendingGamma.gamma} is above J_ub = ${fmt(bound)}, what the searching team can hold (tick force to set it anyway)`
      : " (see its record for why)"), "bad");
    pendingGamma = null;
  }
}

document.addEventListener("click", (ev) => {
  const b = ev.target.closest("button[data-verb]");
  if (!b) return;
  const verb = b.dataset.verb, drone = b.dataset.drone;
  if (b.classList.contains("fleet") && !window.confirm(`${b.textContent}: every drone. Send it?`)) return;
  command(drone ? { verb, drone } : { verb }).catch((e) => status(`${verb}: ${e}`, "bad"));
});

$("#auth").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const t = $("#token").value.trim();
  if (t) sessionStorage.setItem("gw-token", t);
  sessionStorage.setItem("gw-operator", $("#operator").value);
  $("#token").value = "";
  status(t ? "token kept for this tab" : "operator kept", "ok");
});

$("#gamma-form").addEventListener("submit", (ev) => {
  ev.preventDefault();
  const gamma = Number($("#gamma").value);
  const force = $("#force").checked;
  if (!window.confirm(`Set γ = ${gamma}${force ? " (forced)" : ""} for the whole fleet?`)) return;
  command({ verb: "set_gamma", gamma, force }).catch((e) => status(`set_gamma: ${e}`, "bad"));
});

$("#operator").value = sessionStorage.getItem("gw-operator") || "operator";
window.addEventListener("resize", () => { if (hello) { makeChart(); schedule(); } });
connect();
