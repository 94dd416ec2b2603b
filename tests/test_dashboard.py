"""`kilnd dashboard`: the server against real Zenoh sessions and real sockets, and the page in a
real browser (Chromium through Playwright) against a real `kilnd run`.

The browser test needs Debian's `chromium` (apt) and `playwright` (pip, the `test` extra; no
`playwright install`). Either missing is a failure, not a skip. KILND_CHROMIUM overrides the
browser's path; KILND_SCREENSHOT=PATH also saves the screenshot there (docs/dashboard.png).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
from conftest import wait_until
from daemon_process import (
    Collector,
    Proc,
    daemon_config,
    run_kilnd,
    start_daemon,
    stop_daemon,
    subscriber_session,
)

CHROMIUM = os.environ.get("KILND_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


# ---------------------------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------------------------
def _http(url: str, body: bytes | None = None, headers: dict | None = None) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=body, headers=headers or {}, method="POST" if body is not None else "GET")
    try:
        with urllib.request.urlopen(req, timeout=15) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


class SSEReader:
    """A browser stand-in on a raw socket: reads /events and keeps every message."""

    def __init__(self, host: str, port: int, rcvbuf: int | None = None, read: bool = True) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if rcvbuf is not None:  # before connect, so the TCP window stays that small
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        self.sock.connect((host, port))
        self.sock.sendall(f"GET /events HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        self.messages: list[tuple[float, dict]] = []
        self.lock = threading.Lock()
        self._stop = False
        if read:
            threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        buf = b""
        self.sock.settimeout(0.5)
        while not self._stop:
            try:
                chunk = self.sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            while b"\n\n" in buf:
                block, buf = buf.split(b"\n\n", 1)
                for line in block.split(b"\n"):
                    if line.startswith(b"data: "):
                        with self.lock:
                            self.messages.append((time.monotonic(), json.loads(line[6:])))

    def latest(self, key: str):
        with self.lock:
            for _, m in reversed(self.messages):
                if key in m.get("signals", {}):
                    return m["signals"][key]["v"]
        return None

    def close(self) -> None:
        self._stop = True
        self.sock.close()


@pytest.fixture
def dashboard_on(zenoh_pair, key_prefix):
    """factory(**kw) -> a Dashboard in this process on a free port, its session connected to
    the zenoh_pair's publishing session; everything closed after the test."""
    from kilnd.apps.dashboard.server import Dashboard
    from kilnd.apps.dashboard.state import DashboardState

    server, client, _ = zenoh_pair
    made = []

    def make(state: DashboardState | None = None, **kw) -> Dashboard:
        d = Dashboard(client, state or DashboardState(key_prefix), ("127.0.0.1", 0), **kw)
        d.start()
        d.serve_in_thread()
        made.append(d)
        return d

    yield make, server
    for d in made:
        d.close()


# ---------------------------------------------------------------------------------------------
# server: fan-out, slow browsers, history, the ack endpoint's guards, the command line
# ---------------------------------------------------------------------------------------------
def test_a_stalled_browser_never_blocks_the_bus_or_other_browsers(dashboard_on, key_prefix):
    make, pub_session = dashboard_on
    dash = make(send_timeout_s=6.0)
    host, port = dash.http.server_address[:2]
    keys = [f"{key_prefix}/load/{i}" for i in range(200)]
    pubs = [pub_session.declare_publisher(k) for k in keys]
    counter = {"n": 0}
    stop = threading.Event()

    def publish() -> None:  # 200 signals at 10 Hz: ~25 kB per 0.25 s update
        while not stop.is_set():
            counter["n"] += 1
            ts = time.time()
            for p in pubs:
                p.put(json.dumps({"value": float(counter["n"]), "unit": "", "quality": "good", "ts": ts}))
            time.sleep(0.1)

    live = SSEReader(host, port)
    stalled = SSEReader(host, port, rcvbuf=2048, read=False)  # connected, never reads
    threading.Thread(target=publish, daemon=True).start()
    try:
        # the stalled browser's queue overflows (and is reset to a resync), it stays bounded
        def stalled_stats():
            return [c for c in dash.hub.stats() if c["peer"] == "127.0.0.1" and c["overflows"] > 0]

        assert wait_until(stalled_stats, 40.0), dash.hub.stats()
        assert all(c["queued"] <= dash.hub.queue_len for c in dash.hub.stats())
        # meanwhile the other browser keeps getting the bus's current values
        for _ in range(3):
            target = counter["n"]
            assert wait_until(lambda: (live.latest(f"load/{7}") or 0) >= target, 10.0), (target, live.latest("load/7"))
        # and the stuck one is dropped by its send timeout, not kept forever
        assert wait_until(lambda: len(dash.hub.stats()) == 1, 40.0), dash.hub.stats()
        target = counter["n"]
        assert wait_until(lambda: (live.latest("load/7") or 0) >= target, 10.0)
        assert dash.bridge.dropped == 0
    finally:
        stop.set()
        live.close()
        stalled.close()


