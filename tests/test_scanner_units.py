"""Shell scanners without a wire: the config models, the revolution checks (calibration,
blocked bands, hot spots, dropouts, missed revolutions, a stuck image), the handover between the
client thread and the loop, and the sector driver on a hand-filled process image."""

from __future__ import annotations

import math
import threading
import time
import tomllib

import numpy as np
import pytest

from drivers.scanner.handover import Handover
from drivers.scanner.quality import RevolutionChecks, describe
from drivers.scanner.sectors import ScannerSectorsDriver
from kilnd.config import ConfigError, parse_config
from kilnd.config.examples import example_path
from kilnd.config.scanner import AxialCalibration, ScannerChecks, ScannerOpcua, ScannerSectors, scanner_points
from kilnd.io.image import IOImage
from kilnd.signals.profiles import AxialProfile
from kilnd.signals.quality import Quality

GOOD, UNCERTAIN, BAD = int(Quality.GOOD), int(Quality.UNCERTAIN), int(Quality.BAD)


def _errors(devices: dict) -> list[str]:
    data = tomllib.loads(example_path("lab-kiln").read_text())
    data["devices"].update(devices)
    with pytest.raises(ConfigError) as e:
        parse_config(data)
    return e.value.errors


# -- config ----------------------------------------------------------------------------------
def test_the_scanner_bench_config_gives_both_views_of_one_scanner():
    from kilnd.config import load_config

    cfg = load_config(example_path("scanner-bench"))
    pts = scanner_points(cfg.devices)
    kinds = {p.signal: (p.kind, p.device, p.channel) for p in pts}
    assert kinds["shell/profile"] == ("shell_profile", "scanner", "profile")
    assert kinds["shell/sectors"] == ("shell_profile", "scanner_sectors", "sectors")
    assert kinds["shell/sector/1/mean"] == ("current_4_20", "ni", "ai4")
    assert kinds["shell/sector/4/max"] == ("current_4_20", "t7", "AIN3")
    assert next(p for p in pts if p.signal == "shell/sector/4/max").params["shunt_ohm"] == 249.0
    # the sector loops are listed before the profile they make (their devices read first)
    order = [p.signal for p in pts]
    assert order.index("shell/sector/1/mean") < order.index("shell/sectors")


@pytest.mark.parametrize(
    "device, want",
    [
        ({"model": "scanner-opcua", "transport": "opcua"}, "needs 'endpoint'"),
        (
            {
                "model": "scanner-opcua",
                "endpoint": "opc.tcp://h:1",
                "nodes": {"positions": "p", "start": "a", "end": "b"},
            },
            "not both",
        ),
        ({"model": "scanner-opcua", "nodes": {"positions": None, "start": "a"}}, "both 'start' and 'end'"),
        ({"model": "scanner-opcua", "checks": {"blocked_m": [[9.0, 8.0]]}}, "end > start"),
        ({"model": "scanner-opcua", "calibration": {"direction": 2}}, "calibration.direction"),
        ({"model": "scanner-opcua", "endpoint_url": "x"}, "endpoint_url: unknown key"),
        ({"model": "scanner-optics"}, "'scanner-optics' is not a known model"),
    ],
)
def test_scanner_config_mistakes_are_clear(device, want):
    errs = _errors({"sc": device})
    assert any(want in e and e.startswith("devices.sc") for e in errs), errs


def test_optional_nodes_can_be_left_out_from_toml():
    dev = ScannerOpcua.model_validate(
        tomllib.loads('model = "scanner-opcua"\n[nodes]\nstart = "S"\nend = "E"\nvalid = ""\nend_time = ""\n')
    )
    n = dev.nodes
    assert (n.positions, n.start, n.end, n.valid, n.end_time) == (None, "S", "E", None, None)


def _sector(a, b, ch, device="ni"):
    return {
        "start_m": a,
        "end_m": b,
        "mean": {"device": device, "channel": ch, "span": {"low": 0, "high": 600, "unit": "degC"}},
    }


def test_sector_config_checks_order_devices_and_channels():
    errs = _errors({"sec": {"model": "scanner-sectors", "sectors": [_sector(0, 20, "ai4"), _sector(10, 30, "ai5")]}})
    assert any("must not overlap" in e for e in errs), errs
    errs = _errors({"sec": {"model": "scanner-sectors", "sectors": [_sector(0, 20, "ai4"), _sector(20, 30, "ai0")]}})
    assert any("devices.sec.sectors[1].mean.channel: ni:ai0 is already used" in e for e in errs), errs
    errs = _errors(
        {
            "mfc": {"model": "mfc-serial"},
            "sec": {"model": "scanner-sectors", "sectors": [_sector(0, 20, "x", device="mfc")]},
        }
    )
    assert any("sector loops are read on an ni-9203 or a labjack-t7" in e for e in errs), errs
    errs = _errors({"sec": {"model": "scanner-sectors", "sectors": [_sector(0, 20, "ai4", device="nowhere")]}})
    assert any("unknown device 'nowhere'" in e for e in errs), errs
    two = {"model": "scanner-sectors", "sectors": [_sector(0, 20, "ai4")]}
    errs = _errors({"a": two, "b": {**two, "sectors": [_sector(0, 20, "ai5")]}})
    assert any("'shell/profile' is already the profile of devices.a" in e for e in errs), errs


