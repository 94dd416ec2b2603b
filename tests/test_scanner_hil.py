"""The shell scanner driver against the scanner emulator over a real OPC UA socket (asyncua on
both sides), and the sector variant from 4-20 mA loops on the emulated NI 9203 and T7, all
through the composite hardware the daemon uses (drivers.hardware.DeviceHardware)."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from conftest import wait_until

from drivers.hardware import DeviceHardware
from drivers.registry import HardwareBackend, driver_class
from kilnd.config import load_config
from kilnd.config.examples import example_path
from kilnd.config.scanner import ScannerOpcua, scanner_points
from kilnd.io.image import IOImage
from kilnd.signals.quality import Quality
from sim_hardware.bench import Bench, free_port, isolated_bench_config
from sim_hardware.emulators.faults import Faults
from sim_hardware.emulators.scanner_opcua import ScannerOpcuaEmulator
from sim_hardware.scanner_source import StandInScanner, sector_stats

pytestmark = [pytest.mark.hil, pytest.mark.slow]  # the protocol emulators, on real sockets; seconds each

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)
LAP_S = 0.25
TYRES = [[8.0, 9.5], [35.5, 37.0], [60.5, 62.0]]
SIGNAL = "shell/profile"


class Recorded(StandInScanner):
    """The stand-in, keeping every revolution it gave the server (to compare with what the
    driver delivers)."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.given: dict[int, np.ndarray] = {}

    def revolution(self, now):
        rev = super().revolution(now)
        if rev is not None:
            self.given[rev.counter] = rev.temperatures
        return rev


class Rig:
    """An emulator, a driver in its composite hardware, and the task's image."""

    def __init__(self, source: Recorded, faults: Faults, emu: ScannerOpcuaEmulator, dev: ScannerOpcua) -> None:
        self.source, self.faults, self.emu, self.dev = source, faults, emu, dev
        pts = scanner_points({"scanner": dev})
        self.hw = DeviceHardware(
            "thermal", pts, [], lambda n, i, o: driver_class("opcua")(n, dev, i, o), lambda n: (0.2, 1.0)
        )
        self.image = IOImage(pts, [])
        self.profile = self.image.profiles[SIGNAL]
        self.driver = self.hw.slots["scanner"].driver
        self.read_s: list[float] = []

    def read(self) -> tuple[float, int]:
        t0 = time.monotonic()
        self.hw.read(t0, 0.05, self.image)
        self.read_s.append(time.monotonic() - t0)
        return self.image.value[0], self.image.quality[0]

    def next_revolution(self, timeout: float = 10.0) -> int:
        """Read until a new revolution is in the image; its counter."""
        before = self.profile.revolution
        assert wait_until(lambda: self.read() and self.profile.revolution != before, timeout, poll=0.02), (
            self.hw.health(),
            self.driver.status,
        )
        return self.profile.revolution

    def set_fault(self, mode: str) -> None:
        """Set the emulator's fault mode and read until the image holds a revolution published
        under it. The revolution in flight when the mode changes may still carry the old mode;
        the one after it cannot."""
        self.faults.mode = mode
        published = self.emu.published
        assert wait_until(lambda: self.emu.published >= published + 2, 10.0, poll=0.01)
        counter = self.emu.counter
        assert wait_until(lambda: self.read() and self.profile.revolution >= counter, 10.0, poll=0.02), (
            self.hw.health(),
            self.driver.status,
        )


def _rig(port: int, **over) -> Rig:
    source = Recorded(n_points=500, lap_s=LAP_S)
    faults = Faults()
    emu = ScannerOpcuaEmulator(source, port=port, path="scanner", faults=faults, calibration=(70.0, 1.0, -1))
    emu.start()
    settings = {
        "model": "scanner-opcua",
        "transport": "opcua",
        "endpoint": emu.endpoint,
        "timeout_s": 0.5,
        "calibration": {"offset_m": 70.0, "direction": -1},
        "checks": {"blocked_m": TYRES, "max_dropout": 0.02, "hot_spot_c": 350.0},
    }
    settings.update(over)
    rig = Rig(source, faults, emu, ScannerOpcua.model_validate(settings))
    rig.hw.open()
    return rig


@pytest.fixture
def rig(free_tcp_port):
    r = _rig(free_tcp_port)
    yield r
    r.hw.close()
    r.emu.stop()


