"""Benchmark (not a test): the drive plant's exact steps against its 20 substeps per millisecond.

1. One-step (local) error. The daemon runs the lab kiln on virtual time with exact steps; every
   97th drive cycle the plant is copied (its random stream too) and the same step is taken with
   substeps of 50 us (the default) and of 1 us (close to the continuous model the exact step
   solves). Max and RMS over the run of the difference in speed, current, angle, the
   amplifier's PI integral and the load torque.
2. Closed loop. The daemon runs a speed profile (1.9, 1.0, 3.0 kiln rpm, a stop, 1.9 and 2.5
   rpm) three times from one seed: exact steps, 50 us substeps, 5 us substeps; the differences
   of the plant's speed, current and load torque at every cycle. A closed loop amplifies any
   difference by the encoder's quantisation (a count edge that moves by one cycle), so the
   comparison that matters is with the substep model's own difference from itself at a 10x
   finer step.

    python benchmarks/plant_discretisation.py --local-s 60 --closed-s 120
"""

from __future__ import annotations

import argparse
import copy
import sys

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import load_config, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.runtime.daemon import Daemon
from sim_hardware.plant.drive import DrivePlant


def local_errors(seconds: float) -> None:
    daemon = Daemon(load_config(None), MemoryPublisher(), clock=VirtualClock())
    plant = daemon.backend.drive.plant
    errs: dict[str, list] = {"50 us": [], "1 us": []}
    k = [0]

    class Probe(DrivePlant):
        """The plant, whose every 97th step is also taken with substeps from a copy."""

        __slots__ = ()

        def step(self, dt: float, cmd: float) -> None:
            k[0] += 1
            if k[0] % 97 or self.omega_m < 0.5:
                DrivePlant.step(self, dt, cmd)
                return
            refs = {}
            for name, h in (("50 us", 50e-6), ("1 us", 1e-6)):
                r = copy.deepcopy(self)
                r.__class__ = DrivePlant
                r.discretisation = "substep"
                r.max_substep_s = h
                r.step(dt, cmd)
                refs[name] = r
            n = self.exact_steps
            DrivePlant.step(self, dt, cmd)
            if self.exact_steps == n:
                return  # this step was substepped too: nothing to compare
            for name, r in refs.items():
                errs[name].append(
                    (
                        self.omega_m - r.omega_m,
                        self.i_a - r.i_a,
                        self.theta_m - r.theta_m,
                        self.pi_integral - r.pi_integral,
                        self.load_torque - r.load_torque,
                    )
                )

    plant.__class__ = Probe
    daemon.run(seconds)
    print(f"1. one-step error, {seconds:g} s of the lab kiln, {len(errs['50 us'])} steps compared (max / RMS):")
    print(
        f"   {'vs substeps of':16s} "
        + " ".join(f"{c:>22s}" for c in ("w rad/s", "i_a A", "theta rad", "PI integral V", "T_load N m"))
    )
    for name, e in errs.items():
        a = np.abs(np.array(e))
        cells = [f"{a[:, j].max():9.2e} / {np.sqrt(np.mean(a[:, j] ** 2)):9.2e}" for j in range(5)]
        print(f"   {name:16s} " + " ".join(f"{c:>22s}" for c in cells))


def closed_loop(seconds: float) -> None:
    data = load_config(None).model_dump()
    f = seconds / 120.0
    data["drive"]["speed_ref_profile"] = [
        [0.0, 1.9], [20 * f, 1.0], [40 * f, 3.0], [60 * f, 0.0], [80 * f, 1.9], [100 * f, 2.5],
    ]  # fmt: skip
    cfg = parse_config(data)
    runs = {}
    for name, mode, h in (
        ("exact", "exact", 50e-6),
        ("substep 50 us", "substep", 50e-6),
        ("substep 5 us", "substep", 5e-6),
    ):
        daemon = Daemon(cfg, MemoryPublisher(), clock=VirtualClock())
        plant = daemon.backend.drive.plant
        plant.discretisation = mode
        plant.max_substep_s = h
        trace: list = []

        class Traced(DrivePlant):
            __slots__ = ()

            def step(self, dt: float, cmd: float, trace=trace) -> None:
                DrivePlant.step(self, dt, cmd)
                trace.append((self.omega_m, self.i_a, self.load_torque))

        plant.__class__ = Traced
        daemon.run(seconds)
        runs[name] = np.array(trace)
        print(f"   {name}: {plant.exact_steps} exact steps, {plant.substepped_steps} substepped", flush=True)
    print(f"2. closed loop over {seconds:g} s of a speed profile with a stop (max / RMS of the difference):")
    print(f"   {'':30s} {'w rad/s':>22s} {'i_a A':>22s} {'T_load N m':>22s}")
    for a, b in (("exact", "substep 50 us"), ("substep 5 us", "substep 50 us"), ("exact", "substep 5 us")):
        n = min(len(runs[a]), len(runs[b]))
        d = np.abs(runs[a][:n] - runs[b][:n])
        cells = [f"{d[:, j].max():9.2e} / {np.sqrt(np.mean(d[:, j] ** 2)):9.2e}" for j in range(3)]
        print(f"   {a + ' vs ' + b:30s} " + " ".join(f"{c:>22s}" for c in cells))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--local-s", type=float, default=60.0)
    ap.add_argument("--closed-s", type=float, default=120.0)
    args = ap.parse_args()
    local_errors(args.local_s)
    closed_loop(args.closed_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
