"""The accuracy benchmark's cases that run the daemon itself (benchmarks/accuracy.py prints them):
the simulated lab kiln through ``kilnd simulate`` (the real tasks on virtual time), the observers
through ``kilnd replay`` of what it recorded, each scored against the simulation's ground truth.

- dropout: one slice's T2 and T3 lost for 30 minutes during a heat-up (empty cells in the
  replayed recording, as a lost device leaves them): the largest error of anything published
  ``good``, and the RMS error after the inputs return, against the same run without the loss.
- gains: the config's observer gains against gains chosen from a training recording, both scored
  on a held-out recording with faster heat steps. The choice is a function (``CHOOSERS``): today
  the best of a small grid scored on the training run's validation thermocouple (a stand-in),
  ``kilnd tune`` once it is on the branch.
- speed step: a 10 % unramped step of the kiln speed reference, through the drive task, its
  encoder speed estimator and PI on the simulated drive: overshoot and settling time.
"""

from __future__ import annotations

import math
import shlex
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from kilnd.config import DEFAULT_CONFIG
from kilnd.config.overrides import load_config_with
from kilnd.config.root import KilndConfig
from kilnd.tools.csv_format import BAD, GOOD, NO_SAMPLE, Recording, read_recording
from kilnd.tools.replay import replay
from kilnd.tools.simulate import main as simulate_main

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "config" / "bench.toml"
T0 = 1.75e9  # every recording's first timestamp: the runs are the same byte for byte
KALMAN = ["thermal.method=kalman", "thermal.kalman.q_heat=3"]  # the density docs/algorithms.md advises


def simulate(out: Path, duration: float, sets: list[str], *args: str, config: Path | None = None) -> str:
    """Run ``kilnd simulate``; return the command line (for the table's footnote)."""
    argv = [*([str(config)] if config else []), "--duration", f"{duration:g}", "--out", str(out)]
    argv += [a for s in sets for a in ("--set", s)] + list(args)
    code = simulate_main([*argv, "--t0", f"{T0:g}", "--force", "--no-progress"])
    if code != 0:
        raise SystemExit(f"kilnd simulate failed ({code}): {shlex.join(argv)}")
    shown = [_display(a, out, config) for a in argv]
    return "kilnd simulate " + shlex.join(shown)


def _display(arg: str, out: Path, config: Path | None) -> str:
    """An argument as the table's footnote shows it: paths relative, long profiles elided."""
    if arg == str(out):
        return out.name
    if config is not None and arg == str(config):
        return str(config.relative_to(ROOT))
    return arg if len(arg) < 60 else arg[: arg.index("=") + 1] + "[...]"


def replayed(cfg: KilndConfig, rec: Recording, workdir: Path, name: str) -> Recording:
    out = workdir / f"{name}.csv"
    replay(cfg, rec, out, progress=False, on_notice=lambda msg: None)
    return read_recording(out)


def errors(est: Recording, rec: Recording, n: int, node: str = "t1_hat") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(seconds from the start, estimate - truth, quality) of slice n's T1 hat (or q hat)."""
    truth = "t1" if node == "t1_hat" else "q"
    t, v, q = est.samples(f"thermal/slice/{n}/{node}")
    tt, vt, _ = rec.samples(f"sim/thermal/slice/{n}/{truth}")
    return t - T0, v - np.interp(t, tt, vt), q


def rms(x: np.ndarray) -> float:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else math.nan


# ---------------------------------------------------------------------------------------------
# dropout
# ---------------------------------------------------------------------------------------------
@dataclass
class Dropout:
    method: str
    max_good_t1: float  # K: the largest |T1 hat - T1| published good, with the loss
    max_good_q: float  # W: the same of q hat
    rms_after: float  # K: T1 hat RMS over what was published good after the inputs returned
    bad_for: float  # s from the return of the inputs to the first good T1 hat
    normal_max: float  # K: the largest good error without the loss
    normal_rms: float  # K: the RMS over rms_after's span without the loss


