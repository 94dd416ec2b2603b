"""The in-process 'sim' backend's fast paths (no sensor fault set: the sources read without the
fault table's wrapper, the slice thermocouples as one vector) give the values the wrapped,
scalar reads give, bit for bit, and the block noise buffer's vector draws are its scalar ones."""

from __future__ import annotations

import math

import numpy as np

from kilnd.config import load_config
from kilnd.io import scaling
from kilnd.io.image import IOImage
from kilnd.runtime.backends import load_backend
from sim_hardware.plant.sensors import Thermocouple, _NormalBuffer


def _drive(backend, cfg, cycles: int, through_sink: bool = False) -> list[tuple]:
    d_in, d_out = cfg.drive_points()
    hw = backend.hardware("drive", d_in, d_out)
    image = IOImage(d_in, d_out)
    backend.drive.plant.reset(omega0=1.8)
    cmd = d_out[0]
    sink = backend.wiring.sink(cmd.device, cmd.channel)
    p = cmd.params
    out = []
    for k in range(cycles):
        hw.read(k * 1e-3, 1e-3, image)
        image.out[0] = 0.1 + 0.02 * np.sin(k / 50) if k % 700 else (math.nan if k % 1400 else 99.0)
        if through_sink:  # what the wiring's sink takes from the scaled volts
            sink.write(scaling.analog_out(image.out[0], p["full_scale"], p["full_scale_v"], p["zero_v"]))
        else:
            hw.write(k * 1e-3, 1e-3, image)
        out.append((*image.value, *image.quality, backend.drive.command))
    return out


def _thermal(backend, cfg, cycles: int) -> list[tuple]:
    points = cfg.thermal_points()
    hw = backend.hardware("thermal", points, [])
    image = IOImage(points, [])
    hw.open()
    out = []
    for k in range(cycles):
        hw.read(float(k), 1.0, image)
        out.append((*image.value, *image.quality))
    return out


def test_reads_without_a_fault_equal_the_wrapped_reads():
    cfg = load_config(None)
    fast, wrapped = load_backend(cfg), load_backend(cfg)
    # A fault scheduled long after the run: the table is not empty, so every read goes through
    # it, and it changes no value.
    wrapped.faults.schedule("t7", "AIN49", "open", at_s=1e9)
    assert not fast.faults.any_set() and wrapped.faults.any_set()
    assert _drive(fast, cfg, 3000) == _drive(wrapped, cfg, 3000, through_sink=True)
    a, b = _thermal(fast, cfg, 30), _thermal(wrapped, cfg, 30)
    assert a == b
    assert len(a[0]) == 2 * len(cfg.thermal_points()) and all(q == 0 for q in a[-1][len(a[-1]) // 2 :])


def test_vector_draws_are_the_scalar_draws():
    rng_a, rng_b = np.random.default_rng(5), np.random.default_rng(5)
    a, b = _NormalBuffer(rng_a, block=16), _NormalBuffer(rng_b, block=16)
    scalar = [a() for _ in range(3 + 40 + 1)]
    vector = [b() for _ in range(3)] + b.take(40).tolist() + [b()]  # across 3 blocks
    assert scalar == vector
    tc_a = Thermocouple(0.5, np.random.default_rng(9), offset_c=0.25)
    tc_b = Thermocouple(0.5, np.random.default_rng(9), offset_c=0.25)
    true = np.linspace(200.0, 1300.0, 2500)  # more than one block
    assert [tc_a.read(x) for x in true] == tc_b.read_each(true).tolist()
    tc_b.open_circuit = True
    assert np.isnan(tc_b.read_each(true[:3])).all()


def test_truth_values_are_the_truth_reads():
    cfg = load_config(None)
    backend = load_backend(cfg)
    points = cfg.thermal_points()
    hw = backend.hardware("thermal", points, [])
    image = IOImage(points, [], arrays=True)
    hw.open()
    hw.read(5.0, 5.0, image)
    assert hw.truth_values() == [float(ts.read()) for ts in hw.truth]


def test_drive_truth_values_are_the_truth_reads():
    cfg = load_config(None)
    backend = load_backend(cfg)
    d_in, d_out = cfg.drive_points()
    hw = backend.hardware("drive", d_in, d_out)
    backend.drive.plant.reset(omega0=1.7)
    backend.drive.plant.step(1e-3, 0.1)
    assert hw.truth_values() == [ts.read() for ts in hw.truth]


def test_a_virtual_run_is_the_same_with_the_drive_cycle_in_one_call():
    # TaskRunner.run_virtual uses DriveTask.cycle (read, compute, write, publish in one call)
    # where the task has it: the same samples as the four phases called one by one.
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.loop.clock import VirtualClock
    from kilnd.runtime.daemon import Daemon

    runs = []
    for fused in (True, False):
        pub = MemoryPublisher(keep_history=True)
        daemon = Daemon(load_config(None), pub, clock=VirtualClock(wall_offset=1.7e9))
        if not fused:
            for r in daemon.runners:
                r._fused = None
        daemon.run(3.0)
        runs.append({k: v for k, v in pub.history.items() if k.startswith(("drive/", "sim/drive/"))})
    assert runs[0] == runs[1] and len(runs[0]["drive/torque_hat"]) > 100
