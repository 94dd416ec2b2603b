"""What an operator may retune at run time (``cmd/tune``), with the check each value must pass.

Each tunable is owned by one task, which applies it at a cycle boundary. Observer gains are
checked for stability at 1.5x the task's period, as at config load
(:func:`kilnd.config.checks.gain_problem`); RISE gains are tunable only where the RISE observer
runs (``thermal.method`` / ``drive.torque_method`` = "rise").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from kilnd.config.checks import DT_MARGIN, gain_problem
from kilnd.config.root import KilndConfig

__all__ = ["Tunable", "tunables"]


@dataclass(frozen=True, slots=True)
class Tunable:
    name: str
    task: str  # "drive" or "thermal": the task that applies it
    unit: str
    check: Callable[[float], str | None]


def _between(lo: float, hi: float, unit: str) -> Callable[[float], str | None]:
    def check(v: float) -> str | None:
        if not (math.isfinite(v) and lo <= v <= hi):
            return f"value: {v} out of bounds {lo:g} .. {hi:g} {unit}".rstrip()
        return None

    return check


def _k1(dt: float, taus: list[float]) -> Callable[[float], str | None]:
    """k1 for an observer whose slices have the time constants taus (one k1 for them all)."""

    def check(v: float) -> str | None:
        if not v > -1.0:
            return f"value: k1 = {v} must be > -1"
        for tau in dict.fromkeys(taus):
            msg = gain_problem(dt, v, tau)
            if msg is not None:
                return f"value: {msg}"
        return None

    return check


def tunables(cfg: KilndConfig) -> dict[str, Tunable]:
    d, th = cfg.drive, cfg.thermal
    dt_drive = DT_MARGIN / cfg.loop.drive.rate_hz
    dt_thermal = DT_MARGIN / cfg.loop.thermal.rate_hz
    out = [
        Tunable("drive.speed_ramp_rpm_per_s", "drive", "rpm/s", _between(0.01, 5.0, "rpm/s")),
        Tunable("drive.safe_state.creep_rpm", "drive", "rpm", _between(0.01, 2.0, "rpm")),
        Tunable("thermal.max_hold_s", "thermal", "s", _between(1.0, 86400.0, "s")),
    ]
    a = cfg.alarms  # a disabled alarm has no limit to tune
    if a.bzt_high.enabled:
        out.append(Tunable("alarms.bzt_high.limit", "thermal", "degC", _between(0.0, 2000.0, "degC")))
    if a.shell_high.enabled:
        out.append(Tunable("alarms.shell_high.limit", "thermal", "degC", _between(0.0, 1000.0, "degC")))
    if a.drive_overload.enabled:
        out.append(Tunable("alarms.drive_overload.limit", "drive", "", _between(0.1, 5.0, "x rated torque")))
    if d.torque_method == "rise":
        tau = d.torque_gains(cfg.loop.drive.rate_hz).tau_s
        out += [
            Tunable("drive.torque_observer.k1", "drive", "", _k1(dt_drive, [tau])),
            Tunable("drive.torque_observer.k2", "drive", "", _between(0.0, 1e6, "")),
        ]
    if th.method == "rise" and th.slices:
        # The gains in use: as configured, or derived per slice (a k1 sent is one for all).
        designs = dict(
            zip(("t1_observer", "q_observer"), th.observer_gains(cfg.slice_rc(), 1.0 / cfg.loop.thermal.rate_hz))
        )
        for obs, g in designs.items():
            out += [
                Tunable(f"thermal.{obs}.k1", "thermal", "", _k1(dt_thermal, [float(t) for t in g.tau])),
                Tunable(f"thermal.{obs}.k2", "thermal", "", _between(0.0, 1e6, "")),
            ]
    return {t.name: t for t in out}
