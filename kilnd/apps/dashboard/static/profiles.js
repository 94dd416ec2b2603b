// The kiln along its length, from the axial profiles (shell/profile, thermal/profile/ti_hat):
// a strip of sections coloured by the estimated inner temperature over the shell band the
// scanner sees, with the burning zone and the hot spots marked; the two along the kiln as a
// chart; and a heat map of the shell over the last revolutions (/api/heatmap, then the live rows).
/* global uPlot */
import { $, el, fmt, fmtClock } from "./util.js";
import { S, hooks } from "./model.js";
import { tempRGB } from "./kiln.js";

const TI = "thermal/profile/ti_hat", BZT = "thermal/bzt_hat";
const HEAT_WINDOW_S = 7200;
// a shell's own scale: 100 (cold) to 450 degC (a hot spot)
const SHELL_STOPS = [[100, [30, 46, 90]], [200, [40, 110, 160]], [280, [70, 170, 120]], [340, [220, 200, 70]],
  [400, [240, 110, 40]], [450, [230, 40, 50]]];
function shellRGB(t) {
  if (t == null || !Number.isFinite(t)) return [58, 63, 70];
  if (t <= SHELL_STOPS[0][0]) return SHELL_STOPS[0][1];
  for (let i = 1; i < SHELL_STOPS.length; i++) {
    const [t1, c1] = SHELL_STOPS[i], [t0, c0] = SHELL_STOPS[i - 1];
    if (t <= t1) { const f = (t - t0) / (t1 - t0); return c0.map((c, j) => Math.round(c + f * (c1[j] - c))); }
  }
  return SHELL_STOPS[SHELL_STOPS.length - 1][1];
}
const rgb = (c) => `rgb(${c.join(",")})`;
const shellKey = () => Object.keys(S.profiles).filter((k) => k.startsWith("shell/")).sort()[0];

(function legend() {
  const grad = (stops) => {
    const lo = stops[0][0], hi = stops[stops.length - 1][0];
    return `linear-gradient(to right, ${stops.map(([t, c]) => `${rgb(c)} ${((t - lo) / (hi - lo) * 100).toFixed(1)}%`).join(", ")})`;
  };
  const box = $("along-legend");
  for (const [label, stops] of [["T̂I °C 100–1450", [[100, [44, 47, 107]], [700, [194, 60, 79]], [1450, [252, 239, 160]]]],
    ["shell °C 100–450", SHELL_STOPS]]) {
    const bar = el("div", "bar");
    bar.style.background = grad(stops);
    box.append(el("span", null, label), bar);
  }
})();

// -- the extent along the kiln -----------------------------------------------------------------
function extent(profiles) {
  let z0 = Infinity, z1 = -Infinity;
  for (const p of profiles) if (p && p.z.length) { z0 = Math.min(z0, p.z[0]); z1 = Math.max(z1, p.z[p.z.length - 1]); }
  return z1 > z0 ? [z0, z1] : null;
}
const pct = (z, ext) => (100 * (z - ext[0]) / (ext[1] - ext[0]));

// -- the strip of sections ---------------------------------------------------------------------
let stripSig = "";
function drawStrip(ti, ext) {
  const box = $("k-strip");
  if (!ti) { box.textContent = ""; stripSig = ""; return; }
  const z = ti.z, n = z.length;
  const sig = z.join(",");
  if (sig !== stripSig) { // sections: boundaries half way between centres
    stripSig = sig;
    box.textContent = "";
    for (let i = 0; i < n; i++) {
      const a = i ? (z[i - 1] + z[i]) / 2 : Math.max(ext[0], z[0] - (n > 1 ? (z[1] - z[0]) / 2 : 1));
      const b = i < n - 1 ? (z[i] + z[i + 1]) / 2 : Math.min(ext[1], z[n - 1] + (n > 1 ? (z[n - 1] - z[n - 2]) / 2 : 1));
      const c = el("div", "sec");
      c.dataset.section = String(i + 1);
      c.style.left = pct(a, ext) + "%";
      c.style.width = (pct(b, ext) - pct(a, ext)) + "%";
      c.append(el("span", "sec-v"));
      box.append(c);
    }
  }
  const cells = box.children;
  for (let i = 0; i < n; i++) {
    const v = ti.v[i], q = ti.q[i], c = cells[i];
    c.style.backgroundColor = rgb(tempRGB(v));
    c.dataset.t = v == null ? "" : String(v);
    c.dataset.quality = ["good", "uncertain", "bad"][q] || "bad";
    c.firstChild.textContent = v == null ? "—" : v.toFixed(0);
    c.title = `section ${i + 1} at ${z[i].toFixed(2)} m: T̂I ${fmt(v, "degC")} °C (${c.dataset.quality})`;
  }
}

