"""Section linings from a recording (`kilnd estimate` with a production-kiln config): R_1 and C_I
from shell temperatures and fuel, identified only when the fuel moved."""

from __future__ import annotations

import contextlib
import io
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.algorithms.linalg import discretize
from kilnd.algorithms.section_ls import fit_sections
from kilnd.config import load_config
from kilnd.tools import estimate
from kilnd.tools.csv_format import write_history

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "production-kiln.toml"
HEATING = 7.8e6  # W per t/h, the config's


def recording(rc, hours=72.0, dt=30.0, steps=True, seed=1, ambient=25.0):
    """(t, ts (rows, N), fuel t/h, true share w): the section model with fuel steps of +-10 %
    every 8 h and 0.3 K of scanner noise."""
    n = rc.n
    a, b = rc.network()
    f, g = discretize(a, b, dt)
    w = 0.002 * (1.0 + 0.3 * np.sin(np.linspace(0.0, 3.0, n)))
    fuel = lambda t: 10.0 * (1.0 + (0.1 * np.sign(np.sin(2 * np.pi * t / (16 * 3600))) if steps else 0.0))
    ti, ts = rc.steady_state(w * HEATING * fuel(0.0), ambient)
    x = np.concatenate([ti, ts])
    rng = np.random.default_rng(seed)
    out_t, out_ts, out_f = [], [], []
    for k in range(int(hours * 3600 / dt)):
        fk = fuel(k * dt)
        x = f @ x + g @ np.concatenate([w * HEATING * fk, [ambient]])
        out_t.append((k + 1) * dt)
        out_ts.append(x[n:] + rng.normal(0.0, 0.3, n))
        out_f.append(fk)
    return np.array(out_t), np.array(out_ts), np.array(out_f), w


def test_fuel_steps_identify_each_sections_lining():
    rc = load_config(CONFIG).section_rc()
    t, ts, fuel, w = recording(rc)
    fit = fit_sections(rc, t, ts, fuel * HEATING, 25.0, beta=1 / 7200)
    for name, true, est in (("r1", rc.r1, fit.r1), ("c_i", rc.c_i, fit.c_i), ("w", w, fit.w)):
        assert fit.identified[name].all(), name
        err = np.abs(est / true - 1.0)
        assert np.max(err) < 0.1 and np.median(err) < 3.0 * np.median(fit.rel_se[name]), name


def test_a_steady_kiln_identifies_the_heat_share_only():
    rc = load_config(CONFIG).section_rc()
    t, ts, fuel, w = recording(rc, hours=24.0, steps=False)
    fit = fit_sections(rc, t, ts, fuel * HEATING, 25.0, beta=1 / 7200)
    assert fit.identified["w"].all() and np.allclose(fit.w, w, rtol=0.02)
    assert not fit.identified["r1"].any() and not fit.identified["c_i"].any()


@pytest.mark.slow
@pytest.mark.parametrize("steps", [True, False])
def test_kilnd_estimate_prints_a_sections_snippet(tmp_path, steps):
    cfg = load_config(CONFIG)
    rc = cfg.section_rc()
    t, ts, fuel, _ = recording(rc, hours=72.0 if steps else 30.0, steps=steps)
    wall = 1.7e9 + t
    history = {
        f"thermal/section/{i + 1}/ts": [(x, float(v), "good") for x, v in zip(wall, ts[:, i])] for i in range(rc.n)
    }
    history["burner/fuel_flow"] = [(x - 0.5, float(v), "good") for x, v in zip(wall, fuel)]
    path = tmp_path / "rec.csv"
    write_history(path, history)
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        assert estimate.main([str(path), str(CONFIG)]) == 0
    snippet = tomllib.loads(out.getvalue())["sections"]
    rows = snippet["rc"]
    assert len(rows) == rc.n and snippet["rho_b"] == pytest.approx(rc.rho_b.tolist(), rel=1e-4)
    r1 = np.array([r["r1"] for r in rows])
    assert [r["r2"] for r in rows] == pytest.approx(rc.r2.tolist(), rel=1e-4)  # the config's
    if steps:
        assert np.all(np.abs(r1 / rc.r1 - 1.0) < 0.1)
    else:
        assert np.all(np.isnan(r1)) and "NOT identified" in out.getvalue()


def test_a_recording_without_the_sections_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "rec.csv"
    write_history(path, {"burner/fuel_flow": [(1.0, 10.0, "good"), (2.0, 10.0, "good")]})
    assert estimate.main([str(path), str(CONFIG)]) == 2
    assert "thermal/section/1/ts" in capsys.readouterr().err
