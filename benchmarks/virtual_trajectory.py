"""Benchmark (not a test): the closed loop of `kilnd run --virtual`, recorded to compare two trees.

Runs the lab kiln on virtual time through a speed profile (1.9, 1.0, 3.0 kiln rpm, a stop, 1.9
and 2.5 rpm: exact plant steps and, through the stop, substeps) and saves, at every drive cycle,
the time, the plant's speed, current and angle, the encoder count and the current the drive task
read, and its speed estimate, current reference, torque estimate and command (an .npy file).
`--compare A B` prints how far two recordings are apart, column by column. Run it with
PYTHONPATH set to each tree (and KILND_JIT=0 for the Python kernels), then compare:

    PYTHONPATH=/path/to/before python benchmarks/virtual_trajectory.py before.npy --duration 60
    python benchmarks/virtual_trajectory.py after.npy --duration 60
    python benchmarks/virtual_trajectory.py --compare before.npy after.npy
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

COLUMNS = ("t", "omega_m", "i_a", "theta_m", "count", "current", "omega_est", "i_ref", "torque_hat", "command")


def record(path: str, duration: float) -> None:
    from kilnd.bus.memory import MemoryPublisher
    from kilnd.config import load_config, parse_config
    from kilnd.loop.clock import VirtualClock
    from kilnd.runtime.daemon import Daemon

    data = load_config(None).model_dump()
    data["drive"]["speed_ref_profile"] = [[0.0, 1.9], [10, 1.0], [20, 3.0], [30, 0.0], [40, 1.9], [50, 2.5]]
    daemon = Daemon(parse_config(data), MemoryPublisher(), clock=VirtualClock(wall_offset=0.0))
    plant, task = daemon.backend.drive.plant, daemon.drive
    rows: list[tuple[float, ...]] = []
    compute = task.compute

    def traced(t: float, dt: float) -> None:
        compute(t, dt)
        v = task.image.value
        rows.append(
            (
                t,
                plant.omega_m,
                plant.i_a,
                plant.theta_m,
                v[0],
                v[1],
                task.omega,
                task.i_ref,
                task.torque_hat,
                task.command,
            )
        )

    task.compute = traced  # type: ignore[method-assign]
    daemon.run(duration)
    np.save(path, np.array(rows))
    print(f"{path}: {len(rows)} cycles, {plant.exact_steps} exact plant steps, {plant.substepped_steps} substepped")


def compare(a: str, b: str) -> int:
    x, y = np.load(a), np.load(b)
    if x.shape != y.shape:
        print(f"different lengths: {x.shape} vs {y.shape}")
        return 1
    same = bool(np.array_equal(x, y))
    print(f"{len(x)} cycles: {'identical, bit for bit' if same else 'different'}")
    if not same:
        for name, d in zip(COLUMNS, np.abs(x - y).max(axis=0), strict=True):
            print(f"   {name:12s} max |difference| {d:.3g}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("out", nargs="?", help="the .npy file to record to")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds (default 60)")
    ap.add_argument("--compare", nargs=2, metavar=("A", "B"), help="compare two recordings")
    args = ap.parse_args()
    if args.compare:
        return compare(*args.compare)
    if not args.out:
        ap.error("give a file to record to, or --compare A B")
    record(args.out, args.duration)
    return 0


if __name__ == "__main__":
    sys.exit(main())