let bandSig = "";
function drawShellBand(shell, ext) {
  const cv = $("k-shell"), w = Math.max(200, $("k-wrap").clientWidth);
  const sig = [w, ext, shell ? shell.rev : "", shell ? shell.ts : ""].join("|");
  if (sig === bandSig) return;
  bandSig = sig;
  if (cv.width !== w) cv.width = w;
  const g = cv.getContext("2d");
  g.clearRect(0, 0, cv.width, cv.height);
  if (!shell) return;
  const z = shell.z, v = shell.v;
  for (let i = 0; i < z.length; i++) { // each point up to the next one
    const x0 = pct(z[i], ext) / 100 * w, x1 = (i + 1 < z.length ? pct(z[i + 1], ext) : 100) / 100 * w;
    g.fillStyle = rgb(shellRGB(v[i]));
    g.fillRect(Math.floor(x0), 0, Math.max(1, Math.ceil(x1 - x0)), cv.height);
  }
}

function burningZone(ti) {
  const s = S.signals[BZT];
  if (s && s.pos != null) return { at: s.pos, t: s.v, src: "thermal/bzt_hat" };
  if (!ti) return null;
  let k = -1;
  ti.v.forEach((v, i) => { if (v != null && (k < 0 || v > ti.v[k])) k = i; });
  return k < 0 ? null : { at: ti.z[k], t: ti.v[k], src: "hottest section" };
}

function drawMarks(shell, ti, ext) {
  const box = $("k-marks");
  box.textContent = "";
  const bz = burningZone(ti);
  if (bz) {
    const m = el("div", "bz-mark", "▼");
    m.id = "bz";
    m.dataset.at = String(bz.at);
    m.style.left = pct(bz.at, ext) + "%";
    m.title = `burning zone at ${bz.at.toFixed(2)} m (${bz.src})`;
    box.append(m);
  }
  $("bz-info").textContent = bz ? `burning zone ${bz.at.toFixed(1)} m · T̂ ${fmt(bz.t, "degC")} °C` : "burning zone —";
  $("bz-info").dataset.at = bz ? String(bz.at) : "";
  const hs = shell ? shell.hot : [];
  for (const [a, b, peak] of hs) {
    const m = el("div", "hs-mark");
    m.dataset.at = String(a);
    m.style.left = pct(a, ext) + "%";
    m.style.width = `max(3px, ${pct(b, ext) - pct(a, ext)}%)`;
    m.title = `hot spot ${a.toFixed(2)}–${b.toFixed(2)} m, ${peak} °C`;
    box.append(m);
  }
  const info = $("hs-info");
  info.dataset.count = String(hs.length);
  info.classList.toggle("alert", hs.length > 0);
  info.textContent = hs.length
    ? `${hs.length} hot spot${hs.length > 1 ? "s" : ""}: ` + hs.map(([a, b, p]) => `${a.toFixed(1)}–${b.toFixed(1)} m ${p.toFixed(0)} °C`).join("; ")
    : "no hot spot";
  const p = shell || ti;
  $("rev-info").textContent = p ? `revolution ${p.rev} · ${fmtClock(p.ts)}` : "—";
}

let rulerSig = "";
function drawRuler(ext) {
  const sig = ext.join(",");
  if (sig === rulerSig) return;
  rulerSig = sig;
  const box = $("k-ruler");
  box.textContent = "";
  const span = ext[1] - ext[0], step = [1, 2, 5, 10, 20, 50, 100].find((s) => span / s <= 10) || 100;
  for (let z = Math.ceil(ext[0] / step) * step; z <= ext[1] + 1e-9; z += step) {
    const t = el("span", "tick", `${+z.toFixed(2)} m`);
    t.style.left = pct(z, ext) + "%";
    box.append(t);
  }
  box.append(Object.assign(el("span", "end", "inlet"), { title: "feed end" }), el("span", "end r", "outlet · burner"));
}

// -- along the kiln: the chart ----------------------------------------------------------------
let along = null, alongSig = "";
function drawAlong(shell, ti, ext) {
  const fig = $("chart-along");
  const series = [[shell, "shell (scanner)", "#4c9aff"], [ti, "T̂I (estimate per section)", "#ff9b3d"]].filter((x) => x[0]);
  const sig = series.map((x) => x[1]).join(",") + "|" + ext.join(",");
  const data = uPlot.join(series.map(([p]) => [p.z, p.v]));
  if (sig !== alongSig || !along) {
    alongSig = sig;
    if (along) along.destroy();
    fig.textContent = "";
    const head = el("div", "c-head");
    head.append(el("span", "c-title", "Along the kiln, this revolution"), el("span", "c-unit", "°C over m from the inlet"));
    const box = el("div", "c-plot");
    fig.append(head, box);
    const ax = { stroke: "#8d96a2", font: "11px DejaVu Sans, system-ui, sans-serif", grid: { stroke: "#2b3139", width: 1 },
      ticks: { stroke: "#2b3139", width: 1, size: 4 } };
    const scales = { x: { time: false, range: () => ext } };
    const axes = [{ ...ax, values: (p, ticks) => ticks.map((z) => `${+z.toFixed(1)} m`) }];
    series.forEach((_, i) => {
      scales["y" + i] = { auto: true };
      axes.push({ ...ax, scale: "y" + i, side: i ? 1 : 3, size: 52, grid: i ? { show: false } : ax.grid });
    });
    along = new uPlot({
      width: Math.max(200, fig.clientWidth - 18), height: 210, padding: [6, 10, 0, 2], scales, axes,
      series: [{ value: (p, v) => (v == null ? "—" : `${v.toFixed(2)} m`) }].concat(series.map(([, label, color], i) => ({
        label, stroke: color, width: i ? 2 : 1.2, scale: "y" + i, spanGaps: i === 1, points: { show: false },
        value: (p, v) => (v == null ? "—" : `${v.toFixed(1)} °C`) }))),
      legend: { live: true }, cursor: { drag: { x: false, y: false } },
    }, data, box);
  } else along.setData(data, true);
}

