"""Dropout benchmark (not a test): what the virtual sensors publish around a lost input.

The simulated lab kiln (the shipped config's slices, gains and 1 Hz thermal task; the first
`--slices` slices) heats up from ambient; `--at` seconds in, slice 2's T2 and T3 read open for
`--gap` seconds ([[sim.faults]]), on virtual time. For the RISE observers and the Kalman filter it
prints, for T1 hat and q hat:

- normal: the RMS error of the undisturbed slices from the dropout to the end;
- good max: the largest error the disturbed slice publishes with quality good from the dropout to
  the end, raw and as the mean over the 61 good samples around each (a minute: the RISE
  estimate carries the thermocouple noise x S(k1 + 1) sample by sample, whose raw peaks pass 3x
  its RMS on an undisturbed slice too);
- first hour back: the disturbed slice's RMS error over the hour after its inputs return,
  whatever its quality, and when it was published good again.

Then the load-torque observers (the lab drive at 1 kHz, the armature current lost for 2 s while
the burden steps from 3 to 5 kg, the safe state held off), and the online least squares (three
thesis slices at 10 Hz, noise-free, slice 1's T1 lost for 30 s at 150 s while the fuel steps):
the largest error published good after the loss against the normal one (the same run without
the loss, over the same window). The same script runs on an older checkout
(PYTHONPATH) for the figures before a change: it uses only the tasks and the sim backend.

    python benchmarks/dropout.py            # about a minute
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
from kilnd.tasks.drive import DriveTask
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
        smooth = good_mean(e, good, 61)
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


def drive_run(method: str, at: float, gap: float, fault: bool):
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["zenoh"]["publish_sim_truth"] = True
    data["sim"]["burden"]["burden_profile"] = [[0.0, 3.0], [20.0, 5.0]]
    if fault:
        data["sim"]["faults"] = [{"signal": "drive/armature_current", "mode": "open", "at_s": at, "until_s": at + gap}]
    data["drive"]["safe_state"] = {"stale_s": 5.0}
    if method == "kalman":
        data["drive"].update(torque_method="kalman", torque_kalman={"sigma_omega": 0.02, "q_torque": 0.05})
    cfg = parse_config(data)
    d_in, d_out = cfg.drive_points()
    pub = MemoryPublisher(keep_history=True)
    clock = VirtualClock()
    task = DriveTask(cfg.drive_part(), load_backend(cfg).hardware("drive", d_in, d_out), pub)
    VirtualScheduler([TaskRunner(task, clock)], clock).run(at + gap + 5.0)
    t, hat, q = series(pub, "drive/torque_hat")
    _, true, _ = series(pub, "sim/drive/torque")
    return t, hat - true, q


def good_mean(e: np.ndarray, good: np.ndarray, n: int) -> float:
    """The largest error published good, as the mean over the n good samples around each."""
    x = e[good]
    c = np.concatenate([[0.0], np.cumsum(x)])
    i = np.arange(x.size)
    lo, hi = np.maximum(i - n // 2, 0), np.minimum(i + n // 2 + 1, x.size)
    return float(np.max(np.abs((c[hi] - c[lo]) / (hi - lo)))) if x.size else float("nan")


def torque(method: str, at: float = 19.0, gap: float = 2.0) -> str:
    t_ref, e_ref, _ = drive_run(method, at, gap, fault=False)
    t, e, q = drive_run(method, at, gap, fault=True)
    normal = np.sqrt(np.mean(e_ref[t_ref >= at] ** 2))
    good = (t >= at) & (q == "good")
    raw = np.max(np.abs(e[good]))
    smooth = good_mean(e, good, 5)
    again = t[(t >= at + gap) & (q == "good")]
    return (
        f"  torque_hat ({method}): normal RMS {normal:.3g} N m (the run without the loss); good max after "
        f"the loss {raw:.3g} N m = {raw / normal:.2g}x raw, {smooth:.3g} N m = {smooth / normal:.2g}x as a "
        f"0.1-s mean (the run without the loss: {good_mean(e_ref, t_ref >= at, 5) / normal:.2g}x); good again "
        f"{again[0] - at - gap:.3f} s after"
    )


THESIS = dict(r1=4.0, r2=1.5, r3=0.1, c1=0.4, c2=0.8, c3=0.2, r_air=2.0)
TRUE = {"c1_hat": 0.4, "r1_hat": 4.0, "c2_hat": 0.8, "r2_hat": 1.5}


def least_squares(fault: bool, at: float = 150.0, gap: float = 30.0) -> MemoryPublisher:
    data = tomllib.loads(DEFAULT_CONFIG.read_text())
    data["thermal"]["slices"] = data["thermal"]["slices"][:3]
    for sl in data["thermal"]["slices"]:
        sl.pop("geometry")
        sl["rc"] = dict(THESIS)
        sl["heat_share"] = 1.0
    data["pyrometers"] = []
    data["thermal"].update(
        estimator={"enabled": True, "q_source": "burner", "beta": 2.0, "sigma_tc_c": 0.01},
        t1_observer={"k1": 1.0, "k2": 0.0, "tau_s": 2.0},
        q_observer={"k1": 1.0, "k2": 0.0, "tau_s": 2.0},
    )
    data["burner"]["wall_fraction"] = 0.1
    data["loop"]["thermal"] = {"rate_hz": 10.0}
    steps = [[float(t), 15.0 if (t // 20) % 2 == 0 else 21.0] for t in range(0, 400, 20)]
    data["sim"].update(tc_noise_c=0.0, fuel_profile=steps, mfc_time_constant_s=0.5)
    data["signals"] = {"frozen_s": 0.0, "tc_type_range": False, "thermocouple": {"low": -50.0, "high": 1e6}}
    if fault:
        data["sim"]["faults"] = [{"signal": "thermal/slice/1/t1", "mode": "open", "at_s": at, "until_s": at + gap}]
    return run(parse_config(data), 300.0 / 3600.0)


def least_squares_report(at: float = 150.0) -> list[str]:
    ref, pub = least_squares(False), least_squares(True)
    lines = []
    for name, true in TRUE.items():
        t, v, _ = series(ref, f"thermal/slice/1/{name}")
        normal = np.sqrt(np.mean((v[t >= at] / true - 1.0) ** 2))
        t, v, q = series(pub, f"thermal/slice/1/{name}")
        good = (t >= at) & (q == "good")
        worst = np.max(np.abs(v[good] / true - 1.0))
        _, v2, _ = series(pub, f"thermal/slice/2/{name}")
        _, r2, _ = series(ref, f"thermal/slice/2/{name}")
        other = np.nanmax(np.abs(v2 / r2 - 1.0))
        lines.append(
            f"  {name}: normal {normal * 100:.2g} %; lost slice good max after {worst * 100:.2g} % = "
            f"{worst / normal:.2g}x; slice 2 (kept its inputs) off its run without the loss by {other * 100:.2g} %"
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
    print("the lab drive's armature current lost for 2 s at 19 s while the burden steps at 20 s")
    for method in ("rise", "kalman"):
        print(torque(method))
    print("online least squares, thesis slices at 10 Hz: slice 1's T1 lost for 30 s at 150 s")
    print("\n".join(least_squares_report()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
