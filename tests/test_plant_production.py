"""The simulated production kiln: the fine wall plant (energy, steady state), the burning zone and
coating, the shell scanner, and the kiln assembled from config/production-kiln.toml."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.config import parse_config
from sim_hardware.plant.burning_zone import BurningZone, ZoneParams
from sim_hardware.plant.scanner import ScannerParams, ShellScanner
from sim_hardware.production_kiln import ProductionKiln, SpeedProfileRotation, build_cells

ROOT = Path(__file__).resolve().parents[1]


def production(**sim_kiln):
    data = tomllib.loads((ROOT / "config" / "production-kiln.toml").read_text())
    data["sim"]["kiln"].update(sim_kiln)
    return parse_config(data)


@pytest.fixture(scope="module")
def kiln():
    cfg = production(coating_loss=[])
    return cfg, ProductionKiln(cfg, SpeedProfileRotation([(0.0, 2.0)]), np.random.default_rng(1))


def test_the_steady_wall_passes_on_all_the_heat_it_takes_and_stepping_keeps_it(kiln):
    cfg, k = kiln
    p = k.plant
    t_drv = k.zone.t_drv(1.0)
    p.steady(t_drv)
    assert p.heat_gain(t_drv).sum() == pytest.approx(p.heat_loss().sum(), rel=1e-9)
    before = p.T.copy()
    p.step(10.0, t_drv)
    assert np.max(np.abs(p.T - before)) < 1e-8  # the scheme's steady state is the network's


def test_a_step_changes_the_stored_heat_by_what_came_in_less_what_went_out(kiln):
    _, k = kiln
    p = k.plant
    t_drv = k.zone.t_drv(1.0)
    p.steady(t_drv)
    hotter = t_drv + 100.0
    e0, gain, loss = p.stored_energy(), p.heat_gain(hotter).sum(), p.heat_loss().sum()
    p.step(0.01, hotter)  # short: the coating node (~30 s) barely warms, the inflow barely falls
    assert p.stored_energy() - e0 == pytest.approx((gain - loss) * 0.01, rel=1e-3)
    for _ in range(1000):  # and it settles to the new steady state (a week of 10-minute steps)
        p.step(600.0, hotter)
    settled = p.T.copy()
    p.steady(hotter)
    assert np.max(np.abs(settled - p.T)) < 0.5


def test_the_fine_plant_at_steady_state_is_close_to_the_section_model(kiln):
    cfg, k = kiln
    k.plant.steady(k.zone.t_drv(1.0))
    rc = cfg.section_rc()
    ti_model, ts_model = rc.steady_state(k.section_q(), cfg.sections.ambient_c)
    open_ = ~cfg.sections.tyre_sections()
    # the model leaves out the lining's axial conduction (most at the lining change), its two
    # nodes, the tyres' h: a few K off the plant in the open sections, tens of K under a tyre
    assert np.max(np.abs(ts_model - k.section_ts())[open_]) < 3.0
    assert np.max(np.abs(ti_model - k.section_ti())[open_]) < 3.0
    assert np.min(np.abs(ts_model - k.section_ts())[~open_]) > 20.0


def test_cells_follow_the_geometry_tyres_thicken_the_shell_and_shield_it():
    cfg = production()
    cells, section = build_cells(cfg)
    assert cells.n == 4 * cfg.sections.n and np.bincount(section).tolist() == [4] * cfg.sections.n
    tyre = np.abs(cells.z - 33.75) <= 1.25 / 2
    near = (np.abs(cells.z - 33.75) < 1.5) & ~tyre
    assert np.all(cells.r_so[tyre | near] == pytest.approx(2.25 + 0.08))
    assert np.all(cells.r_so[np.abs(cells.z - 20.0) < 2] == pytest.approx(2.29))
    h = 1.0 / (cells.r_air * 2 * math.pi * cells.r_so * cells.ell)
    assert np.all(h[tyre] == pytest.approx(30.0 * 0.7)) and np.all(h[near] == pytest.approx(30.0))


def test_the_burning_zone_moves_with_fuel_and_speed_and_the_coating_follows():
    z = np.linspace(0.0, 70.0, 113)
    zone = BurningZone(ZoneParams(length_m=70.0), z)
    assert zone.z_f == pytest.approx(56.0)
    assert zone.target(1.1, 1.0) < zone.z_f < zone.target(1.0, 1.25)  # more fuel: up the kiln
    for _ in range(40):
        zone.advance(60.0, 1.1, 1.0)
    assert zone.z_f == pytest.approx(zone.target(1.1, 1.0) + (56.0 - zone.target(1.1, 1.0)) * math.exp(-2.0))
    t = zone.t_drv(1.0)
    assert abs(z[np.argmax(t)] - zone.z_f) < 1.0
    delta = np.zeros_like(z)
    after = zone.coat(delta, 4 * 3600.0)  # builds with tau 4 h: 63 % after 4 h
    eq = zone.coating_equilibrium()
    np.testing.assert_allclose(after, eq * (1 - math.exp(-1.0)), rtol=1e-12)
    gone = zone.coat(2 * eq + 0.1, 1.5 * 3600.0)  # erodes faster, tau 1.5 h
    np.testing.assert_allclose(gone - eq, (eq + 0.1) * math.exp(-1.0), rtol=1e-12)


def _scanner(**kw):
    p = ScannerParams(points=100, end_m=70.0, blocked=((33.75, 1.25),), **kw)
    return ShellScanner(p, np.random.default_rng(2))


def test_the_scanner_images_once_per_revolution_and_cannot_see_behind_a_tyre():
    sc = _scanner(missed_per_revolution=0.0, dust_per_revolution=0.0)
    surface = lambda z: 250.0 + 0 * z
    assert sc.trigger(0.2, 0.0, 2.0, surface) is None  # sets the phase
    assert sc.trigger(0.9, 20.0, 2.0, surface) is None
    img = sc.trigger(1.1, 33.0, 2.0, surface)
    assert img is not None and img.counter == 1 and img.time_s == pytest.approx(30.0)
    assert img.lap_time_s == pytest.approx(30.0)
    hidden = np.abs(sc.positions_m - 33.75) <= 0.625
    assert hidden.any() and not img.valid[hidden].any() and np.isnan(img.mean[hidden]).all()
    assert np.abs(np.nanmean(img.mean) - 250.0) < 1.0 and np.all(img.minimum[~hidden] < img.maximum[~hidden])


def test_missed_images_stuck_and_stopped_scanners():
    sc = _scanner(missed_per_revolution=1.0)
    surface = lambda z: 250.0 + 0 * z
    sc.trigger(0.0, 0.0, 2.0, surface)
    assert sc.trigger(1.0, 30.0, 2.0, surface) is None and sc.missed == 1  # counted, never arrives
    sc = _scanner(missed_per_revolution=0.0)
    sc.trigger(0.0, 0.0, 2.0, surface)
    first = sc.trigger(1.0, 30.0, 2.0, surface)
    sc.fault = "stuck"
    again = sc.trigger(2.0, 60.0, 2.0, surface)
    assert again is not None and again.counter == 2 and again.mean is first.mean
    sc.fault = "stopped"
    assert sc.trigger(3.0, 90.0, 2.0, surface) is None
    sc.fault = None
    back = sc.trigger(4.0, 120.0, 2.0, surface)
    assert back is not None and back.counter == 3  # the stopped revolution was never counted


def test_dust_reads_low_and_the_densest_part_is_flagged():
    sc = _scanner(dust_per_revolution=1.0, missed_per_revolution=0.0, noise_c=0.0, pattern_c=0.0)
    surface = lambda z: 250.0 + 0 * z
    sc.trigger(0.0, 0.0, 2.0, surface)
    img = sc.trigger(1.0, 30.0, 2.0, surface)
    assert sc.dust_clouds == 1
    low = img.valid & (img.mean < 249.0)
    assert low.any()  # the scanner cannot tell these from a cold shell


def test_a_server_of_the_scanner_gets_revolutions_on_its_clock():
    from sim_hardware.production_kiln import KilnScannerSource

    cfg = production(scanner={"missed_per_revolution": 0.0, "scale": -1.0, "offset_m": 70.0})
    k = ProductionKiln(cfg, SpeedProfileRotation([(0.0, 2.0)]), np.random.default_rng(1))
    src = KilnScannerSource(k, now=100.0, wall=lambda: 1.7e9, mono=lambda: 100.0)
    assert np.all(np.diff(src.positions_m) > 0)  # kiln metres, increasing, whatever its direction
    assert src.revolution(110.0) is None
    first = src.revolution(131.0)
    assert first is not None and first.counter == 1 and first.end_time == pytest.approx(1.7e9 + 30.0, abs=0.5)
    assert src.revolution(140.0) is first  # the latest until the next revolution
    for now in np.arange(145.0, 200.0, 5.0):  # a server asks more often than once a revolution
        later = src.revolution(now)
    assert later.counter == 3 and later.lap_s == pytest.approx(30.0, abs=0.5)
    hidden = np.abs(src.positions_m - 33.75) < 0.6
    assert np.all(np.isnan(later.temperatures[hidden])) and np.nanmin(later.temperatures) > 100.0
