// DOM helpers, local storage, and the formatting of values, units, ages and durations.
export const $ = (id) => document.getElementById(id);
export function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text != null) e.textContent = text;
  return e;
}
export const store = {
  get(k, d) { try { const v = localStorage.getItem("kilnd." + k); return v == null ? d : JSON.parse(v); } catch (e) { return d; } },
  set(k, v) { try { localStorage.setItem("kilnd." + k, JSON.stringify(v)); } catch (e) { /* private mode */ } },
};

export const UNITS = { degC: ["°C", 1], W: ["W", 0], rpm: ["rpm", 3], "rad/s": ["rad/s", 3], A: ["A", 3],
  V: ["V", 3], "N*m": ["N·m", 2], SLPM: ["SLPM", 1], "K/W": ["K/W", 4], "J/K": ["J/K", 0] };
export const unitLabel = (u) => (UNITS[u] ? UNITS[u][0] : (u || ""));
export function fmt(v, u) {
  if (v == null || !Number.isFinite(v)) return "—";
  if (UNITS[u]) return v.toFixed(UNITS[u][1]);
  const a = Math.abs(v);
  return a !== 0 && (a >= 1e6 || a < 1e-3) ? v.toExponential(3) : String(+v.toPrecision(5));
}
export function fmtAge(s) {
  if (s == null || !Number.isFinite(s)) return "—";
  if (s < 0) s = 0;
  if (s < 10) return s.toFixed(1) + " s";
  if (s < 120) return Math.round(s) + " s";
  if (s < 7200) return Math.round(s / 60) + " min";
  if (s < 172800) return (s / 3600).toFixed(1) + " h";
  return Math.round(s / 86400) + " d";
}
export const fmtClock = (t) => new Date(t * 1000).toLocaleTimeString([], { hour12: false });
export function fmtUs(us) {
  if (us == null || !Number.isFinite(us)) return "—";
  if (us < 1000) return us.toFixed(0) + " µs";
  if (us < 1e6) return (us / 1000).toFixed(us < 1e4 ? 2 : 1) + " ms";
  return (us / 1e6).toFixed(2) + " s";
}
export function fmtRate(period) {
  if (!period) return "";
  const hz = 1 / period;
  return hz >= 1000 ? (hz / 1000).toFixed(hz % 1000 ? 1 : 0) + " kHz" : (+hz.toPrecision(3)) + " Hz";
}
export const natural = (a, b) => a.localeCompare(b, undefined, { numeric: true });
