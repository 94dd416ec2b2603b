"""The dashboard's side of the Zenoh bus: one subscriber on ``{prefix}/**``, the daemon's
liveliness token, and the one command it forwards (``cmd/alarm/ack``).

zenoh calls the callbacks on its own threads, where nothing may block or take long: they take
no lock and only append (key, payload bytes, is-delete, receipt time) to a bounded deque. The push thread drains
it (:meth:`Bridge.drain`) and the state decodes. If the push thread ever fell that far behind,
the oldest samples are dropped and counted, never the bus blocked.
"""

from __future__ import annotations

import collections
import itertools
import json
import logging
import secrets
import time
from typing import Any

import zenoh

from kilnd.apps.dashboard.state import ALIVE, DashboardState
from kilnd.bus.encoding import decode
from kilnd.bus.errors import BusError, zenoh_message

__all__ = ["Bridge", "ACK_KEY"]

log = logging.getLogger("kilnd.apps.dashboard")

ACK_KEY = "cmd/alarm/ack"
BACKLOG = 50_000  # samples between two drains (0.25 s): ~30x the lab kiln's rate
ALIVE_GRACE_S = 3.0  # no liveliness token by then: the daemon is not there
MAX_ALARM_NAME = 200


class Bridge:
    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        state: DashboardState,
        ack_timeout_s: float = 5.0,
        backlog: int = BACKLOG,
    ) -> None:
        self.session = session
        self.prefix = prefix
        self.state = state
        self.ack_timeout_s = ack_timeout_s
        self._queue: collections.deque[tuple[str, bytes, bool, float]] = collections.deque(maxlen=backlog)
        self.dropped = 0
        self._ids = itertools.count(1)
        self._tag = secrets.token_hex(2)  # tells two dashboards' command ids apart in the log
        self._started = time.monotonic()
        self._handles: list[Any] = []

    def start(self) -> None:
        try:
            self._handles.append(self.session.declare_subscriber(f"{self.prefix}/**", self._on_sample))
            self._handles.append(
                self.session.liveliness().declare_subscriber(f"{self.prefix}/{ALIVE}", self._on_alive, history=True)
            )
        except zenoh.ZError as exc:
            raise BusError(f"cannot subscribe to {self.prefix}/**: {zenoh_message(exc)}") from None

    # -- zenoh threads -------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        q = self._queue
        if len(q) == q.maxlen:
            self.dropped += 1
        q.append((str(sample.key_expr), sample.payload.to_bytes(), sample.kind == zenoh.SampleKind.DELETE, time.time()))

    def _on_alive(self, sample: zenoh.Sample) -> None:
        # the token's key is {prefix}/status/alive: queued like a sample, applied by the state
        self._queue.append((str(sample.key_expr), b"", sample.kind == zenoh.SampleKind.DELETE, time.time()))

    # -- push thread ---------------------------------------------------------------------------
    def drain(self) -> list[tuple[str, bytes, bool, float]]:
        out = []
        q = self._queue
        while True:
            try:
                out.append(q.popleft())
            except IndexError:
                return out

    def poll(self) -> None:
        """Refresh what the page shows about the bus itself (about once a second)."""
        try:
            peers = len(list(self.session.info.peers_zid()))
            routers = len(list(self.session.info.routers_zid()))
        except zenoh.ZError:  # session closing
            return
        self.state.set_bus({"peers": peers, "routers": routers, "dropped": self.dropped})
        if self.state.alive is None and time.monotonic() - self._started > ALIVE_GRACE_S:
            self.state.set_alive(False)

    # -- HTTP threads --------------------------------------------------------------------------
    def ack(self, alarm: str, source: str) -> dict[str, Any]:
        """Send ``cmd/alarm/ack`` for one alarm (or "all") and wait for the reply.

        Every reply is returned; the one shown is the first that accepted, else the first. Two
        repliers mean two daemons on one prefix (or a test double): the page says so.
        """
        cid = f"dash-{self._tag}-{next(self._ids)}"
        key = f"{self.prefix}/{ACK_KEY}"
        body = json.dumps({"id": cid, "alarm": alarm}).encode()
        replies: list[dict[str, Any]] = []
        try:
            for reply in self.session.get(
                key, payload=body, timeout=self.ack_timeout_s, consolidation=zenoh.ConsolidationMode.NONE
            ):
                replies.append(_reply(reply))
        except zenoh.ZError as exc:
            log.warning("ack %s id=%s from %s: query failed: %s", alarm, cid, source, zenoh_message(exc))
            return {"ok": False, "id": cid, "alarm": alarm, "error": f"query failed: {zenoh_message(exc)}"}
        if not replies:
            log.warning("ack %s id=%s from %s: no reply within %.0f s", alarm, cid, source, self.ack_timeout_s)
            return {
                "ok": False,
                "id": cid,
                "alarm": alarm,
                "error": f"no reply on {key} within {self.ack_timeout_s:g} s (is the daemon running and reachable?)",
            }
        chosen = next((r for r in replies if r.get("accepted") is True), replies[0])
        log.info(
            "ack %s id=%s from %s: %s (%s)%s",
            alarm,
            cid,
            source,
            "accepted" if chosen.get("accepted") else "rejected",
            chosen.get("reason"),
            f" [{len(replies)} replies]" if len(replies) > 1 else "",
        )
        return {"ok": True, "id": cid, "alarm": alarm, "reply": chosen, "replies": replies}

    def close(self) -> None:
        for h in self._handles:
            try:
                h.undeclare()
            except Exception:  # the session may be closed already
                pass
        self._handles.clear()


def _reply(reply: zenoh.Reply) -> dict[str, Any]:
    if reply.ok is not None:
        try:
            obj = decode(reply.ok.payload.to_bytes())
        except ValueError as exc:
            return {"accepted": False, "reason": f"unreadable reply: {exc}"}
        return {"id": obj.get("id"), "accepted": obj.get("accepted") is True, "reason": str(obj.get("reason", ""))}
    err = reply.err
    text = err.payload.to_bytes().decode("utf-8", "replace") if err is not None else "?"
    return {"accepted": False, "reason": f"error reply: {text}"}