# -- the revolution checks -------------------------------------------------------------------
def _checks(**kw) -> tuple[RevolutionChecks, AxialProfile]:
    cal = kw.pop("calibration", AxialCalibration())
    return RevolutionChecks(ScannerChecks(**kw), cal, 64), AxialProfile(64)


def _noise(n=20, seed=0):
    return 250.0 + np.random.default_rng(seed).normal(0.0, 1.0, n)


def test_calibration_turns_scanner_positions_into_increasing_kiln_metres():
    rc, out = _checks(calibration=AxialCalibration(offset_m=70.0, scale=0.5, direction=-1))
    s = np.arange(10.0) * 10.0  # scanner units from the burner end
    t = np.arange(10.0) + 200.0
    rc.assess(s, t, None, 1, 0.0, out)
    pos, vals, _ = out.view()
    np.testing.assert_allclose(pos, 70.0 - 0.5 * s[::-1])
    np.testing.assert_allclose(vals, t[::-1])  # the temperatures follow their points


def test_blocked_bands_and_invalid_readings_are_bad_points_but_only_dropouts_count():
    rc, out = _checks(blocked_m=[(4.0, 6.0)], valid_range_c=(0.0, 900.0), max_dropout=0.1)
    z = np.arange(20.0)
    t = _noise()
    t[4:7] = np.nan  # the tyre: hidden by design
    a = rc.assess(z, t, None, 1, 0.0, out)
    q = out.view()[2]
    assert np.all(q[4:7] == BAD) and a.quality == GOOD and a.dropout_share == 0.0
    t2 = _noise(seed=1)
    t2[10] = -9999.0  # a scanner's 'no reading'
    valid = np.ones(20, bool)
    valid[15:17] = False  # flagged invalid by the scanner
    a = rc.assess(z, t2, valid, 2, 0.0, out)
    q = out.view()[2]
    assert q[10] == BAD and np.all(q[15:17] == BAD) and math.isnan(out.view()[1][10])
    assert a.dropout_runs == 2 and a.dropout_share == pytest.approx(3 / 17)
    assert a.quality == UNCERTAIN and "dropouts" in a.reason and "dropouts 18%" in describe(a)
    a = rc.assess(z, np.full(20, np.nan), None, 3, 0.0, out)
    assert a.quality == BAD and a.reason.startswith("no valid point")


def test_hot_spots_are_uncertain_points_with_their_extent():
    rc, out = _checks(hot_spot_c=400.0)
    t = _noise()
    t[8:11] = [420.0, 450.0, 410.0]
    a = rc.assess(np.arange(20.0), t, None, 1, 0.0, out)
    q = out.view()[2]
    assert np.all(q[8:11] == UNCERTAIN) and np.count_nonzero(q == GOOD) == 17
    assert a.quality == GOOD and a.hot_spots == [(8.0, 10.0, 450.0)]


def test_counter_jumps_are_missed_revolutions_and_a_restart_is_not():
    rc, out = _checks()
    z = np.arange(20.0)
    assert rc.assess(z, _noise(seed=1), None, 10, 0.0, out).quality == GOOD
    a = rc.assess(z, _noise(seed=2), None, 13, 0.0, out)
    assert a.quality == UNCERTAIN and a.missed == 2 and "2 revolution(s) missed" in a.reason
    assert rc.assess(z, _noise(seed=3), None, 14, 0.0, out).quality == GOOD
    assert rc.assess(z, _noise(seed=4), None, 0, 0.0, out).quality == GOOD  # the scanner restarted
    a = rc.assess(z, _noise(seed=5), None, 2**32 - 1, 0.0, out)  # went back: a restart, not 4e9 missed
    assert a.missed == 2
    assert rc.assess(z, _noise(seed=6), None, 1, 0.0, out).missed == 3  # wrapped: 0 was missed


def test_the_same_image_again_is_a_stuck_scanner_whatever_the_counter_says():
    rc, out = _checks(stuck_revolutions=2)
    z, t = np.arange(20.0), _noise()
    t[3] = np.nan
    assert rc.assess(z, t, None, 1, 0.0, out).quality == GOOD
    a = rc.assess(z, t.copy(), None, 2, 0.0, out)
    assert a.quality == BAD and a.stuck and np.all(out.view()[2] == BAD)
    assert rc.assess(z, t + 1e-9, None, 3, 0.0, out).quality == GOOD  # any change is a live image


def test_a_revolution_that_cannot_be_placed_is_empty_and_bad():
    rc, out = _checks()
    a = rc.assess(np.array([0.0, 1.0, 1.0]), np.ones(3), None, 1, 5.0, out)
    assert a.quality == BAD and "not distinct" in a.reason and out.n == 0 and out.revolution == 1
    a = rc.assess(np.arange(3.0), np.ones(4), None, 2, 5.0, out)
    assert a.quality == BAD and "4 temperatures for 3 positions" in a.reason
    a = rc.assess(np.arange(65.0), np.ones(65), None, 3, 5.0, out)
    assert "capacity 64" in a.reason


