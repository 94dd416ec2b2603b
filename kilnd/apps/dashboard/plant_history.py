"""Trends zoomed out past what the dashboard holds, from the historian.

The page's trend buffers hold the last 2 hours at most, and only since the dashboard started.
When a trend request's window begins before the oldest point held for a signal, the part before
it is asked of the plant's historian, decimated at the historian (``step=``): ``{prefix}/{signal}
?_time=[t0..t_oldest[;step=S`` with S the wider of the buffer's bucket and the window / 1200.
The answer is prepended to the buffer's points; a series says how many points came from the
historian (``"historian": n``). No historian on the bus (no reply within the timeout) is no
error: the trend shows what the dashboard holds.
"""

from __future__ import annotations

import logging
import math
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from kilnd.apps.dashboard.state import QUALITY_CODES
from kilnd.bus.encoding import decode
from kilnd.bus.time_range import format_instant

__all__ = ["HistoryFill", "StateWithHistory"]

log = logging.getLogger("kilnd.apps.dashboard")

POINTS = 1200  # at most, per signal, from the historian
TIMEOUT_S = 5.0


class HistoryFill:
    def __init__(self, session: zenoh.Session, timeout_s: float = TIMEOUT_S, workers: int = 8) -> None:
        self.session = session
        self.timeout_s = timeout_s
        self._pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="dashboard-history")

    def fetch(self, key: str, t0: float, t1: float, step: float) -> tuple[list[float], list[float | None], list[int]]:
        """(t, v, q) of ``key`` in [t0, t1[ in buckets of ``step`` s, in time order."""
        selector = f"{key}?_time=[{format_instant(t0)}..{format_instant(t1)}[;step={step!r}"
        t: list[float] = []
        v: list[float | None] = []
        q: list[int] = []
        try:
            for reply in self.session.get(selector, consolidation=zenoh.ConsolidationMode.NONE, timeout=self.timeout_s):
                if reply.ok is None:
                    log.debug("%s: %s", selector, reply.err.payload.to_bytes()[:200])
                    continue
                try:
                    obj = decode(reply.ok.payload.to_bytes())
                except ValueError:
                    continue
                ts, value = obj.get("ts"), obj.get("value")
                if not isinstance(ts, (int, float)) or not t0 <= ts < t1:
                    continue
                t.append(float(ts))
                v.append(float(value) if isinstance(value, (int, float)) and math.isfinite(value) else None)
                q.append(QUALITY_CODES.get(obj.get("quality"), 2))
        except zenoh.ZError as exc:
            log.debug("%s: %s", selector, exc)
        order = sorted(range(len(t)), key=t.__getitem__)
        return [t[i] for i in order], [v[i] for i in order], [q[i] for i in order]

    def fill(self, prefix: str, result: dict[str, Any]) -> dict[str, Any]:
        """``result`` of DashboardState.trend with the history before each series' first point."""
        t_end, window = result["t_end"], result["window"]
        t0 = t_end - window
        jobs = {}
        for key, s in result["series"].items():
            first = s["t"][0] if s["t"] else t_end
            step = max(float(s.get("step") or 0.0), window / POINTS)
            if first - t0 > step:  # the buffer starts later than the window: ask for the rest
                jobs[key] = (step, self._pool.submit(self.fetch, f"{prefix}/{key}", t0, first, step))
        for key, (step, job) in jobs.items():
            t, v, q = job.result()
            if t:
                s = result["series"][key]
                s["historian"] = len(t)
                if s["t"] and s["t"][0] - t[-1] > 3 * step:  # no data in between: a gap, not a line
                    t, v, q = t + [t[-1] + step], v + [None], q + [2]
                s["t"] = [round(x, 3) for x in t] + s["t"]
                s["v"] = v + s["v"]
                s["q"] = q + s["q"]
        return result

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)


class StateWithHistory:
    """A kiln's DashboardState whose ``trend`` also asks the historian (everything else is the
    state's own)."""

    def __init__(self, state: Any, history: HistoryFill) -> None:
        self._state = state
        self._history = history

    def __getattr__(self, name: str) -> Any:
        return getattr(self._state, name)

    def trend(self, keys: list[str], window_s: float) -> dict[str, Any]:
        result = self._state.trend(keys, window_s)
        for key in keys:  # a signal the page names but this dashboard never saw: history only
            if key not in result["series"]:
                result["series"][key] = {"step": 0.0, "t": [], "v": [], "q": []}
        out = self._history.fill(self._state.prefix, result)
        out["series"] = {k: s for k, s in out["series"].items() if s["t"] or k in self._state.trends}
        return out
