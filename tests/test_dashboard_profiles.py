"""The dashboard's kiln along its length: axial profiles (the shell scanner's image, the inner
temperature per section) kept with their hot spots and a heat map, served to the page, and drawn
in Chromium as a strip of sections, a chart and a heat map that follow the bus."""

from __future__ import annotations

import json
import os
import shutil
import threading
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from conftest import wait_until

from kilnd.apps.dashboard.profiles import ProfileStore, hot_spots
from kilnd.signals.profiles import profile_payload
from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
T0 = 1765555200.0
SECTIONS = 28


def shell(rev: int, n: int = 1000, hot_at: float = 41.0):
    """A 70 m shell: tyres the scanner cannot see, a hot spot of 2 m at ``hot_at``."""
    z = np.linspace(0.0, 70.0, n)
    t = 180.0 + 60.0 * z / 70.0 + 130.0 * np.exp(-(((z - 56.0) / 8.4) ** 2)) + 0.1 * rev
    t[np.abs(z - hot_at) <= 1.0] = 455.0
    for zt in (8.75, 36.25, 61.25):
        t[np.abs(z - zt) <= 0.625] = np.nan
    q = np.where(np.isnan(t), BAD, np.where(t >= 400.0, UNCERTAIN, GOOD))
    return profile_payload(z, t, "degC", q, T0 + 30.0 * rev, rev)


def ti(rev: int):
    z = (np.arange(SECTIONS) + 0.5) * 2.5
    t = 700.0 + 700.0 * np.exp(-(((z - 56.0) / 10.0) ** 2)) + rev
    return profile_payload(z, t, "degC", "uncertain", T0 + 30.0 * rev, rev)


# -- the store --------------------------------------------------------------------------------
def test_hot_spots_are_runs_at_or_above_the_limit():
    z = np.arange(10.0)
    v = np.array([1, 5, 6, 1, np.nan, 9, 9, 9, 1, 7.0])
    assert hot_spots(z, v, 5.0) == [[1.0, 2.0, 6.0], [5.0, 7.0, 9.0], [9.0, 9.0, 7.0]]


def test_the_store_keeps_the_latest_profile_and_a_bounded_heat_map_of_maxima():
    st = ProfileStore(hot_c=400.0, bins=70, rows=5)
    for rev in range(1, 9):
        assert st.add("shell/profile", shell(rev), 100.0 + rev)
    assert len(st.take_update("shell/profile")["rows"]) == 8 and st.take_update("shell/profile")["rows"] == []
    assert st.add("shell/profile", shell(8), 200.0)  # the same revolution again: no new row
    assert st.take_update("shell/profile")["rows"] == []
    p = st.latest["shell/profile"]
    assert p["rev"] == 8 and p["qs"] == "uncertain" and len(p["z"]) == 1000 and p["v"][125] is None
    assert [[round(a), round(b), v] for a, b, v in p["hot"]] == [[40, 42, 455.0]]
    heat = st.heatmap("shell/profile", 1e9)
    assert heat["rev"] == [4, 5, 6, 7, 8] and heat["grid"] == [0.0, 1.0, 70]
    row = heat["v"][-1]
    assert row[41] == 455.0  # the bin's max: the hot spot shows even where it is narrower than a bin
    assert row[36] is not None and row[61] is not None  # a bin only partly behind a tyre keeps its max
    assert st.heatmap("shell/profile", 45.0)["rev"] == [7, 8]  # 45 s before the newest
    assert not st.add("shell/profile", {"positions_m": [1, 0], "values": [1, 2], "ts": 1}, 0.0)
    assert st.rejected == 1
    st.add("thermal/profile/ti_hat", ti(1), 0.0)
    assert st.latest["thermal/profile/ti_hat"]["hot"] == []  # hot spots are the shell's


def test_a_recordings_profiles_preload_the_heat_map(tmp_path):
    from kilnd.apps.dashboard.history import load_history
    from kilnd.apps.dashboard.state import DashboardState
    from kilnd.signals.profiles import parse_profile
    from kilnd.tools.csv_format import RecordingWriter
    from kilnd.tools.profile_csv import ProfileWriter, profiles_path

    out = tmp_path / "run.csv"
    pw = ProfileWriter(profiles_path(out))
    for rev in range(1, 11):
        pos, vals, q, _, ts, _ = parse_profile(shell(rev))
        pw.add("shell/profile", ts, rev, pos, vals, q)
    pw.close()
    RecordingWriter(out, []).close()  # a recording of profiles alone
    state = DashboardState("kiln/prod")
    state.profiles.rows = 8
    loaded = load_history(state, [str(out)])
    assert loaded[0]["signals"] == 1
    heat = state.heatmap("shell/profile", 1e9)
    assert heat["rev"] == list(range(3, 11))  # what the heat map keeps
    snap = state.snapshot()["profiles"]["shell/profile"]
    assert snap["rev"] == 10 and snap["hot"]


