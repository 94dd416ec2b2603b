"""Command intake over Zenoh: a queryable on ``{prefix}/cmd/**``.

A client sends a command as a query with a payload,
``session.get("{prefix}/cmd/drive/speed", payload=b'{"id": "a1", "speed_rpm": 1.95}')``, and
gets one JSON reply ``{"id": ..., "accepted": true|false, "reason": ...}``. Accepted means
validated and queued: the loop applies it at its next cycle boundary (see ``status/commands``).

The queryable callback runs on a zenoh thread under the GIL, so it stays short: a token-bucket
check, one pydantic parse of at most 1 KiB, a non-blocking queue put, a reply and a log line.
It never touches the loop's state.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Callable, Sequence

import zenoh

from kilnd.bus.errors import BusError, zenoh_message
from kilnd.operator.commands import CommandLimits, CommandQueue, RateLimiter, Rejection, parse_command
from kilnd.signals.names import check_key

__all__ = ["CommandIntake", "CMD_PREFIX"]

log = logging.getLogger(__name__)
CMD_PREFIX = "cmd"


class CommandIntake:
    """``route(cmd)`` names the queues of the tasks that apply a command (default: ``queue``);
    ``gate(cmd)`` says why the daemon's present state refuses it (a speed setpoint while the
    drive creeps in its safe state), or None. Both run on zenoh's thread: they only read."""

    def __init__(
        self,
        session: zenoh.Session,
        prefix: str,
        limits: CommandLimits,
        clock_now: Callable[[], float],
        queue: CommandQueue | None = None,
        route: Callable[[object], Sequence[CommandQueue]] | None = None,
        gate: Callable[[object], str | None] | None = None,
        on_queued: Callable[[object], None] | None = None,
    ) -> None:
        self.prefix = check_key(prefix, "prefix")
        self.limits = limits
        self.now = clock_now
        self.queue = queue if queue is not None else CommandQueue(limits.queue_len)
        self.limiter = RateLimiter(limits.rate_per_s, limits.burst)
        self.route = route if route is not None else (lambda cmd: (self.queue,))
        self.gate = gate
        self.on_queued = on_queued
        self._root = f"{self.prefix}/{CMD_PREFIX}/"
        self._lock = threading.Lock()  # zenoh may call back from several threads at once
        self.accepted = 0
        self.rejected = 0
        key = f"{self.prefix}/{CMD_PREFIX}/**"
        try:
            self._queryable = session.declare_queryable(key, self._on_query)
        except zenoh.ZError as exc:
            raise BusError(f"cannot declare the command queryable {key!r}: {zenoh_message(exc)}") from None

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            key = str(query.key_expr)
            suffix = key[len(self._root) :] if key.startswith(self._root) else key
            payload = query.payload.to_bytes() if query.payload is not None else b""
            with self._lock:
                result = parse_command(suffix, payload, self.limits, self.limiter, self.now())
                refused = None
                if not isinstance(result, Rejection) and self.gate is not None:
                    refused = self.gate(result)
                if isinstance(result, Rejection):
                    cid, accepted, reason = result.id, False, result.reason
                elif refused is not None:
                    cid, accepted, reason = result.id, False, refused
                else:
                    queues = self.route(result)
                    if all(len(q) < q.maxlen for q in queues) and all(q.put(result) for q in queues):
                        cid, accepted, reason = result.id, True, "queued; applied at the next cycle"
                        if self.on_queued is not None:
                            self.on_queued(result)
                    else:
                        cid, accepted, reason = result.id, False, "command queue full"
                if accepted:
                    self.accepted += 1
                else:
                    self.rejected += 1
            src = query.source_info
            source = str(src.source_id) if src is not None and src.source_id is not None else "unknown"
            log.info(
                "command %s id=%s from %s: %s (%s)%s",
                key,
                cid,
                source,
                "accepted" if accepted else "rejected",
                reason,
                "" if accepted else f" payload={payload[:120]!r}",
            )
            query.reply(
                query.key_expr,
                json.dumps({"id": cid, "accepted": accepted, "reason": reason}),
                encoding=zenoh.Encoding.APPLICATION_JSON,
            )
        except Exception:  # never let an exception out into zenoh's thread
            log.exception("command intake failed on a query")

    def close(self) -> None:
        try:
            self._queryable.undeclare()
        except Exception:  # session already closed
            pass
