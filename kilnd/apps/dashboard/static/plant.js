// The plant overview: a tile per kiln from /api/plant, refreshed every second; a tile opens
// that kiln's page (relative links, so the dashboard works behind a path on a reverse proxy).
import { $, el, fmt, fmtAge, unitLabel } from "./util.js";

const tiles = new Map();
function setInd(id, state, text) { const e = $(id); e.dataset.state = state; e.querySelector("b").textContent = text; }

function tile(prefix) {
  const a = el("a", "ktile");
  a.dataset.kiln = prefix;
  a.href = prefix.split("/").map(encodeURIComponent).join("/") + "/";
  const head = el("div", "k-head"), name = el("span", "k-name", prefix), health = el("span", "k-health");
  head.append(name, health);
  const row = (label, cls) => { const r = el("div", "k-row"), v = el("span", "k-val " + cls); r.append(el("span", "k-lbl", label), v); a.append(r); return v; };
  a.append(head);
  const t = { a, health, bzt: row("BZT", "k-bzt"), speed: row("Kiln speed", "k-speed"),
    mode: row("Drive mode", "k-mode"), alarms: row("Alarms", "k-alarms"), age: row("Newest sample", "k-age") };
  t.why = el("div", "k-why");
  a.append(t.why);
  return t;
}

function render(j) {
  $("keyexpr").textContent = j.keyexpr;
  setInd("ind-kilns", j.kilns.length ? "ok" : "unknown", String(j.kilns.length));
  const box = $("ktiles");
  if (j.kilns.length && box.querySelector(".empty")) box.textContent = "";
  for (const k of j.kilns) {
    let t = tiles.get(k.prefix);
    if (!t) { t = tile(k.prefix); tiles.set(k.prefix, t); box.append(t.a); }
    t.a.dataset.health = k.health;
    t.health.textContent = k.health === "ok" ? "healthy" : k.health;
    t.bzt.textContent = k.bzt ? `${fmt(k.bzt.v, k.bzt.u)} ${unitLabel(k.bzt.u)}` : "—";
    t.bzt.title = k.bzt ? `T̂₁ of slice ${k.bzt.slice}, the hottest (${k.bzt.q})` : "no thermal/slice/*/t1_hat yet";
    t.bzt.dataset.slice = k.bzt ? String(k.bzt.slice) : "";
    t.bzt.previousSibling.textContent = k.bzt ? `BZT · slice ${k.bzt.slice}` : "BZT";
    t.bzt.dataset.quality = k.bzt ? k.bzt.q : "";
    t.speed.textContent = k.speed ? `${fmt(k.speed.v, k.speed.u)} ${unitLabel(k.speed.u)}` : "—";
    t.mode.textContent = k.mode || "—";
    const n = k.alarms.unack || k.alarms.active;
    t.alarms.dataset.count = String(n);
    t.alarms.textContent = n ? `${k.alarms.active} active, ${k.alarms.unack} unacknowledged` + (k.alarms.names.length ? ` (${k.alarms.names.join(", ")})` : "") : "none";
    t.age.textContent = k.age_s == null ? "—" : fmtAge(k.age_s) + " ago";
    t.why.textContent = k.why || "";
  }
}

async function poll() {
  try {
    const r = await fetch("api/plant", { cache: "no-store" });
    render(await r.json());
    setInd("ind-server", "ok", "live");
  } catch (e) { setInd("ind-server", "warn", "unreachable"); }
}
poll();
setInterval(poll, 1000);
