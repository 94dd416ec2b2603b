// The trend charts (uPlot, vendored): what each shows, the data from /api/trend, redraws.
/* global uPlot */
import { $, el, fmt, fmtClock, unitLabel } from "./util.js";
import { S, TR, hooks, trim } from "./model.js";

// uPlot draws the first series on top: the truth is a wide pale band under the estimate
const C = { virtual: "#ff9b3d", measured: "#4c9aff", truth: "rgba(197, 204, 214, 0.42)", ref: "#b48cff" };
const TRUTH = { color: C.truth, width: 4 };
const PALETTE = ["#4c9aff", "#ff9b3d", "#3fb27f", "#e5484d", "#b48cff", "#e0a526", "#38c6d9", "#f27bbd"];
function specs() {
  const s = S.slice;
  return {
    "chart-t1": { title: `Slice ${s} · inner-tube temperature T₁`, series: [
      { key: `thermal/slice/${s}/t1_hat`, label: "T̂₁ virtual", color: C.virtual, width: 2 },
      { key: `thermal/slice/${s}/t1`, label: "T₁ thermocouple", color: C.measured },
      { key: `sim/thermal/slice/${s}/t1`, label: "truth (sim)", ...TRUTH }] },
    "chart-q": { title: `Slice ${s} · wall heat rate q_w`, series: [
      { key: `thermal/slice/${s}/q_hat`, label: "q̂_w virtual", color: C.virtual, width: 2 },
      { key: `sim/thermal/slice/${s}/q`, label: "truth (sim)", ...TRUTH }] },
    "chart-speed": { title: "Kiln drive speed", series: [
      { key: "drive/speed", label: "speed (encoder)", color: C.measured, width: 1.5 },
      { key: "drive/speed_ref", label: "reference", color: C.ref, width: 1.5 },
      { key: "sim/drive/speed", label: "truth (sim)", ...TRUTH }] },
    "chart-torque": { title: "Load torque at the kiln axis", series: [
      { key: "drive/kiln_torque_hat", label: "T̂_L virtual", color: C.virtual, width: 1.5 },
      { key: "sim/drive/kiln_torque", label: "truth (sim)", ...TRUTH }] },
    "chart-custom": { title: "Selected signals", custom: true,
      series: (S.custom || []).map((k, i) => ({ key: k, label: k, color: PALETTE[i % PALETTE.length] })) },
  };
}

