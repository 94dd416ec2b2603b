"""The simulated drive's kernels (sim_hardware/plant/drive_kernels.py): compiled or run as Python
they give the same closed loop, and the fused step-and-sense read gives what the plant's step
followed by the separate sensor reads gives, random streams included."""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.io.image import IOImage
from kilnd.loop.clock import VirtualClock
from kilnd.runtime.daemon import Daemon
from sim_hardware.inprocess import SimBackend
from sim_hardware.plant import drive_kernels as dk

DRIVE_KEYS = ("drive/speed", "drive/motor_speed", "drive/armature_current", "drive/torque_hat", "drive/command")


def _lab(**drive):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["drive"].update(drive)
    return parse_config(data)


def _closed_loop(seconds: float):
    # a speed profile through a stop and back: exact steps, and substeps through the standstill
    cfg = _lab(speed_ref_profile=[[0.0, 1.9], [4.0, 3.0], [8.0, 0.0], [12.0, 2.5]])
    pub = MemoryPublisher(keep_history=True)
    daemon = Daemon(cfg, pub, clock=VirtualClock())
    daemon.run(seconds)
    plant = daemon.backend.drive.plant
    out = {k: np.array([v for _, v, _ in pub.history[k]], dtype=float) for k in DRIVE_KEYS}
    return out, plant


@pytest.mark.slow
@pytest.mark.skipif(not dk.ENABLED, reason="numba not installed (or KILND_JIT=0): nothing compiled to compare")
def test_compiled_and_python_kernels_give_the_same_closed_loop(monkeypatch):
    compiled, cp = _closed_loop(16.0)
    dk.use_compiled()
    monkeypatch.setattr(dk, "exact_step", dk.exact_step.py_func)
    monkeypatch.setattr(dk, "step_and_sense", dk.step_and_sense.py_func)
    python, pp = _closed_loop(16.0)
    assert cp.exact_steps > 10_000 and cp.substepped_steps > 100  # both ways were taken
    assert (cp.exact_steps, cp.substepped_steps) == (pp.exact_steps, pp.substepped_steps)
    # The same IEEE operations in the same order: equal (measured: bit for bit); the tolerance
    # leaves room for a libm whose sin differs by an ulp from the one numba links.
    for key in DRIVE_KEYS:
        assert len(compiled[key]) == len(python[key]) > 700
        np.testing.assert_allclose(compiled[key], python[key], rtol=1e-12, atol=1e-12, err_msg=key)
    assert cp.theta_m == pytest.approx(pp.theta_m, rel=1e-12)


def _drive_hw(unfused: bool):
    backend = SimBackend(_lab())
    inputs, outputs = backend.cfg.drive_points()
    hw = backend.hardware("drive", inputs, outputs)
    if unfused:
        hw._pair = None  # the per-input loop: plant.step, then each source on its own
    return hw, IOImage(inputs, outputs)


def test_step_and_sense_reads_what_the_step_and_the_sensors_give():
    fused, img_f = _drive_hw(False)
    plain, img_p = _drive_hw(True)
    cmd = 0.4
    for k in range(3000):  # past two noise blocks of each stream (1024 draws)
        t = k * 1e-3
        if k == 1500:
            cmd = 0.12
        for hw, img in ((fused, img_f), (plain, img_p)):
            hw.sim.command = cmd
            hw.read(t, 1e-3, img)
        assert img_f.value == img_p.value, k
        assert img_f.quality == img_p.quality
    pf, pp = fused.sim.plant, plain.sim.plant
    assert pf.exact_steps > 2000  # the fused call did the work once the kiln turned
    assert (pf.omega_m, pf.i_a, pf.theta_m, pf.pi_integral) == (pp.omega_m, pp.i_a, pp.theta_m, pp.pi_integral)
