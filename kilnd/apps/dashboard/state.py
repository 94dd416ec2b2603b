"""What the dashboard knows about the kiln: the latest sample of every signal, the alarms, the
status objects, the daemon's liveliness, and a trend per numeric signal.

Keys are the bus keys without the prefix (``thermal/slice/3/t1_hat``). Samples arrive as raw
bytes (:meth:`DashboardState.ingest`, called by the push thread with what the zenoh callbacks
queued); decoding happens here, never on a zenoh thread. What changed since the last call is
collected for :meth:`take_update`, so a signal that changes 50 times a second is sent to the
browsers once per push interval with its latest value ("coalescing").

Messages to the browser use short field names because a thermal cycle changes ~100 signals at
once: ``{"v": value, "u": unit, "q": quality, "ts": the sample's own time, "rt": when this
server received it (wall s), "std": ..., "h": true when it comes from a recording}``. Ages are
computed from ``rt`` against the message's ``now``, both this server's clock, so neither the
daemon's clock nor the browser's needs to agree with it. A signal's ``position_m`` (the burning
zone's, with ``thermal/bzt_hat``) is sent as ``pos``; its update interval, once it has been
received twice, as ``iv`` (s, smoothed), so a page that has just connected can tell a
once-a-revolution key from a stale one.

Axial profiles (``shell/profile``, ``thermal/profile/ti_hat``) are kept apart, with their heat
map (:mod:`kilnd.apps.dashboard.profiles`), and sent under ``profiles`` once per revolution.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from kilnd.apps.dashboard.profiles import HOT_SPOT_C, ProfileStore
from kilnd.apps.dashboard.trends import DEFAULT_TIERS, TierSpec, Trend
from kilnd.bus.encoding import decode
from kilnd.signals.profiles import is_profile

__all__ = ["DashboardState", "QUALITY_CODES"]

QUALITY_CODES = {"good": 0, "uncertain": 1, "bad": 2}
_QUALITY_NAMES = ("good", "uncertain", "bad")
STATUS = "status/"
ALARMS = "alarms/"
ALIVE = "status/alive"
MAX_TREND_KEYS = 24  # per trend request: what a page asks for, with room to spare
MAX_WINDOW_S = 24 * 3600.0


def _num(x: Any) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


class DashboardState:
    def __init__(
        self,
        prefix: str,
        tiers: tuple[TierSpec, ...] = DEFAULT_TIERS,
        clock: Callable[[], float] = time.time,
        hot_c: float = HOT_SPOT_C,
    ) -> None:
        self.prefix = prefix
        self._root = prefix + "/"
        self._tiers = tiers
        self._clock = clock
        self.lock = threading.Lock()
        self.signals: dict[str, dict[str, Any]] = {}
        self.alarms: dict[str, dict[str, Any]] = {}
        self.status: dict[str, dict[str, Any]] = {}
        self.trends: dict[str, Trend] = {}
        self.alive: bool | None = None  # None: not known yet
        self.bus: dict[str, Any] = {}
        self.history: list[dict[str, Any]] = []  # the recordings preloaded
        self.rejected = 0  # payloads that were not JSON objects
        self.profiles = ProfileStore(hot_c)
        self._d_profiles: set[str] = set()
        self._d_signals: set[str] = set()
        self._d_alarms: set[str] = set()
        self._d_status: set[str] = set()
        self._d_meta = True

    # -- input ---------------------------------------------------------------------------------
    def ingest(self, batch: Iterable[tuple[str, bytes, bool, float]]) -> None:
        """Apply queued samples: (full key, payload, is a delete, receipt wall time)."""
        with self.lock:
            for key, payload, deleted, rt in batch:
                if not key.startswith(self._root):
                    continue
                self._one(key[len(self._root) :], payload, deleted, rt)

    def _one(self, key: str, payload: bytes, deleted: bool, rt: float) -> None:
        if key == ALIVE:  # the daemon's liveliness token (from the liveliness subscriber)
            alive = not deleted
            if alive != self.alive:
                self.alive = alive
                self._d_meta = True
            return
        if key.startswith(ALARMS):
            name = key[len(ALARMS) :]
            if deleted:
                if self.alarms.pop(name, None) is not None:
                    self._d_alarms.add(name)
                return
            obj = self._decode(payload)
            if obj is not None:
                obj["rt"] = rt
                self.alarms[name] = obj
                self._d_alarms.add(name)
            return
        if key.startswith(STATUS):
            if deleted:
                return
            obj = self._decode(payload)
            if obj is not None:
                obj["rt"] = rt
                self.status[key[len(STATUS) :]] = obj
                self._d_status.add(key[len(STATUS) :])
            return
        if deleted:
            return
        obj = self._decode(payload)
        if obj is not None and is_profile(obj):
            if self.profiles.add(key, obj, rt):
                self._d_profiles.add(key)
            return
        if obj is None or "value" not in obj:
            return
        q = obj.get("quality")
        q = q if q in QUALITY_CODES else "bad"
        v = _num(obj.get("value"))
        ts = _num(obj.get("ts"))
        entry: dict[str, Any] = {
            "v": v,
            "u": obj.get("unit") if isinstance(obj.get("unit"), str) else "",
            "q": q,
            "ts": ts,
            "rt": rt,
        }
        std = _num(obj.get("std"))
        if std is not None:
            entry["std"] = std
        pos = _num(obj.get("position_m"))
        if pos is not None:
            entry["pos"] = pos
        old = self.signals.get(key)
        if old is not None and not old.get("h") and rt > old["rt"]:
            # Its update interval (smoothed as the page does): a page that has just connected
            # judges a once-a-revolution key stale by it, not by the fast signals' 5 s.
            gap, iv = rt - old["rt"], old.get("iv")
            entry["iv"] = gap if iv is None else 0.8 * iv + 0.2 * gap
        self.signals[key] = entry
        self._d_signals.add(key)
        trend = self.trends.get(key)
        if trend is None:
            trend = self.trends[key] = Trend(self._tiers)
        trend.add(ts if ts is not None else rt, v, QUALITY_CODES[q])

    def _decode(self, payload: bytes) -> dict[str, Any] | None:
        try:
            return decode(payload)
        except ValueError:
            self.rejected += 1
            return None

    def set_alive(self, alive: bool) -> None:
        with self.lock:
            if alive != self.alive:
                self.alive = alive
                self._d_meta = True

    def set_bus(self, info: dict[str, Any]) -> None:
        with self.lock:
            if info != self.bus:
                self.bus = info
                self._d_meta = True

    def preload(self, name: str, t: np.ndarray, v: np.ndarray, q: np.ndarray, unit: str) -> None:
        """A recorded signal into its trend, and as its latest value unless the bus gave one."""
        if t.size == 0:
            return
        with self.lock:
            trend = self.trends.get(name)
            if trend is None:
                trend = self.trends[name] = Trend(self._tiers)
            trend.extend(t, v, q)
            cur = self.signals.get(name)
            if cur is None or cur.get("h"):
                last_v = float(v[-1])
                self.signals[name] = {
                    "v": last_v if math.isfinite(last_v) else None,
                    "u": unit,
                    "q": _QUALITY_NAMES[max(0, min(2, int(q[-1])))],
                    "ts": float(t[-1]),
                    "rt": float(t[-1]),
                    "h": True,
                }
                self._d_signals.add(name)

    # -- output --------------------------------------------------------------------------------
    def _meta(self, now: float) -> dict[str, Any]:
        return {
            "now": now,
            "prefix": self.prefix,
            "alive": self.alive,
            "bus": self.bus,
            "history": self.history,
            "rejected": self.rejected,
        }

    def snapshot(self) -> dict[str, Any]:
        with self.lock:
            return {
                "type": "snapshot",
                **self._meta(self._clock()),
                "signals": dict(self.signals),
                "alarms": dict(self.alarms),
                "status": dict(self.status),
                "profiles": dict(self.profiles.latest),
            }

    def take_update(self) -> dict[str, Any] | None:
        """What changed since the last call (None: nothing); clears the change sets."""
        with self.lock:
            if not (self._d_signals or self._d_alarms or self._d_status or self._d_meta or self._d_profiles):
                return None
            msg: dict[str, Any] = {"type": "update", "now": self._clock()}
            if self._d_meta:
                msg.update(self._meta(msg["now"]))
            msg["signals"] = {k: self.signals[k] for k in self._d_signals if k in self.signals}
            msg["alarms"] = {k: self.alarms.get(k) for k in self._d_alarms}  # None: removed
            msg["status"] = {k: self.status[k] for k in self._d_status}
            if self._d_profiles:
                msg["profiles"] = {k: self.profiles.take_update(k) for k in self._d_profiles}
                self._d_profiles.clear()
            self._d_signals.clear()
            self._d_alarms.clear()
            self._d_status.clear()
            self._d_meta = False
            return msg

    def heatmap(self, key: str, window_s: float) -> dict[str, Any] | None:
        """A profile's heat map over the last ``window_s`` (None: no such profile)."""
        with self.lock:
            return self.profiles.heatmap(key, window_s)

    def trend(self, keys: list[str], window_s: float) -> dict[str, Any]:
        """The trend of each key over the last ``window_s`` before the newest sample of any
        trend (the daemon's time, so a recording from yesterday shows its own last hours)."""
        with self.lock:
            ends = [tr.last_t for tr in self.trends.values() if tr.last_t is not None]
            t_end = max(ends) if ends else self._clock()
            series: dict[str, Any] = {}
            for key in keys:
                tr = self.trends.get(key)
                if tr is None:
                    continue
                width, t, v, q = tr.window(t_end, window_s)
                series[key] = {
                    "step": width,
                    "t": [round(x, 3) for x in t.tolist()],
                    "v": [x if math.isfinite(x) else None for x in v.tolist()],
                    "q": q.tolist(),
                }
            return {"t_end": t_end, "window": window_s, "series": series}
