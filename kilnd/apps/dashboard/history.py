"""Recordings (kilnd's CSV format, :func:`kilnd.tools.csv_format.read_recording`) into the trend buffers.

A dashboard started after the daemon (or after a restart) shows the hours before it from the
file ``kilnd record`` writes; with no daemon at all it shows a recording as it was. Only what
the trend tiers hold is kept (the last 2 hours by default), so once loaded a day-long file costs
no more memory than a live session (reading it takes what ``read_recording`` needs, once).

A recording's axial profiles (its ``.profiles.csv``) preload the profiles' heat maps (their last
revolutions) and latest profile.

A recording has no units (the CSV header names signals only), so the units of kilnd's own
signals are taken from the key's last part (``t1_hat`` -> degC); a live sample's unit replaces
it as soon as one arrives.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from pathlib import Path

from kilnd.apps.dashboard.state import DashboardState
from kilnd.signals.profiles import profile_payload
from kilnd.tools.csv_format import Recording, RecordingError, read_recording

__all__ = ["load_history", "unit_hint", "RecordingError"]

# The units of kilnd's signals (docs/bus-keys.md); the first match wins.
_UNITS = (
    (re.compile(r"(^|/)t[1-4](_hat)?$|/temperature$"), "degC"),
    (re.compile(r"(^|/)(q|q_hat|heat_rate)$"), "W"),
    (re.compile(r"(^|/)(r[12]_hat)$"), "K/W"),
    (re.compile(r"(^|/)(c[12]_hat)$"), "J/K"),
    (re.compile(r"(^|/)(fuel_flow|air_flow)$"), "SLPM"),
    (re.compile(r"drive/(speed|speed_ref)$"), "rpm"),
    (re.compile(r"drive/motor_speed$"), "rad/s"),
    (re.compile(r"drive/(armature_current|current_ref)$"), "A"),
    (re.compile(r"drive/command$"), "V"),
    (re.compile(r"drive/(kiln_)?torque(_hat)?$"), "N*m"),
)


def unit_hint(name: str) -> str:
    for pattern, unit in _UNITS:
        if pattern.search(name):
            return unit
    return ""


def _load_one(state: DashboardState, rec: Recording) -> int:
    n = 0
    for name in rec.signals:
        if name.startswith(("alarms/", "status/")):
            # `kilnd record` keeps an alarm's "value" like a signal's; as a trend it would only
            # duplicate the signal it watches, and the page shows live alarms from the bus
            continue
        t, v, q = rec.samples(name)
        if t.size:
            state.preload(name, t, v, q, unit_hint(name))
            n += 1
    for name, series in rec.profiles.items():
        first = max(0, len(series) - state.profiles.rows)  # only what the heat map keeps
        with state.lock:
            for k in range(first, len(series)):
                z, v, q = series.at(k)
                obj = profile_payload(z, v, "degC", q, float(series.t[k]), int(series.revolution[k]))
                state.profiles.add(name, obj, float(series.t[k]))
            state.profiles.take_update(name)  # preloaded rows are in the heat map already
        n += 1
    return n


def _first_profile(rec: Recording) -> float:
    return min((float(s.t[0]) for s in rec.profiles.values() if len(s)), default=float("inf"))


def load_history(state: DashboardState, paths: list[str], column_map: Mapping[str, str] | None = None) -> list[dict]:
    """Read every recording (RecordingError on the first bad one) and preload them oldest
    first, so the trend buffers stay in time order. Returns what was loaded, per file."""
    recs = [read_recording(p, column_map) for p in paths]
    recs.sort(key=lambda r: float(r.t[0]) if len(r) else _first_profile(r))
    loaded = []
    for rec in recs:
        n = _load_one(state, rec)
        info = {
            "path": str(Path(rec.path).name),
            "signals": n,
            "rows": len(rec),
            "t0": float(rec.t[0]) if len(rec) else None,
            "t1": float(rec.t[-1]) if len(rec) else None,
        }
        loaded.append(info)
    with state.lock:
        state.history = loaded
    return loaded
