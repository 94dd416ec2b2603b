"""The Zenoh side of the gateway: samples into the asyncio loop, commands out as queries.

Zenoh calls back on its own threads. :class:`Inbox` keeps only the latest payload of each key
under a lock (a key published at 50 Hz while the loop is busy costs one dict slot, not a
growing queue) and wakes the loop's single consumer with ``call_soon_threadsafe`` at most once
per batch: the gateway can never fall behind the bus, it skips intermediate samples instead.
The number of distinct keys is bounded too (a stray publisher cannot grow it without limit).

:func:`send_command` sends one command query with a callback handler and awaits the replies
on the loop, so a write waiting for the daemon blocks neither the loop nor a thread.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import zenoh

__all__ = ["Inbox", "CommandOutcome", "send_command"]

log = logging.getLogger(__name__)

# key -> (payload, deleted)
Batch = dict[str, tuple[bytes, bool]]


class Inbox:
    """Latest sample per key, handed from zenoh threads to one consumer on the asyncio loop.

    ``on_sample`` is the zenoh callback; :meth:`run` awaits batches and passes each to
    ``handle`` (one at a time, so updates of one key are applied in order), then waits
    ``batch_s`` so that a burst of cycles coalesces into one batch.
    """

    def __init__(
        self,
        loop: asyncio.AbstractEventLoop,
        handle: Callable[[Batch], Awaitable[None]],
        max_keys: int = 20_000,
        batch_s: float = 0.02,
    ) -> None:
        self._loop = loop
        self._handle = handle
        self._max_keys = max_keys
        self._batch_s = batch_s
        self._lock = threading.Lock()
        self._pending: Batch = {}
        self._woken = False
        self._event = asyncio.Event()
        self.received = 0
        self.coalesced = 0  # samples replaced by a newer one before the loop took them
        self.refused = 0  # samples of new keys beyond max_keys
        self._delete = zenoh.SampleKind.DELETE

    def on_sample(self, sample: zenoh.Sample) -> None:  # zenoh thread: keep it short
        try:
            key = str(sample.key_expr)
            item = (sample.payload.to_bytes(), sample.kind == self._delete)
        except Exception:  # never raise into zenoh
            return
        with self._lock:
            self.received += 1
            if key in self._pending:
                self.coalesced += 1
            elif len(self._pending) >= self._max_keys:
                self.refused += 1
                return
            self._pending[key] = item
            if self._woken:
                return
            self._woken = True
        try:
            self._loop.call_soon_threadsafe(self._event.set)
        except RuntimeError:  # the loop is closed: the gateway is shutting down
            pass

    def take(self) -> Batch:
        with self._lock:
            batch, self._pending = self._pending, {}
            self._woken = False
        return batch

    async def run(self) -> None:
        while True:
            await self._event.wait()
            self._event.clear()
            batch = self.take()
            if batch:
                try:
                    await self._handle(batch)
                except Exception:  # one bad batch must not stop the gateway
                    log.exception("failed to apply a batch of %d samples", len(batch))
            await asyncio.sleep(self._batch_s)


@dataclass(frozen=True)
class CommandOutcome:
    """What became of one command query."""

    answered: bool  # a reply arrived
    accepted: bool = False
    reason: str = ""
    timed_out: bool = False  # no reply within the timeout (vs. no queryable at all)
    error: str = ""  # an error reply or a reply that is not the daemon's JSON


async def send_command(session: zenoh.Session, key: str, payload: dict[str, Any], timeout: float) -> CommandOutcome:
    """Send ``payload`` as a query on ``key`` and return the daemon's verdict.

    The first well-formed reply decides. A query that ends without a reply before ``timeout``
    found no queryable (the daemon is not running or not reachable); one that ends at the
    timeout was not answered in time.
    """
    loop = asyncio.get_running_loop()
    done = loop.create_future()
    replies: list[tuple[bool, bytes]] = []
    lock = threading.Lock()

    def on_reply(reply: zenoh.Reply) -> None:  # zenoh thread
        try:
            if reply.ok is not None:
                item = (True, reply.ok.payload.to_bytes())
            else:
                item = (False, reply.err.payload.to_bytes() if reply.err is not None else b"")
        except Exception:
            item = (False, b"unreadable reply")
        with lock:
            replies.append(item)

    def on_done() -> None:  # zenoh thread: the query is finished (all replies or timeout)
        def finish() -> None:
            if not done.done():
                done.set_result(None)

        try:
            loop.call_soon_threadsafe(finish)
        except RuntimeError:
            pass

    t0 = time.monotonic()
    try:
        session.get(
            key,
            zenoh.handlers.Callback(on_reply, on_done),
            payload=json.dumps(payload),
            encoding=zenoh.Encoding.APPLICATION_JSON,
            timeout=timeout,
        )
    except zenoh.ZError as exc:
        return CommandOutcome(answered=False, error=f"query failed: {exc}")
    try:
        # zenoh ends the query at its timeout; the margin covers a late drop callback.
        await asyncio.wait_for(asyncio.shield(done), timeout + 2.0)
    except TimeoutError:
        pass
    elapsed = time.monotonic() - t0
    with lock:
        got = list(replies)
    errors = []
    for ok, body in got:
        if not ok:
            errors.append(body.decode("utf-8", "replace")[:200] or "error reply")
            continue
        try:
            obj = json.loads(body)
        except ValueError:
            errors.append("reply is not JSON")
            continue
        if isinstance(obj, dict) and isinstance(obj.get("accepted"), bool):
            reason = obj.get("reason")
            return CommandOutcome(
                answered=True, accepted=obj["accepted"], reason=reason if isinstance(reason, str) else ""
            )
        errors.append("reply without 'accepted'")
    if errors:
        return CommandOutcome(answered=True, error="; ".join(errors))
    return CommandOutcome(answered=False, timed_out=elapsed >= 0.9 * timeout)