def test_history_preloads_bounded_decimated_trends(tmp_path, dashboard_on, key_prefix):
    from kilnd.apps.dashboard.history import load_history
    from kilnd.apps.dashboard.state import DashboardState
    from kilnd.tools.csv_format import write_history

    # 3 hours of a 1 Hz ramp (1 degC per s) and 5 minutes of a 20 Hz drive signal
    t_end = time.time() - 60.0
    ramp = [(t_end - 3 * 3600 + i, float(i), "good") for i in range(3 * 3600 + 1)]
    speed = [(t_end - 300 + i / 20, 1.9, "good" if i % 100 else "uncertain") for i in range(300 * 20)]
    path = tmp_path / "rec.csv"
    write_history(path, {"thermal/slice/1/t1_hat": ramp, "drive/speed": speed})
    state = DashboardState(key_prefix)
    loaded = load_history(state, [str(path)])
    assert loaded[0]["signals"] == 2 and loaded[0]["rows"] > 3 * 3600
    make, _ = dashboard_on
    dash = make(state)
    base = dash.url

    status, snap = _http(base + "api/snapshot")
    assert status == 200
    s = snap["signals"]["thermal/slice/1/t1_hat"]
    assert s["h"] is True and s["u"] == "degC" and s["v"] == pytest.approx(3 * 3600)
    assert snap["history"][0]["path"] == "rec.csv"

    # 10 minutes: the fine tier, 1 Hz data at its own times
    status, tr = _http(base + "api/trend?key=thermal/slice/1/t1_hat&key=drive/speed&window=600")
    assert status == 200
    fine = tr["series"]["thermal/slice/1/t1_hat"]
    assert fine["step"] == 0.25 and 590 <= len(fine["t"]) <= 601
    assert fine["v"][-1] == pytest.approx(3 * 3600)
    d = tr["series"]["drive/speed"]  # 20 Hz decimated to 4 points a second, worst quality kept
    assert d["step"] == 0.25 and 1150 <= len(d["t"]) <= 1201 and 1 in d["q"]
    # 2 hours: the coarse tier, 5 s means of the ramp; nothing older than the tier holds
    status, tr = _http(base + "api/trend?key=thermal/slice/1/t1_hat&window=7200")
    coarse = tr["series"]["thermal/slice/1/t1_hat"]
    assert coarse["step"] == 5.0 and 1400 <= len(coarse["t"]) <= 1441
    t0 = t_end - 3 * 3600
    for t, v in zip(coarse["t"][:-1], coarse["v"][:-1]):
        assert v == pytest.approx(t - t0, abs=0.01)  # a bucket's mean value at its mean time
    assert coarse["t"][0] >= t_end - 7200 - 5
    status, tr = _http(base + "api/trend?key=thermal/slice/1/t1_hat&window=86400")
    assert len(tr["series"]["thermal/slice/1/t1_hat"]["t"]) <= 1441  # bounded: 2 h at 5 s
    # bad requests are refused with a reason
    assert _http(base + "api/trend?window=60")[0] == 400
    status, err = _http(base + "api/trend?key=a&window=-1")
    assert status == 400 and "window" in err["error"]


def test_the_ack_endpoint_forwards_only_same_origin_json(dashboard_on, key_prefix):
    make, pub_session = dashboard_on
    dash = make()
    base = dash.url
    seen = []

    def answer(query) -> None:  # stands in for the daemon's command queryable
        body = json.loads(query.payload.to_bytes())
        seen.append(body)
        query.reply(query.key_expr, json.dumps({"id": body["id"], "accepted": True, "reason": "queued"}))

    qable = pub_session.declare_queryable(f"{key_prefix}/cmd/alarm/ack", answer)
    try:
        js = {"Content-Type": "application/json"}
        # The queryable takes a moment to reach the dashboard's session: ask until it answers.
        deadline = time.monotonic() + 15.0
        while True:
            status, r = _http(base + "api/ack", b'{"alarm": "bzt_high"}', js)
            if status == 200 or time.monotonic() > deadline:
                break
        assert status == 200 and r["ok"] and r["reply"]["accepted"] is True, r
        assert seen[-1] == {"id": r["id"], "alarm": "bzt_high"}
        n0 = len(seen)
        host = base.split("/")[2]
        status, r = _http(base + "api/ack", b'{"alarm": "all"}', {**js, "Origin": f"http://{host}"})
        assert status == 200 and seen[-1]["alarm"] == "all"
        # what a cross-site page could send is refused before the bus sees it
        assert _http(base + "api/ack", b'{"alarm": "x"}', {**js, "Origin": "http://evil.example"})[0] == 403
        assert _http(base + "api/ack", b'{"alarm": "x"}', {"Content-Type": "text/plain"})[0] == 415
        # a DNS-rebinding page is same-origin to itself, but not localhost
        rebound = {
            **js,
            "Host": f"evil.example:{host.split(':')[1]}",
            "Origin": f"http://evil.example:{host.split(':')[1]}",
        }
        status, r = _http(base + "api/ack", b'{"alarm": "x"}', rebound)
        assert status == 403 and "Host" in r["error"]
        assert _http(base + "api/snapshot", headers={"Host": "evil.example"})[0] == 403
        assert _http(base + "api/ack", b'{"alarm": ', js)[0] == 400
        status, r = _http(base + "api/ack", b'{"name": "x"}', js)
        assert status == 400 and "alarm" in r["error"]
        assert len(seen) == n0 + 1  # only the same-origin "all" reached the bus
    finally:
        qable.undeclare()
    # nobody answers: a clear error, not a hang
    dash.bridge.ack_timeout_s = 1.0
    status, r = _http(base + "api/ack", b'{"alarm": "bzt_high"}', {"Content-Type": "application/json"})
    assert status == 504 and "no reply" in r["error"]
    ro = make(read_only=True)
    status, r = _http(ro.url + "api/ack", b'{"alarm": "bzt_high"}', {"Content-Type": "application/json"})
    assert status == 403 and "read-only" in r["error"]