class Chart {
  constructor(id) { this.id = id; this.fig = $(id); this.u = null; this.sig = null; this.series = []; this.spec = null; }
  keys() { return this.spec ? this.spec.series.map((x) => x.key) : []; }
  update(spec, force) {
    this.spec = spec;
    const series = spec.series.filter((x) => x.key in S.signals);
    const units = series.map((x) => S.signals[x.key].u);
    const sig = spec.title + "|" + series.map((x) => x.key).join(",") + "|" + units.join(",");
    if (sig !== this.sig) {
      const added = series.some((x) => !(x.key in TR));
      this.build(spec, series, units, sig);
      if (added) needTrends();
    }
    if (this.u) this.u.setData(this.data(), true);
    if (this.u && this.u.cursor.left < 0 && this.u.data[0].length) this.u.setLegend({ idx: this.u.data[0].length - 1 });
  }
  data() {
    const t0 = S.tEnd - S.window;
    const tables = this.series.map((x) => {
      const tr = TR[x.key];
      if (!tr) return [[], []];
      trim(tr, t0);
      return [tr.t, tr.v];
    });
    if (!tables.length) return [[]];
    return tables.length === 1 ? [tables[0][0].slice(), tables[0][1].slice()] : uPlot.join(tables);
  }
  build(spec, series, units, sig) {
    this.sig = sig;
    this.series = series;
    if (this.u) { this.u.destroy(); this.u = null; }
    this.fig.textContent = "";
    const head = el("div", "c-head");
    head.append(el("span", "c-title", spec.title));
    const uniq = [...new Set(units)];
    head.append(el("span", "c-unit", uniq.map(unitLabel).filter(Boolean).join(" · ")));
    this.fig.append(head);
    if (!series.length) {
      this.fig.append(el("div", "c-note", spec.custom ? "Tick signals in the table below to trend them here."
        : "no data on the bus for these signals"));
      return;
    }
    const box = el("div", "c-plot");
    this.fig.append(box);
    const axisBase = { stroke: "#8d96a2", font: "11px DejaVu Sans, system-ui, sans-serif",
      grid: { stroke: "#2b3139", width: 1 }, ticks: { stroke: "#2b3139", width: 1, size: 4 } };
    const axes = [{ ...axisBase, space: 70,
      values: (p, ticks, ax, space, incr) => ticks.map((t) => new Date(t * 1000).toLocaleTimeString([],
        incr < 60 ? { hour12: false } : { hour12: false, hour: "2-digit", minute: "2-digit" })) }];
    // the window, or less while the data does not fill it yet (a fresh start)
    const scales = { x: { time: true, range: (p) => {
      const t0 = S.tEnd - S.window, first = p.data[0].length ? p.data[0][0] : t0;
      return [Math.max(t0, Math.min(first, S.tEnd - 30)), S.tEnd];
    } } };
    uniq.forEach((u, i) => {
      scales[u || "_"] = { auto: true };
      axes.push({ ...axisBase, scale: u || "_", side: i === 0 ? 3 : 1, show: i < 2, size: 58,
        grid: i === 0 ? axisBase.grid : { show: false },
        values: (p, vals) => vals.map((v) => fmt(v, "")) });
    });
    const useries = [{ value: (p, v) => (v == null ? "—" : fmtClock(v)) }].concat(series.map((x, i) => ({
      label: x.label, stroke: x.color, width: x.width || 1.25, dash: x.dash, scale: units[i] || "_",
      points: { show: false }, spanGaps: false,
      value: (p, v, si, idx) => {
        if (v == null && (idx == null || idx === p.data[0].length - 1)) v = (S.signals[x.key] || {}).v;
        return v == null ? "—" : fmt(v, units[i]) + " " + unitLabel(units[i]);
      },
    })));
    const width = Math.max(200, this.fig.clientWidth - 18);
    this.u = new uPlot({ width, height: this.fig.classList.contains("wide") ? 170 : 190,
      padding: [6, 18, 0, 2], scales, axes, series: useries,
      cursor: { drag: { x: false, y: false }, points: { size: 5 } },
      legend: { live: true } }, this.data(), box);
  }
  resize() { if (this.u) this.u.setSize({ width: Math.max(200, this.fig.clientWidth - 18), height: this.u.height }); }
}
export const charts = ["chart-t1", "chart-q", "chart-speed", "chart-torque", "chart-custom"].map((id) => new Chart(id));
export function renderCharts(force) {
  if (S.slice == null || S.tEnd == null) return;
  const sp = specs();
  for (const c of charts) c.update(sp[c.id], force);
}
new ResizeObserver(() => charts.forEach((c) => c.resize())).observe(document.querySelector(".charts"));

let trendGen = 0, trendTimer = null;
export function needTrends() { clearTimeout(trendTimer); trendTimer = setTimeout(fetchTrends, 50); }
async function fetchTrends() {
  const keys = [...new Set(charts.flatMap((c) => c.keys()))].slice(0, 24);
  if (!keys.length) return;
  const gen = ++trendGen;
  const qs = keys.map((k) => "key=" + encodeURIComponent(k)).join("&") + "&window=" + S.window;
  let j;
  try { j = await (await fetch("api/trend?" + qs)).json(); } catch (e) { return; }
  if (gen !== trendGen) return; // a newer request is on its way
  for (const k of keys) {
    const s = j.series[k] || { t: [], v: [], step: 0.25 };
    const old = TR[k];
    const tr = { t: s.t, v: s.v, step: s.step };
    if (old) { // keep live samples that arrived while the request was out
      const last = tr.t.length ? tr.t[tr.t.length - 1] : -Infinity;
      old.t.forEach((t, i) => { if (t > last) { tr.t.push(t); tr.v.push(old.v[i]); } });
    }
    TR[k] = tr;
  }
  renderCharts(true);
}
hooks.needTrends = needTrends;
