"""The wheel as a kiln PC gets it: built from this checkout, installed into a fresh venv, and run
from a directory that has nothing of the checkout in it (the shipped configs are package data)."""

from __future__ import annotations

import os
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _run(cmd: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    return subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(the fresh venv's kilnd executable, an unrelated working directory)."""
    tmp = tmp_path_factory.mktemp("wheel")
    dist = tmp / "dist"
    built = _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(dist), str(ROOT)], cwd=tmp)
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = dist.glob("kilnd-*.whl")
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=True).create(env_dir)
    py = env_dir / "bin" / "python"
    inst = _run([str(py), "-m", "pip", "install", "--quiet", str(wheel)], cwd=tmp)
    assert inst.returncode == 0, inst.stderr[-2000:]
    work = tmp / "site"
    work.mkdir()
    return env_dir / "bin" / "kilnd", work


def test_the_wheel_carries_the_shipped_configs_and_checks_the_default(installed):
    kilnd, work = installed
    r = _run([str(kilnd), "check-config"], cwd=work)
    assert r.returncode == 0, r.stderr
    assert "lab-kiln.toml: ok — 10 slices" in r.stdout
    assert str(ROOT) not in r.stdout  # the installed copy, not this checkout's


def test_the_installed_daemon_runs_the_simulated_lab_kiln_from_any_directory(installed):
    kilnd, work = installed
    r = _run([str(kilnd), "run", "--no-bus", "--virtual", "--duration", "5"], cwd=work, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    lines = {line.split()[0]: line.split() for line in r.stdout.splitlines() if line.strip()}
    assert lines["drive/speed"][-1] == "good"
    assert "thermal/slice/10/t1_hat" in lines


def test_init_writes_an_editable_site_config_that_checks(installed):
    kilnd, work = installed
    site = work / "etc-kilnd"
    r = _run([str(kilnd), "init", "--example", "bench", str(site)], cwd=work)
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in site.iterdir()) == ["bench.toml", "lab-kiln.toml"]  # bench extends lab-kiln
    chk = _run([str(kilnd), "check-config", str(site / "bench.toml")], cwd=work)
    assert chk.returncode == 0, chk.stderr
    again = _run([str(kilnd), "init", "--example", "bench", str(site)], cwd=work)
    assert again.returncode == 2 and "--force" in again.stderr  # nothing overwritten silently
