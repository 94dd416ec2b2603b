// The drive tiles, the loop-health table and the signal table.
import { $, el, fmt, fmtAge, fmtRate, fmtUs, natural, store, unitLabel } from "./util.js";
import { S, hooks, quality, serverNow } from "./model.js";
import { needTrends } from "./charts.js";

const DRIVE = [["drive/speed", "Kiln speed"], ["drive/speed_ref", "Speed reference"], ["drive/motor_speed", "Motor speed"],
  ["drive/kiln_torque_hat", "Load torque T̂, kiln"], ["drive/torque_hat", "Load torque T̂, motor"],
  ["drive/armature_current", "Armature current"], ["drive/current_ref", "Current reference"], ["drive/command", "Drive command"]];
const tiles = {};
export function renderDrive() {
  const box = $("drive-tiles");
  const st = S.status["drive"];
  const items = DRIVE.filter(([k]) => k in S.signals);
  if (st && st.speed_target_rpm != null) items.splice(2, 0, ["status/drive", "Speed target"]);
  const sig = items.map(([k]) => k).join(",");
  if (box.dataset.sig !== sig) {
    box.dataset.sig = sig;
    box.textContent = "";
    for (const [k, label] of items) {
      const t = el("div", "tile"), v = el("div", "t-val"), d = el("span", "qdot");
      t.dataset.key = k;
      t.append(el("div", "t-lbl", label), v, d);
      box.append(t);
      tiles[k] = { t, v, d };
    }
    if (!items.length) box.append(el("div", "empty", "waiting for drive/* …"));
  }
  for (const [k] of items) {
    const x = tiles[k];
    let v, u, q;
    if (k === "status/drive") { v = st.speed_target_rpm; u = "rpm"; q = S.alive ? "good" : "stale"; }
    else { const s = S.signals[k]; v = s.v; u = s.u; q = quality(k, s); }
    x.v.innerHTML = "";
    x.v.append(fmt(v, u), el("span", "unit", unitLabel(u)));
    x.d.dataset.quality = q;
    x.d.title = q;
  }
  const mode = $("drive-mode"), banner = $("safe-banner");
  mode.hidden = !(st && st.mode);
  if (st && st.mode) mode.textContent = "mode: " + st.mode;
  banner.hidden = !(st && st.safe_state);
  if (st && st.safe_state) banner.textContent = "SAFE STATE — " + st.safe_state;
}

export function renderHealth() {
  const box = $("tasks");
  const tasks = Object.keys(S.status).filter((k) => k.startsWith("loop/")).map((k) => k.slice(5)).sort(natural);
  if (!tasks.length) return;
  const now = serverNow();
  const cols = tasks.map((task) => {
    const st = S.status["loop/" + task], dev = S.status["devices/" + task], prev = S.prevLoop["loop/" + task];
    const age = now - st.rt;
    const dOver = prev ? st.overruns - prev.overruns : 0;
    const dCyc = prev ? st.cycles - prev.cycles : 0;
    const degraded = st.rt && st.rt.degraded;
    const devBad = dev && dev.ok === false;
    let health = "ok", label = "OK";
    if (age > 5) { health = "stale"; label = "NO REPORT"; }
    else if (st.errors > 0 || st.consecutive_overruns >= 10 || devBad) { health = "bad"; label = devBad ? "DEVICE FAULT" : st.errors > 0 ? "ERRORS" : "STALLED"; }
    else if (dOver > 0 || degraded) { health = "warn"; label = degraded ? "RT DEGRADED" : "OVERRUNS"; }
    const pct = st.cycles ? (100 * st.overruns / st.cycles) : 0;
    const lat = st.latency_us || {}, busy = st.busy_us || {};
    return { task, health, label, rate: fmtRate(st.period_s), cells: {
      cycles: [String(st.cycles ?? "—")],
      overruns: [`${st.overruns ?? "—"} (${pct.toFixed(pct < 1 ? 2 : 1)} %)`, dOver ? "warn" : ""],
      last: [dCyc ? `+${dOver} in ${dCyc}` : "—", dOver ? "warn" : ""],
      consec: [`${st.consecutive_overruns ?? "—"} / ${st.missed_slots ?? "—"}`, st.consecutive_overruns >= 10 ? "bad" : ""],
      latency: [`${fmtUs(lat.mean)} / ${fmtUs(lat.p99)} / ${fmtUs(lat.max)}`],
      busy: [`${fmtUs(busy.mean)} / ${fmtUs(busy.p99)} / ${fmtUs(busy.max)}`],
      errors: [String(st.errors ?? 0), st.errors ? "bad" : ""],
      devices: [dev && dev.devices ? Object.entries(dev.devices).map(([n, s]) => `${n} ${s}`).join(", ") : "—", devBad ? "bad" : ""],
      age: [fmtAge(age), age > 5 ? "bad" : ""],
    } };
  });
  const ROWS = [["cycles", "Cycles"], ["overruns", "Overruns"], ["last", "  last report"],
    ["consec", "Consecutive / missed"], ["latency", "Latency mean / p99 / max"], ["busy", "Busy mean / p99 / max"],
    ["errors", "Errors"], ["devices", "Devices"], ["age", "Report age"]];
  const table = el("table", "htable");
  const cg = el("colgroup");
  cg.append(el("col", "c-lbl"));
  for (let i = 0; i < cols.length; i++) cg.append(el("col"));
  table.append(cg);
  const hr = el("tr");
  hr.append(el("th"));
  for (const c of cols) {
    const th = el("th");
    th.dataset.task = c.task;
    th.dataset.health = c.health;
    th.append(el("span", "k-name", c.task), el("span", "k-rate", c.rate), el("span", "k-state", c.label));
    hr.append(th);
  }
  table.append(hr);
  for (const [key, label] of ROWS) {
    const tr = el("tr");
    tr.append(el("td", "lbl", label));
    for (const c of cols) {
      const [v, cls] = c.cells[key];
      const td = el("td", "v" + (cls ? " " + cls : ""), v);
      td.dataset.task = c.task;
      td.dataset.metric = key;
      td.title = v;
      tr.append(td);
    }
    table.append(tr);
  }
  box.replaceChildren(table);
  const cmd = S.status["commands"];
  $("health-sub").textContent = cmd ? `operator commands applied: ${cmd.applied ?? 0}` : "";
}