def test_each_revolution_fills_the_profile_in_kiln_metres(rig):
    first = rig.next_revolution()
    for _ in range(4):
        rev = rig.next_revolution()
        assert rev > first
        first = rev
        pos, vals, q = rig.profile.view()
        # the scanner counts from the burner end; the calibration gives metres from the inlet
        np.testing.assert_allclose(pos, rig.source.positions_m)
        truth = rig.source.given[rev]
        in_band = np.zeros(pos.size, bool)
        for a, b in TYRES:
            in_band |= (pos >= a) & (pos <= b)
        assert np.all(np.isnan(truth) <= in_band)  # the configured bands cover the tyres
        visible = ~in_band
        np.testing.assert_allclose(vals[visible], truth[visible])
        assert np.all(q[~visible] == BAD) and np.all(np.isnan(vals[~visible]))
        hot = vals >= 350.0
        assert hot.any() and np.all(q[hot] == UNCERTAIN) and np.all(q[visible & ~hot] == GOOD)
        value, quality = rig.read()
        assert value == rev and quality == GOOD  # hot spots are the points', not the profile's
    assert max(rig.read_s) < 0.5  # never the client's time: a copy of the newest revolution


def test_span_layout_spreads_the_points_from_start_to_end(free_tcp_port):
    r = _rig(
        free_tcp_port,
        nodes={  # as from TOML: start and end replace the default positions
            "start": "ShellScanner/Profile/ObservedStart",
            "end": "ShellScanner/Profile/ObservedEnd",
        },
    )
    try:
        r.next_revolution()
        pos = r.profile.view()[0]
        np.testing.assert_allclose(pos, r.source.positions_m, atol=1e-9)
    finally:
        r.hw.close()
        r.emu.stop()


def test_a_node_the_server_does_not_know_is_a_clear_open_failure(free_tcp_port):
    r = _rig(free_tcp_port, nodes={"temperatures": "ShellScanner/Profile/Average"})
    try:
        assert "node 'ShellScanner/Profile/Average': BadNodeIdUnknown" in r.hw.health()["scanner"]
        assert r.read()[1] == BAD
    finally:
        r.hw.close()
        r.emu.stop()


def test_a_stuck_image_is_bad_until_it_changes(rig):
    rig.next_revolution()
    rig.faults.mode = "stuck"
    rig.next_revolution()  # the first repeat may still be the last good image's successor
    rig.next_revolution()
    assert rig.read()[1] == BAD and np.all(rig.profile.view()[2] == BAD)
    assert "stuck" in rig.driver.status
    rig.faults.mode = "ok"
    rig.next_revolution()
    assert rig.read()[1] == GOOD


def test_missed_revolutions_make_that_revolution_uncertain(rig):
    rig.next_revolution()
    rig.faults.mode = "skip"
    a = rig.next_revolution()
    b = rig.next_revolution()
    assert b - a == 3 and rig.read()[1] == UNCERTAIN and "missed" in rig.driver.status
    rig.faults.mode = "ok"
    c = rig.next_revolution()
    c = rig.next_revolution() if c - b > 1 else c
    assert rig.read()[1] == GOOD


def test_dropouts_are_bad_points_and_an_uncertain_profile(rig):
    rig.next_revolution()
    blocked = rig.profile.view()[2] == BAD  # the tyre bands
    rig.set_fault("dust")
    q = rig.profile.view()[2]
    assert np.count_nonzero(q == BAD) > np.count_nonzero(blocked)  # runs beyond the tyres
    assert rig.read()[1] == UNCERTAIN and "dropouts" in rig.driver.status
    rig.set_fault("ok")
    assert np.count_nonzero(rig.profile.view()[2] == BAD) == np.count_nonzero(blocked)


def test_a_stalled_server_never_blocks_a_read_and_the_driver_recovers(rig):
    rig.next_revolution()
    rig.read_s.clear()
    rig.faults.mode = "silent"  # connections stay open, nothing is answered
    assert wait_until(lambda: rig.read()[1] == BAD, 10.0, poll=0.02), rig.hw.health()
    assert "no answer" in rig.hw.health()["scanner"]
    for _ in range(50):  # while it reconnects in the background
        rig.read()
        time.sleep(0.02)
    assert max(rig.read_s) < rig.dev.timeout_s
    rig.faults.mode = "ok"
    rev = rig.next_revolution(15.0)
    assert rig.hw.health()["scanner"] == "ok"
    # the revolutions it did not see during the stall are missed ones
    assert rig.read()[1] == UNCERTAIN and rig.image.value[0] == rev
    rig.next_revolution()
    assert rig.read()[1] == GOOD


def test_a_dead_server_is_bad_and_a_restarted_one_is_read_again(rig):
    rig.next_revolution()
    rig.read_s.clear()
    rig.emu.stop()
    assert wait_until(lambda: rig.read()[1] == BAD, 10.0, poll=0.02)
    for _ in range(30):
        rig.read()
        time.sleep(0.02)
    assert max(rig.read_s) < rig.dev.timeout_s
    rig.emu.start()
    rig.next_revolution(15.0)
    assert rig.hw.health()["scanner"] == "ok" and rig.read()[1] in (GOOD, UNCERTAIN)


