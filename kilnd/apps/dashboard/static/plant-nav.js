// On a kiln's page, when the dashboard serves a plant: a selector of every kiln and a link to
// the overview. The page is /<root>/<prefix>/; api/plant (relative) answers only in a plant.
import { $, el } from "./util.js";

async function nav() {
  let j;
  try { const r = await fetch("api/plant", { cache: "no-store" }); if (!r.ok) return; j = await r.json(); } catch (e) { return; }
  if (j.mode !== "plant" || !j.current) return;
  const root = location.pathname.slice(0, location.pathname.length - (j.current.length + 1)); // ends with "/"
  const box = $("plant-nav");
  box.hidden = false;
  let sel = box.querySelector("select");
  if (!sel) {
    const home = el("a", "", "plant");
    home.href = root;
    home.title = "every kiln: the plant overview";
    sel = el("select");
    sel.id = "kiln-select";
    sel.title = "show another kiln";
    sel.addEventListener("change", () => { location.href = root + sel.value.split("/").map(encodeURIComponent).join("/") + "/"; });
    box.append(home, sel);
  }
  const have = [...sel.options].map((o) => o.value).join(",");
  const want = j.kilns.map((k) => k.prefix);
  if (have !== want.join(",")) {
    sel.textContent = "";
    for (const k of j.kilns) {
      const o = el("option", "", `${k.prefix}${k.health === "ok" ? "" : " (" + k.health + ")"}`);
      o.value = k.prefix;
      o.selected = k.prefix === j.current;
      sel.append(o);
    }
  }
}
nav();
setInterval(nav, 5000);
