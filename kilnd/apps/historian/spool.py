"""The historian's batches, the bounded local spool they wait in while the database is down or
slow, and the backlog that keeps them in order.

A :class:`Batch` is the rows of one batching interval with a random id (a UUID): the writer
commits the id in the same transaction as the rows (``kilnd.batches``), so a batch whose commit
outcome is unknown (the connection broke during the commit, or the process stopped before it
removed the spool file) is looked up before it is written again, and nothing is stored twice.

The spool is a directory of files, one per batch, named ``<first receipt ns>-<counter>.batch``
so that they sort in arrival order; each is one JSON object ``{"v": 1, "id": ..., "first_rt": ...,
"rows": [[key, ts, value, quality, unit, std, extra], ...]}``, written to a ``.tmp`` file,
fsynced and renamed, so a crash leaves either the whole batch or none of it. It survives the
process: at start the historian writes what a previous run left. It is bounded in bytes; a
batch that does not fit is dropped and counted, never the ones already spooled.

:class:`Backlog` is where batches wait for the writer: a few in memory while the database keeps
up, on disk as soon as memory is full or anything is spooled already, so that batches reach the
database in the order they were made.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import threading
import time
import uuid
from collections import deque
from pathlib import Path
from typing import Any

from kilnd.tools.pg_schema import Row

__all__ = ["Backlog", "Batch", "Spool", "SpoolError"]

log = logging.getLogger("kilnd.apps.historian")

SUFFIX = ".batch"


class SpoolError(Exception):
    """The spool directory cannot be used (a user's mistake: its path or its permissions)."""


class Batch:
    __slots__ = ("id", "rows", "first_rt", "path", "nbytes", "uncertain")

    def __init__(
        self, rows: list[Row], first_rt: float, id: str | None = None, path: Path | None = None, nbytes: int = 0
    ) -> None:
        self.id = id or str(uuid.uuid4())
        self.rows = rows
        self.first_rt = first_rt  # when the oldest of its samples arrived (Unix s): the lag
        self.path = path  # its spool file, once spooled
        self.nbytes = nbytes
        # Its commit outcome is unknown: ask kilnd.batches before writing it.
        self.uncertain = path is not None

    def __len__(self) -> int:
        return len(self.rows)


class Spool:
    """Batches on disk, oldest first, at most ``max_bytes`` of them."""

    def __init__(self, directory: str | Path, max_bytes: int) -> None:
        self.dir = Path(directory)
        self.max_bytes = max_bytes
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            probe = self.dir / ".probe"
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise SpoolError(f"spool directory {self.dir}: {exc.strerror or exc}") from None
        for tmp in self.dir.glob("*.tmp"):  # a write that a crash cut short
            tmp.unlink(missing_ok=True)
        self._files: deque[tuple[Path, int]] = deque((p, p.stat().st_size) for p in sorted(self.dir.glob("*" + SUFFIX)))
        self.bytes = sum(n for _, n in self._files)
        self._counter = itertools.count()
        self.corrupt = 0

    def __len__(self) -> int:
        return len(self._files)

    def add(self, batch: Batch) -> bool:
        """Write ``batch`` (False, nothing written, when it would pass ``max_bytes`` or the disk
        refuses it)."""
        data = json.dumps(
            {"v": 1, "id": batch.id, "first_rt": batch.first_rt, "rows": batch.rows},
            separators=(",", ":"),
            allow_nan=False,
            ensure_ascii=False,
        ).encode("utf-8")
        if self.bytes + len(data) > self.max_bytes:
            return False
        name = f"{int(batch.first_rt * 1e9):020d}-{next(self._counter):08d}{SUFFIX}"
        path = self.dir / name
        tmp = path.with_suffix(".tmp")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            log.error("spool: cannot write %s: %s", path, exc.strerror or exc)
            return False
        self._files.append((path, len(data)))
        if len(self._files) > 1 and self._files[-2][0].name > name:  # spilled at shutdown: older
            self._files = deque(sorted(self._files))
        self.bytes += len(data)
        batch.path, batch.nbytes = path, len(data)
        return True

    def peek(self, max_rows: int) -> list[Batch]:
        """The oldest batches, up to ``max_rows`` rows (at least one batch), read from disk."""
        out: list[Batch] = []
        rows = 0
        for path, nbytes in list(self._files):
            if out and rows >= max_rows:
                break
            batch = self._read(path, nbytes)
            if batch is None:
                continue
            out.append(batch)
            rows += len(batch)
        return out

    def _read(self, path: Path, nbytes: int) -> Batch | None:
        try:
            obj = json.loads(path.read_bytes())
            rows = [tuple(r) for r in obj["rows"]]
            return Batch(rows, float(obj["first_rt"]), str(obj["id"]), path, nbytes)  # type: ignore[arg-type]
        except (OSError, ValueError, KeyError, TypeError) as exc:
            # unreadable: set aside (never retried for ever, never silently deleted)
            self.corrupt += 1
            log.error("spool: %s is unreadable (%s); moved to %s.bad", path, exc, path.name)
            try:
                os.replace(path, path.with_suffix(".bad"))
            except OSError:
                pass
            self._forget(path)
            return None

    def remove(self, batch: Batch) -> None:
        if batch.path is None:
            return
        batch.path.unlink(missing_ok=True)
        self._forget(batch.path)

    def _forget(self, path: Path) -> None:
        for i, (p, n) in enumerate(self._files):
            if p == path:
                del self._files[i]
                self.bytes -= n
                return

    def oldest_rt(self) -> float | None:
        if not self._files:
            return None
        try:
            return int(self._files[0][0].name.split("-", 1)[0]) / 1e9
        except ValueError:
            return None


class Backlog:
    """Batches waiting for the writer, in the order they were made: up to ``memory`` batches in
    memory while nothing is spooled, the rest in the spool."""

    def __init__(self, spool: Spool, memory: int = 4) -> None:
        self.spool = spool
        self.memory = memory
        self._mem: deque[Batch] = deque()
        self._lock = threading.Condition()
        self.dropped = 0  # rows of batches the spool had no room for
        self.spooled_rows = 0
        self._warned = 0.0

    def put(self, batch: Batch) -> None:
        with self._lock:
            if not len(self.spool) and len(self._mem) < self.memory:
                self._mem.append(batch)
            elif self.spool.add(batch):
                self.spooled_rows += len(batch)
            else:
                self.dropped += len(batch)
                now = time.monotonic()
                if now - self._warned > 10.0:
                    self._warned = now
                    log.error(
                        "spool full (%d of %d bytes): %d rows dropped so far",
                        self.spool.bytes,
                        self.spool.max_bytes,
                        self.dropped,
                    )
            self._lock.notify_all()

    def take(self, max_rows: int, timeout: float) -> list[Batch]:
        """The oldest batches (up to ``max_rows`` rows, at least one) without removing them;
        waits up to ``timeout`` for one."""
        with self._lock:
            if not self._mem and not len(self.spool):
                self._lock.wait(timeout)
            if self._mem:
                out, rows = [], 0
                for b in self._mem:
                    if out and rows + len(b) > max_rows:
                        break
                    out.append(b)
                    rows += len(b)
                return out
            return self.spool.peek(max_rows) if len(self.spool) else []

    def done(self, batches: list[Batch]) -> None:
        """The batches are in the database: forget them."""
        with self._lock:
            for b in batches:
                if b.path is not None:
                    self.spool.remove(b)
                elif self._mem and self._mem[0] is b:
                    self._mem.popleft()
                else:
                    try:
                        self._mem.remove(b)
                    except ValueError:
                        pass

    def spill(self) -> int:
        """Move the batches in memory to the spool (at shutdown); rows that did not fit are
        dropped and counted. Returns the rows spooled."""
        with self._lock:
            moved = 0
            # Everything in memory is older than everything spooled (see put): keep that order
            # by writing them with their own arrival times, which sort first.
            while self._mem:
                b = self._mem.popleft()
                if self.spool.add(b):
                    moved += len(b)
                    self.spooled_rows += len(b)
                else:
                    self.dropped += len(b)
            return moved

    def stats(self) -> dict[str, Any]:
        with self._lock:
            mem_rows = sum(len(b) for b in self._mem)
            oldest = self._mem[0].first_rt if self._mem else self.spool.oldest_rt()
            return {
                "memory_batches": len(self._mem),
                "memory_rows": mem_rows,
                "spool_batches": len(self.spool),
                "spool_bytes": self.spool.bytes,
                "spool_max_bytes": self.spool.max_bytes,
                "spool_corrupt": self.spool.corrupt,
                "dropped": self.dropped,
                "oldest_rt": oldest,
            }
