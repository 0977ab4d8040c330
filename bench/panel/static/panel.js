// The bench panel's page: one websocket, uPlot charts, the operator's controls.
// Rows arrive as columns (meta.columns); the page keeps the last KEEP_S seconds.
"use strict";

const KEEP_S = 130;
const MAX_POINTS = 1500;
// Adaptive drawing: the page times its redraws (uPlot's included) and draws fewer points per
// series while they take more than DRAW_BUDGET_MS (10 % of a CPU at 25 updates/s), more again
// when well under it; the update rate stays. ?adaptive=0 draws MAX_POINTS always. A hidden
// page (a background tab) draws nothing until it shows again.
const MIN_POINTS = 300;
const DRAW_BUDGET_MS = 4;
const ADAPTIVE = new URLSearchParams(location.search).get("adaptive") !== "0";
const SLOW_MS = 200;
const $ = (id) => document.getElementById(id);
const state = {
  meta: null, cols: {}, data: [], paused: false, windowS: 10, updates: 0, ups: 0,
  plots: [], status: null, ws: null, lastT: NaN, slowAt: -1e9,
  maxPoints: MAX_POINTS, drawMs: 0,
};
window.panel = state; // for the browser tests and the curious

const PLOTS = [
  { title: "Position [mm]", series: [["y_d", "reference y_d", "#f0a35e", 1e3, null, 4],
                                     ["y", "position y", "#2c6fbb", 1e3]] },
  { title: "Tracking error y - y_d [µm]", series: [["e", "error", "#c0392b", 1e6]] },
  { title: "Pressures [bar]", series: [["p1", "p1", "#8e44ad", 1e-5], ["p2", "p2", "#16a085", 1e-5],
                                       ["ps", "supply", "#d35400", 1e-5], ["pt", "tank", "#7f8c8d", 1e-5]] },
  { title: "Valve command u [V]", series: [["u", "u", "#27ae60", 1]] },
  { title: "Adapted estimates in their bounds (0 lower, 1 upper)", est: true,
    series: [["est1", "", "#2c6fbb", 1], ["est2", "", "#c0392b", 1], ["est3", "", "#27ae60", 1],
             ["est4", "", "#8e44ad", 1], ["est5", "", "#d35400", 1]], range: [-0.05, 1.05] },
];

const shown = new Map();
function setHtml(el, html) {
  if (shown.get(el) !== html) { shown.set(el, html); el.innerHTML = html; }
}
function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

function fmt(x, digits = 3) {
  if (x === null || x === undefined || Number.isNaN(x)) return "—";
  if (Number.isInteger(x) && Math.abs(x) < 1e9) return String(x);
  return Number(x).toPrecision(digits);
}

function buildPlots() {
  const root = $("plots");
  root.innerHTML = "";
  state.plots = [];
  const width = Math.max(400, root.clientWidth - 14);
  for (const spec of PLOTS) {
    const div = document.createElement("div");
    div.className = "plot";
    const h = document.createElement("h3");
    h.textContent = spec.title;
    div.appendChild(h);
    root.appendChild(div);
    const series = [{ label: "t [s]", value: (u, v) => fmt(v, 6) }];
    spec.series.forEach(([col, label, color, , dash, width], i) => {
      const name = spec.est ? (state.meta.est_labels[i] || "") : label;
      series.push({ label: name || col, stroke: color, width: width || 1.4, dash: dash || undefined,
                    show: !spec.est || i < state.meta.est_labels.length,
                    value: (u, v) => fmt(v, 5) });
    });
    const opts = {
      width, height: 150, series, legend: { live: true },
      scales: { x: { time: false }, y: spec.range ? { range: spec.range } : {} },
      axes: [{ label: "", size: 30 }, { size: 60 }],
      cursor: { drag: { x: true, y: false } },
      hooks: { setSelect: [(u) => { if (u.select.width > 0) setPaused(true); }] },
    };
    const plot = new uPlot(opts, [[]].concat(spec.series.map(() => [])), div);
    state.plots.push({ spec, plot });
  }
}

function append(rows) {
  if (!rows || !rows.length || !rows[0].length) return;
  if (!state.data.length) state.data = rows.map(() => []);
  for (let c = 0; c < rows.length; c++) {
    const dst = state.data[c];
    for (const v of rows[c]) dst.push(v);
  }
  const t = state.data[0];
  const last = t[t.length - 1];
  let cut = 0;
  while (cut < t.length && t[cut] < last - KEEP_S) cut++;
  if (cut > 0) state.data = state.data.map((col) => col.slice(cut));
  state.lastT = last;
}