def _cli(*args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return run_kilnd("dashboard", *args, timeout=timeout)


@pytest.mark.integration
def test_user_mistakes_are_clear_errors(tmp_path):
    r = _cli("--history", str(tmp_path / "missing.csv"), "--connect", "tcp/127.0.0.1:9")
    assert r.returncode == 2 and "missing.csv: cannot open" in r.stderr and "Traceback" not in r.stderr
    r = _cli("--listen", "localhost")
    assert r.returncode == 2 and "HOST:PORT" in r.stderr
    r = _cli("--connect", "tcp/nowhere")
    assert r.returncode == 2 and "--connect" in r.stderr and "host:port" in r.stderr
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        r = _cli("--listen", f"127.0.0.1:{port}", "--connect", "tcp/127.0.0.1:9")
    assert r.returncode == 2 and f"cannot listen on 127.0.0.1:{port}" in r.stderr, r.stderr


# ---------------------------------------------------------------------------------------------
# the page, in Chromium, against a real daemon
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def alarm_daemon(tmp_path, key_prefix, zenoh_endpoint):
    """`kilnd run` on the lab kiln with the burning-zone alarm set below the kiln's ~1240 degC,
    so that `bzt_high` is active (unacknowledged) from the first thermal cycles."""
    cfg = daemon_config(tmp_path, key_prefix, zenoh_endpoint)
    cfg.write_text(cfg.read_text() + "\n[alarms]\nbzt_high = { limit = 1000.0, deadband = 10.0, delay_s = 0.0 }\n")
    proc = start_daemon(cfg, 180)
    yield proc, key_prefix, zenoh_endpoint
    stop_daemon(proc)


def _browser():
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.fail(
            "playwright is not installed: `pip install -e '.[test]'` (or `pip install playwright`); "
            "the browser itself is Debian's chromium, not `playwright install`"
        )
    if not (Path(CHROMIUM).exists() or shutil.which(CHROMIUM)):
        pytest.fail(f"no Chromium at {CHROMIUM}: `apt-get install chromium` (or set KILND_CHROMIUM)")
    return sync_playwright


@pytest.mark.browser
@pytest.mark.slow
def test_dashboard_in_a_browser(alarm_daemon, tmp_path):
    sync_playwright = _browser()
    proc, prefix, endpoint = alarm_daemon
    from kilnd.tools.csv_format import write_history

    # An hour-old recording preloads the trends (`kilnd record` output format).
    t_rec = time.time() - 3600
    write_history(
        tmp_path / "earlier.csv", {"thermal/slice/1/t1_hat": [(t_rec + i, 900.0 + i, "good") for i in range(600)]}
    )

    got = Collector()
    bus = subscriber_session(endpoint)
    dash = Proc(
        [
            sys.executable,
            "-m",
            "kilnd.cli",
            "dashboard",
            "--listen",
            "127.0.0.1:0",
            "--connect",
            endpoint,
            "--prefix",
            prefix,
            "--history",
            str(tmp_path / "earlier.csv"),
        ]
    )
    try:
        bus.declare_subscriber(f"{prefix}/**", got)
        assert wait_until(lambda: re.search(r"http://127\.0\.0\.1:\d+/", dash.text()), 30.0), dash.text()
        url = re.search(r"http://127\.0\.0\.1:\d+/", dash.text()).group()
        t1_key = f"{prefix}/thermal/slice/1/t1_hat"
        alarm_key = f"{prefix}/alarms/bzt_high"
        assert wait_until(lambda: t1_key in got.keys(), 60.0), proc.poll()
        assert wait_until(lambda: alarm_key in got.keys() and got.last(alarm_key)["state"] == "unack", 30.0)

        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
            page = browser.new_page(viewport={"width": 1600, "height": 1000})
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)

            def text(sel: str) -> str:
                loc = page.locator(sel)
                return loc.first.inner_text() if loc.count() else ""

            # the kiln strip: every slice, T-hat-1 values that move with the bus
            page.wait_for_selector('.slice[data-slice="10"] .s-t1 .val', timeout=30_000)
            cell = '.slice[data-slice="1"] .s-t1 .val'
            assert wait_until(lambda: re.fullmatch(r"\d+\.\d", text(cell)), 30.0), text(cell)
            first = {n: text(f'.slice[data-slice="{n}"] .s-t1 .val') for n in range(1, 11)}
            assert wait_until(
                lambda: any(text(f'.slice[data-slice="{n}"] .s-t1 .val') != v for n, v in first.items()), 30.0
            )
            # what the page shows is what the bus says (within a sample or two)
            assert wait_until(lambda: text(cell) == f"{got.last(t1_key)['value']:.1f}", 10.0), (
                text(cell),
                got.last(t1_key),
            )

            # quality badges: the slice's and the table's, as the bus has them
            def badge(sel: str) -> str | None:
                loc = page.locator(sel)
                return loc.first.get_attribute("data-quality") if loc.count() else None

            assert wait_until(
                lambda: badge('.slice[data-slice="1"] .s-head .qbadge') == got.last(t1_key)["quality"], 10.0
            )
            assert got.last(t1_key)["quality"] == "uncertain"  # settling (thermal.settle_s)
            t2 = f"{prefix}/thermal/slice/1/t2"
            assert badge('tr[data-key="thermal/slice/1/t2"] .qbadge') == got.last(t2)["quality"] == "good"
            assert page.locator(".sigtable .qbadge[data-quality]").count() >= 100

            # drive, loop health
            assert "rpm" in text('.tile[data-key="drive/speed"] .t-val')
            page.wait_for_selector('th[data-task="drive"]', timeout=15_000)
            for task in ("drive", "thermal"):
                cycles = text(f'td[data-task="{task}"][data-metric="cycles"]')
                assert cycles.isdigit() and int(cycles) > 0, (task, cycles)
            # mean / p99 / max, the p99 from the loop statistics' histograms
            lat = text('td[data-task="drive"][data-metric="latency"]')
            assert lat.count(" / ") == 2 and "—" not in lat and "µs" in lat, lat

            # trends: five uPlot charts; the preloaded hour-old samples are served as well
            assert wait_until(lambda: page.locator(".chart .uplot").count() == 5, 20.0)
            trend = json.loads(
                urllib.request.urlopen(url + "api/trend?key=thermal/slice/1/t1_hat&window=7200", timeout=10).read()
            )["series"]["thermal/slice/1/t1_hat"]
            assert min(trend["t"]) < t_rec + 600 and max(trend["t"]) > time.time() - 60
            assert "earlier.csv" in text("#history")

            # the alarm: unacknowledged, acknowledged from the page, its state follows
            row = '.alarm[data-alarm="bzt_high"]'
            page.wait_for_selector(f'{row}[data-state="unack"]', timeout=20_000)
            page.click(f"{row} .a-ack")
            page.wait_for_selector('#ack-result[data-accepted="true"]', timeout=15_000)
            assert "bzt_high: accepted" in text("#ack-result")
            page.wait_for_selector(f'{row}[data-state="acked"]', timeout=15_000)
            assert got.last(alarm_key)["state"] == "acked"
            assert text(f"{row} .a-state") == "ACKED"

            # a picture for people (and for the README with KILND_SCREENSHOT=docs/dashboard.png)
            wait_until(
                lambda: (
                    len(
                        json.loads(
                            urllib.request.urlopen(url + "api/trend?key=drive/speed&window=60", timeout=10).read()
                        )["series"]["drive/speed"]["t"]
                    )
                    >= 120
                ),
                60.0,
            )
            page.wait_for_timeout(1000)
            shot = tmp_path / "dashboard.png"
            page.screenshot(path=str(shot), full_page=True)
            assert shot.stat().st_size > 50_000
            if os.environ.get("KILND_SCREENSHOT"):
                dest = Path(os.environ["KILND_SCREENSHOT"])
                dest.parent.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(shot, dest)
            assert not errors, errors
            browser.close()
        assert proc.poll() is None, proc.stdout.read()
        out = dash.text()
    finally:
        bus.close()
        rc = dash.stop()
    assert rc == 0, dash.text()
    assert "ack bzt_high id=dash-" in out and "accepted" in out  # every forwarded command is logged
