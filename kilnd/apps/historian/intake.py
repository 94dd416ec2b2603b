"""From the bus to batches: the zenoh callback only queues, a batcher thread decodes.

The callback runs on zenoh's thread and must never make a publisher wait: it appends (key,
payload bytes, zenoh timestamp, receipt time) to a bounded deque and returns; when the deque is
full (the batcher cannot keep up: a far too busy machine) the sample is dropped and counted.
Every ``batch_s`` the batcher turns what is queued into one :class:`~.spool.Batch` of rows
(:func:`kilnd.tools.pg_schema.payload_row`) and hands it to the backlog. Payloads that are not
JSON objects are counted as rejected, deletes as ignored.
"""

from __future__ import annotations

import functools
import logging
import threading
import time
from collections import deque
from typing import Any

from kilnd.apps.historian.spool import Backlog, Batch
from kilnd.tools.pg_schema import Row, payload_row

__all__ = ["Batcher", "Intake"]

log = logging.getLogger("kilnd.apps.historian")

# datetime's range (years 1..9999): a ts outside it cannot be stored
_TS_MIN, _TS_MAX = -62135596800.0, 253402300799.0


class Intake:
    """The subscriber's callback and its bounded queue."""

    def __init__(self, max_queue: int, delete_kind: Any = None) -> None:
        self.max_queue = max_queue
        self.queue: deque[tuple[str, bytes, Any, float]] = deque()
        self.received = 0
        self.dropped = 0  # the queue was full
        self.ignored = 0  # deletes
        self._delete = delete_kind

    def on_sample(self, sample: Any) -> None:
        if sample.kind == self._delete:
            self.ignored += 1
            return
        q = self.queue
        if len(q) >= self.max_queue:
            self.dropped += 1
            return
        q.append((str(sample.key_expr), sample.payload.to_bytes(), sample.timestamp, time.time()))
        self.received += 1

    def oldest_rt(self) -> float | None:
        try:
            return self.queue[0][3]
        except IndexError:
            return None


def _fallback(zts: Any, rt: float) -> float:
    if zts is not None:
        try:
            return float(zts.get_time().timestamp())
        except Exception:  # a timestamp zenoh cannot convert: the receipt time will do
            pass
    return rt


class Batcher(threading.Thread):
    """Every ``batch_s``: what the intake queued, decoded, as one batch into the backlog."""

    def __init__(self, intake: Intake, backlog: Backlog, batch_s: float = 0.5, max_rows: int = 20_000) -> None:
        super().__init__(name="historian-batcher", daemon=True)
        self.intake = intake
        self.backlog = backlog
        self.batch_s = batch_s
        self.max_rows = max_rows
        self.rejected = 0
        self.batches = 0
        self._stop_event = threading.Event()
        self._drained = threading.Event()

    def run(self) -> None:
        q = self.intake.queue
        while True:
            stopping = self._stop_event.wait(self.batch_s)
            while q:
                self._one(q)
                if not stopping and len(q) < self.max_rows:
                    break
            if stopping and not q:
                self._drained.set()
                return

    def _one(self, q: deque) -> None:
        n = min(len(q), self.max_rows)
        rows: list[Row] = []
        first_rt = None
        for _ in range(n):
            key, payload, zts, rt = q.popleft()
            if first_rt is None:
                first_rt = rt
            try:
                row = payload_row(key, payload, functools.partial(_fallback, zts, rt))
            except (ValueError, UnicodeDecodeError):
                self.rejected += 1
                if self.rejected == 1:
                    log.warning("%s: payload is not a JSON object; such samples are counted, not stored", key)
                continue
            if not _TS_MIN < row[1] < _TS_MAX:
                self.rejected += 1
                continue
            rows.append(row)
        if rows:
            self.batches += 1
            self.backlog.put(Batch(rows, first_rt if first_rt is not None else time.time()))

    def stop(self, timeout: float = 10.0) -> None:
        """Batch everything still queued, then end."""
        self._stop_event.set()
        self._drained.wait(timeout)
