"""The shipped production kiln (config/production-kiln.toml) as the daemon runs it: the Table 1
drive turns the kiln, the scanner sees it turn, the section task publishes every key that
docs/production-kiln.md documents; and the commands `kilnd check-config` and `kilnd run`."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.runtime.daemon import Daemon
from kilnd.signals.profiles import parse_profile

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config" / "production-kiln.toml"
DOC = ROOT / "docs" / "production-kiln.md"


def documented_keys(n_sections: int) -> list[str]:
    """The first column of the table under '## Bus keys' in docs/production-kiln.md, with
    {n} expanded to the first and last section."""
    text = DOC.read_text(encoding="utf-8")
    part = text.split("\n## Bus keys", 1)[1].split("\n## ", 1)[0]
    keys = []
    for line in part.splitlines():
        if line.startswith("| `"):
            for key in re.findall(r"`([^`]+)`", line.split("|")[1]):
                keys += [key.replace("{n}", str(n)) for n in (1, n_sections)] if "{n}" in key else [key]
    return keys


@pytest.fixture(scope="module")
def daemon_run():
    data = tomllib.loads(CONFIG.read_text())
    data["drive"]["speed_ref_rpm"] = 4.0  # 15 s a revolution: a few in a short run
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(parse_config(data), pub, clock=VirtualClock())
    daemon.run(80.0)
    return daemon, pub


@pytest.mark.slow
def test_the_table_1_drive_turns_the_kiln_and_the_scanner_counts_its_revolutions(daemon_run):
    daemon, pub = daemon_run
    speed = np.array([v for _, v, _ in pub.history["sim/drive/speed"]])
    assert abs(speed[-1] - 4.0) < 0.02 and pub.latest["drive/speed"]["quality"] == "good"
    torque = pub.latest["sim/drive/torque"]["value"]
    assert 3000.0 < torque < 4500.0  # Table 1's burden and bearings: ~3.8 kN m at the motor
    status = pub.latest["status/scanner"]
    assert status["revolutions"] >= 3 and status["lost"] is False
    laps = np.diff([ts for ts, _, _ in pub.history["thermal/section/1/ts"]])
    assert np.all(np.abs(laps[1:] - 15.0) < 1.5)  # one profile per revolution at 4 rpm


@pytest.mark.slow
def test_every_documented_key_is_published(daemon_run):
    daemon, pub = daemon_run
    n = daemon.cfg.sections.n
    keys = documented_keys(n)
    assert len(keys) > 10
    missing = [k for k in keys if k not in pub.latest]
    assert not missing, missing


@pytest.mark.slow
def test_the_profiles_and_the_burning_zone_estimate(daemon_run):
    daemon, pub = daemon_run
    s = daemon.cfg.sections
    pos, vals, q, unit, ts, rev = parse_profile(pub.latest["thermal/profile/ti_hat"])
    np.testing.assert_allclose(pos, s.centres())
    assert unit == "degC" and rev == pub.latest["status/scanner"]["revolution"] and np.all(np.isfinite(vals))
    for i in range(s.n):
        assert vals[i] == pytest.approx(pub.latest[f"thermal/section/{i + 1}/ti_hat"]["value"])
    pos, vals, q, unit, _, _ = parse_profile(pub.latest["shell/profile"])
    assert len(pos) == 1000 and np.all(np.diff(pos) > 0)
    hidden = np.abs(pos - 33.75) < 0.6
    assert np.all(np.isnan(vals[hidden])) and np.all(q[hidden] == 2)  # behind a tyre
    assert 150.0 < np.nanmean(vals) < 450.0
    bzt = pub.latest["thermal/bzt_hat"]
    i = bzt["section"] - 1
    assert bzt["position_m"] == pytest.approx(s.centres()[i])
    assert bzt["value"] == pytest.approx(pub.latest[f"thermal/section/{i + 1}/ti_hat"]["value"])
    assert daemon.thermal.hottest_temperature() >= bzt["value"]  # the drive's safe state sees it


@pytest.mark.integration
def test_kilnd_check_config_describes_the_sections():
    r = subprocess.run(
        [sys.executable, "-m", "kilnd.cli", "check-config", str(CONFIG)], capture_output=True, text=True, timeout=120
    )
    assert r.returncode == 0, r.stderr
    assert "28 sections over 70 m" in r.stdout and "section 14 (32.5-35 m)" in r.stdout
    assert "(50 % hidden, tyre)" in r.stdout


@pytest.mark.integration
@pytest.mark.slow
def test_kilnd_run_runs_the_production_kiln_out_of_the_box():
    r = subprocess.run(
        [sys.executable, "-m", "kilnd.cli", "run", str(CONFIG), "--virtual", "--duration", "45", "--no-bus"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    rows = {line.split()[0]: line.split() for line in r.stdout.splitlines() if line.strip()}
    assert rows["thermal/section/28/ts"][-1] == "good"
    assert rows["thermal/section/28/ti_hat"][-1] == "uncertain"  # settling
    assert float(rows["drive/speed"][1]) == pytest.approx(2.0, abs=0.05)