def test_no_revolution_for_max_lap_s_is_bad(free_tcp_port):
    r = _rig(free_tcp_port, checks={"blocked_m": TYRES, "max_lap_s": 0.8})
    try:
        r.next_revolution()
        assert r.read()[1] == GOOD
        r.source.set_lap(60.0)  # the kiln nearly stopped: no revolution for a minute
        assert wait_until(lambda: r.read()[1] == BAD, 5.0, poll=0.05)
        assert r.hw.health()["scanner"] == "ok"  # the link is fine: it is the data that is old
    finally:
        r.hw.close()
        r.emu.stop()


# ---------------------------------------------------------------------------------------------
# the bench: both views of one scanner, 4-20 mA sectors on the NI 9203 and the T7
# ---------------------------------------------------------------------------------------------
@pytest.fixture
def bench(tmp_path, key_prefix):
    path = isolated_bench_config(tmp_path, key_prefix, free_port(), base=example_path("scanner-bench"))
    cfg = load_config(path)
    b = Bench(cfg)
    b.scanner.set_lap(0.3)
    b.start()
    yield cfg, b
    b.stop()


def test_sector_outputs_become_a_coarse_profile_at_the_sector_centres(bench):
    cfg, b = bench
    dev = cfg.devices["scanner_sectors"]
    pts = [p for p in scanner_points(cfg.devices) if p.device != "scanner"]  # the sector view only
    hw = HardwareBackend(cfg).hardware("thermal", pts, [])
    image = IOImage(pts, [])
    prof = image.profiles["shell/sectors"]
    hw.open()
    try:

        def read():
            hw.read(time.monotonic(), 0.1, image)
            return prof.revolution

        assert wait_until(lambda: read() >= 2, 20.0, poll=0.05), hw.health()
        pos, vals, q = prof.view()
        np.testing.assert_allclose(pos, [8.75, 26.25, 43.75, 61.25])
        rev = b.scanner.revolution(time.monotonic())
        want = sector_stats(rev, [(s.start_m, s.end_m) for s in dev.sectors])[:, 0]
        # the loops read at most a revolution late, within the NI 9203's resolution and noise
        assert np.all(np.abs(vals - want) < 3.0), (vals, want)
        assert np.all(q == GOOD) and image.quality[image.index("shell/sectors")] == GOOD
        seen = prof.revolution
        assert wait_until(lambda: read() > seen, 5.0, poll=0.05)  # each revolution changes the means

        # a broken loop (0 mA, NE 43 failure) makes its sector BAD, the profile stays usable
        b.control("sensor ni ai5 open")
        assert wait_until(lambda: read() and prof.view()[2][1] == BAD, 5.0, poll=0.05)
        assert math.isnan(prof.view()[1][1]) and image.quality[image.index("shell/sectors")] == UNCERTAIN
        b.control("sensor ni ai5 clear")
        assert wait_until(lambda: read() and prof.view()[2][1] == GOOD, 5.0, poll=0.05)

        # a sector max on the T7 at the hot-spot limit marks its sector UNCERTAIN
        b.control("sensor t7 AIN3 current 19.0")  # 19 mA on a 0-600 degC span: 562 degC
        assert wait_until(lambda: read() and prof.view()[2][3] == UNCERTAIN, 5.0, poll=0.05), prof.view()
        b.control("sensor t7 AIN3 clear")
    finally:
        hw.close()


def test_the_bench_serves_the_scanner_over_opcua(bench):
    cfg, b = bench
    pts = [p for p in scanner_points(cfg.devices) if p.device == "scanner"]
    hw = HardwareBackend(cfg).hardware("thermal", pts, [])
    image = IOImage(pts, [])
    prof = image.profiles[SIGNAL]
    hw.open()
    try:
        assert wait_until(lambda: hw.read(time.monotonic(), 0.1, image) or prof.revolution >= 2, 20.0, poll=0.05)
        pos, vals, q = prof.view()
        assert pos.size == 1000 and pos[0] == 0.0 and pos[-1] == 70.0
        assert 150.0 < np.nanmin(vals) and np.nanmax(vals) < 400.0
        assert "stuck" in b.control("fault scanner stuck")
        assert wait_until(lambda: hw.read(time.monotonic(), 0.1, image) or image.quality[0] == BAD, 10.0, poll=0.05)
        assert b.control("lap scanner 0.01").startswith("error")  # below 50 ms is refused
    finally:
        hw.close()
