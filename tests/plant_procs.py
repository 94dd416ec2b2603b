"""Plant processes for tests and benchmarks: `kilnd router` and `kilnd historian` as a user runs
them, their output drained by a thread, and the bus sessions that talk to them."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import zenoh

ROOT = Path(__file__).resolve().parents[1]


class Proc:
    """A `kilnd ...` subprocess whose output (stdout and stderr, one pipe) a thread keeps."""

    def __init__(self, args: list[str], prefix: list[str] | None = None, env: dict | None = None) -> None:
        self.args = args
        self.p = subprocess.Popen(
            [*(prefix or []), sys.executable, "-m", "kilnd.cli", *args],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})},
        )
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._drain, daemon=True)
        self._t.start()

    def _drain(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line)

    def output(self) -> str:
        return "".join(self.lines)

    def wait_for(self, pattern: str, timeout: float = 30.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(pattern, self.output())
            if m:
                return m
            if self.p.poll() is not None:
                self._t.join(2.0)
                m = re.search(pattern, self.output())
                if m:
                    return m
                raise AssertionError(f"kilnd {' '.join(self.args)} exited {self.p.returncode}:\n{self.output()}")
            time.sleep(0.05)
        raise AssertionError(f"no {pattern!r} from kilnd {' '.join(self.args)} in {timeout} s:\n{self.output()}")

    def stop(self, timeout: float = 20.0) -> int:
        """SIGTERM, then SIGKILL if it does not stop; the exit code."""
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        self._t.join(2.0)
        return self.p.returncode

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
            self.p.wait(5)
        self._t.join(2.0)


def session(mode: str, connect: list[str] = (), listen: list[str] = ()) -> zenoh.Session:  # type: ignore[assignment]
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
    conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)


def start_router(endpoint: str, *extra: str, prefix: list[str] | None = None) -> Proc:
    r = Proc(["router", "--listen", endpoint, *extra], prefix=prefix)
    r.wait_for(r"kilnd router: zid \w+")
    return r


def start_historian(db: str, endpoint: str, spool: Path, *extra: str) -> Proc:
    h = Proc(["historian", "--db", db, "--connect", endpoint, "--spool", str(spool), *extra])
    h.wait_for(r"kilnd historian: storing ")
    return h


class Status:
    """The latest status object on each key of a subscription (e.g. plant/**)."""

    def __init__(self, s: zenoh.Session, keyexpr: str = "plant/**") -> None:
        self.lock = threading.Lock()
        self.latest: dict[str, dict] = {}
        self.sub = s.declare_subscriber(keyexpr, self._on)

    def _on(self, sample: Any) -> None:
        obj = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.latest[str(sample.key_expr)] = obj

    def get(self, key: str) -> dict | None:
        with self.lock:
            return self.latest.get(key)

    def wait(self, key: str, pred: Callable[[dict], bool], timeout: float = 30.0) -> dict:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            st = self.get(key)
            if st is not None and pred(st):
                return st
            time.sleep(0.05)
        raise AssertionError(f"{key}: condition not met in {timeout} s; last {self.get(key)}")


def history(s: zenoh.Session, selector: str, timeout: float = 15.0) -> tuple[list[tuple[str, dict]], list[str]]:
    """(key, payload) of each ok reply in order, and the error replies' texts."""
    ok, err = [], []
    for r in s.get(selector, timeout=timeout, consolidation=zenoh.ConsolidationMode.NONE):
        if r.ok is not None:
            ok.append((str(r.ok.key_expr), json.loads(r.ok.payload.to_bytes())))
        else:
            err.append(r.err.payload.to_bytes().decode("utf-8", "replace"))
    return ok, err
