// The kiln strip: one cell per slice, coloured by T-hat-1, with q-hat-w and the qualities.
import { $, el, fmt, store } from "./util.js";
import { S, hooks, quality } from "./model.js";
import { needTrends } from "./charts.js";

const STOPS = [[100, [44, 47, 107]], [400, [122, 42, 140]], [700, [194, 60, 79]], [1000, [238, 106, 31]],
  [1250, [249, 179, 43]], [1450, [252, 239, 160]]];
export function tempRGB(t) {
  if (t == null || !Number.isFinite(t)) return [58, 63, 70];
  if (t <= STOPS[0][0]) return STOPS[0][1];
  for (let i = 1; i < STOPS.length; i++) {
    const [t1, c1] = STOPS[i], [t0, c0] = STOPS[i - 1];
    if (t <= t1) { const f = (t - t0) / (t1 - t0); return c0.map((c, j) => Math.round(c + f * (c1[j] - c))); }
  }
  return STOPS[STOPS.length - 1][1];
}
const luminance = ([r, g, b]) => (0.2126 * r + 0.7152 * g + 0.0722 * b) / 255;
(function legend() {
  const lo = STOPS[0][0], hi = STOPS[STOPS.length - 1][0];
  const grad = STOPS.map(([t, c]) => `rgb(${c.join(",")}) ${((t - lo) / (hi - lo) * 100).toFixed(1)}%`).join(", ");
  const wrap = el("div");
  const bar = el("div", "bar");
  bar.style.background = `linear-gradient(to right, ${grad})`;
  const ticks = el("div", "ticks");
  for (const t of [lo, 500, 900, 1300]) ticks.append(el("span", null, String(t)));
  wrap.append(bar, ticks);
  $("legend").append(el("span", null, "T̂₁ °C"), wrap, el("span", null, "hatched: bad or stale"));
})();

let stripSig = "";
const cells = {};
function sliceNumbers() {
  const ns = [];
  for (const k of Object.keys(S.signals)) { const m = /^thermal\/slice\/(\d+)\/t1_hat$/.exec(k); if (m) ns.push(+m[1]); }
  return ns.sort((a, b) => a - b);
}
export function renderStrip() {
  const ns = sliceNumbers();
  if (!ns.length) return;
  if (S.slice == null || !ns.includes(S.slice)) { // default: the hottest slice, the burning zone
    let best = ns[0], bt = -Infinity;
    for (const n of ns) { const v = S.signals[`thermal/slice/${n}/t1_hat`].v; if (v != null && v > bt) { bt = v; best = n; } }
    S.slice = best;
    needTrends();
  }
  const sig = ns.join(",");
  if (sig !== stripSig) {
    stripSig = sig;
    const strip = $("strip");
    strip.textContent = "";
    for (const n of ns) {
      const c = el("div", "slice");
      c.dataset.slice = n;
      const head = el("div", "s-head");
      const name = el("span", null, `Slice ${n}`), badge = el("span", "qbadge");
      head.append(name, badge);
      const t1 = el("div", "s-t1"), tv = el("span", "val"), tu = el("span", "unit", "°C");
      t1.append(tv, tu);
      const q = el("div", "s-q"), qv = el("span", "val"), qdot = el("span", "qdot");
      q.append(el("span", "lbl", "q̂w"), qv, el("span", "unit", " W"), qdot);
      const tc = el("div", "s-tc");
      c.append(head, t1, q, tc);
      c.addEventListener("click", () => { S.slice = n; store.set("slice", n); needTrends(); hooks.render(); });
      strip.append(c);
      cells[n] = { c, badge, t1, tv, tu, q, qv, qdot, tc };
    }
  }
  for (const n of ns) {
    const x = cells[n];
    const k1 = `thermal/slice/${n}/t1_hat`, kq = `thermal/slice/${n}/q_hat`;
    const s1 = S.signals[k1], sq = S.signals[kq];
    const q1 = quality(k1, s1), qq = quality(kq, sq);
    const rgb = tempRGB(s1 && s1.v);
    x.c.style.backgroundColor = `rgb(${rgb.join(",")})`;
    x.c.classList.toggle("dark", luminance(rgb) > 0.55);
    x.c.classList.toggle("selected", n === S.slice);
    x.c.dataset.quality = q1;
    x.t1.dataset.quality = q1;
    x.badge.dataset.quality = q1;
    x.badge.textContent = q1;
    x.tv.textContent = fmt(s1 && s1.v, "degC");
    x.q.dataset.quality = qq;
    x.qdot.dataset.quality = qq;
    x.qdot.title = "q̂w quality: " + qq;
    x.qv.textContent = sq ? fmt(sq.v, "W") : "—";
    const tc = S.signals[`thermal/slice/${n}/t1`], tru = S.signals[`sim/thermal/slice/${n}/t1`];
    const parts = [];
    const whole = (v) => (v == null || !Number.isFinite(v) ? "—" : v.toFixed(0)); // fits the cell
    if (tc) parts.push(["TC", whole(tc.v)]);
    if (tru) parts.push(["sim", whole(tru.v)]);
    x.tc.textContent = parts.map((p) => p.join(" ")).join(" · ") || " ";
    x.c.title = `Slice ${n}: T̂1 ${fmt(s1 && s1.v, "degC")} °C (${q1}), q̂w ${sq ? fmt(sq.v, "W") : "—"} W (${qq})` +
      (tc ? `, validation TC ${fmt(tc.v, "degC")} °C` : "") + (tru ? `, truth ${fmt(tru.v, "degC")} °C` : "") +
      " — click to trend this slice";
  }
}
