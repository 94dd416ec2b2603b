"""`kilnd dashboard` against the production kiln's daemon: `kilnd run config/production-kiln.toml`
(simulated backend, its own Zenoh port and prefix) and the dashboard as processes, the page in
Chromium: the strip has every section with the daemon's T_I hat, the shell band the scanner's
points (grey behind the tyres), the burning zone where `thermal/bzt_hat` says; each compared
with what the daemon published for the revolution the page shows (a Zenoh subscriber beside it).
The browser is the same as tests/test_dashboard.py's (missing: a failure, not a skip)."""

from __future__ import annotations

import json
import re
import urllib.request
from decimal import ROUND_HALF_UP, Decimal

import numpy as np
import pytest
from conftest import _free_port, wait_until
from daemon_process import Collector, Proc, kilnd_args, production_config, subscriber_session
from test_dashboard import CHROMIUM, CHROMIUM_ARGS, _browser

from kilnd.config import load_config
from kilnd.signals.profiles import parse_profile

pytestmark = [pytest.mark.browser, pytest.mark.slow]

N = 28
TYRE_M = 33.75
GREY = [58, 63, 70]  # profiles.js: where the scanner sees nothing
# profiles.js's shell scale (SHELL_STOPS)
SHELL_STOPS = [
    (100, (30, 46, 90)),
    (200, (40, 110, 160)),
    (280, (70, 170, 120)),
    (340, (220, 200, 70)),
    (400, (240, 110, 40)),
    (450, (230, 40, 50)),
]


def js_fixed(x: float, digits: int) -> str:
    """JavaScript's x.toFixed(digits): the exact binary value, a tie rounded up (Python's
    format rounds it to even)."""
    return str(Decimal(x).quantize(Decimal(1).scaleb(-digits), rounding=ROUND_HALF_UP))


def shell_rgb(t: float) -> list[int]:
    if not np.isfinite(t):
        return GREY
    if t <= SHELL_STOPS[0][0]:
        return list(SHELL_STOPS[0][1])
    for (t0, c0), (t1, c1) in zip(SHELL_STOPS, SHELL_STOPS[1:]):
        if t <= t1:
            f = (t - t0) / (t1 - t0)
            return [round(a + f * (b - a)) for a, b in zip(c0, c1)]
    return list(SHELL_STOPS[-1][1])


# One look at the page, in one turn of its event loop (so one revolution): what the strip, the
# shell band and the marks show, and the shell band's pixels at the positions asked for.
LOOK = """(zs) => {
  const cells = Array.from(document.querySelectorAll('.k-strip .sec')).map((c) => ({
    n: +c.dataset.section, t: c.dataset.t, q: c.dataset.quality, text: c.innerText }));
  const cv = document.getElementById('k-shell'), g = cv.getContext('2d');
  const px = zs.map((x) => Array.from(g.getImageData(Math.round(x * cv.width), 8, 1, 1).data).slice(0, 3));
  const bz = document.getElementById('bz');
  return { rev: document.getElementById('rev-info').innerText, cells, px, width: cv.width,
    bz: bz ? bz.dataset.at : null, bzInfo: document.getElementById('bz-info').innerText };
}"""