// -- the heat map -----------------------------------------------------------------------------
const HEAT = {};
let heatFetch = null;
async function fetchHeat(key) {
  if (heatFetch === key) return;
  heatFetch = key;
  try {
    const r = await fetch(`api/heatmap?key=${encodeURIComponent(key)}&window=${HEAT_WINDOW_S}`);
    if (r.ok) { const j = await r.json(); HEAT[key] = j; renderProfiles(); }
  } finally { heatFetch = null; }
}
hooks.profile = (key, p, snap) => {
  if (snap) { delete HEAT[key]; return; } // a (re)connect: fetch the heat map again, gaps and all
  const h = HEAT[key];
  if (!h) return;
  if (h.grid.join(",") !== p.grid.join(",")) { delete HEAT[key]; return; }
  for (const [t, rev, row] of p.rows || []) {
    const n = h.t.length;
    if (n && t <= h.t[n - 1]) continue; // already in what /api/heatmap gave
    h.t.push(t); h.rev.push(rev); h.v.push(row);
  }
  while (h.t.length && h.t[0] < p.ts - HEAT_WINDOW_S) { h.t.shift(); h.rev.shift(); h.v.shift(); }
};

let heatSig = "";
function drawHeat(key, ext) {
  const cv = $("k-heat"), w = Math.max(200, cv.parentElement.clientWidth - 64);
  const hh0 = HEAT[key];
  const sig = [key, w, ext, hh0 ? hh0.v.length : -1, hh0 && hh0.t.length ? hh0.t[hh0.t.length - 1] : ""].join("|");
  if (sig === heatSig) return; // a full redraw only when a revolution came (or the size changed)
  heatSig = sig;
  if (cv.width !== w) cv.width = w;
  const g = cv.getContext("2d");
  g.fillStyle = "#0e1013";
  g.fillRect(0, 0, cv.width, cv.height);
  const h = HEAT[key];
  if (!h) { if (key) fetchHeat(key); cv.dataset.rows = "0"; return; }
  const [z0, dz, nb] = h.grid, rows = h.v.length;
  cv.dataset.rows = String(rows);
  cv.dataset.key = key;
  if (!rows) return;
  const rh = cv.height / Math.max(rows, 24); // a few revolutions fill only the top rows
  for (let r = 0; r < rows; r++) {
    const row = h.v[rows - 1 - r], y = Math.floor(r * rh), hh = Math.max(1, Math.ceil(rh));
    for (let b = 0; b < nb; b++) {
      const za = z0 + b * dz, x0 = pct(za, ext) / 100 * w, x1 = pct(za + dz, ext) / 100 * w;
      g.fillStyle = rgb(shellRGB(row[b]));
      g.fillRect(Math.floor(x0), y, Math.max(1, Math.ceil(x1 - x0)), hh);
    }
  }
  const times = $("heat-times");
  const tEnd = h.t[rows - 1], tStart = h.t[0];
  times.innerHTML = "";
  const bottom = el("span", "bottom", rows > 1 ? fmtClock(tStart) : "");
  bottom.style.top = `${Math.max(14, Math.min(cv.height, rows * rh) - 13)}px`; // beside the oldest row
  times.append(el("span", null, fmtClock(tEnd)), bottom);
  times.title = `${rows} revolutions, ${fmtClock(tStart)} to ${fmtClock(tEnd)}`;
}

export function renderProfiles() {
  const sk = shellKey(), shell = sk ? S.profiles[sk] : null, ti = S.profiles[TI] || null;
  const panel = $("along");
  const ext = extent([shell, ti]);
  panel.hidden = !ext;
  if (!ext) return;
  drawStrip(ti, ext);
  drawShellBand(shell, ext);
  drawMarks(shell, ti, ext);
  drawRuler(ext);
  drawAlong(shell, ti, ext);
  drawHeat(sk, ext);
}
new ResizeObserver(() => { if (along) along.setSize({ width: Math.max(200, $("chart-along").clientWidth - 18), height: 210 }); })
  .observe($("chart-along"));
