"""The production kiln's section task against the simulated kiln (finer plant, scanner with tyres,
noise, dust, missed revolutions): the observers converge and track, bad scanner data degrade
quality and never publish a good wrong value, 3 sections (Fig. 35) and hundreds work."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.config import parse_config
from sim_hardware.production_run import run_sections

ROOT = Path(__file__).resolve().parents[1]
GOOD, UNCERTAIN, BAD = 0, 1, 2
H = 3600.0


def production(method="kalman", **sim):
    data = tomllib.loads((ROOT / "config" / "production-kiln.toml").read_text())
    data["sections"]["method"] = method
    data["sim"]["kiln"]["coating_loss"] = []
    data["sim"].update(sim)
    return data


@pytest.fixture(scope="module", params=["kalman", "rise"])
def fuel_step(request):
    """3 h: steady, then 10 % more fuel at 1 h (the burning zone moves up the kiln)."""
    data = production(request.param, fuel_profile=[[0.0, 10.0], [H, 11.0]], mfc_time_constant_s=300.0)
    return request.param, run_sections(parse_config(data), 3.0, [(0.0, 2.0)])


@pytest.mark.slow
def test_the_observers_converge_and_track_a_fuel_step_on_the_finer_plant(fuel_step):
    method, rec = fuel_step
    a = rec.arrays()
    task = rec.task
    open_ = ~task.tyre
    t = a["t"]
    err = (a["ti_hat"] - a["ti_true"])[:, open_]
    steady = (t > 0.5 * H) & (t < H)
    after = t > H
    # Model mismatch (finer plant, two lining nodes, coating, axial lining) and scanner noise in
    # steady operation; the tnet filter follows a change of heat faster and is noisier
    # (docs/production-kiln.md, accuracy).
    bound = {"kalman": (15.0, 15.0, 50.0), "rise": (6.0, 15.0, 50.0)}[method]
    assert np.sqrt(np.mean(err[steady] ** 2)) < bound[0]
    assert np.sqrt(np.mean(err[after] ** 2)) < bound[1]
    assert np.max(np.abs(err[t > 0.5 * H])) < bound[2]
    rise = (a["ti_hat"][-4:].mean(axis=0) - a["ti_hat"][steady][-4:].mean(axis=0))[open_]
    true_rise = (a["ti_true"][-1] - a["ti_true"][steady][-1])[open_]
    assert rise.mean() > 0.0 and np.corrcoef(rise, true_rise)[0, 1] > 0.4  # the right sections warm
    if method == "kalman":  # it has followed the mean rise two hours later; RISE lags by hours
        assert abs(rise.mean() - true_rise.mean()) < 0.5 * true_rise.mean()
        assert np.all(a["ti_std"] > 0)
    assert np.all(np.isfinite(a["ti_hat"])) and np.all(np.isfinite(a["q_hat"]))
    q_rel = np.abs(a["q_hat"] - a["q_true"])[steady][:, open_] / a["q_true"][steady][:, open_]
    assert np.median(q_rel) < 0.05
    # quality: uncertain while settling (settle_s after the first mean), good after, tyres uncertain
    q = a["q_est"]
    assert np.all(q[t < 0.9 * H] >= UNCERTAIN)
    assert np.mean(q[t > 1.1 * H][:, open_] == GOOD) > 0.9
    assert np.all(q[:, task.tyre] >= UNCERTAIN)


@pytest.fixture(scope="module")
def bad_scanner():
    """A steady kiln seen by a bad scanner: dust on 30 % of the revolutions, 10 % missed, stuck
    from 1.5 h to 1.85 h, stopped from 2.2 h to 2.55 h."""
    data = production(fuel_profile=[[0.0, 10.0]])
    data["sim"]["kiln"]["scanner"] = {"dust_per_revolution": 0.3, "missed_per_revolution": 0.1}
    data["sim"]["faults"] = [
        {"signal": "shell/profile", "mode": "freeze", "at_s": 1.5 * H, "until_s": 1.85 * H},
        {"signal": "shell/profile", "mode": "open", "at_s": 2.2 * H, "until_s": 2.55 * H},
    ]
    return run_sections(parse_config(data), 3.0, [(0.0, 2.0)], keep_history=True)


@pytest.mark.slow
def test_a_good_section_mean_is_within_the_gate_of_what_the_scanner_sees(bad_scanner):
    rec = bad_scanner
    a = rec.arrays()
    task = rec.task
    assert task.missed > 10 and task.gate.rejected > 50 and rec.backend.kiln.scanner.dust_clouds > 50
    good = a["q_ts"] == GOOD
    err = np.abs(a["ts_in"] - a["ts_seen"])[good]
    # the stated bound: max_jump_c (3 K) + 1 K of noise and fixed pattern
    assert good.mean() > 0.6 and np.max(err) < task.cfg.scanner.max_jump_c + 1.0


@pytest.mark.slow
def test_a_stuck_scanner_holds_every_section_then_turns_them_bad(bad_scanner):
    rec = bad_scanner
    task = rec.task
    hist = rec.publisher.history["thermal/section/10/ts"]
    assert task.gate.stuck > 10
    t0 = hist[0][0] - rec.t[0]  # wall time of the plant's start (the run's virtual wall)

    def quality(lo, hi):
        return {q for ts, _, q in hist if lo <= ts - t0 < hi}

    hold = task.cfg.max_hold_s
    assert quality(1.5 * H + 60, 1.5 * H + hold - 60) == {"uncertain"}
    assert quality(1.5 * H + hold + 60, 1.85 * H) == {"bad"}
    assert "good" in quality(1.9 * H, 2.2 * H)  # moving again


@pytest.mark.slow
def test_a_stopped_scanner_is_lost_its_sections_age_and_the_kiln_counts_as_hot(bad_scanner):
    rec = bad_scanner
    task = rec.task
    hist = rec.publisher.history["thermal/section/10/ti_hat"]
    t0 = rec.publisher.history["thermal/section/10/ts"][0][0] - rec.t[0]
    during = [q for ts, _, q in hist if 2.2 * H + task.cfg.max_hold_s + 60 < ts - t0 < 2.55 * H]
    assert during and set(during) == {"bad"}  # republished every timeout_s, bad
    assert task.timeouts >= 1 and not task.lost  # found again after 2.55 h
    status = rec.publisher.latest["status/scanner"]
    assert status["timeouts"] == task.timeouts and status["stuck"] == task.gate.stuck


@pytest.mark.slow
def test_no_good_estimate_strays_from_the_truth(bad_scanner):
    a = bad_scanner.arrays()
    good = a["q_est"] == GOOD
    err = np.abs(a["ti_hat"] - a["ti_true"])
    assert good.mean() > 0.3
    # a steady kiln: the network filter's noise and the model mismatch, not the bad data
    assert np.max(err[good]) < 40.0 and np.sqrt(np.mean(err[good] ** 2)) < 12.0


def test_three_sections_as_in_fig_35():
    data = production()
    s = data["sections"]
    s["length_m"], s["count"] = 7.5, 3
    s["geometry"]["zones"] = [s["geometry"]["zones"][1] | {"from_m": 0.0, "to_m": 7.5}]
    s["geometry"]["tyres"], s["geometry"]["hidden"] = [], []
    data["sim"]["kiln"]["distance_m"] = 3.0
    cfg = parse_config(data)
    rec = run_sections(cfg, 0.5, [(0.0, 2.0)])
    a = rec.arrays()
    assert a["ti_hat"].shape[1] == 3 and rec.task.obs.kf.w == 3  # the whole network, exactly
    late = a["t"] > 0.2 * H
    assert np.sqrt(np.mean((a["ti_hat"] - a["ti_true"])[late] ** 2)) < 10.0
    assert rec.publisher.latest["thermal/bzt_hat"]["section"] in (1, 2, 3)


@pytest.mark.slow
def test_hundreds_of_sections():
    data = production()
    s = data["sections"]
    s["count"] = 200  # 0.35 m, five scanner points each: a tyre hides three sections whole
    s["kalman"]["sigma_ts_c"] = 1.0  # five points' mean
    zones = s["geometry"]["zones"]
    zones[0]["to_m"] = zones[1]["from_m"] = 107 * 0.35
    data["sim"]["kiln"]["refine"] = 2
    cfg = parse_config(data)
    rec = run_sections(cfg, 0.5, [(0.0, 2.0)])
    task = rec.task
    latest = rec.publisher.latest
    hidden = ~task.measured
    assert hidden.sum() >= 9
    for n in range(1, 201):
        for node in ("ts", "ti_hat", "q_hat"):
            assert f"thermal/section/{n}/{node}" in latest
    quality = np.array([latest[f"thermal/section/{n}/ts"]["quality"] for n in range(1, 201)])
    assert set(quality[hidden]) == {"bad"}
    a = rec.arrays()
    late = a["t"] > 0.2 * H
    # good but in the revolutions after a missed one (the scanner's rule: uncertain) and dust
    assert np.mean(a["q_ts"][late][:, ~hidden] == GOOD) > 0.9
    err, std = (a["ti_hat"] - a["ti_true"])[late], a["ti_std"][late]
    usable = a["q_est"][late] != BAD
    assert np.all(np.isfinite(err)) and np.mean(np.abs(err[usable]) < 3.0 * std[usable]) > 0.95
    # beside the hidden band the shell's axial heat is as strong as the radial: the filter says so
    est = np.array([latest[f"thermal/section/{n}/ti_hat"]["quality"] for n in range(1, 201)])
    beside = np.flatnonzero(~hidden[:-1] & hidden[1:])
    assert set(est[beside]) <= {"uncertain", "bad"}
    profile = latest["thermal/profile/ti_hat"]
    assert len(profile["values"]) == 200 and math.isclose(profile["positions_m"][0], 0.175)
