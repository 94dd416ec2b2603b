"""Dropout benchmark (not a test): what the thermal virtual sensors publish around a lost input.

The simulated lab kiln (the shipped config's slices, gains and 1 Hz thermal task; the first
`--slices` slices) heats up from ambient; `--at` seconds in, slice 2's T2 and T3 read open for
`--gap` seconds ([[sim.faults]]), on virtual time. For the RISE observers and the Kalman filter it
prints, for T1 hat and q hat:

- normal: the RMS error of the undisturbed slices from the dropout to the end;
- good max: the largest error the disturbed slice publishes with quality good from the dropout to
  the end, raw and as a one-minute mean (the RISE estimate carries the thermocouple noise x
  S(k1 + 1) sample by sample: its raw peaks pass 3x its RMS on an undisturbed slice too);
- first hour back: the disturbed slice's RMS error over the hour after its inputs return,
  whatever its quality, and when it was published good again.

    python benchmarks/dropout.py            # about 30 s
"""

from __future__ import annotations

import argparse
import sys
import time
import tomllib

import numpy as np

from kilnd.bus.memory import MemoryPublisher
from kilnd.config import DEFAULT_CONFIG, parse_config
from kilnd.loop.clock import VirtualClock
from kilnd.loop.runner import TaskRunner
from kilnd.loop.scheduler import VirtualScheduler
from kilnd.runtime.backends import load_backend
from kilnd.tasks.thermal import ThermalTask

LOST = 2  # the slice whose T2 and T3 are lost


def config(method: str, slices: int, at: float, gap: float):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["thermal"]["slices"] = data["thermal"]["slices"][:slices]
    data["pyrometers"] = []
    data["zenoh"]["publish_sim_truth"] = True
    data["sim"].update(start="ambient", dropout_rate_per_h=0.0)
    data["sim"]["faults"] = [
        {"signal": f"thermal/slice/{LOST}/{n}", "mode": "open", "at_s": at, "until_s": at + gap} for n in ("t2", "t3")
    ]
    if method == "kalman":
        data["thermal"].update(method="kalman", kalman={"q_heat": 3.0, "sigma_tc_c": 0.5})
    return parse_config(data)


def run(cfg, hours: float) -> MemoryPublisher:
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    hw = load_backend(cfg).hardware("thermal", cfg.thermal_points(), [])
    VirtualScheduler([TaskRunner(ThermalTask(cfg.thermal_part(), hw, pub), clock)], clock).run(hours * 3600.0)
    return pub


def series(pub: MemoryPublisher, key: str):
    h = pub.history[key]
    t = np.array([s[0] for s in h])
    v = np.array([np.nan if s[1] is None else s[1] for s in h])
    return t - t[0], v, np.array([s[2] for s in h])


def minute_mean(x: np.ndarray, n: int = 60) -> np.ndarray:
    k = np.ones(n) / n
    return np.convolve(x, k, mode="same")


def report(pub: MemoryPublisher, slices: int, at: float, gap: float) -> list[str]:
    lines = []
    for what, truth in (("t1_hat", "t1"), ("q_hat", "q")):
        errs, quals = {}, {}
        for n in range(1, slices + 1):
            t, hat, q = series(pub, f"thermal/slice/{n}/{what}")
            _, true, _ = series(pub, f"sim/thermal/slice/{n}/{truth}")
            m = min(len(hat), len(true))
            errs[n], quals[n], tt = hat[:m] - true[:m], q[:m], t[:m]
        win = tt >= at
        normal = np.sqrt(np.mean(np.concatenate([errs[n][win] ** 2 for n in errs if n != LOST])))
        normal_max = max(np.max(np.abs(errs[n][win])) for n in errs if n != LOST)
        e, q = errs[LOST], quals[LOST]
        good = win & (q == "good")
        back = tt >= at + gap
        raw = np.max(np.abs(e[good])) if good.any() else float("nan")
        smooth = np.max(np.abs(minute_mean(e)[good])) if good.any() else float("nan")
        hour = back & (tt < at + gap + 3600.0)
        again = tt[back & (q == "good")]
        unit = "K" if what == "t1_hat" else "W"
        lines.append(
            f"  {what}: normal RMS {normal:.3g} {unit} (max {normal_max:.3g}); lost slice good max "
            f"{raw:.3g} {unit} raw = {raw / normal:.2g}x, {smooth:.3g} {unit} 1-min mean = {smooth / normal:.2g}x; "
            f"first hour back RMS {np.sqrt(np.mean(e[hour] ** 2)):.3g} {unit}; good again "
            + (f"{again[0] - at - gap:.0f} s after" if again.size else "not within the run")
        )
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--hours", type=float, default=6.0)
    p.add_argument("--at", type=float, default=7200.0, help="dropout start, s (default 2 h into the heat-up)")
    p.add_argument("--gap", type=float, default=1800.0, help="dropout length, s")
    p.add_argument("--slices", type=int, default=4)
    args = p.parse_args()
    print(f"lab kiln heat-up from ambient, slice {LOST}'s T2 and T3 open from {args.at:g} s for {args.gap:g} s")
    for method in ("rise", "kalman"):
        t0 = time.perf_counter()
        pub = run(config(method, args.slices, args.at, args.gap), args.hours)
        print(f"{method} ({time.perf_counter() - t0:.0f} s)")
        print("\n".join(report(pub, args.slices, args.at, args.gap)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
