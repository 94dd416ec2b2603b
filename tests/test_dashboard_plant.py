"""`kilnd dashboard` for a plant, in Chromium: a router, two `kilnd run` daemons (kiln/1, and
kiln/2 with an active alarm), the historian on a real PostgreSQL, and the dashboard without
--prefix: an overview tile per kiln, each kiln's page with a kiln selector, an acknowledge that
reaches only its own kiln, and a trend zoomed out past what the page holds completed from the
historian. Needs Debian's chromium and playwright, as tests/test_dashboard.py."""

from __future__ import annotations

import json
import os
import re
import shutil
import time
import urllib.request
from pathlib import Path

import pytest
from conftest import _free_port, wait_until
from pg_cluster import PgCluster, pg_unavailable
from plant_procs import Proc, Status, session, start_historian, start_router
from test_dashboard import CHROMIUM, CHROMIUM_ARGS, _browser
from test_plant import Reports, kiln_config

from kilnd.bus.encoding import dumps

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def get(url: str) -> dict:
    return json.loads(urllib.request.urlopen(url, timeout=15).read())


def test_the_plant_dashboard_in_a_browser(tmp_path):
    sync_playwright = _browser()
    why = pg_unavailable()
    if why:
        pytest.fail(why)
    pg = PgCluster()
    ep = f"tcp/127.0.0.1:{_free_port()}"
    procs: list[Proc] = []
    client = None
    try:
        assert Proc(["historian", "--db", pg.url, "--init"]).p.wait(30) == 0
        procs.append(start_router(ep))
        procs.append(start_historian(pg.url, ep, tmp_path / "spool"))
        client = session("client", connect=[ep])
        status = Status(client)
        status.wait("plant/historian/status/historian", lambda s: s["db"] == "ok")
        # Three hours ago, an hour of kiln/1's slice 3 that only the historian has.
        old = time.time() - 3 * 3600
        for i in range(60):
            client.put(
                "kiln/1/thermal/slice/3/t1_hat",
                dumps({"value": 1100.0 + i, "unit": "degC", "quality": "good", "ts": old + 60.0 * i}),
            )
        status.wait("plant/historian/status/historian", lambda s: s["rows"] >= 60)

        dash = Proc(["dashboard", "--listen", "127.0.0.1:0", "--connect", ep, "--mode", "client"])
        procs.append(dash)
        url = dash.wait_for(r"http://127\.0\.0\.1:\d+/").group()
        reports = Reports(client)
        for k in (1, 2):
            cfg = kiln_config(tmp_path, k, ep)
            if k == 2:  # the burning zone is far above this limit: bzt_high is active at once
                cfg.write_text(
                    cfg.read_text() + "\n[alarms]\nbzt_high = { limit = 1000.0, deadband = 10.0, delay_s = 0.0 }\n"
                )
            procs.append(Proc(["run", str(cfg), "--duration", "240"]))
        assert wait_until(lambda: all(reports.cycles(f"kiln/{k}") >= 4 for k in (1, 2)), 90.0)

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1500, "height": 900})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)

            def text(sel: str) -> str:
                loc = page.locator(sel)
                return loc.first.inner_text() if loc.count() else ""

            # the overview: a tile per kiln, BZT and speed as the bus has them, kiln/2's alarm
            page.wait_for_selector('.ktile[data-kiln="kiln/2"][data-health="ok"]', timeout=30_000)
            page.wait_for_selector('.ktile[data-kiln="kiln/1"][data-health="ok"]', timeout=30_000)
            assert page.locator(".ktile").count() == 2
            assert wait_until(lambda: re.fullmatch(r"1\d{3}\.\d °C", text('.ktile[data-kiln="kiln/1"] .k-bzt')), 20.0)
            tiles = {t["prefix"]: t for t in get(url + "api/plant")["kilns"]}
            assert tiles["kiln/1"]["bzt"]["v"] > 1000 and tiles["kiln/1"]["speed"]["u"] == "rpm"
            page.wait_for_selector('.ktile[data-kiln="kiln/2"] .k-alarms:not([data-count="0"])', timeout=30_000)
            assert "bzt_high" in text('.ktile[data-kiln="kiln/2"] .k-alarms')
            assert text('.ktile[data-kiln="kiln/1"] .k-alarms') == "none"
            assert "rpm" in text('.ktile[data-kiln="kiln/2"] .k-speed')
            page.screenshot(path=str(tmp_path / "plant.png"))

            # kiln/2's page: its own prefix, its alarm, the selector of every kiln
            page.click('.ktile[data-kiln="kiln/2"]')
            page.wait_for_url(url + "kiln/2/")
            page.wait_for_selector("#kiln-select", timeout=15_000)
            assert text("#prefix") == "kiln/2"
            assert page.locator("#kiln-select option").all_inner_texts() == ["kiln/1", "kiln/2"]
            row = '.alarm[data-alarm="bzt_high"]'
            page.wait_for_selector(f'{row}[data-state="unack"]', timeout=20_000)
            page.click(f"{row} .a-ack")
            page.wait_for_selector('#ack-result[data-accepted="true"]', timeout=15_000)
            page.wait_for_selector(f'{row}[data-state="acked"]', timeout=15_000)
            # the acknowledge went to kiln/2 only (kiln/1 has no such active alarm to ack)
            assert "kiln/2/cmd/alarm/ack" not in procs[-2].output()
            assert "kiln/2/cmd/alarm/ack" in procs[-1].output()

            # to kiln/1 with the selector; zoomed out to 8 h, the trend reaches the historian's data
            page.select_option("#kiln-select", "kiln/1")
            page.wait_for_url(url + "kiln/1/")
            page.wait_for_selector(".chart .uplot", timeout=20_000)
            with page.expect_response(lambda r: "window=28800" in r.url, timeout=20_000) as resp:
                page.click('#window button[data-w="28800"]')
            series = resp.value.json()["series"]["thermal/slice/3/t1_hat"]
            assert series["historian"] >= 60 and min(series["t"]) == pytest.approx(old, abs=60)
            assert max(series["t"]) > time.time() - 60  # and the live part after it
            page.wait_for_timeout(1000)
            page.screenshot(path=str(tmp_path / "kiln1-8h.png"), full_page=True)
            if os.environ.get("KILND_SCREENSHOT_DIR"):
                for name in ("plant.png", "kiln1-8h.png"):
                    shutil.copyfile(tmp_path / name, Path(os.environ["KILND_SCREENSHOT_DIR"]) / name)
            assert not errors, errors
            browser.close()
    finally:
        if client is not None:
            client.close()
        for p in procs[::-1]:
            p.stop()
        pg.close()