def test_the_production_kiln_in_a_browser(tmp_path, key_prefix):
    sync_playwright = _browser()
    zport = _free_port()
    cfg_path = production_config(tmp_path, key_prefix, zport)
    cfg = load_config(cfg_path)
    centres = cfg.sections.centres()
    endpoint = f"tcp/127.0.0.1:{zport}"
    daemon = Proc(kilnd_args("run", str(cfg_path), "--duration", "200"))
    got = Collector()
    bus = dash = None
    try:
        bus = subscriber_session(endpoint)
        bus.declare_subscriber(f"{key_prefix}/**", got)
        dash = Proc(kilnd_args("dashboard", "--listen", "127.0.0.1:0", "--connect", endpoint, "--prefix", key_prefix))
        assert wait_until(lambda: re.search(r"http://127\.0\.0\.1:\d+/", dash.text()), 30.0), dash.text()
        url = re.search(r"http://127\.0\.0\.1:\d+/", dash.text()).group()
        scanner = f"{key_prefix}/status/scanner"
        assert wait_until(lambda: scanner in got.keys() and got.last(scanner)["revolutions"] >= 2, 90.0), daemon.text()[
            -2000:
        ]

        def sent(key: str, rev: int) -> dict:
            with got.lock:
                return next(p for _, p in reversed(got.samples[f"{key_prefix}/{key}"]) if p.get("revolution") == rev)

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1100})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            page.wait_for_selector("#along:not([hidden])", timeout=30_000)
            page.wait_for_selector(f'.k-strip .sec[data-section="{N}"]', timeout=10_000)
            assert page.locator(".k-strip .sec").count() == N

            checked = 0
            for _ in range(3):  # the revolution shown now, and the next ones as they come
                shown = page.evaluate(LOOK, [])
                rev = int(re.match(r"revolution (\d+)", shown["rev"]).group(1))
                z, v, _, _, _, _ = parse_profile(sent("shell/profile", rev))
                ext = (z[0], z[-1])
                # visible points along the kiln (away from the tyres and the band's ends), and a tyre
                picks = [i for i in range(20, len(z) - 20, 97) if np.isfinite(v[i - 3 : i + 4]).all()]
                at = [((z[i] + z[i + 1]) / 2 - ext[0]) / (ext[1] - ext[0]) for i in picks]
                at.append((TYRE_M - ext[0]) / (ext[1] - ext[0]))
                look = page.evaluate(LOOK, at)
                if look["rev"] != shown["rev"]:  # a revolution came in between: look again
                    continue
                checked += 1

                # the strip: every section, its T_I hat and quality as the daemon published them
                _, ti, tq, _, ts, _ = parse_profile(sent("thermal/profile/ti_hat", rev))
                cells = {c["n"]: c for c in look["cells"]}
                assert sorted(cells) == list(range(1, N + 1))
                for n in range(1, N + 1):
                    want = round(float(ti[n - 1]), 1)
                    c = cells[n]
                    assert float(c["t"]) == want and c["text"] == js_fixed(want, 0), (n, c, want)
                    assert c["q"] == ("good", "uncertain", "bad")[int(tq[n - 1])], (n, c)
                    assert 150.0 < want < 1700.0
                # the shell band: each point on the shell scale, grey behind the tyre
                for i, rgb in zip(picks, look["px"]):
                    near = [shell_rgb(v[j]) for j in range(i - 2, i + 4)]
                    assert any(max(abs(a - b) for a, b in zip(rgb, c)) <= 2 for c in near), (z[i], v[i], rgb, near)
                assert look["px"][-1] == GREY, look["px"][-1]
                assert len({tuple(p) for p in look["px"][:-1]}) > 3  # it varies along the kiln
                # the burning zone: where the daemon's thermal/bzt_hat of that revolution is
                with got.lock:
                    bzt = next(p for _, p in got.samples[f"{key_prefix}/thermal/bzt_hat"] if p["ts"] == ts)
                assert float(look["bz"]) == pytest.approx(bzt["position_m"]), (look, bzt)
                assert bzt["position_m"] == pytest.approx(centres[bzt["section"] - 1])
                assert f"burning zone {bzt['position_m']:.1f} m" in look["bzInfo"]
                assert f"T̂ {js_fixed(bzt['value'], 1)} °C" in look["bzInfo"], (look["bzInfo"], bzt)
                page.wait_for_function(
                    "(r) => !document.getElementById('rev-info').innerText.startsWith(r)",
                    arg=f"revolution {rev} ",
                    timeout=40_000,
                )

            assert checked >= 2

            # the section's own signals in the table, as the bus has them
            key = "thermal/section/1/ts"
            row = f'tr[data-key="{key}"]'
            page.wait_for_selector(row, timeout=10_000)
            assert wait_until(
                lambda: (
                    page.locator(f"{row} td.num").first.inner_text()
                    == js_fixed(got.last(f"{key_prefix}/{key}")["value"], 1)
                ),
                20.0,
            )
            assert page.locator(f"{row} .qbadge").get_attribute("data-quality") == "good"
            # what the page got is what the server serves
            snap = json.loads(urllib.request.urlopen(url + "api/snapshot", timeout=10).read())
            assert len(snap["profiles"]["thermal/profile/ti_hat"]["z"]) == N
            assert len(snap["profiles"]["shell/profile"]["z"]) == 1000
            assert not errors, errors
            browser.close()
        assert daemon.p.poll() is None, daemon.text()[-2000:]
    finally:
        if bus is not None:
            bus.close()
        rc = dash.stop() if dash is not None else 0
        daemon.stop()
    assert rc == 0 and "Traceback" not in dash.text(), dash.text()[-3000:]