# -- the handover ----------------------------------------------------------------------------
def test_the_handover_gives_the_newest_whole_revolution_and_never_a_torn_one():
    h = Handover(lambda: [0, 0])
    assert h.take() is None
    stop = threading.Event()

    def writer():
        k = 0
        while not stop.is_set():
            k += 1
            slot = h.back
            slot[0] = k
            slot[1] = k  # a reader seeing [k, j] with j != k would have a torn revolution
            h.publish()
            time.sleep(0)  # let the reader run

    th = threading.Thread(target=writer)
    th.start()
    seen = []
    try:
        while len(seen) < 50:
            s = h.take()
            if s is not None:
                assert s[0] == s[1]
                seen.append(s[0])
    finally:
        stop.set()
        th.join()
    assert seen == sorted(seen) and len(set(seen)) == len(seen)  # newer each time, never twice
    h.back[:] = [-1, -1]
    h.publish()
    assert h.take() == [-1, -1] and h.take() is None and h.front == [-1, -1]


# -- the sector driver -----------------------------------------------------------------------
def _sector_image(hot_spot_c=400.0, max_lap_s=120.0, **clocks):
    dev = ScannerSectors.model_validate(
        {
            "model": "scanner-sectors",
            "sectors": [
                _sector(0, 10, "ai4"),
                _sector(10, 30, "ai5"),
                {**_sector(30, 40, "ai6"), "max": _sector(0, 1, "ai7")["mean"]},
            ],
            "checks": {"hot_spot_c": hot_spot_c, "max_lap_s": max_lap_s, "max_dropout": 0.2},
        }
    )
    pts = scanner_points({"sc": dev})
    image = IOImage(pts, [])
    drv = ScannerSectorsDriver("sc", dev, [p for p in pts if p.device == "sc"], [], **clocks)
    drv.bind_image(image)
    return drv, image


def _loops(image, m1, m2, m3, mx3, q=(GOOD, GOOD, GOOD, GOOD)):
    for (sig, v), qq in zip(
        [
            ("shell/sector/1/mean", m1),
            ("shell/sector/2/mean", m2),
            ("shell/sector/3/mean", m3),
            ("shell/sector/3/max", mx3),
        ],
        q,
    ):
        i = image.index(sig)
        image.value[i], image.quality[i] = v, qq


def test_sector_means_become_a_profile_at_the_centres_on_each_change():
    drv, image = _sector_image()
    values, quality = [0.0], [0]
    prof = image.profiles["shell/profile"]
    _loops(image, 210.0, 250.0, 300.0, 320.0)
    drv.read(values, quality)
    pos, vals, q = prof.view()
    assert list(pos) == [5.0, 20.0, 35.0] and list(vals) == [210.0, 250.0, 300.0] and list(q) == [GOOD] * 3
    assert values == [1.0] and quality == [GOOD]
    _loops(image, 210.05, 250.0, 300.1, 320.0)  # loop noise, below change_c: the same revolution
    drv.read(values, quality)
    assert values == [1.0] and prof.revolution == 1
    _loops(image, 211.0, 250.0, 300.0, 420.0)  # the next revolution, with a hot spot in sector 3
    drv.read(values, quality)
    assert values == [2.0] and list(prof.view()[2]) == [GOOD, GOOD, UNCERTAIN] and quality == [GOOD]
    _loops(image, 211.0, 250.0, 300.0, 420.0, q=(GOOD, BAD, GOOD, GOOD))  # a failed loop
    drv.read(values, quality)
    assert values == [3.0] and math.isnan(prof.view()[1][1]) and quality == [UNCERTAIN]
    _loops(image, 211.0, 250.0, 300.0, 420.0, q=(BAD, BAD, BAD, GOOD))
    drv.read(values, quality)
    assert quality == [BAD]


def test_sector_outputs_that_stop_changing_are_bad():
    now = [1000.0]
    drv, image = _sector_image(max_lap_s=60.0, clock=lambda: now[0], wall=lambda: 1.7e9 + now[0])
    values, quality = [0.0], [0]
    _loops(image, 210.0, 250.0, 300.0, 320.0)
    drv.read(values, quality)
    now[0] += 59.0
    drv.read(values, quality)
    assert quality == [GOOD]
    now[0] += 2.0
    drv.read(values, quality)
    assert quality == [BAD] and values == [1.0]
    assert image.profiles["shell/profile"].ts == 1.7e9 + 1000.0  # stamped when it changed


def test_check_config_names_each_scanner(capsys):
    from kilnd.tools import check_config

    assert check_config.main([str(example_path("scanner-bench"))]) == 0
    out = capsys.readouterr().out
    assert (
        "scanner scanner: OPC UA at opc.tcp://127.0.0.1:48410/scanner (security none (unsigned, unencrypted), "
        "anonymous), profile shell/profile" in out
    )
    assert "kiln z = 70 - 1 x s m, 3 blocked band(s)" in out
    assert "scanner scanner_sectors: 4 sector outputs over 0-70 m on ni, t7, profile shell/sectors" in out