def test_the_snapshot_carries_each_keys_update_interval():
    """A page that connects between two revolutions judges a once-a-revolution key by its own
    interval (sent as iv), not by the 5 s of the fast signals."""
    from kilnd.apps.dashboard.state import DashboardState
    from kilnd.bus.encoding import SignalEncoder

    state = DashboardState("kiln/prod")
    enc = SignalEncoder("degC")
    key = "kiln/prod/thermal/section/1/ti_hat"
    for k, rt in enumerate((100.0, 115.0, 130.0)):  # a revolution every 15 s
        state.ingest([(key, enc.encode(900.0 + k, "good", rt), False, rt)])
        state.ingest([("kiln/prod/drive/speed", SignalEncoder("rpm").encode(2.0, "good", rt), False, rt)])
    snap = state.snapshot()["signals"]
    assert snap["thermal/section/1/ti_hat"]["iv"] == pytest.approx(15.0)
    assert snap["thermal/section/1/ti_hat"]["v"] == 902.0
    state.ingest([(key, enc.encode(903.0, "good", 160.0), False, 160.0)])  # one revolution missed
    assert state.snapshot()["signals"]["thermal/section/1/ti_hat"]["iv"] == pytest.approx(0.8 * 15.0 + 0.2 * 30.0)
    first = DashboardState("kiln/prod")
    first.ingest([(key, enc.encode(900.0, "good", 100.0), False, 100.0)])
    assert "iv" not in first.snapshot()["signals"]["thermal/section/1/ti_hat"]  # not known from one


# -- the page ---------------------------------------------------------------------------------
@pytest.mark.browser
@pytest.mark.slow
def test_the_kiln_along_its_length_in_a_browser(zenoh_pair, key_prefix, tmp_path):
    from test_dashboard import CHROMIUM, CHROMIUM_ARGS, _browser

    from kilnd.apps.dashboard.server import Dashboard
    from kilnd.apps.dashboard.state import DashboardState
    from kilnd.bus.publisher import SignalPublisher

    sync_playwright = _browser()
    server, client, _ = zenoh_pair
    pub = SignalPublisher(server, key_prefix)
    hs, ht = pub.declare("shell/profile", "degC"), pub.declare("thermal/profile/ti_hat", "degC")
    hb = pub.declare("thermal/bzt_hat", "degC")
    hd = pub.declare("drive/speed", "rpm")
    dash = Dashboard(client, DashboardState(key_prefix), ("127.0.0.1", 0))
    dash.start()
    dash.serve_in_thread()
    rev = {"n": 0}
    lock = threading.Lock()

    def revolution() -> None:
        with lock:
            rev["n"] += 1
            n = rev["n"]
            pub.put_json(hs, shell(n))
            pub.put_json(ht, ti(n))
            pub.put(hb, 1400.0 + n, "uncertain", T0 + 30.0 * n, position_m=56.25)
            pub.put(hd, 2.0, "good", T0 + 30.0 * n)

    try:
        for _ in range(6):
            revolution()
            time.sleep(0.05)
        assert wait_until(lambda: dash.state.profiles.latest.get("shell/profile", {}).get("rev") == 6, 15.0)
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1100})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(dash.url)
            page.wait_for_selector("#along:not([hidden])", timeout=20_000)
            # the strip: one cell per section, coloured and labelled with the estimate
            page.wait_for_selector(f'.k-strip .sec[data-section="{SECTIONS}"]', timeout=10_000)
            assert page.locator(".k-strip .sec").count() == SECTIONS
            cell = page.locator('.k-strip .sec[data-section="23"]')  # the section at 56.25 m
            want = round(float(ti(6)["values"][22]), 1)  # the dashboard sends 0.1 degC
            assert float(cell.get_attribute("data-t")) == want and cell.get_attribute("data-quality") == "uncertain"
            assert cell.inner_text() == f"{want:.0f}"
            # the burning zone (thermal/bzt_hat's position) and the hot spot the shell shows
            assert page.locator("#bz").get_attribute("data-at") == "56.25"
            assert "burning zone 56.3 m" in page.locator("#bz-info").inner_text()
            assert page.locator("#hs-info").get_attribute("data-count") == "1"
            assert "40.0–42.0 m 455 °C" in page.locator("#hs-info").inner_text()
            assert page.locator(".hs-mark").count() == 1
            # the chart along the kiln, and the heat map: one row per revolution, growing live
            assert wait_until(lambda: page.locator("#chart-along .uplot").count() == 1, 10.0)
            heat = page.locator("#k-heat")
            assert wait_until(lambda: heat.get_attribute("data-rows") == "6", 10.0), heat.get_attribute("data-rows")
            for _ in range(3):
                revolution()
            assert wait_until(lambda: heat.get_attribute("data-rows") == "9", 10.0), heat.get_attribute("data-rows")
            assert wait_until(lambda: page.locator("#rev-info").inner_text().startswith("revolution 9"), 5.0)
            api = json.loads(urllib.request.urlopen(dash.url + "api/heatmap?key=shell/profile&window=7200").read())
            assert api["rev"] == list(range(1, 10))
            # the hottest bin of the newest row is drawn in the hot end of the shell scale
            px = page.evaluate(
                """() => { const c = document.getElementById('k-heat');
                const g = c.getContext('2d'); const x = Math.round(c.width * 41 / 70);
                return Array.from(g.getImageData(x, 1, 1, 1).data); }"""
            )
            assert px[0] > 200 and px[1] < 80, px  # red: 455 degC
            page.wait_for_timeout(500)
            shot = tmp_path / "along.png"
            page.locator("#along").screenshot(path=str(shot))
            if os.environ.get("KILND_SCREENSHOT_ALONG"):
                shutil.copyfile(shot, Path(os.environ["KILND_SCREENSHOT_ALONG"]))
            assert not errors, errors
            browser.close()
    finally:
        dash.close()
        pub.close()
