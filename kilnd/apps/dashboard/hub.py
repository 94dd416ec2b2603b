"""Fan-out of the push thread's messages to the browsers connected to ``/events``.

Each browser has its own bounded queue, written by the push thread and read by that browser's
HTTP thread, which alone blocks on the socket. The push thread never waits for a browser: when
a queue is full (a browser that stopped reading, a slow link), the queue is emptied and the
client marked for a **resync** — its thread sends a fresh snapshot next, which replaces every
update it missed. A browser that stays stuck is dropped by its socket's send timeout.
"""

from __future__ import annotations

import threading
from collections import deque

__all__ = ["Client", "Hub"]

QUEUE_LEN = 16  # messages (4 s at the 0.25 s push interval)
MAX_CLIENTS = 32


class Client:
    def __init__(self, peer: str, maxlen: int = QUEUE_LEN) -> None:
        self.peer = peer
        self.maxlen = maxlen
        self.cond = threading.Condition()
        self.queue: deque[bytes] = deque()
        self.resync = True  # the first thing a client gets is a snapshot
        self.closed = False
        self.overflows = 0
        self.sent = 0

    def offer(self, message: bytes) -> None:
        """Queue a message; never blocks (beyond the condition's short lock)."""
        with self.cond:
            if self.closed:
                return
            if len(self.queue) >= self.maxlen:
                self.queue.clear()
                self.resync = True
                self.overflows += 1
            elif not self.resync:  # while a resync is pending, updates are redundant
                self.queue.append(message)
            self.cond.notify()

    def take(self, timeout: float) -> tuple[bool, list[bytes]]:
        """(resync needed, messages) after waiting at most ``timeout`` for either."""
        with self.cond:
            if not (self.queue or self.resync or self.closed):
                self.cond.wait(timeout)
            resync, self.resync = self.resync, False
            items = list(self.queue)
            self.queue.clear()
            return resync, items

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify()


class Hub:
    def __init__(self, max_clients: int = MAX_CLIENTS, queue_len: int = QUEUE_LEN) -> None:
        self.max_clients = max_clients
        self.queue_len = queue_len
        self._lock = threading.Lock()
        self._clients: list[Client] = []
        self.closed = False

    def add(self, peer: str) -> Client | None:
        """A new client, or None when there are ``max_clients`` already (or the hub closed)."""
        with self._lock:
            if self.closed or len(self._clients) >= self.max_clients:
                return None
            c = Client(peer, self.queue_len)
            self._clients.append(c)
            return c

    def remove(self, client: Client) -> None:
        client.close()
        with self._lock:
            if client in self._clients:
                self._clients.remove(client)

    def broadcast(self, message: bytes) -> None:
        with self._lock:
            clients = list(self._clients)
        for c in clients:
            c.offer(message)

    def stats(self) -> list[dict]:
        with self._lock:
            return [
                {"peer": c.peer, "queued": len(c.queue), "overflows": c.overflows, "sent": c.sent}
                for c in self._clients
            ]

    def close(self) -> None:
        with self._lock:
            self.closed = True
            clients = list(self._clients)
        for c in clients:
            c.close()