function lowerBound(arr, x) {
  let lo = 0, hi = arr.length;
  while (lo < hi) { const mid = (lo + hi) >> 1; if (arr[mid] < x) lo = mid + 1; else hi = mid; }
  return lo;
}

function redraw() {
  if (state.paused || !state.data.length || document.hidden) return;
  const started = performance.now();
  const t = state.data[0];
  const i0 = lowerBound(t, t[t.length - 1] - state.windowS);
  // at most maxPoints per series (a long window): every k-th point, back from the newest
  const k = Math.max(1, Math.ceil((t.length - i0) / state.maxPoints));
  const pick = (arr) => {
    if (k === 1) return arr.slice(i0);
    const out = [];
    for (let i = t.length - 1 - Math.floor((t.length - 1 - i0) / k) * k; i < t.length; i += k) out.push(arr[i]);
    return out;
  };
  const ts = pick(t);
  for (const { spec, plot } of state.plots) {
    const ys = spec.series.map(([col, , , scale]) =>
      pick(state.data[state.cols[col]]).map((v) => (v === null ? null : v * scale)));
    plot.setData([ts].concat(ys));
  }
  queueMicrotask(() => adapt(performance.now() - started));  // after uPlot's own commit
}

function adapt(ms) {
  state.drawMs = 0.9 * state.drawMs + 0.1 * ms;
  if (!ADAPTIVE) return;
  if (state.drawMs > DRAW_BUDGET_MS && state.maxPoints > MIN_POINTS) {
    state.maxPoints = Math.max(MIN_POINTS, Math.floor(state.maxPoints * 0.8));
  } else if (state.drawMs < DRAW_BUDGET_MS / 3 && state.maxPoints < MAX_POINTS) {
    state.maxPoints = Math.min(MAX_POINTS, Math.ceil(state.maxPoints * 1.05));
  }
}

function setPaused(p) {
  state.paused = p;
  $("btn-pause").textContent = p ? "Resume" : "Pause";
  if (!p) redraw();
}

function showStatus(s) {
  state.status = s;
  const el = $("state");
  setText(el, s.state);
  if (el.dataset.state !== s.state) el.dataset.state = s.state;
  setText($("fault"), s.fault && s.fault !== "NONE"
    ? `${s.fault}${s.message ? ": " + s.message : ""}` : "");
  const live = state.meta && state.meta.live;
  for (const op of ["arm", "stop", "reset"]) {
    const b = $("btn-" + op);
    const hide = !live || !state.meta.takes[op].includes(s.state);
    if (b.hidden !== hide) b.hidden = hide;
  }
  if (s.outcomes && s.outcomes.length) {
    const o = s.outcomes[s.outcomes.length - 1];
    setText($("outcome"), `${o.action}: ${o.text}`);
  }
  setHtml($("transitions"), s.transitions.slice().reverse()
    .map((x) => `<li>${escapeHtml(x)}</li>`).join(""));
  setHtml($("decisions"), s.decisions.slice().reverse().map((d) => {
    const cls = d.result === "ACCEPTED" ? "accepted" : "refused";
    const tick = d.tick === null ? "" : `tick ${d.tick} `;
    return `<li class="${cls}" data-name="${d.name}" data-result="${d.result}">` +
      `${tick}${escapeHtml(d.name)} = ${fmt(d.requested, 6)}: ${d.result}` +
      ` (now ${fmt(d.value, 6)})</li>`;
  }).join(""));
  for (const p of s.params) {
    const cell = document.querySelector(`tr[data-name="${p.name}"] .now`);
    if (cell) setText(cell, fmt(p.value, 6));
  }
  if (performance.now() - state.slowAt < SLOW_MS) return;  // timing and counters at 5 Hz
  state.slowAt = performance.now();
  showTiming(s);
  setHtml($("counters"), Object.entries(s.counters).map(([k, v]) =>
    `<span>${k}</span><span>${typeof v === "object" ? escapeHtml(JSON.stringify(v))
      : typeof v === "string" ? escapeHtml(v) : fmt(v, 6)}</span>`).join(""));
  const rates = Object.entries(s.rates);
  let html = rates.map(([k, v]) => `<span>${k}</span><span>${v} /s</span>`).join("");
  if (s.bus_load !== null) {
    const budget = s.counters.bus_load_budget;
    html += `<span>bus load</span><span>${(100 * s.bus_load).toFixed(1)} %` +
      (budget ? ` (DBC worst case ${(100 * budget).toFixed(1)} %)` : "") + "</span>";
  }
  setHtml($("rates"), html);
}

