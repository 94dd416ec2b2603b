"""The 4-20 mA sector variant of the shell scanner feeding the section task: the production kiln
with a ``scanner-sectors`` device instead of the OPC UA scanner, its loops on the NI 9203, the
coarse profile (one point per sector, at its centre) reduced to one section per sector."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.config import parse_config
from kilnd.signals.profiles import parse_profile
from sim_hardware.production_run import run_sections
from sim_hardware.scanner_source import Revolution, sector_stats

ROOT = Path(__file__).resolve().parents[1]
EDGES = [0.0, 17.5, 37.5, 52.5, 70.0]  # the lining changes at 37.5 m: a sector edge too
SPAN = {"low": 0.0, "high": 600.0, "unit": "degC"}


def sectors_config():
    data = tomllib.loads((ROOT / "config" / "production-kiln.toml").read_text())
    data["devices"]["scanner"] = {
        "model": "scanner-sectors",
        "description": "the scanner's sector outputs: the mean of four sectors, the max of the two hot ones",
        "sectors": [
            {"start_m": a, "end_m": b, "mean": {"device": "ni", "channel": f"ai{4 + k}", "span": SPAN}}
            for k, (a, b) in enumerate(zip(EDGES, EDGES[1:]))
        ],
        "checks": {"change_c": 0.05},  # four means of ~250 points: each moves ~0.1 K a revolution
    }
    data["sections"].pop("count")
    data["sections"]["edges_m"] = EDGES
    data["sections"]["scanner"] |= {"min_points": 1}  # one point per section: its sector's mean
    data["sim"]["kiln"]["coating_loss"] = []
    return parse_config(data)


@pytest.mark.slow
def test_sector_outputs_feed_the_section_task():
    cfg = sectors_config()
    profile = [p for p in cfg.thermal_points() if p.kind == "shell_profile"]
    loops = [p.signal for p in cfg.thermal_points() if p.signal.startswith("shell/sector/")]
    assert [p.signal for p in profile] == ["shell/profile"] and len(loops) == 4
    rec = run_sections(cfg, 1.0, [(0.0, 2.0)])
    task, kiln, latest = rec.task, rec.backend.kiln, rec.publisher.latest
    # A revolution is a change of the sector means: most of the kiln's 120 are seen (none
    # missed can be told: a current loop has no counter).
    assert task.revolutions > 0.8 * kiln.scanner.counter
    # The coarse profile: the sector means at the sector centres, as the loops carry them.
    z, v, q, unit, _, _ = parse_profile(latest["shell/profile"])
    np.testing.assert_allclose(z, cfg.sections.centres())
    img = kiln.scanner.latest
    rev = Revolution(kiln.scanner.positions_m, img.mean, img.counter, img.time_s, img.lap_time_s)
    edges = [(s.start_m, s.end_m) for s in cfg.devices["scanner"].sectors]
    truth = sector_stats(rev, edges)[:, 0]
    np.testing.assert_allclose(v, truth, atol=0.06)  # the profile's 0.1 K
    assert np.all(q == 0)
    for n in range(1, len(EDGES)):
        loop = latest[f"shell/sector/{n}/mean"]
        assert loop["quality"] == "good" and loop["value"] == pytest.approx(truth[n - 1], abs=0.05)
        # one section per sector: its mean is the sector's
        ts = latest[f"thermal/section/{n}/ts"]
        assert ts["quality"] == "good" and ts["value"] == pytest.approx(truth[n - 1], abs=0.05)
        ti = latest[f"thermal/section/{n}/ti_hat"]
        assert ts["value"] < ti["value"] < 1700.0 and ti["std"] > 0.0
        assert latest[f"thermal/section/{n}/q_hat"]["value"] > 0.0
    # T_I hat of 17.5 m sections against the mean hot face of each, on a steady kiln (measured
    # here: within 9 K; the 2.5 m sections of the OPC UA scanner do better in transients)
    a = rec.arrays()
    late = a["t"] > 0.5 * 3600.0
    assert np.all(np.abs(a["ti_hat"][late] - a["ti_true"][late]) < 20.0)
