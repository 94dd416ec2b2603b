"""kilnd as a user runs it, for tests: any `kilnd ...` command in its own process (`run_kilnd`
for one that ends, `Proc` for one that keeps running), a daemon with an isolated Zenoh endpoint
and key prefix, and a subscriber session that reaches it."""

from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import zenoh

from kilnd.config import DEFAULT_CONFIG

ROOT = Path(__file__).resolve().parents[1]
_ENV = {**os.environ, "PYTHONUNBUFFERED": "1"}


def kilnd_args(*args: str) -> list[str]:
    """The command line of `kilnd ARGS...` with this interpreter."""
    return [sys.executable, "-m", "kilnd.cli", *args]


def run_kilnd(*args: str, timeout: float = 60.0, stdin: str | None = None) -> subprocess.CompletedProcess:
    """Run `kilnd ARGS...` to its end; its stdout and stderr as text."""
    return subprocess.run(kilnd_args(*args), cwd=ROOT, input=stdin, capture_output=True, text=True, timeout=timeout)


class Proc:
    """A child process whose merged output is drained by a thread (so its pipe never fills):
    ``lines`` as they came, ``expect(prefix)`` to wait for one, ``send`` to its stdin."""

    def __init__(self, args: list[str], stdin: bool = False) -> None:
        self.p = subprocess.Popen(
            args,
            cwd=ROOT,
            text=True,
            stdin=subprocess.PIPE if stdin else subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            env=_ENV,
        )
        self.lines: list[str] = []
        self._new: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._drain, daemon=True).start()

    def _drain(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line)
            self._new.put(line.strip())

    def text(self) -> str:
        return "".join(self.lines)

    def expect(self, prefix: str, timeout: float) -> str:
        """The next output line that starts with ``prefix``; AssertionError with the output if none comes."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self._new.get(timeout=0.1)
            except queue.Empty:
                if self.p.poll() is not None:
                    break
                continue
            if line.startswith(prefix):
                return line
        raise AssertionError(f"no line starting {prefix!r}; output:\n{self.text()}")

    def send(self, line: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(line + "\n")
        self.p.stdin.flush()

    def stop(self, timeout: float = 15.0) -> int:
        """SIGTERM, then SIGKILL after ``timeout``; the exit status."""
        if self.p.poll() is None:
            self.p.terminate()
            try:
                self.p.wait(timeout)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)
        return self.p.returncode


def start_daemon(cfg: Path, duration: float) -> subprocess.Popen:
    """`kilnd run CFG --duration S` in its own process, output on one text pipe."""
    return subprocess.Popen(
        kilnd_args("run", str(cfg), "--duration", str(duration)),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=_ENV,
    )


def stop_daemon(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(10)


def daemon_config(
    tmp_path: Path, prefix: str, endpoint: str, connect: str | None = None, zenoh_config: Path | None = None
) -> Path:
    """The lab config with its own key prefix, listening on `endpoint` (and connecting out to
    `connect`, e.g. a recorder that listens, so it hears the daemon from its first cycle);
    `zenoh_config` becomes `[zenoh] config_file` (a zenoh JSON5 file: TLS, access control)."""
    text = DEFAULT_CONFIG.read_text()
    text = text.replace('prefix = "kiln/lab"', f'prefix = "{prefix}"', 1)
    listen = f'listen = ["{endpoint}"]' + (f'\nconnect = ["{connect}"]' if connect else "")
    if zenoh_config is not None:
        listen += f"\nconfig_file = {json.dumps(str(zenoh_config))}"  # a JSON string is a TOML one
    text = text.replace('listen = ["tcp/127.0.0.1:7447"]', listen, 1)
    assert prefix in text and endpoint in text
    path = tmp_path / "kiln.toml"
    path.write_text(text)
    return path


# The production kiln fast enough for a test: 4 rpm, a revolution every 15 s (the shipped 2 rpm:
# 30 s). The drive's safe state must not latch on a loaded machine's stalls (creep: a revolution
# would take minutes); tests/test_drive_safe_state.py covers that path.
PRODUCTION_FAST = """
[drive]
speed_ref_rpm = 4.0
[drive.safe_state]
stale_s = 5.0
max_overrun_s = 1000.0
"""


def production_config(tmp_path: Path, prefix: str, zenoh_port: int) -> Path:
    """config/production-kiln.toml (simulated backend) with its own key prefix, listening on
    tcp/127.0.0.1:`zenoh_port`, at PRODUCTION_FAST's speed."""
    from kilnd.config.examples import example_path
    from sim_hardware.bench import isolated_bench_config

    return isolated_bench_config(tmp_path, prefix, zenoh_port, PRODUCTION_FAST, base=example_path("production-kiln"))


class Collector:
    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.samples: dict[str, list[tuple[float, dict]]] = defaultdict(list)

    def __call__(self, sample) -> None:
        payload = json.loads(sample.payload.to_bytes())
        with self.lock:
            self.samples[str(sample.key_expr)].append((time.monotonic(), payload))

    def keys(self) -> set[str]:
        with self.lock:
            return set(self.samples)

    def rate(self, key: str, window: float) -> float:
        with self.lock:
            ts = [t for t, _ in self.samples[key]]
        ts = [t for t in ts if t >= ts[-1] - window]
        return (len(ts) - 1) / (ts[-1] - ts[0])

    def last(self, key: str) -> dict:
        with self.lock:
            return self.samples[key][-1][1]


def subscriber_session(endpoint: str) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([endpoint]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(conf)
