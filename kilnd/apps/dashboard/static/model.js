// The page's model: what the event stream says, and the trend buffers the charts draw.
import { store } from "./util.js";

// set by app.js / charts.js: the model asks for a redraw or new trend data, never draws itself
export const hooks = { render: () => {}, needTrends: () => {}, profile: () => {} };

export const S = {
  signals: {}, alarms: {}, status: {}, alive: null, bus: {}, prefix: "", history: [],
  offset: 0, tEnd: null, iv: {}, stream: "connecting",
  slice: store.get("slice", null), custom: store.get("custom", null), window: store.get("window", 900),
  prevLoop: {}, profiles: {},
};
export const serverNow = () => Date.now() / 1000 + S.offset;
export function stale(key, sig) {
  if (!sig || sig.h) return true;
  const iv = S.iv[key] || 1;
  return serverNow() - sig.rt > Math.max(5, 3 * iv);
}
export const quality = (key, sig) => (!sig ? "stale" : stale(key, sig) ? "stale" : sig.q);

export function apply(msg) {
  if (msg.now != null) S.offset = msg.now - Date.now() / 1000;
  const snap = msg.type === "snapshot";
  if (snap) { S.signals = {}; S.alarms = {}; S.status = {}; S.profiles = {}; }
  for (const f of ["prefix", "alive", "bus", "history"]) if (f in msg) S[f] = msg[f];
  for (const [k, s] of Object.entries(msg.signals || {})) {
    const old = S.signals[k];
    if (old && s.rt < old.rt) continue; // an update older than the snapshot it follows
    if (old && s.rt > old.rt && !old.h) S.iv[k] = S.iv[k] ? 0.8 * S.iv[k] + 0.2 * (s.rt - old.rt) : s.rt - old.rt;
    else if (!S.iv[k] && s.iv) S.iv[k] = s.iv; // the server's, until this page has seen two
    S.signals[k] = s;
    if (s.ts != null && !s.h && (S.tEnd == null || s.ts > S.tEnd)) S.tEnd = s.ts;
    trendAppend(k, s);
  }
  for (const [k, a] of Object.entries(msg.alarms || {})) { if (a == null) delete S.alarms[k]; else S.alarms[k] = a; }
  for (const [k, st] of Object.entries(msg.status || {})) {
    if (k.startsWith("loop/")) { const p = S.status[k]; if (p && p.ts !== st.ts) S.prevLoop[k] = p; }
    S.status[k] = st;
  }
  for (const [k, p] of Object.entries(msg.profiles || {})) { S.profiles[k] = p; hooks.profile(k, p, snap); }
  if (S.tEnd == null) { // history only: the newest recorded sample
    for (const s of Object.values(S.signals)) if (s.ts != null && (S.tEnd == null || s.ts > S.tEnd)) S.tEnd = s.ts;
  }
  if (snap) hooks.needTrends();
  hooks.render();
}

// ---------------------------------------------------------------------------------------
// trends: the server's decimated history, then the live samples appended
// ---------------------------------------------------------------------------------------
export const TR = {}; // key -> {t: [], v: [], step}
export function trendAppend(k, s) {
  const tr = TR[k];
  if (!tr || s.ts == null || s.h) return;
  const n = tr.t.length;
  if (n && s.ts <= tr.t[n - 1]) return;
  // decimate to the tier's step: the newest point moves until a step has passed
  if (n >= 2 && s.ts - tr.t[n - 2] < tr.step) { tr.t[n - 1] = s.ts; tr.v[n - 1] = s.v; }
  else { tr.t.push(s.ts); tr.v.push(s.v); }
}
export function trim(tr, t0) {
  let i = 0;
  while (i < tr.t.length - 1 && tr.t[i] < t0) i++;
  if (i > 0) { tr.t.splice(0, i); tr.v.splice(0, i); }
}