function showTiming(s) {
  const root = $("timing");
  const names = { tick_late_s: "tick lateness", compute_s: "compute", fb_age_s: "feedback age" };
  if (!root.dataset.built) {
    root.innerHTML = Object.keys(names).map((k) =>
      `<div class="hist"><div class="label" id="lab-${k}"></div><canvas id="hist-${k}" width="360" height="46"></canvas></div>`).join("");
    root.dataset.built = "1";
  }
  for (const [k, label] of Object.entries(names)) {
    const t = s.timing[k];
    const us = (x) => (x === null ? "—" : (x * 1e6).toFixed(0));
    // on the bus: the controller's 100 ms windows (CTRL_TIMING_*), p50/p99 of their spread
    const approx = t.windows ? "≈" : "";
    setText($("lab-" + k), t.n
      ? `${label}: p50 ${approx}${us(t.p50)} µs · p99 ${approx}${us(t.p99)} µs · max ${us(t.max)} µs` +
        (t.windows ? ` · ${t.n} ticks in ${t.windows} windows` : ` · ${t.n} ticks`)
      : `${label}: not on this source`);
    const cv = $("hist-" + k);
    const ctx = cv.getContext("2d");
    ctx.clearRect(0, 0, cv.width, cv.height);
    const h = t.hist, top = Math.max(1, ...h), w = cv.width / h.length;
    ctx.fillStyle = "#2c6fbb";
    h.forEach((c, i) => {
      const bh = c ? Math.max(1, (cv.height - 10) * Math.log1p(c) / Math.log1p(top)) : 0;
      ctx.fillRect(i * w + 0.5, cv.height - 10 - bh, w - 1, bh);
    });
    ctx.fillStyle = "#6b7480";
    ctx.font = "9px sans-serif";
    ctx.fillText("0", 1, cv.height - 1);
    ctx.fillText(`${s.timing_edges_us[s.timing_edges_us.length - 1]} µs+`, cv.width - 42, cv.height - 1);
  }
}

function buildParams() {
  const body = document.querySelector("#params tbody");
  body.innerHTML = state.meta.params.map((p) =>
    `<tr data-name="${p.name}"><td>${p.name}</td><td>${fmt(p.min, 4)} … ${fmt(p.max, 4)}` +
    `${p.ramp_s ? ` <span class="dim">ramp ${p.ramp_s} s</span>` : ""}</td>` +
    `<td class="now">${fmt(p.value, 6)}</td><td>` +
    (state.meta.live ? `<input type="number" step="any" aria-label="${p.name}">` +
      `<button class="set">Set</button>` : "") + "</td></tr>").join("");
  body.querySelectorAll("button.set").forEach((b) => b.addEventListener("click", () => {
    const tr = b.closest("tr");
    const v = parseFloat(tr.querySelector("input").value);
    if (Number.isNaN(v)) { $("outcome").textContent = "set: not a number"; return; }
    send({ op: "set", name: tr.dataset.name, value: v });
  }));
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c]));
}

function send(obj) {
  if (state.ws && state.ws.readyState === 1) state.ws.send(JSON.stringify(obj));
}

function connect() {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  state.ws = ws;
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.meta) {
      state.meta = msg.meta;
      state.cols = Object.fromEntries(msg.meta.columns.map((c, i) => [c, i]));
      state.data = [];
      $("source").textContent = { bus: "live on the bus", demo: "rac demo", log: "recorded run" }[msg.meta.source] || "";
      buildPlots();
      buildParams();
    }
    append(msg.rows);
    if (msg.status) showStatus(msg.status);
    state.updates++;
    setText($("t-now"), Number.isNaN(state.lastT) ? "t —" : `t ${state.lastT.toFixed(2)} s`);
    redraw();
  };
  ws.onclose = () => { $("outcome").textContent = "disconnected: retrying"; setTimeout(connect, 1000); };
}

setInterval(() => {
  state.ups = state.updates; state.updates = 0;
  $("ups").textContent = state.ups;
  $("pts").textContent = `${state.maxPoints} points · draw ${state.drawMs.toFixed(1)} ms`;
}, 1000);
document.addEventListener("visibilitychange", redraw);
document.querySelectorAll(".controls button").forEach((b) =>
  b.addEventListener("click", () => send({ op: b.dataset.op })));
$("btn-pause").addEventListener("click", () => setPaused(!state.paused));
$("window").addEventListener("change", (e) => { state.windowS = parseFloat(e.target.value); redraw(); });
window.addEventListener("dblclick", () => setPaused(false));
window.addEventListener("resize", () => { if (state.meta) { buildPlots(); redraw(); } });
connect();