def dropout(workdir: Path, hours: float = 6.0, slice_n: int = 3, at_h: float = 1.5, lost_min: float = 30.0):
    """The lab kiln heated from ambient; slice ``slice_n``'s T2 and T3 are lost from ``at_h``
    hours for ``lost_min`` minutes (their cells emptied in the recording replayed)."""
    cmd = simulate(workdir / "heatup.csv", hours * 3600, ["sim.start=ambient"], "--only", "thermal")
    rec = read_recording(workdir / "heatup.csv")
    t = rec.t - T0
    lost = (t >= at_h * 3600) & (t < at_h * 3600 + lost_min * 60)
    back = at_h * 3600 + lost_min * 60
    holed = Recording(rec.t, dict(rec.values), dict(rec.quality), rec.path)
    for node in ("t2", "t3"):
        name = f"thermal/slice/{slice_n}/{node}"
        holed.values[name] = np.where(lost, np.nan, rec.values[name])
        holed.quality[name] = np.where(lost, NO_SAMPLE, rec.quality[name]).astype(np.int8)
    out = []
    for method, sets in (("RISE", []), ("Kalman", KALMAN)):
        cfg = load_config_with(None, sets)
        normal = replayed(cfg, rec, workdir, f"normal-{method}")
        loss = replayed(cfg, holed, workdir, f"dropout-{method}")
        te, e1, q1 = errors(loss, rec, slice_n)
        _, eq, qq = errors(loss, rec, slice_n, "q_hat")
        tn, en, qn = errors(normal, rec, slice_n)
        good, after = q1 == GOOD, te >= back
        first_good = te[good & after]
        span = (tn >= back) & (qn == GOOD)  # the same span as rms_after, without the loss
        out.append(
            Dropout(
                method,
                float(np.max(np.abs(e1[good]))) if good.any() else math.nan,
                float(np.max(np.abs(eq[qq == GOOD]))) if (qq == GOOD).any() else math.nan,
                rms(e1[good & after]),
                float(first_good[0] - back) if first_good.size else math.inf,
                float(np.max(np.abs(en[qn == GOOD]))) if (qn == GOOD).any() else math.nan,
                rms(en[span]),
            )
        )
    return out, cmd


# ---------------------------------------------------------------------------------------------
# gains from the data
# ---------------------------------------------------------------------------------------------
def fuel_steps(hours: float, dwell_min: float, swing: float, seed: int, mean: float = 20.0) -> list[list[float]]:
    """A fuel profile (SLPM) stepping every ``dwell_min`` to mean x (1 +- up to ``swing``)."""
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, hours * 3600, dwell_min * 60)
    return [
        [float(t), round(float(mean * (1 + rng.uniform(-swing, swing))) if k else mean, 3)] for k, t in enumerate(times)
    ]


def _set_profile(points: list[list[float]]) -> list[str]:
    air = [[t, round(10 * v, 3)] for t, v in points]  # the air follows the fuel at 10:1
    return [f"sim.fuel_profile={points}", f"sim.air_profile={air}"]


def t1_rms(est: Recording, rec: Recording, after_s: float, truth: str = "sim") -> float:
    """T1 hat RMS over every slice after ``after_s``, against the ground truth ("sim") or the
    validation thermocouple ("tc", what a tuner has on a real kiln)."""
    errs = []
    n = len([s for s in est.signals if s.endswith("/t1_hat")])
    for i in range(1, n + 1):
        t, v, _ = est.samples(f"thermal/slice/{i}/t1_hat")
        ref = f"sim/thermal/slice/{i}/t1" if truth == "sim" else f"thermal/slice/{i}/t1"
        tt, vt, _ = rec.samples(ref)
        keep = t - T0 >= after_s
        errs.append(v[keep] - np.interp(t[keep], tt, vt))
    return rms(np.concatenate(errs))


# A chooser: (training recording, its path, the method's overrides, a work directory) -> the
# config of the chosen gains (a file, None for the shipped lab kiln), the overrides on it that
# select the method and set the gains, and what it did (one line).
Chooser = Callable[[Recording, Path, list[str], Path], tuple[Path | None, list[str], str]]


def grid_search(train: Recording, path: Path, base: list[str], workdir: Path) -> tuple[None, list[str], str]:
    """The best of a small grid, scored on the training run's validation thermocouple T1 (not on
    its ground truth): RISE critically damped at w = c/(R1 C2), c in 2..32 (the q observer at w/2,
    as the lab config has it); the Kalman filter's q_heat in 0.3..100."""
    rc = load_config_with(None, base).slice_rc()
    r1c2 = float(np.median(rc.r1 * rc.c2))
    if "thermal.method=kalman" in base:
        candidates = [[*base, f"thermal.kalman.q_heat={q:g}"] for q in (0.3, 1.0, 3.0, 10.0, 30.0, 100.0)]
    else:
        candidates = []
        for c in (2.0, 4.0, 7.5, 15.0, 32.0):
            w = c / r1c2
            candidates.append(
                [
                    *base,
                    f"thermal.t1_observer={{k1 = {2 * w - 1:.9g}, k2 = 0.0, tau_s = {2 / w:.9g}}}",
                    f"thermal.q_observer={{k1 = {w - 1:.9g}, k2 = 0.0, tau_s = {4 / w:.9g}}}",
                ]
            )
    scored = []
    for k, sets in enumerate(candidates):
        est = replayed(load_config_with(None, sets), train, workdir, f"grid-{k}")
        scored.append((t1_rms(est, train, 2 * 3600, truth="tc"), sets))
    best = min(scored, key=lambda s: s[0])
    return None, best[1], f"grid search: best of {len(candidates)} against the training run's validation TC"