// -- signal table ------------------------------------------------------------------------
const GROUPS = [["thermal/", "Thermal"], ["pyrometer/", "Pyrometers"], ["burner/", "Burner"], ["drive/", "Drive"], ["sim/", "Ground truth (simulation)"]];
const groupOf = (k) => { const g = GROUPS.findIndex(([p]) => k.startsWith(p)); return g < 0 ? GROUPS.length : g; };
function kindOf(k) {
  if (k.startsWith("sim/")) return "truth";
  if (/_hat$/.test(k)) return "virtual";
  if (/^drive\/(speed_ref|current_ref|command)$/.test(k)) return "control";
  if (k === "burner/heat_rate" || k === "drive/motor_speed") return "derived";
  return "measured";
}
let tableSig = "";
const rows = new Map();
export function renderTable() {
  const keys = Object.keys(S.signals).sort((a, b) => groupOf(a) - groupOf(b) || natural(a, b));
  const sig = keys.join("|");
  if (sig !== tableSig) {
    tableSig = sig;
    // two columns side by side: the thermal side and the rest, to use a wide screen
    const bodies = [$("signal-rows-a"), $("signal-rows-b")];
    bodies.forEach((b) => { b.textContent = ""; });
    rows.clear();
    let g = -1, body = bodies[0];
    for (const k of keys) {
      if (groupOf(k) !== g) {
        body = bodies[groupOf(k) >= 3 ? 1 : 0];
        g = groupOf(k);
        const tr = el("tr", "group"), td = el("td", null, g < GROUPS.length ? GROUPS[g][1] : "Other");
        td.colSpan = 7;
        tr.append(td);
        body.append(tr);
      }
      const tr = el("tr");
      tr.dataset.key = k;
      const cb = el("input");
      cb.type = "checkbox";
      cb.addEventListener("change", () => toggleCustom(k, cb));
      const tdc = el("td"); tdc.append(cb);
      const val = el("td", "num"), unit = el("td", "unit"), qtd = el("td", "q"), badge = el("span", "qbadge"), age = el("td", "num age");
      qtd.append(badge);
      tr.append(tdc, el("td", "key", k), el("td", "kind", kindOf(k)), val, unit, qtd, age);
      body.append(tr);
      rows.set(k, { tr, cb, val, unit, badge, age });
    }
    applyFilter();
  }
  const now = serverNow();
  for (const [k, x] of rows) {
    const s = S.signals[k];
    const q = quality(k, s);
    x.val.textContent = fmt(s.v, s.u) + (s.std != null ? ` ± ${fmt(s.std, s.u)}` : "");
    x.unit.textContent = unitLabel(s.u);
    x.badge.dataset.quality = q;
    x.badge.textContent = q;
    x.age.textContent = fmtAge(now - s.rt) + (s.h ? " (rec.)" : "");
    x.tr.classList.toggle("stale", q === "stale");
    x.cb.checked = (S.custom || []).includes(k);
  }
  $("signal-count").textContent = String(keys.length);
}
function applyFilter() {
  const f = $("filter").value.trim().toLowerCase();
  for (const [k, x] of rows) x.tr.hidden = !!f && !k.toLowerCase().includes(f);
  for (const tr of document.querySelectorAll(".sigtable tr.group")) tr.hidden = !!f;
}
$("filter").addEventListener("input", applyFilter);
function toggleCustom(k, cb) {
  const cur = S.custom || [];
  if (cb.checked && !cur.includes(k)) {
    if (cur.length >= 8) { cb.checked = false; return; }
    S.custom = cur.concat([k]);
  } else if (!cb.checked) S.custom = cur.filter((x) => x !== k);
  store.set("custom", S.custom);
  needTrends();
  hooks.render();
}
