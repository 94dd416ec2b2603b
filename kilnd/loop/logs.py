"""Logging that never blocks a loop thread: records go through a queue to one writer thread.

A full stderr pipe or a slow journald would otherwise stall the 1 kHz task inside a warning.
"""

from __future__ import annotations

import atexit
import logging
import logging.handlers
import queue

FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"


def setup_logging(level: str = "INFO") -> logging.handlers.QueueListener:
    q: queue.SimpleQueue = queue.SimpleQueue()
    writer = logging.StreamHandler()
    writer.setFormatter(logging.Formatter(FORMAT))
    listener = logging.handlers.QueueListener(q, writer, respect_handler_level=False)
    root = logging.getLogger()
    root.handlers[:] = [logging.handlers.QueueHandler(q)]
    root.setLevel(level)
    listener.start()
    atexit.register(listener.stop)  # flush what is queued at exit
    return listener
