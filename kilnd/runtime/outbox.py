"""Status objects published from a thread of their own, off the loops' critical paths.

The loop statistics, device health and the drive's status objects are due once a second. Each
costs a JSON encoding (tens of microseconds) and a put; made in the drive's thread they add up to
a burst of a few hundred microseconds in one drive cycle. `Outbox.put_json` only queues the
object (a lock-free queue put); the outbox's thread, waiting on the queue without the GIL, wakes
once the loop thread sleeps and encodes and sends it. Objects are sent in the order queued; a
failure is the publisher's to count, as for any put.
"""

from __future__ import annotations

import logging
import queue
import threading

from kilnd.signals.publisher import Publisher

log = logging.getLogger("kilnd")

__all__ = ["Outbox"]


class Outbox:
    def __init__(self, publisher: Publisher, name: str = "kilnd-outbox") -> None:
        self.publisher = publisher
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self.sent = 0

    def start(self) -> None:
        self._thread.start()

    def put_json(self, handle: int, obj: dict) -> bool:
        """Queue a status object (not to be changed afterwards) to be published."""
        self._q.put((handle, obj))
        return True

    def _run(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            handle, obj = item
            try:
                self.publisher.put_json(handle, obj)
                self.sent += 1
            except Exception:
                log.exception("publishing a status object failed")

    def close(self, timeout: float = 5.0) -> None:
        """Send what is queued, then stop the thread."""
        if self._thread.is_alive():
            self._q.put(None)
            self._thread.join(timeout)
