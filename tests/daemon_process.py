"""A daemon as a user runs it, for tests: `kilnd run` in its own process with an isolated Zenoh
endpoint and key prefix, and a subscriber session that reaches it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import zenoh

from kilnd.config import DEFAULT_CONFIG

ROOT = Path(__file__).resolve().parents[1]


def start_daemon(cfg: Path, duration: float) -> subprocess.Popen:
    """`kilnd run CFG --duration S` in its own process, output on one text pipe."""
    return subprocess.Popen(
        [sys.executable, "-m", "kilnd.cli", "run", str(cfg), "--duration", str(duration)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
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
