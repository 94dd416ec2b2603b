/* kilnd dashboard: one EventSource (/events) feeds the page; trends come from /api/trend and
   grow with the live samples; the only write is POST /api/ack. No framework: the DOM is
   updated in place, keyed by signal and alarm, so that buttons keep working while the page
   refreshes four times a second. This module wires the others together. */
import { $, fmtAge, fmtClock, natural, store } from "./util.js";
import { S, apply, hooks } from "./model.js";
import { needTrends, renderCharts } from "./charts.js";
import { renderStrip } from "./kiln.js";
import { renderProfiles } from "./profiles.js";
import { renderAlarms } from "./alarms.js";
import { renderDrive, renderHealth, renderTable } from "./panels.js";

function setInd(id, state, text) { const e = $(id); e.dataset.state = state; e.querySelector("b").textContent = text; }
function renderHeader() {
  $("prefix").textContent = S.prefix || "—";
  setInd("ind-daemon", S.alive === true ? "ok" : S.alive === false ? "bad" : "unknown",
    S.alive === true ? "alive" : S.alive === false ? "gone" : "…");
  const n = (S.bus.peers || 0) + (S.bus.routers || 0);
  setInd("ind-bus", S.bus.peers == null ? "unknown" : n ? (S.bus.dropped ? "warn" : "ok") : "bad",
    S.bus.peers == null ? "…" : n ? `${n} session${n > 1 ? "s" : ""}` + (S.bus.dropped ? `, ${S.bus.dropped} dropped` : "") : "not connected");
  setInd("ind-stream", S.stream === "live" ? "ok" : S.stream === "connecting" ? "unknown" : "warn", S.stream);
  $("clock").textContent = S.tEnd != null ? `newest ${fmtClock(S.tEnd)}` : "—";
  const h = $("history");
  h.hidden = !S.history.length;
  if (S.history.length) {
    h.textContent = "history: " + S.history.map((x) => `${x.path} (${fmtAge(x.t1 - x.t0)})`).join(", ");
    h.title = "trends preloaded from these recordings";
  }
}
for (const b of $("window").querySelectorAll("button")) {
  b.classList.toggle("on", +b.dataset.w === S.window);
  b.addEventListener("click", () => {
    S.window = +b.dataset.w;
    store.set("window", S.window);
    for (const o of $("window").querySelectorAll("button")) o.classList.toggle("on", o === b);
    needTrends();
    render();
  });
}

let pending = false;
function scheduleRender() { if (!pending) { pending = true; requestAnimationFrame(() => { pending = false; render(); }); } }
function render() {
  if (S.custom == null && ("pyrometer/1/temperature" in S.signals)) { // a first visit: something to show
    S.custom = Object.keys(S.signals).filter((k) => /^pyrometer\/\d+\/temperature$/.test(k)).sort(natural);
    needTrends();
  }
  renderHeader();
  renderStrip();
  renderProfiles();
  renderAlarms();
  renderDrive();
  renderHealth();
  renderTable();
  renderCharts(false);
}
setInterval(render, 1000); // ages and staleness move on without new samples

function connect() {
  const es = new EventSource("events");
  es.onopen = () => { S.stream = "live"; renderHeader(); };
  es.onmessage = (e) => { try { apply(JSON.parse(e.data)); } catch (err) { console.error("bad event", err); } };
  es.onerror = () => { S.stream = es.readyState === EventSource.CLOSED ? "closed" : "reconnecting"; renderHeader(); };
}
hooks.render = scheduleRender;
connect();
