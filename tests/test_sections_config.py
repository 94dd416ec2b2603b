"""The production kiln's config ([sections]): the shipped file, what is refused and why."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.config import DEFAULT_CONFIG, ConfigError, parse_config
from kilnd.operator.tunables import tunables

ROOT = Path(__file__).resolve().parents[1]
PRODUCTION = ROOT / "config" / "production-kiln.toml"


def production():
    return tomllib.loads(PRODUCTION.read_text())


def errors_of(data):
    with pytest.raises(ConfigError) as exc:
        parse_config(data, "test.toml")
    return exc.value.errors


def test_the_shipped_production_kiln():
    cfg = parse_config(production())
    s = cfg.sections
    assert s is not None and s.n == 28 and not cfg.thermal.slices
    rc = cfg.section_rc()
    assert rc.n == 28 and np.all(rc.r1 * rc.c_s > 3600.0)  # hours: a physical lining
    assert cfg.drive.j_eq == pytest.approx(6.1805, abs=5e-4)  # Table 1 (erratum 6)
    (scanner,) = [p for p in cfg.thermal_points() if p.kind == "shell_profile"]
    assert scanner.signal == "shell/profile" and scanner.params["capacity"] == 1024
    part = cfg.sections_part()
    assert part.revolution_s == pytest.approx(30.0)  # 2 rpm
    assert s.tyre_sections().sum() == 3 and s.blocked_fraction()[3] == pytest.approx(0.5)
    names = set(tunables(cfg))
    assert "thermal.max_hold_s" in names and not any(n.startswith("thermal.t1_observer") for n in names)


def test_a_config_is_a_lab_kiln_or_a_production_kiln():
    lab = tomllib.loads(DEFAULT_CONFIG.read_text())
    both = production() | {"thermal": lab["thermal"]}
    assert any("not both" in e for e in errors_of(both))
    neither = production()
    del neither["sections"]
    assert any("[[thermal.slices]]" in e and "[sections]" in e for e in errors_of(neither))


def test_the_lining_must_change_on_a_section_edge():
    data = production()
    zones = data["sections"]["geometry"]["zones"]
    zones[0]["to_m"] = zones[1]["from_m"] = 36.0
    assert any("lining changes at 36 m" in e for e in errors_of(data))


def test_rc_given_directly_needs_one_row_per_section_and_the_couplings():
    data = production()
    s = data["sections"]
    del s["geometry"]
    s["count"] = 3
    s["rc"] = [{"r1": 3e-3, "r2": 9e-4, "c_s": 5.8e6, "c_i": 2e7}] * 3
    s["rho_b"] = [10.0]
    assert any("rho_b needs 2 values" in e for e in errors_of(data))
    s["rho_b"] = [10.0, 12.0]
    del data["sim"]["kiln"]
    cfg = parse_config(data)
    assert cfg.section_rc().rho_b.tolist() == [10.0, 12.0]
    assert cfg.section_rc().r_h[0] == pytest.approx(1.5e-3)  # half of r1 by default


def test_unknown_materials_and_unstable_rise_gains_are_named():
    data = production()
    data["sections"]["geometry"]["zones"][1]["lining"][0]["material"] = "unobtainium"
    data["sections"]["method"] = "rise"
    data["sections"]["ti_observer"] = {"k1": 0.0, "k2": 0.0, "tau_s": 100.0}
    errors = errors_of(data)
    assert any(e.startswith("sections.geometry.zones[1].lining[0].material: unknown material") for e in errors)
    assert any(e.startswith("sections.ti_observer: unstable at dt = 120 s") and "k1 <" in e for e in errors)


def test_the_observers_must_take_a_revolution_at_the_drive_speed():
    data = production()
    data["drive"]["speed_ref_rpm"] = 0.4  # 150 s a revolution
    assert any(e.startswith("sections.dt_max_s: 120 s is shorter than one revolution") for e in errors_of(data))


def test_a_scanner_takes_only_stuck_and_stopped_faults():
    data = production()
    data["sim"]["faults"] = [{"signal": "shell/profile", "mode": "offset", "value": 5.0}]
    from kilnd.runtime.backends import BackendError, load_backend

    with pytest.raises(BackendError, match="a scanner takes 'freeze'"):
        load_backend(parse_config(data))


def test_the_sections_read_the_scanner_device_of_devices():
    from kilnd.config.scanner import scanner_points

    cfg = parse_config(production())
    assert cfg.devices["scanner"].model == "scanner-opcua"
    (profile,) = [p for p in cfg.thermal_points() if p.kind == "shell_profile"]
    assert profile == scanner_points({"scanner": cfg.devices["scanner"]})[0]
    data = production()
    data["sections"]["scanner"]["device"] = "ni"
    assert any(e.startswith("sections.scanner.device: 'ni' is a ni-9203, not a shell scanner") for e in errors_of(data))
    data["sections"]["scanner"]["device"] = "scanner2"
    assert any("'scanner2' is not in [devices]" in e for e in errors_of(data))


def test_the_old_scanner_model_and_the_sections_own_calibration_are_refused():
    data = production()
    data["devices"]["scanner"] = {"model": "shell-scanner"}
    assert any("'shell-scanner' is not a known model" in e for e in errors_of(data))
    data = production()
    data["sections"]["scanner"]["offset_m"] = 70.0
    (err,) = [e for e in errors_of(data) if e.startswith("sections.scanner")]
    assert "'offset_m' is the scanner device's now" in err and "[devices.scanner]" in err


def test_a_band_the_geometry_hides_must_be_blocked_for_the_scanner():
    data = production()
    data["devices"]["scanner"]["checks"]["blocked_m"] = [[8.1, 9.4], [29.7, 30.3], [60.6, 61.9]]
    (err,) = errors_of(data)
    assert err.startswith("devices.scanner.checks.blocked_m: no band covers 33.125-34.375 m")
