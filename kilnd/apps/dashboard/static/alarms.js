// The alarm list (ISA-18.2 states as the daemon publishes them) and the acknowledge.
import { $, el, fmt, fmtAge, fmtClock, natural, unitLabel } from "./util.js";
import { S, serverNow } from "./model.js";

const RANK = { unack: 0, rtn_unack: 1, acked: 2, normal: 3 };
const STATE_TEXT = { unack: "UNACK", rtn_unack: "RTN UNACK", acked: "ACKED", normal: "NORMAL" };
const alarmRows = new Map();
function alarmRow(name) {
  const r = el("div", "alarm");
  r.dataset.alarm = name;
  const bar = el("span", "sevbar"), body = el("div", "a-body");
  const title = el("div"), nm = el("span", "a-name", name), sev = el("span", "a-sev");
  title.append(nm, sev);
  const msg = el("div", "a-msg");
  body.append(title, msg);
  const st = el("span", "a-state"), btn = el("button", "btn a-ack", "Ack");
  btn.addEventListener("click", () => ack(r.dataset.name || name, btn));
  r.append(bar, body, st, btn);
  return { r, sev, msg, st, btn };
}
export function renderAlarms() {
  const now = serverNow();
  const all = Object.entries(S.alarms);
  const shown = all.filter(([, a]) => a.state !== "normal" || a.active || a.latched && !a.acked)
    .sort(([ka, a], [kb, b]) => (RANK[a.state] ?? 4) - (RANK[b.state] ?? 4)
      || (a.severity === "alarm" ? 0 : 1) - (b.severity === "alarm" ? 0 : 1) || (b.since || 0) - (a.since || 0) || natural(ka, kb));
  const list = $("alarm-list");
  const keep = new Set(shown.map(([k]) => k));
  for (const [k, row] of alarmRows) if (!keep.has(k)) { row.r.remove(); alarmRows.delete(k); }
  let prev = null;
  for (const [k, a] of shown) {
    let row = alarmRows.get(k);
    if (!row) { row = alarmRow(k); alarmRows.set(k, row); }
    const r = row.r;
    r.dataset.name = typeof a.name === "string" && a.name ? a.name : k;
    r.dataset.state = a.state || "unack";
    r.dataset.severity = a.severity || "alarm";
    r.classList.toggle("stale", now - a.rt > 5);
    row.sev.textContent = a.severity || "alarm";
    const bits = [];
    if (a.message) bits.push(a.message);
    if (a.value != null) bits.push(`${fmt(a.value, a.unit)} ${unitLabel(a.unit)}` + (a.limit != null ? ` (limit ${fmt(a.limit, a.unit)} ${unitLabel(a.unit)})` : ""));
    if (a.since) bits.push("since " + fmtClock(a.since));
    if (now - a.rt > 5) bits.push(`not re-published for ${fmtAge(now - a.rt)}`);
    row.msg.textContent = bits.join(" · ");
    row.st.textContent = STATE_TEXT[a.state] || String(a.state || "?").toUpperCase();
    const ackable = a.state === "unack" || a.state === "rtn_unack";
    row.btn.hidden = !ackable;
    const want = prev ? prev.nextSibling : list.firstChild;
    if (want !== r) list.insertBefore(r, want);
    prev = r;
  }
  let foot = list.querySelector(".alarm-foot, .no-alarms");
  const normal = all.length - shown.length;
  const text = shown.length ? (normal ? `${normal} other alarm${normal > 1 ? "s" : ""} normal` : "")
    : (all.length ? `No active alarms · ${all.length} configured, all normal` : "No alarms on the bus");
  if (!foot) foot = el("div");
  foot.className = shown.length ? "alarm-foot" : "no-alarms";
  foot.textContent = text;
  foot.hidden = !text;
  list.append(foot);
  const unack = shown.filter(([, a]) => a.state === "unack" || a.state === "rtn_unack").length;
  $("alarm-count").textContent = shown.length ? `${shown.length} active${unack ? ` · ${unack} unacknowledged` : ""}` : "";
  $("ack-all").disabled = !unack;
}
async function ack(name, btn) {
  const out = $("ack-result");
  if (btn) btn.disabled = true;
  out.hidden = false;
  out.className = "ack-result";
  out.dataset.accepted = "";
  out.textContent = `Acknowledging ${name} …`;
  try {
    const r = await fetch("api/ack", { method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ alarm: name }) });
    const j = await r.json();
    if (j.ok) {
      const rep = j.reply, n = j.replies.length;
      out.className = "ack-result " + (rep.accepted ? "ok" : "err");
      out.dataset.accepted = String(rep.accepted);
      out.textContent = `${rep.accepted ? "✓" : "✗"} ${name}: ${rep.accepted ? "accepted" : "rejected"} — ${rep.reason}` +
        ` (id ${j.id}${n > 1 ? `; ${n} replies` : ""})`;
    } else {
      out.className = "ack-result err";
      out.dataset.accepted = "false";
      out.textContent = `✗ ${name}: ${j.error}`;
    }
  } catch (e) {
    out.className = "ack-result err";
    out.dataset.accepted = "false";
    out.textContent = `✗ ${name}: the dashboard server did not answer (${e.message || e})`;
  } finally {
    if (btn) btn.disabled = false;
  }
}
$("ack-all").addEventListener("click", (e) => ack("all", e.currentTarget));