def kilnd_tune(train: Recording, path: Path, base: list[str], workdir: Path) -> tuple[Path, list[str], str]:
    """``kilnd tune RECORDING [CONFIG] --out CONFIG.toml`` (issue 10), once it exists: the config it
    writes, with the method selected (the gains and noise densities are its own)."""
    from kilnd.cli import COMMANDS, main

    if "tune" not in COMMANDS:
        raise SystemExit("kilnd tune is not on this branch: run with --gains grid")
    out = workdir / "tuned.toml"
    if not out.exists() and main(["tune", str(path), str(DEFAULT_CONFIG), "--out", str(out)]) != 0:
        raise SystemExit("kilnd tune failed")
    return out, [s for s in base if s.startswith("thermal.method=")], "kilnd tune on the training recording"


CHOOSERS: dict[str, Chooser] = {"grid": grid_search, "tune": kilnd_tune}


@dataclass
class Gains:
    method: str
    default_rms: float
    chosen_rms: float
    chosen: list[str]  # the overrides that set the chosen gains (on the config file, if any)
    how: str


def gains(workdir: Path, chooser: Chooser, hours: float = 8.0) -> tuple[list[Gains], list[str]]:
    """Train on 30-min dwells of +-25 % fuel steps; score on a held-out run with 20-min dwells of
    +-30 % (other noise: another seed), after the first 2 h."""
    train_p = _set_profile(fuel_steps(hours, 30.0, 0.25, seed=11))
    test_p = _set_profile(fuel_steps(hours, 20.0, 0.30, seed=12)) + ["sim.seed=2"]
    cmds = [
        simulate(workdir / "train.csv", hours * 3600, train_p, "--only", "thermal"),
        simulate(workdir / "heldout.csv", hours * 3600, test_p, "--only", "thermal"),
    ]
    train, test = read_recording(workdir / "train.csv"), read_recording(workdir / "heldout.csv")
    out = []
    for method, base in (("RISE", []), ("Kalman", KALMAN)):
        path, chosen, how = chooser(train, workdir / "train.csv", base, workdir)
        default = replayed(load_config_with(None, base), test, workdir, f"heldout-default-{method}")
        tuned = replayed(load_config_with(path, chosen), test, workdir, f"heldout-chosen-{method}")
        shown = [s for s in chosen if s not in base] or [f"the gains of {path}"]
        out.append(Gains(method, t1_rms(default, test, 7200), t1_rms(tuned, test, 7200), shown, how))
    return out, cmds


# ---------------------------------------------------------------------------------------------
# speed step
# ---------------------------------------------------------------------------------------------
@dataclass
class Step:
    config: str
    rate_hz: float
    overshoot: float  # % of the step, the true kiln speed
    overshoot_est: float  # % of the step, the drive's estimate (drive/speed)
    settle_s: float  # to within SETTLE_BAND of the step, for the rest of the run
    rise_s: float  # 10 % to 90 % of the step
    ripple: float  # % of the step: the largest |speed - reference| in the 2 s before the step


SETTLE_BAND = 0.10  # of the step: wider than the load's speed ripple at the bench (up to ~9 %)


def speed_step(workdir: Path, at_s: float = 5.0, after_s: float = 5.0) -> tuple[list[Step], list[str]]:
    """The reference steps 1.9 -> 2.09 rpm at ``at_s`` with the ramp limiter out of the way; the
    start-up from standstill before it is as fast as the current limit allows (over by 3 s)."""
    out, cmds = [], []
    for name, config in (("lab", None), ("bench", BENCH)):
        cfg = load_config_with(config)
        sets = [f"drive.speed_ref_profile=[[0, 1.9], [{at_s:g}, 2.09]]", "drive.speed_ramp_rpm_per_s=1000"]
        path = workdir / f"step-{name}.csv"
        cmds.append(simulate(path, at_s + after_s, sets, "--only", "drive", "--full-rate", config=config))
        rec = read_recording(path)
        t, v, _ = rec.samples("sim/drive/speed")
        te, ve, qe = rec.samples("drive/speed")
        t, te = t - T0, te - T0
        lo, hi = 1.9, 2.09
        step = hi - lo
        after = t >= at_s
        outside = np.nonzero(after & (np.abs(v - hi) > SETTLE_BAND * step))[0]
        settle = float(t[outside[-1] + 1] - at_s) if outside.size else 0.0
        t10 = t[after & (v >= lo + 0.1 * step)][0]
        t90 = t[after & (v >= lo + 0.9 * step)][0]
        out.append(
            Step(
                name,
                cfg.loop.drive.rate_hz,
                100 * (float(np.max(v[after])) - hi) / step,
                100 * (float(np.max(ve[(te >= at_s) & (qe != BAD)])) - hi) / step,
                settle,
                float(t90 - t10),
                100 * float(np.max(np.abs(v[(t >= at_s - 2) & (t < at_s)] - lo))) / step,
            )
        )
    return out, cmds


def workdir() -> tempfile.TemporaryDirectory:
    return tempfile.TemporaryDirectory(prefix="kilnd-accuracy-")
